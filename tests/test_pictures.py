"""``daetissue plot`` and ``daetissue export-vtk``: the files they write, and their
messages."""

import xml.etree.ElementTree as ET

import numpy as np
import pytest
from PIL import Image

import daetissue
from daetissue.apps.cli import main
from daetissue.scene.points import points_geometry, write_points
from daetissue.results.rundir import load_run
from daetissue.scene.synthetic import make_tissue

from conftest import POROUS_TISSUE

STRETCH = {"strain": [[0.0, 0.0], [1.0, 0.1], [2.0, 0.0]], "end": 3.0}
PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    """A 60-cell porous monolayer stretched and released, written to disk."""
    base = tmp_path_factory.mktemp("tissue")
    write_points(base / "cells.csv", make_tissue(60, "disc", "random", seed=9))
    scene = daetissue.scene_from_dict(
        {"geometry": {"type": "points", "file": "cells.csv"}, "law": dict(POROUS_TISSUE),
         "protocol": dict(STRETCH), "output": {"every": 0.25}}, "tissue.toml", base)
    result = daetissue.simulate(scene, out=base / "run")
    assert result.success
    return base / "run"


def test_plot_writes_force_tissue_pictures_and_a_gif(run_dir, tmp_path, capsys):
    out = tmp_path / "pictures"
    assert main(["plot", str(run_dir), "--times", "0", "1", "--field", "P", "--cells",
                 "voronoi", "--gif", "--frames", "5", "--out", str(out)]) == 0
    said = capsys.readouterr().out
    names = sorted(p.name for p in out.iterdir())
    assert names == ["force.png", "tissue_P.gif", "tissue_P_t0.png", "tissue_P_t1.png"]
    assert "wrote 4 files" in said
    for name in names[:1] + names[2:]:
        assert (out / name).read_bytes()[:8] == PNG
        assert Image.open(out / name).size[0] > 400
    gif = Image.open(out / "tissue_P.gif")
    assert gif.format == "GIF" and gif.n_frames == 5
    # default: into the run directory, times 0, largest strain, end; bar field L/L0
    assert main(["plot", str(run_dir), "--field", "L/L0"]) == 0
    for t in ("0", "1", "3"):
        assert (run_dir / f"tissue_L_over_L0_t{t}.png").exists()


