"""Scenes of tissues from cell centres: the points geometry, boundary sets of irregular
shapes, 3D grids, every refusal with its exact line, and the generator's command."""

import numpy as np
import pytest

import daetissue
from daetissue import SceneError
from daetissue.apps.cli import main
from daetissue.scene.points import read_points
from daetissue.scene.synthetic import make_tissue

from conftest import POROUS_TISSUE

PROTOCOL = {"strain": [[0.0, 0.0], [2.0, 0.1], [4.0, 0.0]], "end": 6.0}
# the 4 x 2 lattice and the cell above it of test_tissue.py (hand-checked triangles)
CAP = "x,y\n" + "".join(f"{x},{y}\n" for y in (0, 1) for x in range(4)) + "1.5,1.25\n"


def points_scene(file="cells.csv", boundary=None, **geometry):
    data = {"geometry": {"type": "points", "file": file, **geometry},
            "law": dict(POROUS_TISSUE), "protocol": dict(PROTOCOL)}
    if boundary is not None:
        data["boundary"] = boundary
    return data


@pytest.fixture
def cells(tmp_path):
    def write(text, name="cells.csv"):
        (tmp_path / name).write_text(text)
        return tmp_path / name
    return write


def refuse(write_scene, data, expected):
    path = write_scene(data)
    with pytest.raises(SceneError) as info:
        daetissue.load_scene(path)
    message = str(info.value)
    assert "\n" not in message
    assert message == f"{path}: {expected}", message


def tissue_csv(cells, n=80, seed=3, packing="random"):
    P = make_tissue(n, "rect", packing, seed=seed)
    cells("x,y\n" + "".join(f"{x:.6f},{y:.6f}\n" for x, y in P))
    return P


def test_points_scene_reads_cells_relative_to_the_scene_and_runs(write_scene, cells):
    P = tissue_csv(cells)
    scene = daetissue.load_scene(write_scene(points_scene(filter=0.2)))
    g = scene.geometry
    assert np.allclose(g.X, np.round(P, 6))
    mean = g.rest_lengths.mean()
    # default sides of an irregular tissue: bands half a mean bar length deep
    y = g.X[:, 1]
    assert list(scene.boundary.fixed) == list(np.flatnonzero(y <= y.min() + 0.5 * mean))
    assert list(scene.boundary.driven) == list(np.flatnonzero(y >= y.max() - 0.5 * mean))
    result = daetissue.simulate(scene.updated({"protocol.end": 4.0}))
    assert result.success and result.x.shape[1:] == (80, 2)


def test_boundary_predicates_tolerance_and_ids(write_scene, cells):
    P = tissue_csv(cells)
    y, x = P[:, 1].round(6), P[:, 0].round(6)
    scene = daetissue.load_scene(write_scene(points_scene(boundary={
        "fixed": {"y_below": 1.0}, "driven": {"y_above": 5.5, "x_below": 6.0},
        "direction": "y"})))
    assert list(scene.boundary.fixed) == list(np.flatnonzero(y <= 1.0))
    assert list(scene.boundary.driven) == list(np.flatnonzero((y >= 5.5) & (x <= 6.0)))
    scene = daetissue.load_scene(write_scene(points_scene(boundary={
        "fixed": "bottom", "driven": "top", "tolerance": 1.2})))
    assert list(scene.boundary.fixed) == list(np.flatnonzero(y <= y.min() + 1.2))
    ids = [int(i) for i in np.flatnonzero(y >= y.max() - 1.2)]
    scene = daetissue.load_scene(write_scene(points_scene(boundary={
        "fixed": {"y_below": 1.2}, "driven": ids})))
    assert list(scene.boundary.driven) == ids


def test_3d_grid_keys(write_scene):
    data = {"geometry": {"type": "grid", "nx": 4, "ny": 3, "nz": 3, "spacing": 0.5,
                         "spacing_z": 0.25},
            "law": {"type": "elastic", "k": 1.0},
            "boundary": {"fixed": "back", "driven": "front", "direction": "z"},
            "protocol": dict(PROTOCOL)}
    scene = daetissue.load_scene(write_scene(data))
    g = scene.geometry
    assert g.X.shape == (36, 3) and g.X[:, 2].max() == 0.5
    assert list(scene.boundary.fixed) == list(range(12))
    assert scene.boundary.H == 0.5
    # per layer 9 + 8 + 6 diagonals, per gap 12 vertical + 9 + 8 face diagonals
    assert g.n_bars == 3 * (9 + 8 + 6) + 2 * (12 + 9 + 8)
    data["geometry"]["nz"] = 1
    refuse(lambda d: write_scene(d), data,
           "geometry.spacing_z: used only with nz >= 2 layers")


