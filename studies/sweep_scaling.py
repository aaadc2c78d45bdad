"""Sweeps in parallel (issue 15): speed-up on 2 local workers, overhead per run, and the
wall time of a 10,000-run ensemble on 64 workers estimated from the measured costs.

1. A 16-run sweep of the 300-cell monolayer (models/fluidisation_monolayer.toml, law.k
   over 16 values) with its protocol shortened to ``--end`` seconds (the stretch
   0 -> 10% -> 0 over 4 s, then the 0.75 Hz oscillation up to --end; the full protocol
   runs to 1004 s) on 1 and on 2 local worker processes, alternating, ``--repeats``
   fresh sweeps each (the wall time of ``daetissue.sweep``: pool start, validation, the
   runs, the index); the speed-up is the median ratio of neighbouring 1- and 2-worker
   sweeps, which see about the same load of a shared machine.
2. The overhead per run: N tiny runs (the single active bar, 5 s, 11 outputs) through
   one local worker, and through one Dask worker when ``distributed`` is installed,
   against the same runs written by ``simulate(out=...)`` in a loop here:
   (sweep - loop - pool start) / N.
3. On paper: a 10,000-run ensemble on 64 workers =
   validation (on the workers: 10000 v / 64, v the validation of one combination
   measured here) + start + ceil(10000 / 64) (t_run + overhead), with t_run
   the CPU time of the shortened protocol's median run (what it takes on a core of its
   own) and, without --quick, of one run of the full 1004 s protocol on a worker.

The machine's load (1-minute average) is recorded before and after each measurement:
the speed-up is only meaningful when the load leaves two cores free.

    python studies/sweep_scaling.py [--quick] [--end 44] [--repeats 3] [--speedup-only]
                                    [--out DIR]
"""

import argparse
from concurrent.futures import ProcessPoolExecutor
import json
import math
import os
from pathlib import Path
import shutil
import statistics
import tempfile
import time

import numpy as np

import daetissue
from daetissue.apps.sweep import local_pool, plan

ROOT = Path(__file__).resolve().parents[1]


def load():
    return round(os.getloadavg()[0], 2)


def one_sweep(scene, vary, jobs):
    """Wall (s) of a fresh sweep on ``jobs`` local workers, its table and the loads."""
    out = Path(tempfile.mkdtemp(prefix="sweep-scaling-"))
    before = load()
    start = time.perf_counter()
    table = daetissue.sweep(scene, vary, out=out, jobs=jobs)
    wall = time.perf_counter() - start
    assert set(table["status"]) == {"ok"}, table["message"].tolist()
    shutil.rmtree(out)
    return wall, table, [before, load()]


def spin(n):
    """A pure-Python loop of n additions (the control: no daetissue, no I/O)."""
    x = 0
    for i in range(n):
        x += i
    return x


def control_ratio(n=30_000_000):
    """Wall of two spin loops on 1 worker over their wall on 2 (stdlib pool): what this
    machine gives two processes of one session right now (2.0 on two free cores)."""
    walls = []
    for jobs in (1, 2):
        with ProcessPoolExecutor(jobs) as pool:
            start = time.perf_counter()
            list(pool.map(spin, [n, n]))
            walls.append(time.perf_counter() - start)
    return walls[0] / walls[1]


def overhead(n, executor_kw):
    """Per-run cost of a sweep beyond the runs themselves, for n tiny runs (s)."""
    base = daetissue.load_scene(ROOT / "models" / "active_ramp_hold.toml").updated(
        {"protocol.end": 5.0, "output.every": 0.5})
    ks = [float(k) for k in np.linspace(0.5, 2.0, n)]
    tmp = Path(tempfile.mkdtemp(prefix="sweep-overhead-"))
    daetissue.simulate(base)                                   # compile the kernels
    start = time.perf_counter()
    for i, k in enumerate(ks):
        daetissue.simulate(base.updated({"law.k": k}), out=tmp / f"loop-{i}")
    loop = time.perf_counter() - start
    # a Dask worker stays up between sweeps (warm after the first), a local pool is
    # started by each sweep: the second one-run sweep costs what the n-run one pays
    # besides its n - 1 further runs
    for _ in range(2):
        start = time.perf_counter()
        daetissue.sweep(base, {"law.k": ks[:1]}, out=tmp / f"warm-{_}", **executor_kw)
        warm = time.perf_counter() - start
    start = time.perf_counter()
    daetissue.sweep(base, {"law.k": ks}, out=tmp / "sweep", **executor_kw)
    wall = time.perf_counter() - start
    shutil.rmtree(tmp)
    return {"runs": n, "loop_s": loop, "sweep_s": wall, "start_and_one_run_s": warm,
            "run_s": loop / n, "overhead_per_run_s": (wall - warm - loop * (n - 1) / n)
            / (n - 1)}


