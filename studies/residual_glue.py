"""The assembled System's residual in one C call against the numpy path (issue 18).

``daetissue.dae.compiled_residual.COMPILED_RESIDUAL`` off is the code before (the
numpy gathers and scipy's product around the kernels' C loop, the finite sum in the
callback); on, the one C call.  The parts, each old against new, alternately:

- ``call``: IDA's residual callback itself (``resfn`` of solvers/ida.py, caught as
  scikit-sundae gets it) on the 20 x 20 porous grid of studies/work_precision.py
  (``scene_grid(False)``), read-only y, yp as scikit-sundae passes them: CPU per call,
  medians of ``--repeats-call`` (15) x 400 calls, and whether both give the same bits;
- ``grid``: ``simulate`` of that grid through 100 s of the Fig. 4.7 protocol at rtol
  1e-6, in one process, ``--repeats`` (3) pairs after a warm-up of each: CPU and wall
  time, steps, residual calls, the residual callback's own time (``profile``), and
  whether the force is the same to the bit;
- ``evaluator`` (by name): the residual evaluator alone, old against new and the
  kernels' C loop alone, at ``--evaluator-n`` (20,100), warm and cache-swept;
- ``profile`` (by name): cProfile of that grid's run on each side, the top functions by
  their own time;
- ``copies`` (by name): a numpy array's address against a copy of its 2,886 values
  (writing straight into IDA's arrays against copying);
- ``lsoda`` (by name): SciPy's LSODA on the reduced ODE of that grid at rtol 1e-6,
  old and new once each;
- ``scale``: the 10,000-cell target of studies/scale.py (its part "levers", each run in
  its own process), ``--repeats-scale`` (1) pairs: CPU, wall, counts, the residual
  callback's whole time, the force difference.

Writes docs/figures/residual_glue_<part>[_<tag>].csv.  Pin it to one CPU and one thread
(the numbers of docs/performance.md):

    OMP_NUM_THREADS=1 taskset -c 1 python studies/residual_glue.py [--parts call,grid,scale]
        [--parts evaluator,profile,copies,lsoda]
        [--repeats 3] [--repeats-scale 1] [--tag 24dec]
"""

import argparse
import csv
import os
from pathlib import Path
import statistics
import sys
import tempfile
import time

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "studies"))
import daetissue  # noqa: E402
from daetissue.dae import compiled_residual  # noqa: E402
from daetissue.dae.system import System  # noqa: E402
from daetissue.solvers import _sundials  # noqa: E402
import scale  # noqa: E402
from work_precision import scene_grid  # noqa: E402

SIDES = ("old", "new")
OFF = {"daetissue.dae.compiled_residual.COMPILED_RESIDUAL": False}


def load():
    return os.getloadavg()[0]


def use(side):
    """The residual of the Systems built from now on: the numpy path ("old") or C."""
    compiled_residual.COMPILED_RESIDUAL = side == "new"


def caught_callback(scene, side):
    """IDA's residual callback of a run of ``scene`` on ``side``
    (``_sundials.make_ida`` wrapped to keep the callback it is given)."""
    use(side)
    caught, real = [], _sundials.make_ida

    def make_ida(resfn, **options):
        caught.append(resfn)
        return real(resfn, **options)

    _sundials.make_ida = make_ida
    try:
        daetissue.simulate(scene, rtol=1e-6)
    finally:
        _sundials.make_ida = real
    return caught[-1]