@pytest.mark.parametrize("text, key, expected", [
    (None, "file", "geometry.file: no such file '{dir}/nope.csv'"),
    ("x,y\n0,0\n1,0\n1.0,abc\n", None,
     "geometry.file: cells.csv, line 4: expected 2 or 3 numbers separated by commas, "
     "got '1.0,abc'"),
    ("0,0\n1,0,2\n", None, "geometry.file: cells.csv, line 2: 3 coordinates, but line 1 "
                           "has 2"),
    ("0,0\n1,0,2,3\n", None, "geometry.file: cells.csv, line 2: expected 2 or 3 numbers "
                             "(x,y[,z]), got 4"),
    ("0,0\n1,inf\n2,1\n", None, "geometry.file: cells.csv, line 2: coordinates must be "
                                "finite, got '1,inf'"),
    ("x,y\n0,0\n1,1\n", None, "geometry.file: needs at least 3 cell centres in 2D, got 2"),
    ("x,y\n# only a header\n", None, "geometry.file: cells.csv: no cell centres in the file"),
    ("0,0\n1,1\n2,2\n3,3\n", None, "geometry.file: the cell centres are collinear: no "
                                   "Delaunay simplex"),
    ("0,0\n1,0\n0,1\n1,0\n", None, "geometry.file: cell centres on line 2 and line 4 "
                                   "coincide (1, 0)"),
    (CAP, None, "geometry.file: the cell centre on line 10 (x = 1.5, y = 1.25) is left "
                "without a bar by the boundary filter r/R < 0.2; remove it or lower "
                "geometry.filter"),
])
def test_points_refusals(write_scene, cells, tmp_path, text, key, expected):
    if text is not None:
        cells(text)
    data = points_scene("nope.csv" if key == "file" else "cells.csv")
    refuse(write_scene, data, expected.format(dir=tmp_path))


def test_filter_and_boundary_refusals(write_scene, cells):
    cells(CAP)
    # with r/R < 0.18 the cell above the row keeps its two bars (test_tissue.py)
    assert daetissue.load_scene(write_scene(points_scene(filter=0.18))).geometry.n_bars == 15
    refuse(write_scene, points_scene(filter=0.6),
           "geometry.filter: = 0.6 removes every simplex (the equilateral one has "
           "r/R = 0.5)")
    refuse(write_scene, points_scene(filter=1.5), "geometry.filter: = 1.5: must lie in "
                                                  "[0, 1]")
    refuse(write_scene, points_scene(nx=3), "geometry.nx: not used by geometry type "
                                            "'points'")
    refuse(write_scene, {**points_scene(), "geometry": {"type": "points"}},
           "geometry.file: missing (a CSV of cell centres x,y[,z])")
    tissue_csv(cells)
    allowed = "x_below, x_above, y_below, y_above, z_below, z_above"
    refuse(write_scene, points_scene(boundary={"fixed": {"w_below": 1.0}}),
           f"boundary.fixed.w_below: unknown predicate (allowed: {allowed})")
    refuse(write_scene, points_scene(boundary={"fixed": {"z_below": 1.0}}),
           "boundary.fixed.z_below: the geometry is 2D (no z coordinate)")
    refuse(write_scene, points_scene(boundary={"fixed": {"y_below": "low"}}),
           "boundary.fixed.y_below: must be a finite number, got 'low'")
    refuse(write_scene, points_scene(boundary={"driven": {"y_above": 1e6}}),
           "boundary.driven: selects no node")
    refuse(write_scene, points_scene(boundary={"fixed": {}}),
           f"boundary.fixed: an empty predicate table; give one or more of {allowed}")
    refuse(write_scene, points_scene(boundary={"fixed": "front"}),
           "boundary.fixed: = 'front': the geometry is 2D (no z side)")
    refuse(write_scene, points_scene(boundary={"tolerance": -1.0}),
           "boundary.tolerance: = -1: must be > 0")


def test_csv_header_comments_and_z_column(tmp_path):
    path = tmp_path / "c.csv"
    path.write_text("# from the microscope\nx, y, z\n\n0, 0, 0\n1, 0, 0.5\n0, 1, 0\n")
    P, lines = read_points(path)
    assert P.tolist() == [[0, 0, 0], [1, 0, 0.5], [0, 1, 0]]
    assert lines.tolist() == [4, 5, 6]


def test_make_tissue_is_reproducible_and_packs_like_cells(tmp_path, capsys):
    for shape in ("rect", "disc"):
        for packing in ("hex", "random"):
            a = make_tissue(250, shape, packing, seed=11, jitter=0.1)
            assert a.shape == (250, 2)
            assert np.array_equal(a, make_tissue(250, shape, packing, seed=11, jitter=0.1))
            d = np.linalg.norm(a[:, None] - a[None], axis=2) + np.eye(250) * 1e9
            nearest = d.min(axis=1)
            # measured: hex 0.82 / 0.91, random 0.74 / 0.89 (min / mean nearest)
            assert nearest.min() > (0.8 if packing == "hex" else 0.7)
            assert 0.85 < nearest.mean() < 0.95
    assert not np.array_equal(make_tissue(100, seed=1), make_tissue(100, seed=2))
    out1, out2 = tmp_path / "a.csv", tmp_path / "b.csv"
    for out in (out1, out2):
        assert main(["make-tissue", "--cells", "300", "--shape", "rect", "--packing",
                     "random", "--seed", "7", "--jitter", "0.1", "--aspect", "1.25",
                     "--out", str(out)]) == 0
    assert out1.read_bytes() == out2.read_bytes()
    assert "300 cell centres" in capsys.readouterr().out
    # the model's cells are exactly this command's output
    assert out1.read_text() == open("models/monolayer_cells.csv").read()
    assert main(["make-tissue", "--cells", "50", "--jitter", "0.7", "--out",
                 str(tmp_path / "c.csv")]) == 2
    assert "jitter = 0.7: must lie in [0, 0.5)" in capsys.readouterr().err
    assert not (tmp_path / "c.csv").exists()


def test_monolayer_model_scene():
    scene = daetissue.load_scene("models/fluidisation_monolayer.toml")
    assert scene.geometry.n_nodes == 300 and scene.geometry.n_bars == 846
    assert scene.protocol.end == 1004.0
    assert len(scene.boundary.fixed) >= 8 and len(scene.boundary.driven) >= 8
