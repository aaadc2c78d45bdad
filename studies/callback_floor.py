"""The floor of IDA's per-step cost through scikit-sundae (issue 18, the Fig. 4.7 bar).

Issue 18 asks for the Fig. 4.7 bar at force error 1e-6 at least 3x faster than SciPy's
LSODA.  Both are bound by per-step overhead on two unknowns.  This study splits an IDA
run of the bar into the time spent inside our Python callbacks (residual and Jacobian,
timed inside them) and the rest -- IDA's own C work, scikit-sundae's wrapping of every
callback (numpy views of the N_Vectors) and our output loop -- which no change to our
callbacks can remove.  If that rest alone exceeds a third of LSODA's time, the target
is out of reach of any residual that goes through Python.  The same split on a linear
oscillator whose residual is three scalar assignments shows scikit-sundae's floor per
callback on a problem with nothing to compute.

    python studies/callback_floor.py [--quick] [--repeats N]
        -> docs/figures/callback_floor.csv (with the same bar through CasADi's IDAS,
           daetissue.solvers.casadi_ida, where no callback of ours is called)
    python studies/callback_floor.py --engines [--repeats N]
        -> docs/figures/callback_engines.csv: porous grids of 3 x 3 to 7 x 7 (120
           bars) through the Fig. 4.7 protocol shortened to 100 s at rtol 1e-6, through
           scikit-sundae's IDA and through CasADi's IDAS, CPU medians of N alternated
           pairs: where "auto" should stop taking CasADi's (solvers/casadi_ida.py
           AUTO_LIMIT)
    python studies/callback_floor.py --expand
        -> docs/figures/callback_expand.csv: the cost of one evaluation of the
           residual, the sensitivity residual and d(force)/dp, as CasADi's MX graph
           and expanded to its scalar graph (what daetissue.dae.system.expanded does
           below CHUNK bars), on the bar and small grids
"""

import argparse
import csv
import math
from pathlib import Path
import sys
import time

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import daetissue  # noqa: E402
from daetissue.apps import bench  # noqa: E402
from daetissue.dae.sensitivity import SensitivityGraph  # noqa: E402
from daetissue.dae.system import System  # noqa: E402
from daetissue.model.codegen import BufferedFunction  # noqa: E402
from sksundae import ida as sk_ida  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


class CallbackTimer:
    """Wraps every residual and Jacobian callback handed to scikit-sundae's IDA with a
    timer (perf_counter inside the call); ``inside`` sums them, ``calls`` counts."""

    def __init__(self):
        self.inside, self.calls = 0.0, 0
        self._init = sk_ida.IDA.__init__

    def __enter__(self):
        timer, init = self, self._init

        # scikit-sundae checks the callbacks' signatures: explicit arguments, no *args
        def timed_residual(fn):
            def resfn(t, y, yp, res):
                start = time.perf_counter()
                try:
                    return fn(t, y, yp, res)
                finally:
                    timer.inside += time.perf_counter() - start
                    timer.calls += 1
            return resfn

        def timed_jacobian(fn):
            def jacfn(t, y, yp, res, cj, JJ):
                start = time.perf_counter()
                try:
                    return fn(t, y, yp, res, cj, JJ)
                finally:
                    timer.inside += time.perf_counter() - start
                    timer.calls += 1
            return jacfn

        def wrapped_init(solver, resfn, **options):
            if options.get("jacfn") is not None:
                options["jacfn"] = timed_jacobian(options["jacfn"])
            init(solver, timed_residual(resfn), **options)

        sk_ida.IDA.__init__ = wrapped_init
        return self

    def __exit__(self, *exc):
        sk_ida.IDA.__init__ = self._init