def part_call(args, tmp):
    scene = scene_grid(False)
    callbacks = {side: caught_callback(scene_grid(True), side) for side in SIDES}
    n = System(scene).n
    rng = np.random.default_rng(1)
    y = 1e-3 * rng.standard_normal(n)
    yp = 1e-3 * rng.standard_normal(n)
    y.flags.writeable = yp.flags.writeable = False      # as scikit-sundae passes them
    res = {side: np.zeros(n) for side in SIDES}
    t = 0.25
    for side in SIDES:
        callbacks[side](t, y, yp, res[side])
    same = bool(np.array_equal(res["old"], res["new"]))
    times = {side: [] for side in SIDES}
    calls, load0 = 400, load()
    for k in range(args.repeats_call):
        for side in (SIDES if k % 2 == 0 else SIDES[::-1]):
            fn, out = callbacks[side], res[side]
            start = time.process_time()
            for _ in range(calls):
                fn(t, y, yp, out)
            times[side].append((time.process_time() - start) / calls * 1e6)
    rows = [dict(part="call", side=side, unknowns=n, cpu_us=statistics.median(times[side]),
                 cpu_us_min=min(times[side]), cpu_us_max=max(times[side]),
                 identical=same, load_start=load0, load_end=load()) for side in SIDES]
    for r in rows:
        print(f"call {r['side']}: {r['cpu_us']:.1f} us CPU a residual callback "
              f"({r['cpu_us_min']:.1f}-{r['cpu_us_max']:.1f}), {n} unknowns, "
              f"identical {same}, load {r['load_start']:.2f}-{r['load_end']:.2f}",
              flush=True)
    print(f"call: new/old {rows[1]['cpu_us'] / rows[0]['cpu_us']:.2f}", flush=True)
    return rows


def grid_run(scene):
    start, cpu = time.perf_counter(), time.process_time()
    r = daetissue.simulate(scene, rtol=1e-6, profile=True)
    wall, cpu = time.perf_counter() - start, time.process_time() - cpu
    return r, wall, cpu


def part_grid(args, tmp):
    scene = scene_grid(False)
    for side in SIDES:                  # warm-up: the kernels compiled and cached
        use(side)
        grid_run(scene_grid(True))
    rows, forces = [], {}
    for k in range(args.repeats):
        for side in (SIDES if k % 2 == 0 else SIDES[::-1]):
            use(side)
            load0 = load()
            r, wall, cpu = grid_run(scene)
            forces.setdefault(side, r.force.copy())
            row = dict(part="grid", side=side, repeat=k, status=r.status, cpu_s=cpu,
                       wall_s=wall, steps=r.steps, residual_evals=r.residual_evals,
                       jacobian_evals=r.jacobian_evals,
                       residual_s=r.timing["residual"],
                       residual_us=r.timing["residual"] / r.residual_evals * 1e6,
                       load=load0)
            rows.append(row)
            print(f"grid {side} cpu {cpu:5.2f} s wall {wall:5.2f} s steps {r.steps} "
                  f"residuals {r.residual_evals} ({row['residual_us']:.1f} us each, "
                  f"callback wall) load {load0:.2f}", flush=True)
    same = bool(np.array_equal(forces["old"], forces["new"]))
    for r in rows:
        r["force_identical"] = same
    summary(rows, "grid", f"force identical {same}")
    return rows


def part_scale(args, tmp):
    """The 10,000-cell target through studies/scale.py's part "levers", the lever
    COMPILED_RESIDUAL (off: the code before); its rows, with the residual callback's
    whole time beside (residual_evals are IDA's own, not GMRES's difference quotients:
    no time per call)."""
    scale.LEVERS["compiled_residual"] = OFF
    scale.part_levers(argparse.Namespace(target_n=args.scale_n, levers="compiled_residual",
                                         repeats=args.repeats_scale, quick=False),
                      Path(tmp), tmp)
    with open(Path(tmp) / "scale_levers.csv") as fh:
        rows = [dict(r, part="scale", side={"off": "old", "on": "new"}[r["side"]])
                for r in csv.DictReader(fh)]
    for r in rows:
        r.update({k: float(r[k]) for k in ("cpu_s", "wall_s", "residual_s")})
    summary(rows, "scale", f"force differs by {float(rows[0]['diff_vs_off']):.1e}",
            "residual_s")
    return rows


