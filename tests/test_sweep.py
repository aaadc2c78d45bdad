"""Sweeps on this machine (issue 15): the plan, the refusals, the local worker pool,
interruption and resume, seeds on synthetic tissues, the index files."""

import json
import math
import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

import daetissue
from daetissue.apps.cli import main
from daetissue.apps.sweep import half_relaxation_time, parse_vary
from daetissue.scene.synthetic import make_tissue

from test_closed_forms import active_ramp_hold

ROOT = Path(__file__).resolve().parents[1]


def worker_pool(n=2):
    """A process pool for the tests, from a forkserver with daetissue preloaded: fast
    to start, and safe after the Dask tests (a plain fork of this process copies their
    threads' locks, possibly held: the children deadlocked once)."""
    ctx = multiprocessing.get_context("forkserver")
    ctx.set_forkserver_preload(["daetissue.api", "daetissue.apps.sweep",
                                "daetissue.apps.fitting"])
    return ProcessPoolExecutor(n, mp_context=ctx)
RAMP_HOLD = ROOT / "models" / "active_ramp_hold.toml"     # c = 0.3 /s for 1 s, gamma 0.5


def half_time_closed_form(gamma, c=0.3, t_ramp=1.0):
    """The hold of (3.37): sigma = k (L1 - L)/L with L1 - L = (L1 - Lr) exp(-gamma tau)
    halves when exp(-gamma tau) = L1 / (Lr + L1); Lr from (3.36) at the ramp's end."""
    L1 = 1 + c * t_ramp
    Lr = 1 + c * t_ramp - c / gamma * (1 - math.exp(-gamma * t_ramp))
    return math.log((Lr + L1) / L1) / gamma


def test_vary_lists_and_ranges():
    assert parse_vary("law.k=1,2.5,true,abc") == ("law.k", [1, 2.5, True, "abc"])
    key, values = parse_vary("law.branch[1].gamma=0:1:5")
    assert key == "law.branch[1].gamma" and values == [0.0, 0.25, 0.5, 0.75, 1.0]
    assert parse_vary("protocol.end=3:3:1") == ("protocol.end", [3.0])


