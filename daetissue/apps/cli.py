"""The ``daetissue`` command line (interface.md); ``daetissue COMMAND --help`` for each.

    daetissue run SCENE [--out DIR] [--method ida|theta] [--rtol R] [--atol A]
                        [--dt DT] [--theta TH] [--every E] [--switching S] [--plot]
                        [--resume]
    daetissue compare SCENE [--out DIR] [--rtol R] [--atol A] [--dt DT] [--theta TH]
                            [--sensitivity NAME ...]
    daetissue sweep-frequency SCENE [--time T] [--fmin F] [--fmax F] [--points N]
    daetissue bench SCENE [--methods ida,theta,scipy] [--repeats N] [--out DIR]
    daetissue make-tissue --cells N --out FILE [--shape rect|disc] [--packing hex|random]
                          [--seed S] [--jitter J] [--spacing A] [--aspect W/H]
    daetissue plot RUN_DIR [--times T ...] [--field F] [--cells voronoi|barycentric|none]
                           [--zoom T ...] [--gif] [--frames N] [--removed] [--out DIR]
    daetissue export-vtk RUN_DIR [--out DIR] [--every K]
    daetissue export-netcdf RUN_DIR [--out FILE]
    daetissue examples [NAME] [--copy DIR]
    daetissue fit SCENE DATA [DATA ...] --parameters NAME ... [--bounds NAME=LO:HI ...]
                  [--x0 NAME=V ...] [--weights none|scale] [--jac forward|central]
                  [--columns NAME=COLUMN,...] [--sigma rescaled|absolute]
                  [--separately] [--starts N] [--jobs N | --scheduler ADDRESS] [--out DIR]
    daetissue sweep SCENE --vary KEY=V1,V2,... [--vary KEY=START:STOP:N ...] [--zip]
                    [--seeds N] [--jobs N | --scheduler ADDRESS] [--out DIR] [--quiet]
    daetissue segment-to-scene IMAGE --pixel-size S --out SCENE.toml [--min-area A]

Each command is registered by one small function ``add_<command>(sub)`` listed in
:data:`COMMANDS`; a new command adds its function there.  Choices come from
:mod:`daetissue.options`; the options shared by the commands that integrate are added
by :func:`_solver_options`.

Exit status: 0 on success, 1 when the solver failed (partial output kept, status
"failed" in summary.json), 2 for bad input (one line on stderr, nothing written) and
for a bare ``daetissue`` (the usage on stderr), 130 when interrupted.
"""

import argparse
import ast
import os
from pathlib import Path
import shutil
import signal
import sys
import textwrap

from ..errors import DaetissueError
from ..options import (CELLS, ENGINES, FIT_JACOBIANS, JACOBIANS, LENGTH, LINEAR_SOLVERS,
                       METHODS, PACKINGS, SHAPES, SIGMAS, SOLVER_DEFAULTS, VTK_FORMATS,
                       WEIGHTINGS, SWITCHING)
from . import arguments


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        sys.stderr.write(f"daetissue: error: {message}\n")
        raise SystemExit(2)


# the argument types, under the names the commands' modules have used
_positive, _nonnegative, _unit, _count, _name_value = (
    arguments.positive, arguments.nonnegative, arguments.unit, arguments.count,
    arguments.name_value)


# -- shared options and checks ---------------------------------------------------------

def _scene_default(key):
    return f"(default: the scene's [solver] {key}, else {SOLVER_DEFAULTS[key]:g})"


