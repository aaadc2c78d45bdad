"""The ``daetissue`` command line (interface.md).

    daetissue run SCENE [--out DIR] [--method ida|theta] [--rtol R] [--atol A]
                        [--dt DT] [--theta TH] [--every E]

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