def test_plot_refuses_unknown_fields_and_non_runs(run_dir, tmp_path, capsys):
    assert main(["plot", str(run_dir), "--field", "porosity"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0
    assert err.startswith(f"daetissue: error: {run_dir}: no field 'porosity' (bar fields: ")
    assert "P," in err and "L/L0" in err and "stress_yy" in err
    assert main(["plot", str(tmp_path)]) == 2
    assert "no fields.npz" in capsys.readouterr().err
    assert main(["export-vtk", str(tmp_path / "nothing")]) == 2
    assert "no such run directory" in capsys.readouterr().err


def test_stress_picture_says_which_nodes_have_no_stress(tmp_path, capsys):
    # a hand-made run: a triangulated patch with a two-bar tail (node 61 between 60
    # and 62 on a straight line; 62 has a single bar): no stress there, and we say so
    g = points_geometry(make_tissue(40, "rect", "hex", jitter=0.0))
    top = int(np.argmax(g.X[:, 1]))
    tail = g.X[top] + np.array([[0.0, 1.0], [0.0, 2.0]])
    x = np.vstack([g.X, tail])
    bars = np.vstack([g.bars, [[top, 40], [40, 41]]])
    t = np.array([0.0, 1.0])
    tension = np.vstack([np.zeros(len(bars)), np.linspace(0.1, 0.2, len(bars))])
    run = tmp_path / "hand"
    run.mkdir()
    np.savez(run / "fields.npz", t=t, x=np.stack([1.01 * x, 1.02 * x]), X=x, bars=bars,
             tension=tension, length=tension + 1.0)
    # the reference is the file's X (here the first output is already stretched)
    L0 = np.linalg.norm(x[bars[:, 1]] - x[bars[:, 0]], axis=1)
    assert np.allclose(load_run(run).L0, L0)
    assert main(["plot", str(run), "--field", "stress_mean", "--times", "1"]) == 0
    said = capsys.readouterr().out
    assert ("note: t = 1: 2 nodes whose bars do not span the plane (or without a cell): "
            "stress not defined (x): 40, 41") in said
    assert (run / "tissue_stress_mean_t1.png").read_bytes()[:8] == PNG


def test_vtk_files_are_well_formed_with_the_right_counts(run_dir, tmp_path, capsys):
    out = tmp_path / "vtk"
    assert main(["export-vtk", str(run_dir), "--out", str(out), "--every", "3"]) == 0
    assert "wrote 5 .vtu files" in capsys.readouterr().out
    fields = np.load(run_dir / "fields.npz")
    n_nodes, n_bars = fields["x"].shape[1], fields["bars"].shape[0]
    pvd = ET.parse(out / "run.pvd").getroot()
    assert pvd.get("type") == "Collection"
    sets = pvd.find("Collection").findall("DataSet")
    assert [float(d.get("timestep")) for d in sets] == [0.0, 0.75, 1.5, 2.25, 3.0]
    per_bar = {k for k in fields.files
               if fields[k].shape == (len(fields["t"]), n_bars)} | {"L_over_L0", "l_over_L0"}
    for d, k in zip(sets, (0, 3, 6, 9, 12)):
        root = ET.parse(out / d.get("file")).getroot()
        assert root.get("type") == "UnstructuredGrid"
        piece = root.find("UnstructuredGrid/Piece")
        assert int(piece.get("NumberOfPoints")) == n_nodes
        assert int(piece.get("NumberOfCells")) == n_bars

        def values(array):
            return np.array(array.text.split(), float)

        points = values(piece.find("Points/DataArray")).reshape(-1, 3)
        assert np.allclose(points[:, :2], fields["x"][k], atol=1e-8)
        assert np.all(points[:, 2] == 0)
        cells = {a.get("Name"): values(a) for a in piece.find("Cells")}
        assert np.array_equal(cells["connectivity"].reshape(-1, 2), fields["bars"])
        assert np.array_equal(cells["offsets"], 2 * np.arange(1, n_bars + 1))
        assert np.all(cells["types"] == 3)                      # VTK_LINE
        cell_data = {a.get("Name"): values(a) for a in piece.find("CellData")}
        assert set(cell_data) == per_bar
        assert all(v.size == n_bars for v in cell_data.values())
        assert np.allclose(cell_data["tension"], fields["tension"][k], rtol=1e-8, atol=1e-14)
        point_data = {a.get("Name"): (values(a), a.get("NumberOfComponents"))
                      for a in piece.find("PointData")}
        u, comps = point_data["displacement"]
        assert comps == "3" and u.size == 3 * n_nodes
        assert np.allclose(u.reshape(-1, 3)[:, :2], fields["x"][k] - fields["x"][0],
                           atol=1e-8)
        assert point_data["stress"][0].size == 9 * n_nodes
        assert point_data["stress_defined"][0].size == n_nodes


def test_3d_run_is_plotted_and_exported(tmp_path, capsys):
    scene = daetissue.load_scene("models/maxwell_patch_3d.toml").updated(
        {"geometry.nx": 3, "geometry.ny": 3, "geometry.spacing": 0.5,
         "protocol.end": 2.0, "output.every": 0.5})
    assert daetissue.simulate(scene, out=tmp_path / "p3").success
    assert main(["plot", str(tmp_path / "p3"), "--field", "effective_stiffness"]) == 0
    assert "note" not in capsys.readouterr().out     # no cells in 3D: not asked for
    assert (tmp_path / "p3" / "tissue_effective_stiffness_t1.png").exists()
    assert main(["plot", str(tmp_path / "p3"), "--cells", "voronoi", "--times", "1"]) == 0
    assert "note: t = 1: cell boundaries are drawn in 2D only" in capsys.readouterr().out
    assert main(["export-vtk", str(tmp_path / "p3")]) == 0
    x = np.load(tmp_path / "p3" / "fields.npz")["x"]
    assert x.shape == (5, 18, 3)
    piece = ET.parse(tmp_path / "p3" / "vtk" / "p3_00002.vtu").getroot().find(
        "UnstructuredGrid/Piece")
    assert int(piece.get("NumberOfPoints")) == 18
    points = np.array(piece.find("Points/DataArray").text.split(), float).reshape(-1, 3)
    assert np.allclose(points, x[2], atol=1e-8)
    assert x[0, :, 2].max() == 0.0625 and x[2, :, 2].max() != 0.0625   # it moves in z
