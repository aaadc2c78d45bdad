"""``to_xarray`` of a run directory and of a Result, and ``daetissue export-netcdf``:
the arrays are the run's, on labelled dimensions, with units, scene and versions."""

import json

import numpy as np
import pytest

xr = pytest.importorskip("xarray")

import daetissue
from daetissue.apps.cli import main
from daetissue.results.dataset import to_xarray

from conftest import POROUS_BAR, bar_scene

PROTOCOL = {"strain": [[0.0, 0.0], [1.0, 0.05], [2.0, 0.0]], "end": 12.0,
            "oscillation": {"amplitude": 0.001, "frequency": 0.75, "start": 2.0,
                            "end": 12.0}}


@pytest.fixture(scope="module")
def bar_run(tmp_path_factory):
    base = tmp_path_factory.mktemp("ds")
    scene = daetissue.scene_from_dict(bar_scene(POROUS_BAR, PROTOCOL, {"every": 0.05}),
                                      "bar.toml", base)
    result = daetissue.simulate(scene, out=base / "run")
    assert result.success and result.moduli is not None
    return base / "run", result, scene


def test_run_directory_dataset_holds_the_files_arrays(bar_run):
    run, _, _ = bar_run
    ds = to_xarray(run)
    table = np.loadtxt(run / "series.csv", delimiter=",", skiprows=1)
    header = (run / "series.csv").read_text().splitlines()[0].split(",")
    assert np.array_equal(ds["time"].values, table[:, 0])
    for c, name in enumerate(header[1:], 1):
        assert ds[name].dims == ("time",)
        assert np.array_equal(ds[name].values, table[:, c])
    fields = np.load(run / "fields.npz")
    assert ds["x"].dims == ("time", "node", "dim")
    assert list(ds["dim"].values) == ["x", "y"]
    assert np.array_equal(ds["x"].values, fields["x"])
    assert ds["L"].dims == ("time", "bar") and np.array_equal(ds["L"].values, fields["L"])
    assert np.array_equal(ds["bars"].values, fields["bars"])
    moduli = np.loadtxt(run / "moduli.csv", delimiter=",", skiprows=1)
    assert ds["G_storage"].dims == ("moduli_time",)
    assert np.array_equal(ds["moduli_time"].values, moduli[:, 0])
    assert np.array_equal(ds["delta"].values, moduli[:, 3])
    assert ds["delta"].attrs["units"] == "rad"
    assert ds["force"].attrs["units"] == "force units"
    assert ds["x"].attrs["units"] == "length units"
    assert ds.attrs["version_numpy"] == np.__version__
    assert ds.attrs["version_daetissue"] == daetissue.__version__
    assert json.loads(ds.attrs["versions"])["numpy"] == np.__version__
    assert json.loads(ds.attrs["summary"]) == json.loads((run / "summary.json").read_text())


def test_result_dataset_matches_the_result(bar_run):
    _, result, scene = bar_run
    ds = to_xarray(result, scene)
    assert np.array_equal(ds["force"].values, result.force)
    # the mean state over the bars, as series.csv has it
    assert np.array_equal(ds["mean_P"].values, result.states["P"].mean(axis=1))
    assert np.array_equal(ds["tension"].values, result.fields["tension"])
    assert np.array_equal(ds["G_storage_n"].values, result.moduli["G_storage_n"])
    assert ds.attrs["scene_format"] == "json"
    assert json.loads(ds.attrs["scene"])["law"] == POROUS_BAR


