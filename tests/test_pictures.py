"""``daetissue plot`` and ``daetissue export-vtk``: the files they write, and their
messages."""

import base64
import xml.etree.ElementTree as ET
import zlib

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


VTK_TYPES = {"Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64",
             "Float32", "Float64"}
DTYPES = {"Float64": "<f8", "Int64": "<i8", "UInt8": "u1"}


def decode(array, header="<u8"):
    """A reader written here from the VTK XML format's description: an inline binary
    compressed DataArray is base64(header) + base64(zlib blocks), the header being
    [number of blocks, block size, last partial block size, compressed sizes...]."""
    text = "".join(array.text.split())
    word = np.dtype(header).itemsize
    first = base64.b64decode(text[:4 * -(-3 * word // 3)])
    n = int(np.frombuffer(first[:word], header)[0])
    length = 4 * -(-(3 + n) * word // 3)
    head = np.frombuffer(base64.b64decode(text[:length]), header)
    assert head.size == 3 + n
    block, last, sizes = int(head[1]), int(head[2]), head[3:].astype(int)
    packed = base64.b64decode(text[length:])
    assert len(packed) == sizes.sum()
    raw = b"".join(zlib.decompress(packed[a:a + s])
                   for a, s in zip(np.concatenate([[0], np.cumsum(sizes)[:-1]]), sizes))
    assert len(raw) == (n - 1) * block + (last or block) if n else len(raw) == 0
    values = np.frombuffer(raw, DTYPES[array.get("type")])
    comps = int(array.get("NumberOfComponents", 1))
    return values.reshape(-1, comps) if comps > 1 else values


def check_structure(root):
    """The element and attribute structure that VTK's XML schema for an
    UnstructuredGrid asks for; returns the Piece."""
    assert root.tag == "VTKFile"
    assert root.attrib == {"type": "UnstructuredGrid", "version": "1.0",
                           "byte_order": "LittleEndian", "header_type": "UInt64",
                           "compressor": "vtkZLibDataCompressor"}
    assert [c.tag for c in root] == ["UnstructuredGrid"]
    pieces = root.find("UnstructuredGrid").findall("Piece")
    assert len(pieces) == 1
    piece = pieces[0]
    assert set(piece.attrib) == {"NumberOfPoints", "NumberOfCells"}
    assert sorted(c.tag for c in piece) == ["CellData", "Cells", "PointData", "Points"]
    for a in piece.iter("DataArray"):
        assert a.get("type") in VTK_TYPES and a.get("format") == "binary"
    points = piece.find("Points").findall("DataArray")
    assert len(points) == 1 and points[0].get("NumberOfComponents") == "3"
    assert [a.get("Name") for a in piece.find("Cells")] == ["connectivity", "offsets",
                                                            "types"]
    n, m = int(piece.get("NumberOfPoints")), int(piece.get("NumberOfCells"))
    for a in piece.find("PointData"):
        assert len(decode(a)) == n
    for a in piece.find("CellData"):
        assert len(decode(a)) == m
    return piece


def test_vtk_files_are_binary_compressed_and_read_back(run_dir, tmp_path, capsys):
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
    L0 = np.linalg.norm(fields["X"][fields["bars"][:, 1]] - fields["X"][fields["bars"][:, 0]],
                        axis=1)
    for d, k in zip(sets, (0, 3, 6, 9, 12)):
        piece = check_structure(ET.parse(out / d.get("file")).getroot())
        assert int(piece.get("NumberOfPoints")) == n_nodes
        assert int(piece.get("NumberOfCells")) == n_bars
        points = decode(piece.find("Points/DataArray"))
        assert np.array_equal(points[:, :2], fields["x"][k])       # binary: exact
        assert np.all(points[:, 2] == 0)
        cells = {a.get("Name"): decode(a) for a in piece.find("Cells")}
        assert np.array_equal(cells["connectivity"].reshape(-1, 2), fields["bars"])
        assert np.array_equal(cells["offsets"], 2 * np.arange(1, n_bars + 1))
        assert np.all(cells["types"] == 3)                      # VTK_LINE
        cell_data = {a.get("Name"): decode(a) for a in piece.find("CellData")}
        assert set(cell_data) == per_bar
        assert np.array_equal(cell_data["tension"], fields["tension"][k])
        assert np.array_equal(cell_data["L_over_L0"], fields["L"][k] / L0)
        point_data = {a.get("Name"): decode(a) for a in piece.find("PointData")}
        u = point_data["displacement"]
        assert u.shape == (n_nodes, 3)
        assert np.array_equal(u[:, :2], fields["x"][k] - fields["x"][0])
        assert point_data["stress"].shape == (n_nodes, 9)
        assert set(np.unique(point_data["stress_defined"])) <= {0, 1}


def test_vtk_blocks_split_large_arrays(tmp_path):
    from daetissue.apps.vtk import BLOCK, encode_binary
    # more than two blocks of bytes, and an empty array
    values = np.arange(BLOCK // 4 + 7, dtype=float)
    element = ET.fromstring(f'<DataArray type="Float64" format="binary">'
                            f'{encode_binary(values)}</DataArray>')
    assert np.array_equal(decode(element), values)
    empty = ET.fromstring(f'<DataArray type="Int64" format="binary">'
                          f'{encode_binary(np.zeros(0, int), "Int64")}</DataArray>')
    assert decode(empty).size == 0


def test_vtk_ascii_on_request(run_dir, tmp_path):
    assert main(["export-vtk", str(run_dir), "--out", str(tmp_path), "--every", "12",
                 "--format", "ascii"]) == 0
    piece = ET.parse(tmp_path / "run_00012.vtu").getroot().find("UnstructuredGrid/Piece")
    points = np.array(piece.find("Points/DataArray").text.split(), float).reshape(-1, 3)
    assert np.allclose(points[:, :2], np.load(run_dir / "fields.npz")["x"][12], atol=1e-8)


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
    piece = check_structure(ET.parse(tmp_path / "p3" / "vtk" / "p3_00002.vtu").getroot())
    assert int(piece.get("NumberOfPoints")) == 18
    assert np.array_equal(decode(piece.find("Points/DataArray")), x[2])
    assert x[0, :, 2].max() == 0.0625 and x[2, :, 2].max() != 0.0625   # it moves in z


def test_the_vtk_frame_study_runs_in_its_quick_form(tmp_path):
    import csv
    import importlib
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "studies"))
    importlib.import_module("vtk_frames").main(["--quick", "--simulate", "--out",
                                                str(tmp_path)])
    rows = list(csv.DictReader(open(tmp_path / "vtk_frames_simulated_quick.csv")))
    assert len(rows) == 6 and {r["cells"] for r in rows} == {"300"}
    text = {r["stress"]: float(r["MB_per_frame"]) for r in rows if r["format"] == "ascii"}
    for r in rows:
        # exact float64 values in fewer bytes than nine-digit text
        if r["format"] == "binary":
            assert float(r["MB_per_frame"]) < text[r["stress"]]
            assert float(r["size_vs_ascii"]) == pytest.approx(
                float(r["MB_per_frame"]) / text[r["stress"]], rel=1e-2)


def test_vtk_of_one_bar_has_no_stress_anywhere(tmp_path, capsys):
    run = tmp_path / "bar"
    run.mkdir()
    t = np.array([0.0, 1.0])
    x = np.array([[[0.0, 0.0], [1.0, 0.0]], [[0.0, 0.0], [1.1, 0.0]]])
    np.savez(run / "fields.npz", t=t, x=x, X=x[0], bars=np.array([[0, 1]]),
             tension=np.array([[0.0], [0.1]]), length=np.array([[1.0], [1.1]]))
    assert main(["export-vtk", str(run)]) == 0
    piece = check_structure(ET.parse(run / "vtk" / "bar_00001.vtu").getroot())
    point_data = {a.get("Name"): decode(a) for a in piece.find("PointData")}
    assert np.array_equal(point_data["stress_defined"], [0, 0])
    assert not point_data["stress"].any()
    cell_data = {a.get("Name"): decode(a) for a in piece.find("CellData")}
    assert np.array_equal(cell_data["l_over_L0"], [1.1])
