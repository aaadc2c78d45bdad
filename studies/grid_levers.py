"""The 20 x 20 grid of the work-precision study: the linear-solver and tolerance levers
of issue 18's last target (IDA >= 20x SciPy's LSODA at force error 1e-6), side by side.

The grid of ``studies/work_precision.py`` (1121 bars, 2886 unknowns; the 10% transient
stretch, then 72 cycles of the 0.1% oscillation, 100 s, 201 outputs), each
configuration in turn in one process, ``--repeats`` (3) rounds alternated, CPU time
(``time.process_time``) and wall, the IDA counts and the force error against a run at
rtol 1e-11:

- ``sparse``: today's "auto" at this size (SuperLU_MT on the whole iteration matrix);
- ``condensed``: GMRES preconditioned by the condensed solve, the Jacobian-vector
  product by difference quotients (the path "auto" takes from SPARSE_LIMIT unknowns),
  with the per-bar loops in numpy (``numpy loops``) or compiled (dae/condensation_loops);
- ``condensed, scaled``: the product as the preconditioner's own matrix scaled by
  (1 + cj / cj_setup) / 2 (ida.JV_PRODUCT "scaled": one condensed solve and no
  residual per Newton iteration);
- ``... positions atol xK``: the positions' absolute tolerance K times atol
  (ida.POSITIONS_ATOL);
- ``native, ...``: the same through IDA stepped from C (daetissue.solvers.native, the
  engine "auto" takes for assembled systems), bit-identical to the configuration of
  the same name through scikit-sundae, and its own levers: SuperLU_MT's minimum degree
  ordering on A' + A (``ordering A'+A``, native.SUPERLU_ORDERING) and the positions
  out of IDA's error test (``positions suppressed``, IDASetSuppressAlg,
  native.SUPPRESS_ALGEBRAIC), each on every segment (native.OSCILLATION off);
  ``native, auto``: the engine's default (linear_solver "auto": the condensed path,
  with the scaled product and the positions out of the error test on oscillating
  segments, native.OSCILLATION); ``... divided``: the product whose memo is P^-1 of
  it, GMRES returning the preconditioner's solve divided by the scale (IDA's own
  correction for a changed cj; ida.JV_PRODUCTS, CondensedSolver.product).

The configurations without "native" run through scikit-sundae (engine
"scikit-sundae").

With ``--lsoda`` SciPy's LSODA on the reduced ODE runs once at each rtol in the same
process, for the ratio.  Writes docs/figures/grid_levers.csv (or --out).

``--recovery N``: the same configurations on the 10,000-cell target's protocol (the
transient stretch and 150 s of recovery, studies/scale.py) at N x N cells instead
(grid_levers_recovery_N.csv).  ``--split``: each configuration's callbacks timed inside
one run (residual, preconditioner setup and solve, Jacobian-vector product, Jacobian;
the rest is IDA's own work and scikit-sundae's wrapping), after a warm-up run
(grid_levers_split.csv).

``--floor``: IDA's own cost per step, without our model -- the linear DAE
y' = -lambda y + sin 5t of n unknowns (lambda from 0.1 to 1) through scikit-sundae's IDA
with the sparse solver on its diagonal matrix, rtol 1e-6, atol 1e-9, 100 s, 201
outputs: microseconds per residual evaluation in all and inside the residual's Python
body, at n = 10, 2886 (the grid's unknowns) and 10,000 (grid_levers_floor.csv).

    python studies/grid_levers.py [--repeats 3] [--rtols 3e-6,1e-6,3e-7] [--lsoda] [--quick]
    python studies/grid_levers.py --floor
    python studies/grid_levers.py --recovery 30 --rtols 1e-6 --only "condensed;condensed, scaled"
    python studies/grid_levers.py --split --rtols 1e-6
"""

import argparse
import csv
import gc
from pathlib import Path
import statistics
import sys
import time

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "studies"))
import daetissue  # noqa: E402
from daetissue.apps import bench  # noqa: E402
from daetissue.dae import condensation  # noqa: E402
from daetissue.solvers import ida, native  # noqa: E402
from work_precision import scene_grid  # noqa: E402