# name -> (add_argument keywords, help); which integrator each belongs to is
# options.IDA_OPTIONS / THETA_OPTIONS, checked by api.solver_options
_SOLVER = {
    "method": ({"choices": METHODS}, "integrator: adaptive SUNDIALS IDA or the thesis's "
               "fixed-step theta-scheme (default: the scene's [solver] method, else "
               f"{SOLVER_DEFAULTS['method']})"),
    "rtol": ({"type": _positive}, "IDA relative tolerance " + _scene_default("rtol")),
    "atol": ({"type": _positive}, "IDA absolute tolerance, in the units of the unknowns "
             + _scene_default("atol")),
    "dt": ({"type": _positive}, "theta-scheme step, s " + _scene_default("dt")),
    "theta": ({"type": _unit}, "theta-scheme weight in [0, 1]: 1 backward Euler, 0.5 "
              "trapezoidal " + _scene_default("theta")),
    "switching": ({"choices": SWITCHING}, "IDA's porosity switches: step over the kink, "
                  "log every crossing, or restart at every crossing (default: the "
                  f"scene's [solver] switching, else {SOLVER_DEFAULTS['switching']})"),
    "linear_solver": ({"choices": LINEAR_SOLVERS}, "IDA's linear algebra (default: the "
                      "scene's [solver] linear_solver, else "
                      f"{SOLVER_DEFAULTS['linear_solver']}: chosen by size)"),
    "engine": ({"choices": ENGINES}, "who calls IDA's residual: scikit-sundae's Python "
               "callbacks, CasADi's IDAS plugin, or IDA stepped from C by daetissue "
               "(native) (default: the scene's [solver] engine, else "
               f"{SOLVER_DEFAULTS['engine']}: CasADi's for small systems, native for "
               "assembled ones, where the run allows it)"),
    "every": ({"type": _positive}, "output interval, s (default: the scene's [output] "
              "every or times)"),
}


def _solver_options(parser, names=tuple(_SOLVER), defaults=None):
    """Add the solver options ``names`` (keys of ``_SOLVER``) to ``parser``, with
    ``defaults`` (name -> value) replacing the scene's for a command that has its own."""
    for name in names:
        kwargs, text = _SOLVER[name]
        default = (defaults or {}).get(name)
        if default is not None:
            text = text[:text.index("(default")] + f"(default: {default:g})"
        parser.add_argument("--" + name.replace("_", "-"), default=default, help=text,
                            **kwargs)


def _out_option(parser, what, default, metavar="DIR"):
    parser.add_argument("--out", metavar=metavar, help=f"{what} (default: {default})")


