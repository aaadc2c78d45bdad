"""The run directory as a user keeps it (issue 17, point 3 and the run-side items)."""

import json
from pathlib import Path

import numpy as np
import pytest

import daetissue
from daetissue.results.rundir import load_run, load_series

from conftest import POROUS_BAR, bar_scene

ACTIVE = {"type": "active", "k": 1.0, "gamma": 0.5}

ROOT = Path(__file__).resolve().parents[1]
FIG = {"strain": [[0.0, 0.0], [2.0, 0.1], [4.0, 0.0]], "end": 12.0,
       "oscillation": {"amplitude": 0.001, "frequency": 0.75, "start": 4.0, "end": 12.0}}


def test_scene_toml_repeats_the_run_from_anywhere(tmp_path, monkeypatch):
    scene = daetissue.load_scene(ROOT / "models" / "fluidisation_monolayer.toml").updated(
        {"protocol.end": 4.0, "protocol.oscillation": None, "output.every": 0.25})
    first = daetissue.simulate(scene, out=tmp_path / "run", rtol=1e-7)
    text = (tmp_path / "run" / "scene.toml").read_text()
    assert "rtol = 1e-07" in text and str(ROOT / "models" / "monolayer_cells.csv") in text
    monkeypatch.chdir(tmp_path)                       # somewhere else: absolute file names
    again = daetissue.simulate(daetissue.load_scene("run/scene.toml"))
    np.testing.assert_array_equal(again.force, first.force)
    np.testing.assert_array_equal(again.t, first.t)


def test_summary_has_versions_and_counts_of_a_failed_run(tmp_path):
    scene = daetissue.scene_from_dict(bar_scene(POROUS_BAR, {
        "strain": [[0.0, 0.0]], "end": 100.0,
        "oscillation": {"amplitude": 0.05, "frequency": 2.0, "start": 0.0, "end": 100.0}},
        {"every": 50.0}))
    result = daetissue.simulate(scene, max_steps=200, out=tmp_path)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "failed"
    assert summary["versions"]["daetissue"] == daetissue.__version__
    assert summary["versions"]["numpy"] == np.__version__
    assert summary["residual_evals"] > 200 and summary["steps"] >= 200
    assert summary["residual_evals"] == result.residual_evals


def test_a_new_run_removes_every_file_of_the_old_one(tmp_path):
    out = tmp_path / "x"
    daetissue.simulate(daetissue.scene_from_dict(bar_scene(POROUS_BAR, FIG,
                                                           {"every": 0.05})), out=out)
    (out / "force.png").write_bytes(b"old picture")
    (out / "notes.txt").write_text("mine")
    assert (out / "moduli.csv").exists()
    daetissue.simulate(daetissue.scene_from_dict(bar_scene(ACTIVE, {
        "strain": [[0.0, 0.0], [1.0, 0.1]], "end": 2.0})), out=out)
    names = sorted(p.name for p in out.iterdir())
    assert names == ["events.csv", "fields.npz", "notes.txt", "scene.toml", "series.csv",
                     "summary.json"]          # the phase ends of the new run; no moduli.csv


def test_every_phase_end_is_an_event(tmp_path):
    result = daetissue.simulate(daetissue.scene_from_dict(bar_scene(ACTIVE, {
        "strain": [[0.0, 0.0], [1.0, 0.1], [3.0, 0.1]], "end": 5.0})), out=tmp_path)
    phases = [e for e in result.events if e[1] == "phase"]
    assert [(e[0], e[3]) for e in phases] == [
        (1.0, "phase 0 ended: its duration"), (3.0, "phase 1 ended: its duration"),
        (5.0, "phase 2 ended: the end of the protocol")]
    lines = (tmp_path / "events.csv").read_text().splitlines()
    assert lines[1:] == [f"{t:.17g},phase,-1,{d}" for t, d in
                         ((1.0, phases[0][3]), (3.0, phases[1][3]), (5.0, phases[2][3]))]


def test_coarse_output_of_an_oscillation_is_said_once(capsys):
    scene = daetissue.scene_from_dict(bar_scene(ACTIVE, FIG, {"every": 0.5}),
                                      source="coarse.toml")
    daetissue.simulate(scene)
    daetissue.simulate(scene)
    err = capsys.readouterr().err
    assert err.count("warning") == 1
    assert ("coarse.toml: the outputs are 0.5 s apart, 2.7 per cycle of the 0.75 Hz "
            "oscillation; the moduli need at least 8") in err


def test_an_option_of_the_other_integrator_is_refused():
    scene = daetissue.scene_from_dict(bar_scene(ACTIVE, {"strain": [[0.0, 0.0]], "end": 1.0}))
    with pytest.raises(daetissue.DaetissueError, match=r"^dt does not apply to method "
                       r"'ida' \(it is an option of the theta-scheme\)$"):
        daetissue.simulate(scene, method="ida", dt=0.1)
    with pytest.raises(daetissue.DaetissueError, match=r"^switching does not apply to "
                       r"method 'theta' \(it is an option of IDA\)$"):
        daetissue.simulate(scene, method="theta", switching="recorded")


def test_fields_every_thins_the_fields_not_the_series(tmp_path):
    scene = daetissue.scene_from_dict(bar_scene(POROUS_BAR, {
        "strain": [[0.0, 0.0], [1.0, 0.1]], "end": 2.05},
        {"every": 0.05, "fields_every": 0.5}))
    result = daetissue.simulate(scene, out=tmp_path)
    assert len(load_series(tmp_path)["t"]) == len(result.t) == 42
    run = load_run(tmp_path)
    np.testing.assert_allclose(run.t, [0.0, 0.5, 1.0, 1.5, 2.0, 2.05], atol=1e-12)
    np.testing.assert_allclose(result.fields_t, run.t)
    # the kept fields are those of the same output times
    rows = np.searchsorted(result.t, run.t)
    full = daetissue.simulate(scene.updated({"output.fields_every": None}))
    np.testing.assert_array_equal(run.arrays["P"], full.states["P"][rows])


def test_streamed_fields_equal_the_fields_kept_in_memory(tmp_path):
    scene = daetissue.scene_from_dict(bar_scene(POROUS_BAR, FIG, {"every": 0.05}))
    grid = daetissue.load_scene(ROOT / "models" / "fluidisation_grid.toml").updated(
        {"protocol.end": 6.0, "protocol.oscillation.end": 6.0, "output.every": 0.1,
         "output.fields_every": 0.35})
    for case, s in (("bar", scene), ("grid", grid)):
        kept = daetissue.simulate(s, out=tmp_path / f"{case}_memory")
        streamed = daetissue.simulate(s, out=tmp_path / f"{case}_streamed",
                                      keep_fields=False)
        assert not (tmp_path / f"{case}_streamed" / "fields.parts").exists()
        a, b = load_run(tmp_path / f"{case}_memory"), load_run(tmp_path / f"{case}_streamed")
        np.testing.assert_array_equal(a.t, b.t)
        np.testing.assert_array_equal(a.x, b.x)
        assert sorted(a.arrays) == sorted(b.arrays)
        for name in a.arrays:
            np.testing.assert_array_equal(a.arrays[name], b.arrays[name])
        name = next(iter(kept.states))
        np.testing.assert_array_equal(kept.states[name],
                                      streamed.states[name])
        np.testing.assert_array_equal(kept.x, streamed.x)