# (name, linear solver, JV_PRODUCT, compiled loops, positions' atol factor, engine,
#  the native engine's module constants)
SKSUNDAE, NATIVE = "scikit-sundae", "native"
FIXED = {"OSCILLATION": None}       # the same options on every segment
CONFIGURATIONS = [
    ("sparse", "sparse", "difference", True, 1.0, SKSUNDAE, {}),
    ("condensed, numpy loops", "condensed", "difference", False, 1.0, SKSUNDAE, {}),
    ("condensed", "condensed", "difference", True, 1.0, SKSUNDAE, {}),
    ("condensed, scaled", "condensed", "scaled", True, 1.0, SKSUNDAE, {}),
    ("sparse, positions atol x100", "sparse", "difference", True, 100.0, SKSUNDAE, {}),
    ("condensed, scaled, positions atol x100", "condensed", "scaled", True, 100.0,
     SKSUNDAE, {}),
    ("native, sparse", "sparse", "difference", True, 1.0, NATIVE, FIXED),
    ("native, sparse, ordering A'+A", "sparse", "difference", True, 1.0, NATIVE,
     dict(FIXED, SUPERLU_ORDERING=2)),
    ("native, condensed", "condensed", "difference", True, 1.0, NATIVE, FIXED),
    ("native, condensed, scaled", "condensed", "scaled", True, 1.0, NATIVE, FIXED),
    ("native, sparse, positions suppressed", "sparse", "difference", True, 1.0, NATIVE,
     dict(FIXED, SUPPRESS_ALGEBRAIC=True)),
    ("native, condensed, positions suppressed", "condensed", "difference", True, 1.0,
     NATIVE, dict(FIXED, SUPPRESS_ALGEBRAIC=True)),
    ("native, condensed, scaled, positions suppressed", "condensed", "scaled", True, 1.0,
     NATIVE, dict(FIXED, SUPPRESS_ALGEBRAIC=True)),
    ("native, condensed, divided", "condensed", "divided", True, 1.0, NATIVE, FIXED),
    # the engine's default: linear_solver "auto" -> condensed, and on oscillating
    # segments the scaled product with the positions out of the error test
    ("native, auto", "auto", "difference", True, 1.0, NATIVE, {}),
    ("native, auto, divided", "auto", "difference", True, 1.0, NATIVE,
     {"OSCILLATION": ("divided", True)}),
]


def run(scene, reference, configuration, rtol):
    """One run: (CPU s, wall s, steps, residuals, preconditioner solves, force error)."""
    _, solver, jv, compiled, positions_atol, engine, constants = configuration
    saved = ida.JV_PRODUCT, condensation.COMPILED_LOOPS, ida.POSITIONS_ATOL
    saved_native = {k: getattr(native, k) for k in constants}
    ida.JV_PRODUCT, condensation.COMPILED_LOOPS = jv, compiled
    ida.POSITIONS_ATOL = positions_atol
    for k, v in constants.items():
        setattr(native, k, v)
    # the garbage of the runs before collected outside the clock: alternated runs in
    # one process otherwise pay for each other's (the same run scattered 1.1-1.8 s)
    gc.collect()
    try:
        start, cpu = time.perf_counter(), time.process_time()
        r = daetissue.simulate(scene, rtol=rtol, atol=rtol * 1e-3, linear_solver=solver,
                               engine=engine)
        cpu, wall = time.process_time() - cpu, time.perf_counter() - start
    finally:
        ida.JV_PRODUCT, condensation.COMPILED_LOOPS, ida.POSITIONS_ATOL = saved
        for k, v in saved_native.items():
            setattr(native, k, v)
    error = (bench.force_error(r.force, reference) if r.success and reference is not None
             else float("nan"))
    return cpu, wall, r.steps, r.residual_evals, \
        r.stats.get("preconditioner_solves", 0), error


def recovery_scene(n):
    """The 10,000-cell target's protocol at n x n cells (studies/scale.py's WORKER)."""
    grid = daetissue.load_scene(ROOT / "models" / "fluidisation_grid.toml")
    return grid.updated({"protocol.oscillation": None, "protocol.end": 154.0,
                         "output.every": 7.7, "geometry.nx": n, "geometry.ny": n})


def split(scene, configuration, rtol):
    """({callback: wall s}, the run's wall s, its steps) for one run of
    ``configuration`` with its callbacks timed (by the integrator's own timer,
    daetissue.solvers.ida._timed): the rest is IDA's own work, scikit-sundae's
    wrapping, the build, the consistent start and the outputs."""
    from collections import defaultdict

    from daetissue.solvers import _sundials
    from daetissue.solvers.ida import _timed

    spent = defaultdict(float)
    saved = _sundials.preconditioner, _sundials.jacobian_product, _sundials.make_ida
    precondition, product, make = saved

    def make_timed(resfn, **options):
        if options.get("jacfn") is not None:
            options["jacfn"] = _timed(options["jacfn"], spent, "jacobian")
        return make(_timed(resfn, spent, "residual"), **options)

    _sundials.preconditioner = lambda setup, solve: precondition(
        _timed(setup, spent, "preconditioner setup"),
        _timed(solve, spent, "preconditioner solve"))
    _sundials.jacobian_product = lambda setup, solve: product(
        setup, _timed(solve, spent, "product"))
    _sundials.make_ida = make_timed
    try:
        _, wall, steps = run(scene, None, configuration, rtol)[:3]
    finally:
        _sundials.preconditioner, _sundials.jacobian_product, _sundials.make_ida = saved
    return spent, wall, steps