def main(argv=None):
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", default=None, help="directory for sweep_scaling.json "
                                                    "(default: docs/figures)")
    parser.add_argument("--quick", action="store_true", help="4 runs, --end 8, 1 repeat")
    parser.add_argument("--end", type=float, default=44.0, help="protocol end (s)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--speedup-only", action="store_true",
                        help="only part 1 (into sweep_scaling_speedup.json)")
    parser.add_argument("--tiny", type=int, default=64, help="tiny runs for the overhead")
    args = parser.parse_args(argv)
    runs, end, repeats, tiny = ((4, 8.0, 1, 8) if args.quick else
                                (16, args.end, args.repeats, args.tiny))
    out = Path(args.out) if args.out else ROOT / "docs" / "figures"
    out.mkdir(parents=True, exist_ok=True)

    mono = daetissue.load_scene(ROOT / "models" / "fluidisation_monolayer.toml").updated(
        {"protocol.end": end, "protocol.oscillation.end": end})
    vary = {"law.k": [float(k) for k in np.linspace(0.90, 1.05, runs)]}
    start = time.perf_counter()
    plan(mono, vary)
    validate = (time.perf_counter() - start) / runs
    report = {"scene": "models/fluidisation_monolayer.toml", "protocol_end_s": end,
              "runs": runs, "repeats": repeats, "cores": os.cpu_count(),
              "validation_per_run_s": validate}
    # 1 and 2 workers alternate, so that both see the same drift of a shared machine's
    # load; the speed-up is the median of the ratios of neighbouring pairs
    walls, tables, loads = {1: [], 2: []}, {}, {1: [], 2: []}
    for _ in range(repeats):
        for jobs in (1, 2):
            wall, tables[jobs], load_ = one_sweep(mono, vary, jobs)
            walls[jobs].append(wall)
            loads[jobs].append(load_)
    for jobs in (1, 2):
        table, wall = tables[jobs], statistics.median(walls[jobs])
        cpu = float(table["cpu_time_s"].sum())
        report[f"jobs{jobs}"] = {"wall_s": wall, "walls_s": walls[jobs],
                                 "load_before_after": loads[jobs],
                                 "run_wall_median_s": float(table["wall_time_s"].median()),
                                 "run_cpu_median_s": float(table["cpu_time_s"].median()),
                                 "run_cpu_sum_s": cpu,
                                 "cpu_share_of_workers": cpu / (walls[jobs][-1] * jobs)}
        print(f"{runs} runs of the monolayer (end {end:g} s) on {jobs} worker"
              f"{'s' if jobs > 1 else ''}: {wall:.2f} s (median of {repeats}: "
              f"{', '.join(f'{w:.1f}' for w in walls[jobs])}; loads "
              f"{', '.join(f'{a}->{b}' for a, b in loads[jobs])}); per run "
              f"{table['wall_time_s'].median():.2f} s wall, "
              f"{table['cpu_time_s'].median():.2f} s CPU")
    ratios = [a / b for a, b in zip(walls[1], walls[2])]
    report["speedup_2_vs_1"] = statistics.median(ratios)
    report["speedup_pairs"] = ratios
    print(f"speed-up on 2 workers: {report['speedup_2_vs_1']:.2f}x (median of the pairs "
          f"{', '.join(f'{r:.2f}' for r in ratios)})")
    # what two free cores would give, from the measured CPU times: this machine's
    # scheduler shares the CPU between sessions (autogroup), so that while other
    # sessions are busy a sweep gets the same CPU on 2 workers as on 1 -- the measured
    # ratio above then says nothing about the workers
    start = time.perf_counter()
    local_pool(1).shutdown()        # one spawned worker: its start and imports
    report["local_worker_start_s"] = time.perf_counter() - start
    fixed = report["local_worker_start_s"] + runs * validate
    report["speedup_if_cores_free"] = ((fixed + report["jobs1"]["run_cpu_sum_s"])
                                       / (fixed + report["jobs2"]["run_cpu_sum_s"] / 2))
    print(f"with two free cores (worker start + validation + the runs' CPU times, half "
          f"of them on each worker): {report['speedup_if_cores_free']:.2f}x")
    report["control_ratio_spin_loops"] = control_ratio()
    print(f"control, two pure-Python loops on 2 workers against 1: "
          f"{report['control_ratio_spin_loops']:.2f}x")
    if args.speedup_only:
        return write(report, out / "sweep_scaling_speedup.json")

    report["overhead_local"] = overhead(tiny, {"jobs": 1})
    report["overhead_local"]["load_after"] = load()
    try:
        import distributed
    except ImportError:
        distributed = None
    if distributed is not None:
        with distributed.LocalCluster(n_workers=1, threads_per_worker=1,
                                      dashboard_address=None) as cluster, \
                distributed.Client(cluster) as client:
            report["overhead_dask"] = overhead(tiny, {"client": client})
            report["overhead_dask"]["load_after"] = load()
    for name in ("overhead_local", "overhead_dask"):
        if name in report:
            o = report[name]
            print(f"{name}: {o['runs']} tiny runs, {1e3 * o['run_s']:.1f} ms each in a "
                  f"loop; start + first run {o['start_and_one_run_s']:.2f} s; overhead "
                  f"{1e3 * o['overhead_per_run_s']:.1f} ms per run")

    # on paper: 10,000 runs on 64 workers from the per-run costs measured above: the CPU
    # time of a run is what it costs on a core of its own (the wall time here includes
    # the waits of a shared machine)
    t_run = report["jobs1"]["run_cpu_median_s"]
    o = report.get("overhead_dask", report["overhead_local"])
    waves = math.ceil(10000 / 64)
    report["ensemble_10000_on_64"] = {
        "run_s": t_run, "overhead_per_run_s": o["overhead_per_run_s"],
        "validation_s": 10000 * validate / 64, "waves": waves,
        "runs_s": waves * (t_run + o["overhead_per_run_s"]),
        "total_s": 10000 * validate / 64 + o["start_and_one_run_s"]
                   + waves * (t_run + o["overhead_per_run_s"])}
    e = report["ensemble_10000_on_64"]
    print(f"10,000 runs (end {end:g} s, {t_run:.2f} s CPU each) on 64 workers: validation "
          f"{e['validation_s']:.0f} s + {waves} waves x {t_run + o['overhead_per_run_s']:.2f}"
          f" s = {e['total_s'] / 60:.1f} min")
    if not args.quick:              # one run of the full 1004 s protocol, for the estimate
        full = daetissue.load_scene(ROOT / "models" / "fluidisation_monolayer.toml")
        loads = [load()]
        tmp = Path(tempfile.mkdtemp(prefix="sweep-full-"))
        row = daetissue.sweep(full, {"law.k": [0.97]}, jobs=1, out=tmp).iloc[0]
        shutil.rmtree(tmp)
        t_full = float(row["cpu_time_s"])
        loads.append(load())
        e = report["ensemble_10000_on_64_full_protocol"] = {
            "run_s": t_full, "run_wall_s": float(row["wall_time_s"]),
            "steps": int(row["steps"]), "status": row["status"],
            "load_before_after": loads,
            "total_s": 10000 * validate / 64 + o["start_and_one_run_s"]
                       + waves * (t_full + o["overhead_per_run_s"])}
        print(f"the full protocol (1004 s): {t_full:.1f} s CPU per run "
              f"({row['wall_time_s']:.1f} s wall, {row['steps']} steps, load "
              f"{loads[0]} -> {loads[1]}); 10,000 runs on 64 workers: "
              f"{e['total_s'] / 3600:.2f} h")
    return write(report, out / ("sweep_scaling_quick.json" if args.quick else
                                "sweep_scaling.json"))


def write(report, path):
    path.write_text(json.dumps(report, indent=1) + "\n")
    print(f"-> {path}")
    return report


if __name__ == "__main__":
    main()
