"""The ``daetissue`` command line (interface.md).

    daetissue run SCENE [--out DIR] [--method ida|theta] [--rtol R] [--atol A]
                        [--dt DT] [--theta TH] [--every E]
    daetissue compare SCENE [--out DIR] [--rtol R] [--atol A] [--dt DT] [--theta TH]

Exit status: 0 on success, 1 when the solver failed (partial output kept, status
"failed" in summary.json), 2 for bad input (one line on stderr, nothing written),
130 when interrupted.
"""

import argparse
import signal
import sys
from pathlib import Path

from .errors import DaetissueError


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
    from .scene import load_scene

    scene = load_scene(args.scene)
    if getattr(args, "every", None) is not None:
        scene = scene.updated({"output.every": args.every, "output.times": None})
    return scene


def _run(args):
    from .simulate import simulate

    scene = _scene_with_options(args)
    out = Path(args.out) if args.out else Path("runs") / scene.name
    result = simulate(scene, method=args.method, rtol=args.rtol, atol=args.atol,
                      dt=args.dt, theta=args.theta, out=out, progress=not args.quiet)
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
