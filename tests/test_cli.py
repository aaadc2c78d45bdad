"""The command line: files as the interface page fixes them, exit codes, one-line errors."""

import json
import subprocess
import sys

import numpy as np
import pytest

import daetissue

from daetissue.apps.cli import main

from conftest import POROUS_BAR, POROUS_TISSUE, bar_scene, grid_scene

SHORT = {"strain": [[0.0, 0.0], [2.0, 0.1], [4.0, 0.0]], "end": 6.0,
         "oscillation": {"amplitude": 0.001, "frequency": 0.75, "start": 4.0, "end": 6.0}}
SUMMARY_KEYS = {"method", "status", "message", "wall_time_s", "steps", "residual_evals",
                "jacobian_evals", "events", "n_nodes", "n_bars", "n_unknowns"}


def test_run_writes_series_summary_and_fields(write_scene, tmp_path, capsys):
    scene = write_scene(grid_scene(POROUS_TISSUE, SHORT, 4, 3, {"every": 0.5}))
    out = tmp_path / "run"
    assert main(["run", str(scene), "--out", str(out), "--quiet"]) == 0
    assert "ida reached t = 6 s" in capsys.readouterr().out
    lines = (out / "series.csv").read_text().splitlines()
    assert lines[0].startswith("t,strain,force")
    assert len(lines) == 1 + 13                    # t = 0, 0.5, ..., 6
    table = np.loadtxt(out / "series.csv", delimiter=",", skiprows=1)
    assert table[4, 0] == 2.0 and table[4, 1] == 0.1
    summary = json.loads((out / "summary.json").read_text())
    assert SUMMARY_KEYS <= set(summary)
    assert summary["status"] == "ok" and summary["method"] == "ida"
    assert summary["n_nodes"] == 12 and summary["n_bars"] == 23
    assert summary["steps"] > 0 and summary["jacobian_evals"] > 0
    fields = np.load(out / "fields.npz")
    assert fields["t"].shape == (13,)
    assert fields["x"].shape == (13, 12, 2)
    assert fields["bars"].shape == (23, 2)
    assert fields["L"].shape == fields["P"].shape == (13, 23)
    # the driven top row follows the protocol exactly
    assert np.allclose(fields["x"][4, 8:, 1], 2.0 * 1.1)


def test_every_option_overrides_the_output_interval(write_scene, tmp_path):
    scene = write_scene(bar_scene(POROUS_BAR, SHORT, {"every": 0.5}))
    assert main(["run", str(scene), "--out", str(tmp_path), "--every", "2", "--quiet"]) == 0
    t = np.loadtxt(tmp_path / "series.csv", delimiter=",", skiprows=1)[:, 0]
    assert list(t) == [0.0, 2.0, 4.0, 6.0]


