"""Runs that survive a kill (issue 19, points 1-2): checkpoints, resume, atomic files."""

import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import daetissue
from daetissue.results.rundir import load_run, load_series, read_checkpoint

from conftest import POROUS_TISSUE, grid_scene, toml_text

ROOT = Path(__file__).resolve().parents[1]
PROTOCOL = {"strain": [[0.0, 0.0], [2.0, 0.1], [4.0, 0.0]], "end": 40.0,
            "oscillation": {"amplitude": 0.001, "frequency": 0.75, "start": 4.0,
                            "end": 40.0}}


# the in-process resumes below checkpoint at every output (checkpoint_every 1e-6 wall
# seconds), each checkpoint rewriting fields.npz from the start: the cost grows as the
# square of the run's length, so they run this 8 s form (the stretch and 3 cycles of
# the oscillation) and stop in its oscillation, which is what they are about
SHORT = {"protocol.end": 8.0, "protocol.oscillation": dict(PROTOCOL["oscillation"],
                                                           end=8.0)}


def _scene_file(tmp_path, checkpoint_every=0.02, **extra):
    # 9 x 9 nodes: more unknowns than the chunked solve() path takes, so that every
    # output goes through the recorder one by one and checkpoints fall inside segments
    data = grid_scene(POROUS_TISSUE, PROTOCOL, 9, 9,
                      {"every": 0.05, "checkpoint_every": checkpoint_every})
    for key, value in extra.items():
        section, _, name = key.partition(".")
        data[section][name] = value
    path = tmp_path / "scene.toml"
    path.write_text(toml_text(data))
    return path


def _run(scene, out, *more):
    return subprocess.Popen([sys.executable, "-m", "daetissue", "run", str(scene), "--out",
                             str(out), "--quiet", *more], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, cwd=ROOT,
                            env={**os.environ, "PYTHONPATH": str(ROOT)})


def _rows(out):
    try:
        return (out / "series.csv").read_bytes().count(b"\n") - 1
    except OSError:
        return 0


def _files_agree(out):
    """Every file of a killed run parses and agrees with the others."""
    if not (out / "summary.json").exists():            # killed before the run started
        assert not (out / "fields.npz").exists()
        return
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] in ("running", "ok")
    series = load_series(out)
    assert np.all(np.diff(series["t"]) > 0)                  # whole rows, in order
    if (out / "fields.npz").exists():
        run = load_run(out)
        n = len(run.t)
        assert n <= len(series["t"])
        np.testing.assert_array_equal(run.t, series["t"][:n])
    found = read_checkpoint(out)
    if found is not None:
        state, meta = found
        assert meta["rows"] <= len(series["t"])
        assert series["t"][meta["rows"] - 1] == pytest.approx(meta["t"], abs=1e-12)
        assert np.all(np.isfinite(state["y"]))


def test_a_run_killed_at_random_moments_resumes_to_the_uninterrupted_result(tmp_path):
    scene = _scene_file(tmp_path)
    reference = daetissue.simulate(daetissue.load_scene(scene), out=tmp_path / "reference")
    mean_P = load_series(tmp_path / "reference")["mean_P"]
    out = tmp_path / "killed"
    rng = np.random.default_rng(19)
    kills, resumed = 0, False
    for attempt in range(8):
        # kill at a random moment: when the series has grown by a random number of rows
        # (so the moments do not depend on the machine's speed), or right at the start
        target = _rows(out) + int(rng.integers(60, 220))
        proc = _run(scene, out, *(["--resume"] if attempt else []))
        while proc.poll() is None and _rows(out) < target:
            time.sleep(0.01)
        if proc.poll() is not None:                       # it finished before the kill
            break
        time.sleep(rng.uniform(0.0, 0.05))
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        kills += 1
        _files_agree(out)
        resumed = resumed or read_checkpoint(out) is not None
    final = _run(scene, out, "--resume")
    final.wait()
    assert kills >= 2 and resumed, "the run ended before it could be killed twice"
    assert final.returncode in (0, 2)      # 2: it had already completed ("nothing to resume")
    series = load_series(out)
    np.testing.assert_allclose(series["t"], reference.t, rtol=0, atol=1e-12)   # no duplicates
    scale = np.abs(reference.force).max()
    # a resume restarts IDA from an output state: equal within the tolerance (rtol 1e-6)
    assert np.abs(series["force"] - reference.force).max() < 3e-6 * scale   # 1.3e-7..2.9e-7 seen
    assert np.abs(series["mean_P"] - mean_P).max() < 1e-6
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "ok" and not (out / "checkpoint.npz").exists()