def part_profile(args, tmp):
    """cProfile of ``simulate`` of the grid at rtol 1e-6 on each side (after a warm-up):
    the run's CPU and the ``--profile-top`` functions by their own time (tottime)."""
    import cProfile
    import pstats
    rows = []
    for side in SIDES:
        use(side)
        grid_run(scene_grid(True))
        profile, load0 = cProfile.Profile(), load()
        cpu = time.process_time()
        profile.enable()
        daetissue.simulate(scene_grid(False), rtol=1e-6)
        profile.disable()
        cpu = time.process_time() - cpu
        print(f"profile {side}: cpu {cpu:.2f} s (under cProfile) load {load0:.2f}",
              flush=True)
        stats = pstats.Stats(profile).stats
        top = sorted(stats.items(), key=lambda kv: -kv[1][2])[:args.profile_top]
        for (file, line, name), (_, calls, tottime, cumtime, _) in top:
            where = f"{Path(file).name}:{line}({name})"
            print(f"  {calls:7d} calls tottime {tottime:6.3f} s cumtime {cumtime:6.3f} s "
                  f"{where}", flush=True)
            rows.append(dict(part="profile", side=side, function=where, calls=calls,
                             tottime_s=tottime, cumtime_s=cumtime, run_cpu_s=cpu,
                             load=load0))
    return rows


def part_copies(args, tmp):
    """What writing straight into IDA's arrays would cost instead of copying: a
    numpy array's address (``__array_interface__``, ``.ctypes.data``) against a copy of
    the grid's 2,886 values into a kept array, CPU medians of 15 x 20,000."""
    import timeit
    n = System(scene_grid(True)).n
    kept, given = np.zeros(n), np.asarray(memoryview(np.ones(n)))
    given.flags.writeable = False                       # as scikit-sundae passes it
    ways = {"copy": lambda: kept.__setitem__(slice(None), given),
            "__array_interface__": lambda: given.__array_interface__["data"][0],
            "ctypes.data": lambda: given.ctypes.data}
    rows, load0 = [], load()
    for name, way in ways.items():
        t = statistics.median(timeit.repeat(way, number=20000, repeat=15,
                                            timer=time.process_time)) / 20000 * 1e6
        rows.append(dict(part="copies", way=name, unknowns=n, cpu_us=t, load=load0))
        print(f"copies {name}: {t:.2f} us ({n} values) load {load0:.2f}", flush=True)
    return rows


def part_lsoda(args, tmp):
    """SciPy's LSODA on the reduced ODE of the same grid at rtol 1e-6 (atol 1e-9, as
    studies/work_precision.py), old and new once each (its right-hand side calls the
    System's residual too): the same hour's denominator of issue 18's ratio (not at
    matched error: work_precision.py's ratios are)."""
    from daetissue.solvers.reduced_ode import ReducedODE
    scene, rows = scene_grid(False), []
    for side in SIDES:
        use(side)
        load0 = load()
        start, cpu = time.perf_counter(), time.process_time()
        ode = ReducedODE(scene)
        solution, message, steps = ode.solve(scene.output_times, "LSODA", 1e-6, 1e-9)
        wall, cpu = time.perf_counter() - start, time.process_time() - cpu
        print(f"lsoda {side} cpu {cpu:.2f} s wall {wall:.2f} s steps {steps} "
              f"right-hand sides {ode.calls} ({message}) load {load0:.2f}", flush=True)
        rows.append(dict(part="lsoda", side=side, cpu_s=cpu, wall_s=wall, steps=steps,
                         calls=ode.calls, message=message, load=load0))
    return rows


def summary(rows, part, tail, residual="residual_us"):
    med = {(key, side): statistics.median(r[key] for r in rows if r["side"] == side)
           for key in ("cpu_s", "wall_s", residual) for side in SIDES}
    print(f"{part}: median cpu {med['cpu_s', 'old']:.2f} -> {med['cpu_s', 'new']:.2f} s "
          f"({med['cpu_s', 'new'] / med['cpu_s', 'old']:.3f}), wall "
          f"{med['wall_s', 'old']:.2f} -> {med['wall_s', 'new']:.2f} s, {residual} "
          f"{med[residual, 'old']:.4g} -> {med[residual, 'new']:.4g}; {tail}", flush=True)


