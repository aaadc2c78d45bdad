"""The ``daetissue`` command line (interface.md).

    daetissue run SCENE [--out DIR] [--method ida|theta] [--rtol R] [--atol A]
                        [--dt DT] [--theta TH] [--every E] [--switching S]
    daetissue compare SCENE [--out DIR] [--rtol R] [--atol A] [--dt DT] [--theta TH]
    daetissue sweep-frequency SCENE [--time T] [--fmin F] [--fmax F] [--points N]
    daetissue bench SCENE [--methods ida,theta,scipy] [--repeats N] [--out DIR]
    daetissue make-tissue --cells N --out FILE [--shape rect|disc] [--packing hex|random]
                          [--seed S] [--jitter J] [--spacing A] [--aspect W/H]
    daetissue plot RUN_DIR [--times T ...] [--field F] [--cells voronoi|barycentric|none]
                           [--gif] [--frames N] [--out DIR]
    daetissue export-vtk RUN_DIR [--out DIR] [--every K]
    daetissue fit SCENE DATA [DATA ...] --parameters NAME ... [--bounds NAME=LO:HI ...]
                  [--x0 NAME=V ...] [--weights none|scale] [--jac forward|central]
                  [--separately] [--starts N] [--jobs N | --scheduler ADDRESS] [--out DIR]
    daetissue sweep SCENE --vary KEY=V1,V2,... [--vary KEY=START:STOP:N ...] [--zip]
                    [--seeds N] [--jobs N | --scheduler ADDRESS] [--out DIR] [--quiet]

Exit status: 0 on success, 1 when the solver failed (partial output kept, status
"failed" in summary.json), 2 for bad input (one line on stderr, nothing written),
130 when interrupted.
"""

import argparse
import signal
import sys
from pathlib import Path

import numpy as np

from ..errors import DaetissueError


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        sys.stderr.write(f"daetissue: error: {message}\n")
        raise SystemExit(2)


