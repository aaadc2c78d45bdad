"""``daetissue segment-to-scene`` (issue 16, Build 1)."""

import logging
from pathlib import Path

import numpy as np

import daetissue
from daetissue.apps.cli import main
from daetissue.scene.labels import centroids, read_label_image

IHC = Path(__file__).parent / "data" / "ihc_nuclei.tif"


def test_segment_to_scene_writes_centres_and_a_valid_scene(tmp_path, capsys):
    out = tmp_path / "ihc" / "tissue.toml"
    assert main(["segment-to-scene", str(IHC), "--pixel-size", "0.5", "--out",
                 str(out)]) == 0
    assert f"{out}: 187 cells" in capsys.readouterr().out
    cells = np.loadtxt(tmp_path / "ihc" / "tissue_cells.csv", delimiter=",", skiprows=1)
    labels, P, _ = centroids(read_label_image(IHC), 0.5)
    kept = labels != 117                     # the one cell the r/R filter leaves alone
    np.testing.assert_array_equal(cells[:, 0], labels[kept])
    np.testing.assert_allclose(cells[:, 1:], P[kept], rtol=1e-8)
    scene = daetissue.load_scene(out)
    np.testing.assert_array_equal(scene.geometry.labels, labels[kept])
    # the stretch runs along the longer extent; the bands are 10% of it deep
    X = scene.geometry.X
    extent = np.ptp(X, axis=0)
    axis = int(np.argmax(extent))
    assert scene.boundary.axis == axis
    low = X[:, axis].min() + 0.1 * extent[axis]
    np.testing.assert_array_equal(scene.boundary.fixed,
                                  np.flatnonzero(X[:, axis] <= low * (1 + 1e-6)))
    assert scene.units["length"] == "um"


def test_segment_to_scene_refusals_are_one_line_with_status_2(tmp_path, capsys):
    one = np.zeros((8, 8), np.uint8)
    one[1:4, 1:4] = 1
    np.save(tmp_path / "one.npy", one)
    cases = [([str(tmp_path / "none.tif")], "none.tif: image: no such file"),
             ([str(tmp_path / "one.npy")], "image: holds 1 labelled cell: a 2D tissue "
                                           "needs at least 3"),
             ([str(IHC), "--band", "0.7"], "--band 0.7: must lie in (0, 0.5)")]
    for args, expected in cases:
        code = main(["segment-to-scene", *args, "--pixel-size", "1", "--out",
                     str(tmp_path / "s.toml")])
        err = capsys.readouterr().err
        assert code == 2 and expected in err and err.count("\n") == 1, err
    assert not (tmp_path / "s.toml").exists()
    code = main(["segment-to-scene", str(IHC), "--pixel-size", "1", "--out",
                 str(tmp_path / "s.txt")])
    assert code == 2 and "must name a .toml file" in capsys.readouterr().err