def _out_dir(path, option="--out"):
    """``path`` as a directory that can be written (it is not created here)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise DaetissueError(f"{path}: {option} names a file, not a directory")
    _writable_parent(path, path, option)
    return path


def _out_file(path, option="--out"):
    """``path`` as a file that can be written (its directory is not created here)."""
    path = Path(path)
    if path.is_dir():
        raise DaetissueError(f"{path}: {option} names a directory, not a file")
    _writable_parent(path, path.parent, option)
    return path


def _writable_parent(path, start, option):
    """The nearest existing directory at or above ``start`` must be writable."""
    base = start
    while not base.exists() and base != base.parent:
        base = base.parent
    if not base.is_dir():
        raise DaetissueError(f"{path}: {option}: {base} is a file, not a directory")
    if not os.access(base, os.W_OK | os.X_OK):
        raise DaetissueError(f"{path}: {option}: {base} is not writable")


def _scene(args):
    """The scene of ``args.scene`` with ``--every`` applied."""
    from ..scene import load_scene

    if Path(args.scene).is_dir():
        raise DaetissueError(f"{args.scene}: is a directory, not a scene file (a run "
                             f"directory's scene is RUN/scene.toml)")
    scene = load_scene(args.scene)
    if getattr(args, "every", None) is not None:
        scene = scene.updated({"output.every": args.every, "output.times": None})
    return scene


def _out(args, scene, suffix=""):
    return _out_dir(args.out if args.out else Path("runs") / f"{scene.name}{suffix}")


# -- the commands: one function to register each, one to run it ---------------------

def add_run(sub):
    p = sub.add_parser("run", help="integrate a scene and write its run directory")
    p.add_argument("scene", help="scene file (TOML)")
    _out_option(p, "run directory", "runs/<scene name>")
    _solver_options(p)
    p.add_argument("--resume", action="store_true",
                   help="continue the interrupted run in --out from its checkpoint "
                        "(written every [output] checkpoint_every s, default 60; "
                        "default: off)")
    p.add_argument("--plot", action="store_true",
                   help="draw the run's pictures at the end (daetissue plot; default: off)")
    p.add_argument("--quiet", action="store_true", help="no progress line (default: off)")
    p.add_argument("--sensitivity", action="append", metavar="NAME",
                   help="also integrate d/d(NAME) (a law parameter as a scene key, "
                        "law.k, law.branch[1].gamma, or protocol.amplitude) and write "
                        "sensitivities.csv; repeat for more (default: none)")
    p.set_defaults(handler=_run)


def _run(args):
    from ..api import simulate, solver_options

    scene = _scene(args)
    options = {key: getattr(args, key) for key in
               ("method", "rtol", "atol", "dt", "theta", "switching", "linear_solver",
                "engine")}
    solver_options(scene, **options)     # an option of the other integrator: refused
    out = _out(args, scene)              # before anything is written
    result = simulate(scene, **options, out=out, progress=not args.quiet,
                      resume=args.resume, keep_fields=False,   # the fields are on disk
                      sensitivities=args.sensitivity)
    if not result.success:
        # a run may stop before its first row (a phase condition met at t = 0)
        kept = f"output up to t = {result.t[-1]:g}" if result.t.size else "no output row"
        sys.stderr.write(f"daetissue: {result.message} ({kept} kept in {out})\n")
    else:
        print(f"{scene.name}: {result.method} reached t = {result.t[-1]:g} s in "
              f"{result.wall_time_s:.2f} s ({result.steps} steps, {result.residual_evals} "
              f"residual and {result.jacobian_evals} Jacobian evaluations) -> {out}")
    if args.plot and len(result.t):
        from .plot import plot_run
        _said_plots(*plot_run(out))
    return 0 if result.success else 1


def add_compare(sub):
    p = sub.add_parser("compare", help="run IDA and the theta-scheme and compare them")
    p.add_argument("scene", help="scene file (TOML)")
    _out_option(p, "directory", "runs/<scene name>-compare")
    _solver_options(p, ("rtol", "atol", "dt", "theta", "every"))
    p.add_argument("--quiet", action="store_true", help="no progress line (default: off)")
    p.add_argument("--sensitivity", action="append", metavar="NAME",
                   help="also compare both integrators' d(force)/d(NAME) (a scene key, "
                        "as for run); repeat for more (default: none)")
    p.set_defaults(handler=_compare)


def _compare(args):
    from .compare import compare

    scene = _scene(args)
    out = _out(args, scene, "-compare")
    ida, fixed, diff = compare(scene, dt=args.dt, theta=args.theta, rtol=args.rtol,
                               atol=args.atol, out=out, progress=not args.quiet,
                               sensitivities=args.sensitivity)
    for name, result in (("IDA", ida), ("theta", fixed)):
        status = "ok" if result.success else f"FAILED: {result.message}"
        print(f"{name:6s} {result.wall_time_s:8.2f} s  {result.steps:8d} steps  {status}")
    scale = diff["force_scale"]
    print(f"{'':14s}{'max |theta - IDA|':>20s}{'RMS':>14s}")
    for key, d in diff.items():
        if isinstance(d, dict) and "max" in d:
            rel = f"  ({d['max'] / scale:.2e} of max |force|)" if key == "force" else ""
            print(f"{key:14s}{d['max']:20.4e}{d['rms']:14.4e}{rel}")
    for name, d in diff.get("sensitivities", {}).items():
        print(f"d(force)/d({name}): max {d['max']:.4e}, RMS {d['rms']:.4e} "
              f"({d['max'] / (d['scale'] or 1.0):.2e} of its max |IDA|)")
    for name, top in diff.get("topology", {}).items():
        times = [c["t"] for c in top["changes"]]
        print(f"{name:6s} {top['topology_changes']} topology changes "
              f"({top['bars_removed']} bars removed, {top['bars_added']} added)"
              + (f", from t = {times[0]:.6g} to {times[-1]:.6g}" if times else ""))
    print(f"-> {out / 'compare.png'}")
    return 0 if ida.success and fixed.success else 1


def add_sweep_frequency(sub):
    p = sub.add_parser("sweep-frequency",
                       help="G'(f), G''(f) of the linearised tissue at a time of its run")
    p.add_argument("scene", help="scene file (TOML)")
    p.add_argument("--time", type=_nonnegative, default=0.0,
                   help="state at this time of the protocol, s, without its oscillation "
                        "(default: 0)")
    p.add_argument("--fmin", type=_positive, default=0.01,
                   help="lowest frequency, Hz (default: 0.01)")
    p.add_argument("--fmax", type=_positive, default=100.0,
                   help="highest frequency, Hz (default: 100)")
    p.add_argument("--points", type=_count, default=41,
                   help="number of frequencies, log-spaced (default: 41)")
    _out_option(p, "directory", "runs/<scene name>-sweep")
    p.set_defaults(handler=_sweep_frequency)


def _sweep_frequency(args):
    from .frequency_sweep import frequency_sweep, write_sweep

    scene = _scene(args)
    if not args.fmin < args.fmax:
        raise DaetissueError(f"sweep-frequency: need 0 < --fmin < --fmax (got "
                             f"{args.fmin:g}, {args.fmax:g})")
    if args.time > scene.protocol.end:
        raise DaetissueError(f"sweep-frequency: --time {args.time:g} lies outside the "
                             f"protocol [0, {scene.protocol.end:g}]")
    out = _out(args, scene, "-sweep")
    import numpy as np                    # not at the top: --help needs no numpy

    freqs = np.geomspace(args.fmin, args.fmax, args.points)
    G1, G2, delta = frequency_sweep(scene, freqs, t=args.time)
    write_sweep(out, freqs, G1, G2, delta, f"{scene.name}, t = {args.time:g} s")
    print(f"{'f (Hz)':>10s}{'G_storage':>14s}{'G_loss':>14s}{'delta':>10s}")
    for f, a, b, d in list(zip(freqs, G1, G2, delta))[::max(1, len(freqs) // 10)]:
        print(f"{f:10.4g}{a:14.6g}{b:14.6g}{d:10.4f}")
    print(f"-> {out / 'sweep.csv'}, {out / 'sweep.png'}")
    return 0


BENCH_METHODS = ("ida", "theta", "scipy")


def add_bench(sub):
    p = sub.add_parser("bench", help="work-precision diagram of a scene: IDA, the "
                                     "theta-scheme and SciPy against a reference")
    p.add_argument("scene", help="scene file (TOML)")
    p.add_argument("--methods", default=",".join(BENCH_METHODS),
                   help=f"comma-separated families of {', '.join(BENCH_METHODS)} "
                        f"(default: {','.join(BENCH_METHODS)})")
    p.add_argument("--repeats", type=_count, default=3,
                   help="timed runs per point, median after a warm-up (default: 3)")
    _solver_options(p, ("every",))
    _out_option(p, "directory", "runs/<scene name>-bench")
    p.set_defaults(handler=_bench)


def _bench(args):
    from .bench import run_bench, write_bench

    scene = _scene(args)
    methods = tuple(m.strip() for m in args.methods.split(","))
    unknown = set(methods) - set(BENCH_METHODS)
    if unknown:
        raise DaetissueError(f"bench: unknown method {sorted(unknown)[0]!r} "
                             f"({', '.join(BENCH_METHODS)})")
    out = _out(args, scene, "-bench")
    reference, points = run_bench(scene, methods, repeats=args.repeats)
    write_bench(out, scene, points)
    print(f"reference: IDA at rtol 1e-11 ({reference.steps} steps)")
    print(f"{'method':24s}{'setting':22s}{'status':>10s}{'error':>11s}{'wall s':>10s}"
          f"{'steps':>9s}")
    for p in points:
        print(f"{p.method:24s}{p.setting:22s}{p.status:>10s}{p.error:11.2e}"
              f"{p.wall_s:10.3f}{p.steps:9d}")
    print(f"-> {out / 'bench.csv'}, {out / 'bench.png'}")
    return 0


def add_make_tissue(sub):
    p = sub.add_parser("make-tissue", help="write the cell centres of a synthetic "
                                           "monolayer (a points CSV)")
    p.add_argument("--cells", type=_count, required=True, help="number of cells (required)")
    p.add_argument("--out", required=True, metavar="FILE",
                   help="CSV file to write (required)")
    p.add_argument("--shape", choices=SHAPES, default="rect",
                   help="outline of the tissue (default: rect)")
    p.add_argument("--packing", choices=PACKINGS, default="random",
                   help="hexagonal lattice or relaxed random packing (default: random)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: 0)")
    p.add_argument("--jitter", type=_nonnegative, default=0.1,
                   help="random displacement of each centre, in spacings (default: 0.1)")
    p.add_argument("--spacing", type=_positive, default=1.0,
                   help="mean distance between neighbouring centres, in length units "
                        "(default: 1)")
    p.add_argument("--aspect", type=_positive, default=1.0,
                   help="width / height of the rectangle (default: 1)")
    p.set_defaults(handler=_make_tissue)


def _make_tissue(args):
    from ..scene.points import DEFAULT_FILTER, points_geometry, write_points
    from ..scene.synthetic import make_tissue

    out = _out_file(args.out)
    try:
        P = make_tissue(args.cells, args.shape, args.packing, args.seed, args.jitter,
                        args.spacing, args.aspect)
    except ValueError as exc:
        raise DaetissueError(f"make-tissue: {exc}") from None
    # the centres must make a valid points geometry before anything is written
    g = points_geometry(P, DEFAULT_FILTER, source=args.out, key="make-tissue")
    write_points(out, P)
    size = " x ".join(f"{v:.3g}" for v in P.max(axis=0) - P.min(axis=0))
    print(f"{args.out}: {len(P)} cell centres ({args.packing} packing, {args.shape} "
          f"{size}, seed {args.seed}); {g.n_bars} bars after the boundary filter "
          f"r/R < {DEFAULT_FILTER:g}")
    return 0


def add_plot(sub):
    p = sub.add_parser("plot", help="PNGs (and a GIF) of a run directory")
    p.add_argument("run", help="run directory")
    p.add_argument("--times", type=_nonnegative, nargs="+", metavar="T",
                   help="output times of the tissue pictures, s, nearest recorded "
                        "(default: 0, the largest strain, the end)")
    p.add_argument("--field", default="tension",
                   help="bar field (tension, P, L/L0, l/L0, effective_stiffness, ...) or "
                        "node field (stress_xx, stress_yy, stress_xy, stress_mean) "
                        "(default: tension)")
    p.add_argument("--cells", choices=CELLS,
                   help="cell boundaries (default: barycentric in 2D, none in 3D)")
    p.add_argument("--zoom", type=_nonnegative, nargs="+", metavar="T",
                   help="times, s, of the force plot's insets of a few cycles, for an "
                        "oscillation of many cycles (default: its start, middle and end)")
    p.add_argument("--gif", action="store_true",
                   help="also an animated GIF over the run (default: off)")
    p.add_argument("--frames", type=_count, default=40, help="GIF frames (default: 40)")
    p.add_argument("--removed", action="store_true",
                   help="remodelling runs: also draw, dashed, the bars removed since the "
                        "previous picture (new bars are always marked; default: off)")
    _out_option(p, "directory for the pictures", "RUN_DIR")
    p.set_defaults(handler=_plot)


def _said_plots(written, notes):
    for note in notes:
        print(f"note: {note}")
    print(f"wrote {len(written)} file{'s' if len(written) != 1 else ''}: "
          + ", ".join(str(w) for w in written))


def _plot(args):
    from .plot import plot_run

    out = _out_dir(args.out) if args.out else None
    _said_plots(*plot_run(Path(args.run), args.times, args.field, args.cells, args.gif,
                          args.frames, out, zoom=args.zoom, removed=args.removed))
    return 0


def add_export_vtk(sub):
    p = sub.add_parser("export-vtk", help="a .vtu per output time and a .pvd collection "
                                          "(ParaView)")
    p.add_argument("run", help="run directory")
    _out_option(p, "directory", "RUN_DIR/vtk")
    p.add_argument("--every", type=_count, default=1,
                   help="write every K-th output (default: 1, every output)")
    p.add_argument("--format", choices=VTK_FORMATS, default=VTK_FORMATS[0],
                   help="zlib-compressed binary arrays, or plain text to read by eye "
                        "(default: binary)")
    p.set_defaults(handler=_export_vtk)


def _export_vtk(args):
    from .vtk import export_vtk

    pvd, count = export_vtk(Path(args.run), _out_dir(args.out) if args.out else None,
                            args.every, fmt=args.format)
    print(f"wrote {count} .vtu file{'s' if count != 1 else ''} and {pvd} (open it in "
          f"ParaView)")
    return 0


def add_export_netcdf(sub):
    p = sub.add_parser("export-netcdf", help="the run as one labelled xarray dataset in "
                                             "a netCDF file")
    p.add_argument("run", help="run directory")
    _out_option(p, "netCDF file to write", "RUN_DIR/run.nc", "FILE")
    p.set_defaults(handler=_export_netcdf)


def _export_netcdf(args):
    from ..results.dataset import to_xarray, write_netcdf

    out = _out_file(args.out) if args.out else None
    ds = to_xarray(Path(args.run))
    path = write_netcdf(ds, out if out is not None else Path(args.run) / "run.nc")
    sizes = ", ".join(f"{k} {v}" for k, v in ds.sizes.items())
    print(f"wrote {path}: {len(ds.data_vars)} variables over {sizes}")
    return 0


def add_examples(sub):
    p = sub.add_parser("examples", help="list, show or copy the scenes shipped with "
                                        "daetissue")
    p.add_argument("name", nargs="?", help="a scene (with or without .toml): print it, or "
                                           "copy only it (default: list them all)")
    p.add_argument("--copy", metavar="DIR",
                   help="copy the scene (default: every scene) and the files it reads "
                        "into DIR")
    p.set_defaults(handler=_examples)


def _examples(args):
    from .examples import copy_examples, describe, example_path, list_examples

    if args.copy:
        names = [args.name] if args.name else None
        copied = copy_examples(_out_dir(args.copy, "--copy"), names)
        print(f"copied {len(copied)} file{'s' if len(copied) != 1 else ''} to "
              f"{args.copy}: " + ", ".join(p.name for p in copied))
    elif args.name:
        sys.stdout.write(example_path(args.name).read_text())
    else:
        names = list_examples()
        width = max(len(n) for n in names)
        room = max(30, shutil.get_terminal_size().columns - width - 3)
        for n in names:
            text = textwrap.shorten(describe(n), room, placeholder=" ...")
            print(f"{n:<{width}}  {text}")
    return 0


def add_fit(sub):
    p = sub.add_parser("fit", help="least-squares fit of law parameters to a force or "
                                   "moduli curve (CSV)")
    p.add_argument("scene", help="scene file (TOML)")
    p.add_argument("data", nargs="+", help="CSV of t,force or t,G_storage,delta (header "
                                           "optional); several: fitted jointly")
    p.add_argument("--parameters", nargs="+", required=True, metavar="NAME",
                   help="law parameters to fit (k, gamma0; generalized: k_spring, 0.k, "
                        "1.gamma) (required)")
    p.add_argument("--bounds", nargs="+", metavar="NAME=LO:HI",
                   type=lambda v: _name_value(v, bounds=True),
                   help="bounds (default: the law's rules, e.g. 0:inf)")
    p.add_argument("--x0", nargs="+", metavar="NAME=V", type=_name_value,
                   help="start values (default: the scene's)")
    p.add_argument("--weights", choices=WEIGHTINGS,
                   help="residual weights per series: none, or scale = 1/RMS of the "
                        "series (default: none for force, scale for moduli)")
    p.add_argument("--jacobian", choices=FIT_JACOBIANS,
                   help="the Jacobian from the forward sensitivities or by finite "
                        "differences (default: sensitivity where the scene supports "
                        "it and no --jobs, else finite-difference)")
    p.add_argument("--jac", choices=JACOBIANS, default=JACOBIANS[0],
                   help="finite differences of the Jacobian (default: forward)")
    p.add_argument("--profile", action="store_true",
                   help="also profile-likelihood 95%% intervals (each parameter on a "
                        "grid, the others re-optimised) and profile.png (default: "
                        "off)")
    p.add_argument("--diff-step", type=_positive, default=1e-5,
                   help="relative finite-difference step (default: 1e-05)")
    p.add_argument("--columns", type=_columns, metavar="NAME=COLUMN,...",
                   help="read the data by header names, e.g. t=time_s,force=F,sigma=sd "
                        "(a sigma column weights by 1/sigma; default: t and the series "
                        "in this order)")
    p.add_argument("--sigma", choices=SIGMAS, default=SIGMAS[0],
                   help="covariance: rescaled by the residuals' variance, or absolute "
                        "(the sigma column holds the data's known errors) (default: "
                        "rescaled)")
    _solver_options(p, ("rtol", "atol"), defaults={"rtol": 1e-9, "atol": 1e-12})
    p.add_argument("--max-nfev", type=_count,
                   help="most residual evaluations (default: least_squares', 100 per "
                        "parameter)")
    _out_option(p, "directory", "runs/<scene name>-fit")
    p.add_argument("--separately", action="store_true",
                   help="with several DATA files: one fit each (default: one joint fit "
                        "of all of them)")
    p.add_argument("--starts", type=_count, default=1, metavar="N",
                   help="fits from N start vectors (the given one, then drawn); the best "
                        "is kept (default 1)")
    p.add_argument("--seed", type=int, default=0, help="seed of the drawn starts (default 0)")
    _workers_option(p, "worker processes for the Jacobian's runs and the fits "
                       "(default: serial)")
    p.add_argument("--quiet", action="store_true", help="no progress line (default: off)")
    p.set_defaults(handler=_fit)


def _workers_option(p, jobs_help):
    """``--jobs N`` | ``--scheduler ADDRESS``: local processes or a Dask cluster."""
    where = p.add_mutually_exclusive_group()
    where.add_argument("--jobs", type=_count, metavar="N", help=jobs_help)
    where.add_argument("--scheduler", metavar="ADDRESS",
                       help="a running Dask scheduler, tcp://HOST:PORT (default: none, "
                            "the local processes)")


def _columns(text):
    """NAME=COLUMN,... of --columns as a dict."""
    out = {}
    for item in text.split(","):
        name, eq, column = item.partition("=")
        if not eq or not name.strip() or not column.strip():
            raise argparse.ArgumentTypeError(f"{item!r}: give NAME=COLUMN")
        out[name.strip()] = column.strip()
    return out


def _fit(args):
    from .fitting import write_fit
    from .parallel_fit import cli_fits

    scene = _scene(args)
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
        print(result.summary())
        for note in result.notes:
            print(f"note: {note}")
        print(f"-> {', '.join(map(str, files))}")
        status = max(status, 0 if result.success else 1)
    return status


def add_segment_to_scene(sub):
    p = sub.add_parser("segment-to-scene",
                       help="a label image -> a cell-centre CSV and a scene to edit")
    p.add_argument("image", help="integer label image (.tif, .tiff or .npy; 0 = background)")
    p.add_argument("--pixel-size", type=_positive, required=True,
                   help="length units per pixel (e.g. 0.65 um)")
    p.add_argument("--out", required=True, help="scene file to write (SCENE.toml); the "
                                                "centres go to SCENE_cells.csv beside it")
    p.add_argument("--min-area", type=_nonnegative, default=0.0,
                   help="drop labels of fewer pixels (default 0: keep all)")
    p.add_argument("--filter", type=float, default=None,
                   help="r/R tolerance of the boundary filter (default 0.2)")
    p.add_argument("--length-unit", choices=tuple(LENGTH), default="um",
                   help="unit of --pixel-size (default um)")
    p.add_argument("--band", type=float, default=0.1,
                   help="depth of the fixed and driven bands, fraction of the extent "
                        "(default 0.1)")
    p.set_defaults(handler=_segment_to_scene)


def _segment_to_scene(args):
    from .segment import handle
    return handle(args)


def add_sweep(sub):
    p = sub.add_parser("sweep", help="one run per combination of scene values (sweeps, "
                                     "ensembles), in parallel")
    p.add_argument("scene", help="scene file (TOML)")
    p.add_argument("--vary", action="append", metavar="KEY=V1,V2,...|KEY=START:STOP:N",
                   help="a dotted scene key and its values (repeatable; required)")
    p.add_argument("--zip", action="store_true",
                   help="take the values of the keys together, not every combination "
                        "(default: every combination)")
    p.add_argument("--seeds", type=_count, metavar="N",
                   help="repeat each combination on N synthetic tissues (seeds 0..N-1; "
                        "default: the scene's tissue only)")
    _workers_option(p, "local worker processes (default: the cores)")
    p.add_argument("--out", help="sweep directory (default: runs/<scene name>-batch)")
    p.add_argument("--quiet", action="store_true", help="no progress line (default: off)")
    p.set_defaults(handler=_sweep)


def _sweep(args):
    from .sweep import cli
    return cli(args)


COMMANDS = [add_run, add_compare, add_sweep_frequency, add_bench, add_make_tissue,
            add_plot, add_export_vtk, add_export_netcdf, add_examples, add_fit,
            add_segment_to_scene, add_sweep]


def _complete_help(parser):
    """A required option says so in its help (whoever registered it)."""
    for action in parser._actions:
        if action.option_strings and action.required and "required" not in (
                action.help or ""):
            action.help = (action.help or "") + " (required)"


def build_parser():
    """The parser of every command in :data:`COMMANDS`."""

    parser = _Parser(prog="daetissue", description="Tissue rheology as one index-1 DAE: "
                     "cell-centre bar networks integrated by SUNDIALS IDA.",
                     epilog="daetissue COMMAND --help describes a command.")
    parser.add_argument("--version", action="version",
                        version=f"daetissue {daetissue_version()}",
                        help="print the version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    for add in COMMANDS:
        add(sub)
    for command in sub.choices.values():
        _complete_help(command)
    return parser


def daetissue_version() -> str:
    """``__version__`` of ``daetissue/__init__.py``, read from the file as setuptools
    reads it for ``pyproject.toml`` (importing the package's top from a layer below it
    is refused by tests/test_layers.py): the version of the code that runs."""
    tree = ast.parse((Path(__file__).resolve().parents[1] / "__init__.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(getattr(t, "id", None) == "__version__"
                                                for t in node.targets):
            return ast.literal_eval(node.value)
    raise DaetissueError("daetissue/__init__.py defines no __version__")


def _terminate(signum, frame):
    raise KeyboardInterrupt


def main(argv=None):
    """Run the command line on ``argv`` (default ``sys.argv[1:]``); returns the exit
    status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:                  # a bare ``daetissue``: the usage
        parser.print_help(sys.stderr)
        return 2
    signal.signal(signal.SIGTERM, _terminate)
    try:
        return args.handler(args)
    except DaetissueError as exc:
        sys.stderr.write(f"daetissue: error: {exc}\n")
        return 2
    except OSError as exc:                    # the file system refused: one line too
        where = f"{exc.filename}: " if exc.filename else ""
        sys.stderr.write(f"daetissue: error: {where}{exc.strerror or exc}\n")
        return 2
    except KeyboardInterrupt:
        sys.stderr.write("daetissue: interrupted; the output so far is kept\n")
        return 130


if __name__ == "__main__":
    raise SystemExit(main())