def _positive(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value > 0:
        raise argparse.ArgumentTypeError(f"{text} must be > 0")
    return value


def _unit(text):
    value = _positive(text) if text.strip() not in ("0", "0.0") else 0.0
    if value > 1:
        raise argparse.ArgumentTypeError(f"{text} must lie in [0, 1]")
    return value


def _scene_with_options(args):
    from ..scene import load_scene

    scene = load_scene(args.scene)
    if getattr(args, "every", None) is not None:
        scene = scene.updated({"output.every": args.every, "output.times": None})
    return scene


def _run(args):
    from ..api import simulate

    scene = _scene_with_options(args)
    out = Path(args.out) if args.out else Path("runs") / scene.name
    result = simulate(scene, method=args.method, rtol=args.rtol, atol=args.atol,
                      dt=args.dt, theta=args.theta, switching=args.switching, out=out,
                      progress=not args.quiet)
    if not result.success:
        sys.stderr.write(f"daetissue: {result.message} (output up to "
                         f"t = {result.t[-1]:g} kept in {out})\n")
        return 1
    print(f"{scene.name}: {result.method} reached t = {result.t[-1]:g} s in "
          f"{result.wall_time_s:.2f} s ({result.steps} steps, {result.residual_evals} "
          f"residual and {result.jacobian_evals} Jacobian evaluations) -> {out}")
    return 0


def _compare(args):
    from .compare import compare

    scene = _scene_with_options(args)
    out = Path(args.out) if args.out else Path("runs") / f"{scene.name}-compare"
    ida, fixed, diff = compare(scene, dt=args.dt, theta=args.theta, rtol=args.rtol,
                               atol=args.atol, out=out, progress=not args.quiet)
    for name, result in (("IDA", ida), ("theta", fixed)):
        status = "ok" if result.success else f"FAILED: {result.message}"
        print(f"{name:6s} {result.wall_time_s:8.2f} s  {result.steps:8d} steps  {status}")
    scale = diff["force_scale"]
    print(f"{'':14s}{'max |theta - IDA|':>20s}{'RMS':>14s}")
    for key, d in diff.items():
        if isinstance(d, dict) and "max" in d:
            rel = f"  ({d['max'] / scale:.2e} of max |force|)" if key == "force" else ""
            print(f"{key:14s}{d['max']:20.4e}{d['rms']:14.4e}{rel}")
    print(f"-> {out / 'compare.png'}")
    return 0 if ida.success and fixed.success else 1


def _make_tissue(args):
    from ..scene.points import DEFAULT_FILTER, points_geometry, write_points
    from ..scene.synthetic import make_tissue

    try:
        P = make_tissue(args.cells, args.shape, args.packing, args.seed, args.jitter,
                        args.spacing, args.aspect)
    except ValueError as exc:
        raise DaetissueError(f"make-tissue: {exc}") from None
    # the centres must make a valid points geometry before anything is written
    g = points_geometry(P, DEFAULT_FILTER, source=args.out, key="make-tissue")
    write_points(args.out, P)
    size = " x ".join(f"{v:.3g}" for v in np.ptp(P, axis=0))
    print(f"{args.out}: {len(P)} cell centres ({args.packing} packing, {args.shape} "
          f"{size}, seed {args.seed}); {g.n_bars} bars after the boundary filter "
          f"r/R < {DEFAULT_FILTER:g}")
    return 0


def _plot(args):
    from .plot import plot_run

    if args.field is None:
        args.field = "tension"
    written, notes = plot_run(Path(args.run), args.times, args.field, args.cells,
                              args.gif, args.frames, Path(args.out) if args.out else None)
    for note in notes:
        print(f"note: {note}")
    print(f"wrote {len(written)} file{'s' if len(written) != 1 else ''}: "
          + ", ".join(str(w) for w in written))
    return 0


def _export_vtk(args):
    from ..results.vtk import export_vtk

    pvd, count = export_vtk(Path(args.run), Path(args.out) if args.out else None,
                            args.every)
    print(f"wrote {count} .vtu file{'s' if count != 1 else ''} and {pvd} (open it in "
          f"ParaView)")
    return 0


def _fit(args):
    from .fitting import write_fit
    from .parallel_fit import cli_fits
    from ..scene import load_scene

    scene = load_scene(args.scene)
    status = 0
    for data, result, out in cli_fits(scene, args):
        files = write_fit(result, out, f"{scene.name}: fit to {data}")
        n = sum(c["t"].size for c in result.curves)
        print(f"{scene.name}: {len(result.names)} parameters fitted to {n} times of "
              f"{data} ({result.kind} data, {result.dof} degrees of freedom)")
        print(result.table())
        by_series = ", ".join(f"{k} {v:.3g}" for k, v in
                              result.residual_rms_by_series.items())
        print(f"residual RMS {by_series}; {result.n_runs} runs, {result.njev} "
              f"Jacobians, {result.wall_time_s:.1f} s; {result.message}")
        for note in result.notes:
            print(f"note: {note}")
        print(f"-> {files[0]}, {files[1]}")
        status = max(status, 0 if result.success else 1)
    return status


def _name_value(text, bounds=False):
    name, eq, value = text.partition("=")
    form = "NAME=LO:HI" if bounds else "NAME=VALUE"
    if not eq or not name:
        raise argparse.ArgumentTypeError(f"{text!r}: expected {form}")
    try:
        if bounds:
            lo, colon, hi = value.partition(":")
            if not colon:
                raise ValueError
            return name, (float(lo) if lo else -np.inf, float(hi) if hi else np.inf)
        return name, float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected {form} with numbers "
                                         f"(an empty LO or HI is unbounded)") from None


def _count(text):
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text} must be >= 1")
    return value


def _nonnegative(text):
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value >= 0:
        raise argparse.ArgumentTypeError(f"{text} must be >= 0")
    return value