def bar_rows(quick, repeats):
    scene = daetissue.load_scene(ROOT / "models" / "fluidisation_single_bar.toml")
    end = 104.0 if quick else 1004.0
    scene = scene.updated({"protocol.end": end, "protocol.oscillation.end": end})
    reference = daetissue.simulate(scene, rtol=1e-11, atol=1e-14,
                                   engine="scikit-sundae")
    rows = []
    for rtol in (1e-6, 1e-7):
        best = None
        for _ in range(repeats):
            with CallbackTimer() as timer:
                start = time.perf_counter()
                r = daetissue.simulate(scene, rtol=rtol, atol=rtol * 1e-3,
                                       engine="scikit-sundae")
                wall = time.perf_counter() - start
            if best is None or wall < best[0]:
                best = (wall, timer.inside, timer.calls, r)
        wall, inside, calls, r = best
        error = bench.force_error(r.force, reference)
        rows.append({"run": "Fig. 4.7 bar, IDA", "rtol": rtol, "wall_s": wall,
                     "inside_callbacks_s": inside, "outside_s": wall - inside,
                     "calls": calls, "outside_per_call_us": (wall - inside) / calls * 1e6,
                     "steps": r.steps, "force_error": error})
    for rtol in (1e-6, 1e-7):     # the residual called from C: nothing of ours inside
        p = bench.daetissue_point(scene, reference, "ida", repeats, rtol=rtol,
                                  atol=rtol * 1e-3, engine="casadi")
        rows.append({"run": "Fig. 4.7 bar, IDA through CasADi's IDAS", "rtol": rtol,
                     "wall_s": p.wall_s, "inside_callbacks_s": 0.0,
                     "outside_s": p.wall_s, "calls": p.residual_evals,
                     "outside_per_call_us": p.wall_s / p.residual_evals * 1e6,
                     "steps": p.steps, "force_error": p.error})
    for rtol in (1e-6,):
        p = bench.scipy_point(scene, reference, "LSODA", rtol, repeats)
        rows.append({"run": "Fig. 4.7 bar, SciPy LSODA", "rtol": rtol, "wall_s": p.wall_s,
                     "inside_callbacks_s": np.nan, "outside_s": np.nan,
                     "calls": p.residual_evals, "outside_per_call_us": np.nan, "steps": p.steps,
                     "force_error": p.error})
    return rows


def oscillator_row(quick, repeats):
    """IDA through scikit-sundae on x'' = -w^2 x (three unknowns, one algebraic), the
    residual three scalar assignments: the floor per callback."""
    w = 2 * np.pi / 1.33
    inside = [0.0]

    def resfn(t, y, yp, res):
        start = time.perf_counter()
        res[0] = yp[0] - y[1]
        res[1] = yp[1] + w * w * y[0]
        res[2] = y[2] - y[0]
        inside[0] += time.perf_counter() - start

    times = np.linspace(0.0, 100.0 if quick else 1000.0, 10001)
    y0, yp0 = np.array([0.0, w, 0.0]), np.array([w, 0.0, w])
    best = None
    for _ in range(repeats):
        inside[0] = 0.0
        solver = sk_ida.IDA(resfn, rtol=1e-8, atol=1e-11, algebraic_idx=[2])
        start = time.perf_counter()
        sol = solver.solve(times, y0, yp0)
        wall = time.perf_counter() - start
        if best is None or wall < best[0]:
            best = (wall, inside[0], sol.nfev)
    wall, spent, calls = best
    return {"run": "oscillator, empty residual", "rtol": 1e-8, "wall_s": wall,
            "inside_callbacks_s": spent, "outside_s": wall - spent, "calls": calls,
            "outside_per_call_us": (wall - spent) / calls * 1e6, "steps": np.nan,
            "force_error": np.nan}


def evaluation_us(fn, system, calls=5000, repeats=5):
    """Best of ``repeats`` mean times (us) of one buffered evaluation of ``fn``."""
    bound = BufferedFunction(fn)
    bound.set(mode=system.modes, p=system.params)
    bound.input("y")[:] = 0.01
    best = math.inf
    for _ in range(repeats):
        start = time.perf_counter()
        for _ in range(calls):
            bound.trigger()
        best = min(best, (time.perf_counter() - start) / calls * 1e6)
    return best