def floor(out, sizes=(10, 2886, 10000)):
    """IDA's cost per residual evaluation on a trivial DAE of each size (--floor)."""
    import scipy.sparse as sp
    import sksundae

    rows = []
    for n in sizes:
        rate = np.linspace(0.1, 1.0, n)
        inside = [0.0]

        def resfn(t, y, yp, res):
            start = time.perf_counter()
            res[:] = yp + rate * y - np.sin(5.0 * t)
            inside[0] += time.perf_counter() - start

        def jacfn(t, y, yp, res, cj, JJ):
            JJ[:] = cj + rate

        solver = sksundae.ida.IDA(resfn, rtol=1e-6, atol=1e-9, linsolver="sparse",
                                  sparsity=sp.identity(n, format="csc"), jacfn=jacfn,
                                  max_num_steps=100000)
        start, cpu = time.perf_counter(), time.process_time()
        solution = solver.solve(np.linspace(0.0, 100.0, 201), np.zeros(n), np.zeros(n))
        cpu, wall = time.process_time() - cpu, time.perf_counter() - start
        rows.append(dict(unknowns=n, residual_evals=solution.nfev,
                         us_per_residual=1e6 * cpu / solution.nfev,
                         us_inside_residual=1e6 * inside[0] / solution.nfev,
                         wall_s=wall, cpu_s=cpu))
        print(f"{n} unknowns: {rows[-1]['us_per_residual']:.1f} us of CPU per residual "
              f"evaluation, {rows[-1]['us_inside_residual']:.1f} inside its body",
              flush=True)
    with open(out / "grid_levers_floor.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--rtols", default="3e-6,1e-6,3e-7")
    parser.add_argument("--lsoda", action="store_true")
    parser.add_argument("--quick", action="store_true",
                        help="the protocol to 24 s, one round, the first rtol, a "
                             "reference at rtol 1e-9 (a smoke test)")
    parser.add_argument("--out", default=str(ROOT / "docs" / "figures"))
    parser.add_argument("--recovery", type=int, default=0,
                        help="the stretch-and-recovery protocol at N x N cells instead")
    parser.add_argument("--split", action="store_true",
                        help="each configuration's callbacks timed inside one run")
    parser.add_argument("--floor", action="store_true",
                        help="IDA's own cost per step on a trivial DAE, by size")
    parser.add_argument("--only", default="",
                        help="configuration names separated by ';' (default: all)")
    args = parser.parse_args(argv)
    if args.floor:
        Path(args.out).mkdir(parents=True, exist_ok=True)
        return floor(Path(args.out))
    scene = recovery_scene(args.recovery) if args.recovery else scene_grid(args.quick)
    chosen = [c for c in CONFIGURATIONS
              if not args.only or c[0] in args.only.split(";")]
    repeats = 1 if args.quick else args.repeats
    # the reference (and the kernels' compilation); quick: a cheaper one, for the test;
    # the recovery protocol's at rtol 1e-9, as studies/scale.py's (at 1e-11 IDA's GMRES
    # stalls in the stretch's first femtoseconds on the 50 x 50 grid)
    tight = 1e-9 if args.quick or args.recovery else 1e-11
    reference = daetissue.simulate(scene, rtol=tight, atol=tight * 1e-3)
    if not reference.success:
        raise SystemExit(f"grid_levers: the reference at rtol {tight:g} failed: "
                         f"{reference.message}")
    rtols = [float(v) for v in args.rtols.split(",")]
    if args.quick:
        rtols = rtols[:1]
    if args.split:
        return write_split(Path(args.out), scene, chosen, rtols[0])
    rows = []
    for rtol in rtols:
        runs = {c[0]: [] for c in chosen}
        for _ in range(repeats):
            for c in chosen:
                runs[c[0]].append(run(scene, reference, c, rtol))
                print(f"rtol {rtol:g} {c[0]}: CPU {runs[c[0]][-1][0]:.2f} s, "
                      f"{runs[c[0]][-1][2]} steps, error {runs[c[0]][-1][5]:.2e}",
                      flush=True)
        for c in chosen:
            got = runs[c[0]]
            rows.append(dict(configuration=c[0], rtol=rtol,
                             cpu_s=statistics.median(g[0] for g in got),
                             wall_s=statistics.median(g[1] for g in got),
                             steps=got[-1][2], residual_evals=got[-1][3],
                             preconditioner_solves=got[-1][4], error=got[-1][5],
                             cpus=" ".join(f"{g[0]:.3f}" for g in got)))
        if args.lsoda:
            p = bench.scipy_point(scene, reference, "LSODA", rtol, 1, budget=300.0)
            cpu = float("nan")              # scipy_point times wall only
            rows.append(dict(configuration="scipy LSODA", rtol=rtol, cpu_s=cpu,
                             wall_s=p.wall_s, steps=p.steps,
                             residual_evals=p.residual_evals, preconditioner_solves=0,
                             error=p.error, cpus=""))
            print(f"rtol {rtol:g} LSODA: wall {p.wall_s:.2f} s, error {p.error:.2e}",
                  flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    name = ("grid_levers_quick.csv" if args.quick else
            f"grid_levers_recovery_{args.recovery}.csv" if args.recovery else
            "grid_levers.csv")
    with open(out / name, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    for row in rows:
        print(f"{row['configuration']:42s} rtol {row['rtol']:g}: CPU {row['cpu_s']:.2f} s,"
              f" wall {row['wall_s']:.2f} s, {row['steps']} steps, "
              f"{row['residual_evals']} residuals, error {row['error']:.2e}")
    for line in ratios(rows):
        print(line)


def write_split(out, scene, chosen, rtol):
    """--split: a warm-up run, then one timed run per configuration."""
    run(scene, None, chosen[0], rtol)
    rows = []
    for c in chosen:
        spent, wall, steps = split(scene, c, rtol)
        row = dict(configuration=c[0], rtol=rtol, wall_s=wall, steps=steps, **{
            f"{key}_s": spent.get(key, 0.0) for key in (
                "residual", "jacobian", "preconditioner setup", "preconditioner solve",
                "product")})
        row["rest_s"] = wall - sum(spent.values())
        row["rest_us_per_step"] = 1e6 * row["rest_s"] / steps
        rows.append(row)
        print(", ".join(f"{k} {v:.3f}" if isinstance(v, float) else f"{k} {v}"
                        for k, v in row.items()), flush=True)
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "grid_levers_split.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def cheapest(points, target):
    """The least wall time of the runs whose force error is at most ``target`` (the
    reading that needs no monotone curve), or None."""
    walls = [p.wall_s for p in points if p.status == "ok" and p.error <= target]
    return min(walls) if walls else None


def ratios(rows, target=1e-6):
    """Each configuration's wall time at force error ``target`` (log-log along its rtols,
    bench.time_at_error) and LSODA's over it, and the same for the cheapest run at most
    that far from the reference (where the error is not monotone in rtol the two
    readings differ), as lines of text."""
    curves = {}
    for row in rows:
        curves.setdefault(row["configuration"], []).append(
            bench.Point(row["configuration"], f"rtol {row['rtol']:g}", row["rtol"], "ok",
                        row["error"], wall_s=row["wall_s"]))
    lsoda_points = curves.pop("scipy LSODA", [])
    lsoda = bench.time_at_error(lsoda_points, target)[0]
    lsoda_cheapest = cheapest(lsoda_points, target)
    lines = []
    for name, points in curves.items():
        wall, extrapolated = bench.time_at_error(points, target)
        if wall is not None:
            ratio = f", LSODA / this {lsoda / wall:.1f}" if lsoda else ""
            lines.append(f"at error {target:g}: {name} {wall:.2f} s"
                         f"{' (extrapolated)' if extrapolated else ''}{ratio}")
        best = cheapest(points, target)
        if best is not None:
            ratio = (f", LSODA's cheapest / this {lsoda_cheapest / best:.1f}"
                     if lsoda_cheapest else "")
            lines.append(f"cheapest run at error <= {target:g}: {name} {best:.2f} s{ratio}")
    if lsoda:
        lines.append(f"at error {target:g}: scipy LSODA {lsoda:.1f} s")
    if lsoda_cheapest:
        lines.append(f"cheapest run at error <= {target:g}: scipy LSODA {lsoda_cheapest:.1f} s")
    return lines


if __name__ == "__main__":
    main()