def _sweep(args):
    from ..analysis.linear_probe import frequency_sweep, write_sweep

    scene = _scene_with_options(args)
    if not (0 < args.fmin < args.fmax):
        raise DaetissueError(f"sweep-frequency: need 0 < --fmin < --fmax (got {args.fmin:g}, "
                             f"{args.fmax:g})")
    if args.time < 0 or args.time > scene.protocol.end:
        raise DaetissueError(f"sweep-frequency: --time {args.time:g} lies outside the "
                             f"protocol [0, {scene.protocol.end:g}]")
    freqs = np.geomspace(args.fmin, args.fmax, args.points)
    G1, G2, delta = frequency_sweep(scene, freqs, t=args.time)
    out = Path(args.out) if args.out else Path("runs") / f"{scene.name}-sweep"
    write_sweep(out, freqs, G1, G2, delta, f"{scene.name}, t = {args.time:g} s")
    print(f"{'f (Hz)':>10s}{'G_storage':>14s}{'G_loss':>14s}{'delta':>10s}")
    for f, a, b, d in list(zip(freqs, G1, G2, delta))[::max(1, len(freqs) // 10)]:
        print(f"{f:10.4g}{a:14.6g}{b:14.6g}{d:10.4f}")
    print(f"-> {out / 'sweep.csv'}, {out / 'sweep.png'}")
    return 0


def _bench(args):
    from .bench import run_bench, write_bench

    scene = _scene_with_options(args)
    methods = tuple(m.strip() for m in args.methods.split(","))
    unknown = set(methods) - {"ida", "theta", "scipy"}
    if unknown:
        raise DaetissueError(f"bench: unknown method {sorted(unknown)[0]!r} "
                             f"(ida, theta, scipy)")
    reference, points = run_bench(scene, methods, repeats=args.repeats)
    out = Path(args.out) if args.out else Path("runs") / f"{scene.name}-bench"
    write_bench(out, scene, points)
    print(f"reference: IDA at rtol 1e-11 ({reference.steps} steps)")
    print(f"{'method':24s}{'setting':22s}{'status':>10s}{'error':>11s}{'wall s':>10s}"
          f"{'steps':>9s}")
    for p in points:
        print(f"{p.method:24s}{p.setting:22s}{p.status:>10s}{p.error:11.2e}"
              f"{p.wall_s:10.3f}{p.steps:9d}")
    print(f"-> {out / 'bench.csv'}, {out / 'bench.png'}")
    return 0


def build_parser():
    parser = _Parser(prog="daetissue", description="Tissue rheology as one index-1 DAE.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    run = sub.add_parser("run", help="integrate a scene and write its run directory")
    run.add_argument("scene", help="scene file (TOML)")
    run.add_argument("--out", help="run directory (default: runs/<scene name>)")
    run.add_argument("--method", choices=("ida", "theta"))
    run.add_argument("--rtol", type=_positive)
    run.add_argument("--atol", type=_positive)
    run.add_argument("--dt", type=_positive, help="theta-scheme step (s)")
    run.add_argument("--theta", type=_unit, help="theta-scheme weight in [0, 1]")
    run.add_argument("--every", type=_positive, help="output interval (s)")
    run.add_argument("--switching", choices=("continuous", "recorded", "exact"),
                     help="porosity switches: step over the kink, log every crossing, or "
                          "restart at every crossing")
    run.add_argument("--quiet", action="store_true", help="no progress line")
    run.set_defaults(handler=_run)

    cmp_ = sub.add_parser("compare", help="run IDA and the theta-scheme and compare them")
    cmp_.add_argument("scene", help="scene file (TOML)")
    cmp_.add_argument("--out", help="directory (default: runs/<scene name>-compare)")
    cmp_.add_argument("--rtol", type=_positive)
    cmp_.add_argument("--atol", type=_positive)
    cmp_.add_argument("--dt", type=_positive, help="theta-scheme step (s)")
    cmp_.add_argument("--theta", type=_unit, help="theta-scheme weight in [0, 1]")
    cmp_.add_argument("--every", type=_positive, help="output interval (s)")
    cmp_.add_argument("--quiet", action="store_true", help="no progress line")
    cmp_.set_defaults(handler=_compare)

    sweep = sub.add_parser("sweep-frequency",
                           help="G'(f), G''(f) of the linearised tissue at a time of its run")
    sweep.add_argument("scene", help="scene file (TOML)")
    sweep.add_argument("--time", type=float, default=0.0,
                       help="state at this time of the protocol (without its oscillation)")
    sweep.add_argument("--fmin", type=_positive, default=0.01, help="lowest frequency (Hz)")
    sweep.add_argument("--fmax", type=_positive, default=100.0, help="highest frequency (Hz)")
    sweep.add_argument("--points", type=int, default=41, help="frequencies, log-spaced")
    sweep.add_argument("--out", help="directory (default: runs/<scene name>-sweep)")
    sweep.set_defaults(handler=_sweep)

    bench = sub.add_parser("bench", help="work-precision diagram of a scene: IDA, the "
                                         "theta-scheme and SciPy against a reference")
    bench.add_argument("scene", help="scene file (TOML)")
    bench.add_argument("--methods", default="ida,theta,scipy")
    bench.add_argument("--repeats", type=int, default=3, help="timed runs per point "
                                                              "(median; after a warm-up)")
    bench.add_argument("--out", help="directory (default: runs/<scene name>-bench)")
    bench.set_defaults(handler=_bench)

    mk = sub.add_parser("make-tissue", help="write the cell centres of a synthetic "
                                            "monolayer (a points CSV)")
    mk.add_argument("--cells", type=_count, required=True, help="number of cells")
    mk.add_argument("--out", required=True, help="CSV file to write")
    mk.add_argument("--shape", choices=("rect", "disc"), default="rect")
    mk.add_argument("--packing", choices=("hex", "random"), default="random")
    mk.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    mk.add_argument("--jitter", type=_nonnegative, default=0.1,
                    help="random displacement of each centre, in spacings (default 0.1)")
    mk.add_argument("--spacing", type=_positive, default=1.0,
                    help="mean distance between neighbouring centres (default 1)")
    mk.add_argument("--aspect", type=_positive, default=1.0,
                    help="width / height of the rectangle (default 1)")
    mk.set_defaults(handler=_make_tissue)

    pl = sub.add_parser("plot", help="PNGs (and a GIF) of a run directory")
    pl.add_argument("run", help="run directory")
    pl.add_argument("--times", type=float, nargs="+",
                    help="output times to draw (nearest recorded; default: 0, the "
                         "largest strain, the end)")
    pl.add_argument("--field", help="bar field (tension, P, L/L0, l/L0, "
                                    "effective_stiffness, ...) or node field (stress_xx, "
                                    "stress_yy, stress_xy, stress_mean); default tension")
    pl.add_argument("--cells", choices=("voronoi", "barycentric", "none"),
                    help="cell boundaries (2D only; default barycentric, none in 3D)")
    pl.add_argument("--gif", action="store_true", help="also an animated GIF over the run")
    pl.add_argument("--frames", type=_count, default=40, help="GIF frames (default 40)")
    pl.add_argument("--out", help="directory for the pictures (default: RUN_DIR)")
    pl.set_defaults(handler=_plot)

    vt = sub.add_parser("export-vtk", help="a .vtu per output time and a .pvd collection "
                                           "(ParaView)")
    vt.add_argument("run", help="run directory")
    vt.add_argument("--out", help="directory (default: RUN_DIR/vtk)")
    vt.add_argument("--every", type=_count, default=1, help="write every K-th output")
    vt.set_defaults(handler=_export_vtk)

    ft = sub.add_parser("fit", help="least-squares fit of law parameters to a force or "
                                    "moduli curve (CSV)")
    ft.add_argument("scene", help="scene file (TOML)")
    ft.add_argument("data", nargs="+", help="CSV of t,force or t,G_storage,delta (header "
                                            "optional); several: fitted jointly")
    ft.add_argument("--parameters", nargs="+", required=True, metavar="NAME",
                    help="law parameters to fit (k, gamma0; generalized: k_spring, 0.k, "
                         "1.gamma)")
    ft.add_argument("--bounds", nargs="+", metavar="NAME=LO:HI",
                    type=lambda v: _name_value(v, bounds=True),
                    help="bounds (default: the law's rules, e.g. 0:inf)")
    ft.add_argument("--x0", nargs="+", metavar="NAME=V", type=_name_value,
                    help="start values (default: the scene's)")
    ft.add_argument("--weights", choices=("none", "scale"),
                    help="residual weights per series: none, or scale = 1/RMS of the "
                         "series (default: none for force, scale for moduli)")
    ft.add_argument("--jac", choices=("forward", "central"), default="forward",
                    help="finite differences of the Jacobian (default forward)")
    ft.add_argument("--diff-step", type=_positive, default=1e-5,
                    help="relative finite-difference step (default 1e-5)")
    ft.add_argument("--rtol", type=_positive, default=1e-9, help="IDA rtol (default 1e-9)")
    ft.add_argument("--atol", type=_positive, default=1e-12, help="IDA atol (default 1e-12)")
    ft.add_argument("--max-nfev", type=_count, help="most residual evaluations")
    ft.add_argument("--out", help="directory (default: runs/<scene name>-fit)")
    ft.set_defaults(handler=_fit)
    from .parallel_fit import add_fit_options
    add_fit_options(ft)

    from .sweep import add_sweep
    add_sweep(sub)
    return parser


def _terminate(signum, frame):
    raise KeyboardInterrupt


def main(argv=None):
    args = build_parser().parse_args(argv)
    signal.signal(signal.SIGTERM, _terminate)
    try:
        return args.handler(args)
    except DaetissueError as exc:
        sys.stderr.write(f"daetissue: error: {exc}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("daetissue: interrupted; the output so far is kept\n")
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