def _stop_after_a_checkpoint(monkeypatch, scene, out, t_stop, **options):
    """Run ``scene`` into ``out`` and stop it (as Ctrl-C does) right after the first
    checkpoint past ``t_stop``."""
    from daetissue.results.recorder import Recorder

    original = Recorder._checkpoint

    def checkpoint_then_stop(self, last):
        original(self, last)
        if last[0] > t_stop:
            raise KeyboardInterrupt
    monkeypatch.setattr(Recorder, "_checkpoint", checkpoint_then_stop)
    with pytest.raises(KeyboardInterrupt):
        daetissue.simulate(scene, out=out, **options)
    monkeypatch.setattr(Recorder, "_checkpoint", original)


@pytest.mark.parametrize("streamed", [False, True])
def test_resume_from_a_checkpoint_inside_a_segment_in_process(tmp_path, monkeypatch,
                                                              streamed):
    # stop a run by an exception right after a checkpoint inside the oscillation phase,
    # then resume it: the rows before are kept, none is repeated (fields kept in memory
    # and written at each checkpoint, or streamed and reopened)
    scene = daetissue.load_scene(_scene_file(tmp_path, checkpoint_every=1e-6, **SHORT))
    reference = daetissue.simulate(scene)
    out = tmp_path / "run"
    _stop_after_a_checkpoint(monkeypatch, scene, out, 6.0, keep_fields=not streamed)
    state, meta = read_checkpoint(out)
    assert 6.0 < meta["t"] < 7.0 and meta["context"]["phase"] >= 2   # inside a segment
    assert (meta["parts"] is not None) == streamed
    result = daetissue.simulate(scene, out=out, resume=True, keep_fields=not streamed)
    assert result.success
    run = load_run(out)
    np.testing.assert_allclose(run.t, reference.t, rtol=0, atol=1e-12)
    # measured: P within 7.6e-9, the force within 2.0e-7 (rtol 1e-6; to 40 s and stopped
    # at 20 s, 3e-9..1.2e-8 and 1.3e-7..2.9e-7)
    assert np.abs(run.arrays["P"] - reference.states["P"]).max() < 1e-7
    np.testing.assert_allclose(result.t, reference.t, rtol=0, atol=1e-12)
    scale = np.abs(reference.force).max()
    assert np.abs(result.force - reference.force).max() < 3e-6 * scale
    before = reference.t <= meta["t"]
    np.testing.assert_array_equal(result.force[before], reference.force[before])


def test_resume_against_a_changed_scene_is_refused_naming_what_changed(tmp_path,
                                                                       monkeypatch):
    path = _scene_file(tmp_path, checkpoint_every=1e-6, **SHORT)
    scene = daetissue.load_scene(path)
    _stop_after_a_checkpoint(monkeypatch, scene, tmp_path / "run", 6.0)
    changed = scene.updated({"law.k": 1.5, "protocol.oscillation.amplitude": 0.002})
    with pytest.raises(daetissue.DaetissueError, match=r"the scene changed since the "
                       r"checkpoint \(law\.k, protocol\.oscillation\.amplitude\); resume "
                       r"refused"):
        daetissue.simulate(changed, out=tmp_path / "run", resume=True)
    # the solver options may change (a restart can change what failed)
    result = daetissue.simulate(scene, out=tmp_path / "run", resume=True, rtol=1e-7)
    assert result.success and result.t[-1] == 8.0


def test_an_unwritable_directory_is_one_line_and_exit_2(tmp_path):
    scene = _scene_file(tmp_path)
    proc = _run(scene, "/sys/daetissue-test-run")
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 2
    assert err.count("\n") == 1 and "cannot write the run directory" in err


def test_a_full_disk_during_the_run_fails_with_what_was_kept(tmp_path):
    scene = _scene_file(tmp_path, checkpoint_every=60.0)
    out = tmp_path / "full"
    out.mkdir()
    # fields.npz goes through fields.tmp.npz: make that a device that is always full
    (out / "fields.tmp.npz").symlink_to("/dev/full")
    proc = _run(scene, out)
    _, err = proc.communicate(timeout=300)
    assert proc.returncode == 1
    assert "fields.npz failed: No space left on device" in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed" and "No space left on device" in summary["message"]
    assert len(load_series(out)["t"]) == 801                  # every row was kept