@pytest.mark.parametrize("args, message", [
    (["--vary", "law.q=1"], "sweep: run 0 (law.q = 1): {scene}: law.q: not a parameter of "
                            "the active law (allowed: ec, elasticity, gamma, k)"),
    (["--vary", "law.k=1,-1"], "sweep: run 1 (law.k = -1): {scene}: law.k: = -1: must be > 0"),
    (["--vary", "law.k=1:2:0"], "sweep: --vary law.k=1:2:0: an empty range (N = 0; give "
                                "N >= 1)"),
    (["--vary", "law.k="], "sweep: --vary law.k=: no values"),
    (["--vary", "law.k=1", "--seeds", "2"], "sweep: --seeds needs a geometry of type "
                                            "'synthetic' ({scene} has type 'bar')"),
    (["--vary", "law.k=1,2", "--vary", "law.gamma=1", "--zip"],
     "sweep: --zip needs as many values for every key (law.k has 2, law.gamma has 1)"),
    (["--vary", "law.k=1,1"], "sweep: law.k: the value 1 is given twice"),
    (["--vary", "law.k=1", "--vary", "law.k=2"], "sweep: law.k is varied twice"),
    (["--vary", "protocol.end=1:0.5:2"], "sweep: run 1 (protocol.end = 0.5): {scene}: "
                                         "protocol.end: = 0.5 is before the last knot "
                                         "(t = 1)"),
])
def test_bad_sweeps_are_refused_in_one_line_before_anything_is_written(
        args, message, tmp_path, capsys):
    out = tmp_path / "sweep"
    assert main(["sweep", str(RAMP_HOLD), *args, "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err == "daetissue: error: " + message.format(scene=RAMP_HOLD) + "\n"
    assert not out.exists()


def test_half_relaxation_time_of_an_exponential_and_without_a_hold():
    t = np.linspace(0, 5, 51)
    strain = np.minimum(t, 1.0)                          # ramp to t = 1, then held
    force = np.where(t <= 1, t, np.exp(-0.7 * (t - 1)))
    assert half_relaxation_time(t, strain, force) == pytest.approx(math.log(2) / 0.7,
                                                                   rel=1e-12)
    assert half_relaxation_time(t, t, force) is None                 # never held
    assert math.isnan(half_relaxation_time(t, strain, np.where(t <= 1, 1.0, 0.9)))


def test_zip_runs_the_values_together_with_closed_form_results(tmp_path):
    out = tmp_path / "zip"
    ks, gammas = [0.5, 1.0, 2.0], [0.25, 0.5, 1.0]
    scene = daetissue.load_scene(RAMP_HOLD).updated({"solver.rtol": 1e-9,
                                                     "solver.atol": 1e-12})
    table = daetissue.sweep(scene, {"law.k": ks, "law.gamma": gammas}, zip=True, jobs=2,
                            out=out)
    assert list(table["run"]) == ["run-0000", "run-0001", "run-0002"]
    assert list(table["law.k"]) == ks and list(table["law.gamma"]) == gammas
    assert list(table["status"]) == ["ok"] * 3 and table.attrs["ran"] == 3
    for k, gamma, row in zip(ks, gammas, table.itertuples()):
        exact = active_ramp_hold(k, gamma, 0.3, 1.0, [10.0])[0]
        # IDA keeps L to about rtol L1 (1.3e-9); the force k (L1 - L)/L of the late hold
        # inherits that absolute error
        assert row.force_final == pytest.approx(exact, rel=1e-6, abs=10 * k * 1e-9 * 1.3)
        # the hold starts at an output (t = 1); log-linear interpolation over 0.05 s
        assert row.t_half_relaxation_s == pytest.approx(half_time_closed_form(gamma),
                                                        abs=1e-4)
    # index.csv holds the same table; no G' column without an oscillation
    import pandas as pd
    csv = pd.read_csv(out / "index.csv")
    assert list(csv.columns) == ["run", "status", "law.k", "law.gamma", "wall_time_s",
                                 "cpu_time_s", "steps", "force_final",
                                 "t_half_relaxation_s", "message"]
    assert np.allclose(csv["force_final"], table["force_final"], rtol=1e-15)
    import xarray as xr
    with xr.open_dataset(out / "index.nc", engine="scipy") as ds:
        assert ds["force_final"].dims == ("run",)
        assert list(ds["law.gamma"].values) == gammas
    assert not (out / ".partial").exists()


def test_seeds_run_each_combination_on_each_synthetic_tissue(tmp_path, write_scene):
    path = write_scene({"geometry": {"type": "synthetic", "cells": 20, "packing": "random",
                                     "jitter": 0.1},
                        "law": {"type": "active", "k": 1.0, "gamma": 0.5},
                        "protocol": {"strain": [[0.0, 0.0], [1.0, 0.05]], "end": 2.0},
                        "output": {"every": 0.5}})
    out = tmp_path / "seeds"
    with worker_pool() as pool:                                     # any Executor
        table = daetissue.sweep(path, {"law.k": [1.0, 2.0]}, seeds=2, out=out,
                                executor=pool)
    assert list(zip(table["law.k"], table["geometry.seed"])) == [
        (1.0, 0), (1.0, 1), (2.0, 0), (2.0, 1)]
    assert set(table["status"]) == {"ok"}
    for _, row in table.iterrows():
        with np.load(out / row["run"] / "fields.npz") as npz:
            X = npz["X"]
        expected = make_tissue(20, "rect", "random", row["geometry.seed"], 0.1)
        assert np.array_equal(X, expected)
    # the active law is linear in k: the same tissue gives twice the force at k = 2
    f = table.set_index(["law.k", "geometry.seed"])["force_final"]
    for seed in (0, 1):
        assert f[(2.0, seed)] == pytest.approx(2 * f[(1.0, seed)], rel=1e-5)
    assert f[(1.0, 0)] != pytest.approx(f[(1.0, 1)], rel=1e-3)       # other tissues
    import xarray as xr
    with xr.open_dataset(out / "index.nc", engine="scipy") as ds:
        assert ds["force_final"].dims == ("law.k", "geometry.seed")
        assert float(ds["force_final"].sel({"law.k": 2.0, "geometry.seed": 1})) == \
            pytest.approx(f[(2.0, 1)], rel=1e-12)
        assert str(ds["run"].sel({"law.k": 1.0, "geometry.seed": 1}).values) == "run-0001"


def test_an_interrupted_sweep_resumes_with_only_the_missing_runs(tmp_path):
    out = tmp_path / "resume"
    ks = "0.5,0.75,1,1.25,1.5,2"
    # slowish runs (the theta-scheme at dt = 2 ms, 5000 steps) on one worker
    cmd = [sys.executable, "-m", "daetissue", "sweep", str(RAMP_HOLD), "--vary",
           f"law.k={ks}", "--vary", "solver.method=theta", "--vary", "solver.dt=0.002",
           "--jobs", "1", "--out", str(out), "--quiet"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    while len(list(out.glob("run-*"))) < 2 and time.monotonic() < deadline:
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(30) == 130
    done = sorted(p.name for p in out.glob("run-*"))
    assert 2 <= len(done) < 6
    for name in done:       # whatever is in place is complete
        assert json.loads((out / name / "summary.json").read_text())["status"] == "ok"
    index = (out / "index.csv").read_text()
    assert index.count(",pending,") == 6 - len(done)
    before = {n: (out / n / "summary.json").stat().st_mtime_ns for n in done}
    with worker_pool() as pool:
        table = daetissue.sweep(RAMP_HOLD, {"law.k": [_v(v) for v in ks.split(",")],
                                            "solver.method": ["theta"],
                                            "solver.dt": [0.002]}, out=out, executor=pool)
    assert table.attrs["ran"] == 6 - len(done) and table.attrs["resumed"] == len(done)
    assert set(table["status"]) == {"ok"}
    assert {n: (out / n / "summary.json").stat().st_mtime_ns for n in done} == before
    assert not (out / ".partial").exists()


def _v(text):
    return int(text) if text.isdigit() else float(text)


def test_a_changed_scene_redoes_the_runs(tmp_path):
    """Same run names, another resolved scene: nothing is taken for done."""
    out = tmp_path / "changed"
    with worker_pool() as pool:
        first = daetissue.sweep(RAMP_HOLD, {"law.k": [1.0, 2.0]}, out=out, executor=pool)
        again = daetissue.sweep(RAMP_HOLD, {"law.k": [1.0, 2.0]}, out=out, executor=pool)
        other = daetissue.sweep(RAMP_HOLD, {"law.k": [1.0, 2.0], "law.gamma": [0.25]},
                                out=out, executor=pool)
    assert (first.attrs["ran"], again.attrs["ran"], other.attrs["ran"]) == (2, 0, 2)
    assert other["force_final"].iloc[0] == pytest.approx(
        active_ramp_hold(1.0, 0.25, 0.3, 1.0, [10.0])[0], rel=1e-4)


def test_the_local_pool_survives_a_killed_worker(tmp_path):
    """A dead worker breaks the stdlib pool: a new one redoes the runs it lost."""
    import threading

    out = tmp_path / "killed"
    killed = []

    def kill_the_first_worker_that_starts_a_run():
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and not killed:
            for record in (out / ".partial").glob("run-*/sweep.json"):
                try:
                    info = json.loads(record.read_text())
                except (OSError, ValueError):
                    continue
                os.kill(info["pid"], signal.SIGKILL)
                killed.append((info["run"], info["pid"]))
                break
            time.sleep(0.005)

    killer = threading.Thread(target=kill_the_first_worker_that_starts_a_run)
    killer.start()
    table = daetissue.sweep(RAMP_HOLD, {"law.k": [0.5, 1.0, 1.5, 2.0],
                                        "solver.method": ["theta"], "solver.dt": [0.002]},
                            jobs=2, out=out)
    killer.join()
    run, pid = killed[0]
    assert set(table["status"]) == {"ok"}
    assert sorted(p.name for p in out.iterdir() if p.is_dir()) == [
        f"run-{i:04d}" for i in range(4)]
    assert json.loads((out / run / "sweep.json").read_text())["pid"] != pid
    forces = table["force_final"].to_numpy()
    assert np.allclose(forces / forces[0], [1, 2, 3, 4], rtol=1e-10)   # linear in k


def test_a_failed_run_is_listed_redone_on_resume_and_progress_is_shown(tmp_path, capsys):
    out = tmp_path / "failing"
    vary = {"solver.max_steps": [3, 100000]}        # 3 IDA steps cannot reach t = 10
    with worker_pool() as pool:
        first = daetissue.sweep(RAMP_HOLD, vary, out=out, executor=pool, progress=True)
        err = capsys.readouterr().err
        again = daetissue.sweep(RAMP_HOLD, vary, out=out, executor=pool)
    assert list(first["status"]) == ["failed", "ok"] and first.attrs["failed"] == 1
    assert "more than max_steps = 3 steps" in first["message"].iloc[0]    # the solver's
    assert json.loads((out / "run-0000" / "summary.json").read_text())["status"] == "failed"
    # the last progress line: runs done of the total, the failures, the time left
    last = err.strip().splitlines()[-1]
    assert last.startswith("daetissue sweep: 2/2 runs done, 1 failed, ")
    assert last.endswith(" s elapsed, about 0 s left")
    assert (again.attrs["ran"], again.attrs["resumed"]) == (1, 1)        # only the failed
    assert capsys.readouterr().err == ""                                # quiet by default


def test_a_large_plan_is_validated_on_the_workers(tmp_path, monkeypatch):
    from daetissue.apps import sweep as module

    monkeypatch.setattr(module, "PARALLEL_PLAN", 4)          # "large" from 4 runs on
    monkeypatch.setattr(module, "PLAN_CHUNK", 2)
    out = tmp_path / "large"
    with worker_pool() as pool:
        with pytest.raises(module.SweepError) as err:
            daetissue.sweep(RAMP_HOLD, {"law.k": [1, 2, 3, -4, 5, -6]}, out=out,
                            executor=pool)
        assert str(err.value) == (f"sweep: run 3 (law.k = -4): {RAMP_HOLD}: law.k: = -4: "
                                  f"must be > 0")            # the first refused, in order
        assert not out.exists()
        vary = {"law.k": [1.0, 2.0, 3.0, 4.0, 5.0]}
        table = daetissue.sweep(RAMP_HOLD, vary, out=out, executor=pool)
    serial = module.plan(daetissue.load_scene(RAMP_HOLD), vary)   # hashed here
    assert [json.loads((out / r / "sweep.json").read_text())["scene_hash"]
            for r in table["run"]] == [r.digest for r in serial]
    assert set(table["status"]) == {"ok"}
