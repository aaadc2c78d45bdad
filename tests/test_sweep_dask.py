"""Sweeps on a real Dask cluster (issue 15): a LocalCluster of two worker processes,
started here; one of them killed in the middle of a run."""

import json
import os
from pathlib import Path
import signal
import threading
import time

import numpy as np
import pytest

import daetissue
from daetissue.results.rundir import load_run

from test_closed_forms import active_ramp_hold

distributed = pytest.importorskip("distributed")

ROOT = Path(__file__).resolve().parents[1]
RAMP_HOLD = ROOT / "models" / "active_ramp_hold.toml"     # c = 0.3 /s for 1 s, gamma 0.5
RTOL = 1e-9


@pytest.fixture(scope="module")
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as c:
        yield c


@pytest.fixture(scope="module")
def client(cluster):
    with distributed.Client(cluster) as c:
        yield c


def scene():
    return daetissue.load_scene(RAMP_HOLD).updated({"solver.rtol": RTOL,
                                                     "solver.atol": 1e-12})


def check_closed_form(out, table, ks):
    """Every run's force against (3.36)-(3.37) for its k, each k listed once, ok."""
    assert sorted(table["law.k"]) == sorted(ks) and len(set(table["law.k"])) == len(ks)
    assert set(table["status"]) == {"ok"}
    for _, row in table.iterrows():
        run = load_run(out / row["run"])
        assert run.summary["status"] == "ok"
        t, force = run.series["t"], run.series["force"]
        exact = active_ramp_hold(row["law.k"], 0.5, 0.3, 1.0, t)
        # relative 1e-6 as in test_closed_forms; late in the hold the force k (L1 - L)/L
        # carries IDA's absolute error on L (about rtol L1)
        assert np.all(np.abs(force - exact) <= 1e-6 * np.abs(exact)
                      + 10 * row["law.k"] * RTOL * 1.3)


def test_a_dask_sweep_of_k_matches_3_36_and_3_37(client, tmp_path):
    ks = [0.5, 1.0, 1.7, 3.0]
    out = tmp_path / "k"
    table = daetissue.sweep(scene(), {"law.k": ks}, client=client, out=out)
    assert table.attrs["ran"] == 4
    check_closed_form(out, table, ks)
    pids = {json.loads((out / r / "sweep.json").read_text())["pid"] for r in table["run"]}
    assert pids <= set(client.run(os.getpid).values())    # the runs ran on the workers


def test_a_sweep_survives_a_killed_worker(client, tmp_path):
    ks = [0.5, 0.8, 1.1, 1.4, 1.7, 2.0]
    out = tmp_path / "killed"
    killed = []

    def kill_the_first_worker_that_starts_a_run():
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            for record in (out / ".partial").glob("run-*/sweep.json"):
                try:
                    info = json.loads(record.read_text())
                except (OSError, ValueError):      # being replaced right now
                    continue
                os.kill(info["pid"], signal.SIGKILL)
                killed.append((info["run"], info["pid"]))
                return
            time.sleep(0.005)

    # theta at dt = 2 ms: 5000 steps, so the kill lands in the middle of the run
    killer = threading.Thread(target=kill_the_first_worker_that_starts_a_run)
    killer.start()
    table = daetissue.sweep(scene(), {"law.k": ks, "solver.method": ["theta"],
                                      "solver.dt": [0.002]}, client=client, out=out)
    killer.join()
    assert killed, "no run was seen starting"
    run, pid = killed[0]
    assert set(table["status"]) == {"ok"} and len(table) == 6
    dirs = sorted(p.name for p in out.iterdir() if p.is_dir())
    assert dirs == [f"run-{i:04d}" for i in range(6)]          # each once, nothing else
    for name in dirs:
        record = json.loads((out / name / "sweep.json").read_text())
        assert record["status"] == "ok"
        assert load_run(out / name).summary["status"] == "ok"
    # the killed run was redone by another worker process
    assert json.loads((out / run / "sweep.json").read_text())["pid"] != pid
    # the trapezoidal theta-scheme against the closed form: second order, error below
    # k dt^2 (the force's second derivative is below k gamma^2 c = 0.075 k /s^2)
    for _, row in table.iterrows():
        series = load_run(out / row["run"]).series
        exact = active_ramp_hold(row["law.k"], 0.5, 0.3, 1.0, series["t"])
        assert np.abs(series["force"] - exact).max() < row["law.k"] * 0.002**2


def test_the_cli_submits_to_a_running_scheduler(cluster, tmp_path, capsys):
    from daetissue.apps.cli import main

    out = tmp_path / "cli"
    assert main(["sweep", str(RAMP_HOLD), "--vary", "law.k=1,2", "--scheduler",
                 cluster.scheduler_address, "--out", str(out), "--quiet"]) == 0
    assert capsys.readouterr().out == (
        f"active_ramp_hold: 2 runs, 2 ok, 0 failed (2 run now, 0 already done) -> "
        f"{out / 'index.csv'}, {out / 'index.nc'}\n")
    f = [load_run(out / r).series["force"] for r in ("run-0000", "run-0001")]
    assert np.allclose(f[1], 2 * f[0], rtol=1e-5, atol=1e-12)     # linear in k


def test_a_fit_sends_its_jacobian_to_the_cluster(client):
    from daetissue.apps.fitting import fit
    from daetissue.apps.parallel_fit import fit_parallel

    base = scene().updated({"output.every": 0.2, "protocol.end": 6.0})
    truth = daetissue.simulate(base.updated({"law.k": 1.3, "law.gamma": 0.7}), rtol=1e-11,
                               atol=1e-14)
    d = {"t": truth.t, "force": truth.force}
    x0 = {"k": 0.8, "gamma": 0.4}
    [parallel] = fit_parallel(base, [d], ["k", "gamma"], x0=x0, client=client)
    serial = fit(base, d, ["k", "gamma"], x0=x0, jacobian="finite-difference")
    assert parallel.parameters == serial.parameters and parallel.n_runs == serial.n_runs
    assert parallel.parameters["gamma"] == pytest.approx(0.7, rel=1e-6)