def part_evaluator(args, tmp):
    """The residual evaluator alone on the porous grid at each of ``--evaluator-n``
    (no protocol: the stretch's state y ~ 1e-3): the numpy path's trigger and the
    callback's finite sum (the code before) against ``checked()``, and the kernels' C
    loop alone, CPU medians of 15 x m calls, alternately; each call warm and after a
    48 MB sweep (the run's solves evict the kernel's data)."""
    grid = daetissue.load_scene(ROOT / "models" / "fluidisation_grid.toml")
    rows = []
    sweep = np.zeros(6_000_000)
    for n in map(int, args.evaluator_n.split(",")):
        scene = grid.updated({"protocol.oscillation": None, "geometry.nx": n,
                              "geometry.ny": n})
        made = {}
        for side in SIDES:
            use(side)
            made[side] = System(scene, assembled=True)
        use("new")
        rng = np.random.default_rng(1)
        y, drive = 1e-3 * rng.standard_normal(made["new"].n), np.array([0.03, 0.0, 0.0])
        for s in made.values():
            s.residual_eval.set(y=y, drive=drive)
        old, new = made["old"].residual_eval, made["new"].residual_eval
        same = bool(np.array_equal(old()[0], new()[0]))

        def before():
            old.trigger()
            return np.isfinite(old.outputs[0].sum())

        calls = {"old": before, "new": new.checked,
                 "kernel": made["new"].assembly.kernels.get("residual").trigger}
        m = max(5, 20000 // n ** 2)
        for swept in (False, True):
            times, load0 = {k: [] for k in calls}, load()
            for k in range(15):
                for name in (list(calls) if k % 2 == 0 else list(calls)[::-1]):
                    total = 0.0
                    for _ in range(m):
                        if swept:
                            sweep += 1.0
                        start = time.process_time()
                        calls[name]()
                        total += time.process_time() - start
                    times[name].append(total / m * 1e6)
            for name, t in times.items():
                rows.append(dict(part="evaluator", n=n, bars=made["new"].nb,
                                 call=name, swept=swept, cpu_us=statistics.median(t),
                                 identical=same, load_start=load0, load_end=load()))
            med = {name: statistics.median(t) for name, t in times.items()}
            print(f"evaluator n {n} ({made['new'].nb} bars){' swept' if swept else ''}: "
                  f"old {med['old']:.1f} us, new {med['new']:.1f} us "
                  f"({med['new'] / med['old']:.2f}), kernel alone {med['kernel']:.1f} us: "
                  f"glue {med['old'] - med['kernel']:.1f} -> "
                  f"{med['new'] - med['kernel']:.1f} us; identical {same}; load "
                  f"{load0:.2f}", flush=True)
    return rows


PARTS = {"call": part_call, "grid": part_grid, "evaluator": part_evaluator,
         "profile": part_profile, "copies": part_copies, "lsoda": part_lsoda,
         "scale": part_scale}


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--parts", default="call,grid,scale")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--repeats-call", type=int, default=15)
    ap.add_argument("--repeats-scale", type=int, default=1)
    ap.add_argument("--scale-n", type=int, default=100)
    ap.add_argument("--evaluator-n", default="20,100")
    ap.add_argument("--profile-top", type=int, default=14)
    ap.add_argument("--tag", default="")
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "figures")
    args = ap.parse_args(argv)
    print(f"load {os.getloadavg()}, affinity {sorted(os.sched_getaffinity(0))}, "
          f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS')}", flush=True)
    tag = f"_{args.tag}" if args.tag else ""
    parts = args.parts.split(",")
    unknown = [part for part in parts if part not in PARTS]
    if unknown:
        ap.error(f"--parts: unknown part {unknown[0]!r} (one of {', '.join(PARTS)})")
    with tempfile.TemporaryDirectory() as tmp:
        for part in parts:
            rows = PARTS[part](args, tmp)
            scale.write(rows, args.out / f"residual_glue_{part}{tag}.csv")
    use("new")


if __name__ == "__main__":
    main()