def test_units_and_scene_toml_come_from_the_run_directory(bar_run, tmp_path):
    run, _, _ = bar_run
    copy = tmp_path / "run"
    copy.mkdir()
    for f in run.iterdir():
        copy.joinpath(f.name).write_bytes(f.read_bytes())
    summary = json.loads((run / "summary.json").read_text())
    summary["units"] = {"length": "um", "force": "nN", "time": "s"}
    (copy / "summary.json").write_text(json.dumps(summary))
    (copy / "scene.toml").write_text('[geometry]\ntype = "bar"\n')
    ds = to_xarray(copy)
    assert ds["x"].attrs["units"] == "um" and ds["force"].attrs["units"] == "nN"
    assert ds["G_storage"].attrs["units"] == "nN per unit strain"
    # a unit the scene did not state (None in summary.json) is named generically
    summary["units"] = {"length": "um", "time": None, "stress": None, "force": None,
                        "thickness": None}
    (copy / "summary.json").write_text(json.dumps(summary))
    partial = to_xarray(copy)
    assert partial.attrs["units_length"] == "um"
    assert partial["force"].attrs["units"] == "force units"
    assert partial.attrs["units_time"] == "s"
    assert ds.attrs["scene"] == '[geometry]\ntype = "bar"\n'
    assert ds.attrs["scene_format"] == "toml"


def test_export_netcdf_writes_a_file_that_reads_back(bar_run, tmp_path, capsys):
    run, _, _ = bar_run
    out = tmp_path / "bar.nc"
    assert main(["export-netcdf", str(run), "--out", str(out)]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    assert out.read_bytes()[:3] == b"CDF"                 # netCDF-3 (scipy engine)
    with xr.open_dataset(out, engine="scipy") as back:
        ds = to_xarray(run)
        assert np.array_equal(back["force"].values, ds["force"].values)
        assert np.array_equal(back["x"].values, ds["x"].values)
        assert back.attrs["version_xarray"] == xr.__version__
    assert main(["export-netcdf", str(run), "--out", str(tmp_path)]) == 2
    assert capsys.readouterr().err == (f"daetissue: error: {tmp_path}: --out names a "
                                       f"directory, not a file\n")
    assert main(["export-netcdf", str(tmp_path / "none")]) == 2
    assert "no such run directory" in capsys.readouterr().err


def test_branch_states_get_netcdf_names(tmp_path):
    scene = daetissue.load_scene("models/relaxation_two_branch_active.toml").updated(
        {"protocol.end": 2.0, "output.every": 0.5})
    result = daetissue.simulate(scene, out=tmp_path / "g")
    ds = to_xarray(tmp_path / "g")
    names = [k for k in result.states if k[0].isdigit()]
    assert names                                        # branch states: 0_L, ...
    for k in names:
        assert ds[f"branch{k}"].attrs["name"] == k
        assert np.array_equal(ds[f"branch{k}"].values, result.states[k])
    assert main(["export-netcdf", str(tmp_path / "g")]) == 0
    assert (tmp_path / "g" / "run.nc").exists()


def test_a_scene_with_units_gives_named_units_stress_and_its_toml(tmp_path):
    from conftest import POROUS_TISSUE, grid_scene

    data = grid_scene(POROUS_TISSUE, PROTOCOL, 3, 3, {"every": 0.05})
    data["units"] = {"length": "um", "time": "s", "stress": "Pa", "thickness": 5.0}
    scene = daetissue.scene_from_dict(data, tmp_path / "grid.toml", tmp_path)
    assert daetissue.simulate(scene, out=tmp_path / "g").success
    ds = to_xarray(tmp_path / "g")
    assert ds.attrs["scene"] == (tmp_path / "g" / "scene.toml").read_text()
    assert ds.attrs["scene_format"] == "toml"
    assert ds["x"].attrs["units"] == "um" and ds.attrs["units_stress"] == "Pa"
    series = np.loadtxt(tmp_path / "g" / "series.csv", delimiter=",", skiprows=1)
    header = (tmp_path / "g" / "series.csv").read_text().splitlines()[0].split(",")
    assert np.array_equal(ds["stress"].values, series[:, header.index("stress")])
    assert ds["stress"].attrs["units"] == "Pa"
    moduli = (tmp_path / "g" / "moduli.csv").read_text().splitlines()[0].split(",")
    assert "E_storage" in moduli and ds["E_storage"].attrs["units"] == "Pa"