def expand_rows():
    """MX against expanded (SX) evaluations: the bar (six sensitivities) and porous
    grids of 2 x 2 to 7 x 7 cells (two)."""
    bar = daetissue.load_scene(ROOT / "models" / "fluidisation_single_bar.toml")
    grid = daetissue.load_scene(ROOT / "models" / "fluidisation_grid.toml")
    names = ["law.k", "law.gamma0", "law.c1", "law.c2_plus", "law.c2_minus", "law.c3"]
    cases = [("Fig. 4.7 bar", bar, names)] + [
        (f"{n}x{n} grid", grid.updated({"geometry.nx": n, "geometry.ny": n}), names[:2])
        for n in (2, 3, 5, 7)]
    rows = []
    for label, scene, sens in cases:
        system = System(scene)
        graph = SensitivityGraph(system, sens)
        for what, fn in (("residual", system.f_residual),
                         (f"sensitivity residual, p = {len(sens)}", graph.f_residual),
                         (f"d(force)/dp, p = {len(sens)}", graph.f_force)):
            start = time.perf_counter()
            scalar = fn.expand()
            expand_s = time.perf_counter() - start
            mx, sx = evaluation_us(fn, system), evaluation_us(scalar, system)
            rows.append({"scene": label, "bars": system.nb, "function": what,
                         "mx_us": mx, "expanded_us": sx, "ratio": sx / mx,
                         "expand_ms": expand_s * 1e3})
    return rows


def engine_rows(repeats, sizes=(3, 4, 5, 6, 7)):
    """Both engines on porous grids by size: CPU medians of ``repeats`` alternated
    pairs, after one warm-up run of each; each one's force error against a reference
    (scikit-sundae's IDA at rtol 1e-10)."""
    base = daetissue.load_scene(ROOT / "models" / "fluidisation_grid.toml").updated(
        {"protocol.end": 100.0, "protocol.oscillation.end": 100.0, "output.every": 0.125})
    rows = []
    for n in sizes:
        scene = base.updated({"geometry.nx": n, "geometry.ny": n})
        reference = daetissue.simulate(scene, rtol=1e-10, atol=1e-13,
                                       engine="scikit-sundae")
        runs = {"scikit-sundae": [], "casadi": []}
        last = {}
        for k in range(repeats + 1):
            for engine in runs:
                start = time.process_time()
                r = daetissue.simulate(scene, rtol=1e-6, atol=1e-9, engine=engine)
                if k:                               # the first pair warms up
                    runs[engine].append(time.process_time() - start)
                last[engine] = r
        a, b = last["scikit-sundae"], last["casadi"]
        cpu = {e: float(np.median(v)) for e, v in runs.items()}
        rows.append({"grid": f"{n}x{n}", "bars": scene.geometry.n_bars,
                     "unknowns": a.n_unknowns, "scikit_sundae_cpu_s": cpu["scikit-sundae"],
                     "casadi_cpu_s": cpu["casadi"],
                     "ratio": cpu["casadi"] / cpu["scikit-sundae"],
                     "scikit_sundae_steps": a.steps, "casadi_steps": b.steps,
                     "scikit_sundae_force_error": bench.force_error(a.force, reference),
                     "casadi_force_error": bench.force_error(b.force, reference)})
    return rows


def write_rows(path, rows):
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    for row in rows:
        print(", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                        for k, v in row.items()))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="100 s instead of 1000 s")
    parser.add_argument("--repeats", type=int, default=5, help="best of N (default 5)")
    parser.add_argument("--expand", action="store_true",
                        help="MX against expanded evaluations instead")
    parser.add_argument("--engines", action="store_true",
                        help="both engines on small grids by size instead")
    parser.add_argument("--out", default=str(ROOT / "docs" / "figures"))
    args = parser.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.expand:
        write_rows(out / "callback_expand.csv", expand_rows())
        return
    if args.engines:
        write_rows(out / "callback_engines.csv", engine_rows(args.repeats))
        return
    rows = bar_rows(args.quick, args.repeats) + [oscillator_row(args.quick, args.repeats)]
    write_rows(out / "callback_floor.csv", rows)
    ida, casadi, lsoda = rows[0], rows[2], rows[4]
    print(f"at rtol 1e-6: IDA outside our callbacks {ida['outside_s']:.3f} s; LSODA / 3 = "
          f"{lsoda['wall_s'] / 3:.3f} s; through CasADi's IDAS {casadi['wall_s']:.3f} s "
          f"({lsoda['wall_s'] / casadi['wall_s']:.2f}x faster than LSODA)")


if __name__ == "__main__":
    main()