def test_bad_scene_is_one_line_and_writes_nothing(write_scene, tmp_path, capsys):
    data = bar_scene(POROUS_BAR, SHORT)
    data["law"]["k"] = -1.0
    scene = write_scene(data)
    out = tmp_path / "never"
    assert main(["run", str(scene), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert err == f"daetissue: error: {scene}: law.k: = -1: must be > 0\n"
    assert not out.exists()


def test_bad_option_is_one_line(write_scene, capsys):
    scene = write_scene(bar_scene(POROUS_BAR, SHORT))
    try:
        main(["run", str(scene), "--rtol", "-1"])
    except SystemExit as exit:
        assert exit.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "argument --rtol: -1 must be > 0" in err


def test_solver_failure_exits_1_and_keeps_the_rows(write_scene, tmp_path, capsys):
    law = dict(POROUS_BAR, c2_plus=0.5)
    scene = write_scene(bar_scene(law, {"strain": [[0.0, 0.0], [1.0, 0.5]], "end": 40.0},
                                  {"every": 0.5}))
    assert main(["run", str(scene), "--out", str(tmp_path), "--quiet"]) == 1
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "left the admissible domain" in err
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "failed" and "admissible" in summary["message"]
    rows = np.loadtxt(tmp_path / "series.csv", delimiter=",", skiprows=1)
    assert rows.shape[0] > 3 and rows[-1, 0] < summary["t_failed"]
    assert np.load(tmp_path / "fields.npz")["t"].shape[0] == rows.shape[0]


def test_console_script_runs_a_model(tmp_path):
    out = tmp_path / "bar"
    done = subprocess.run([sys.executable, "-m", "daetissue", "run",
                           "models/active_ramp_hold.toml", "--out", str(out), "--quiet"],
                          capture_output=True, text=True, cwd=__file__.rsplit("/tests", 1)[0])
    assert done.returncode == 0, done.stderr
    assert (out / "summary.json").exists()


def test_interrupted_run_keeps_its_rows_and_says_so(tmp_path):
    import signal
    import time

    out = tmp_path / "grid"
    # the theta-scheme at a small step: a run of a minute, certain to be mid-run
    proc = subprocess.Popen([sys.executable, "-m", "daetissue", "run",
                             "models/fluidisation_grid.toml", "--out", str(out), "--quiet",
                             "--method", "theta", "--dt", "0.005"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            cwd=__file__.rsplit("/tests", 1)[0])
    series = out / "series.csv"
    deadline = time.time() + 60
    while time.time() < deadline:       # wait until rows have been flushed
        time.sleep(0.5)
        if series.exists() and len(series.read_text().splitlines()) > 5:
            break
    time.sleep(1.5)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted" in err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    rows = np.loadtxt(series, delimiter=",", skiprows=1)
    assert rows.shape[0] > 5 and rows[-1, 0] < 1004
    assert np.load(out / "fields.npz")["t"].shape[0] == rows.shape[0]


def test_bench_command_draws_a_work_precision_diagram(write_scene, tmp_path, capsys):
    scene = write_scene(bar_scene({"type": "active", "k": 1.0, "gamma": 0.5},
                                  {"strain": [[0.0, 0.0], [1.0, 0.2]], "end": 3.0},
                                  {"every": 0.1}))
    assert main(["bench", str(scene), "--methods", "ida,theta,scipy", "--repeats", "1",
                 "--out", str(tmp_path)]) == 0
    table = (tmp_path / "bench.csv").read_text().splitlines()
    assert table[0].startswith("method,setting,status,error,wall_s")
    rows = [line.split(",") for line in table[1:]]
    ida = sorted(float(r[3]) for r in rows if r[0] == "ida")
    assert ida[0] < 1e-6 < ida[-1]             # tighter tolerance, smaller error
    assert {r[0] for r in rows} >= {"ida", "theta 0.5", "theta 1", "scipy LSODA"}
    assert (tmp_path / "bench.png").exists()
    assert main(["bench", str(scene), "--methods", "matlab"]) == 2


def test_progress_line_appears_only_for_long_runs(monkeypatch):
    import io

    from daetissue.results import recorder

    clock = [100.0]
    monkeypatch.setattr(recorder.time, "perf_counter", lambda: clock[0])
    stream = io.StringIO()                       # not a terminal: one line per 10 s
    progress = recorder.Progress(1000.0, stream=stream)
    clock[0] += 1.0
    progress.update(100.0, 50)
    assert stream.getvalue() == ""               # a short run says nothing
    clock[0] += 11.0
    progress.update(250.0, 400)
    line = stream.getvalue()
    assert line == ("daetissue: t = 250 of 1000 s (25%), 400 steps, 12.0 s elapsed, "
                    "about 36 s left\n")
    progress.update(260.0, 410)                  # too soon after the last line
    assert stream.getvalue() == line


def test_interrupt_while_writing_the_output_says_so(tmp_path, monkeypatch):
    from daetissue.results.recorder import Recorder

    def interrupted(self):
        raise KeyboardInterrupt

    scene = daetissue.load_scene(__file__.rsplit("/tests", 1)[0]
                                 + "/models/active_ramp_hold.toml")
    monkeypatch.setattr(Recorder, "_write_fields", interrupted)
    with pytest.raises(KeyboardInterrupt):
        daetissue.simulate(scene, out=tmp_path / "run")
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    assert summary["message"].startswith("interrupted while the output was written (the "
                                         "run itself had ended: the run reached the end")
