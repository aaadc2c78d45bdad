"""Work-precision measurements: every speed claim against an error, on the same problem.

The protocol (Hairer & Wanner's work-precision diagrams): a reference solution per
scene at tight tolerance, trusted because two independent methods agree on it; the
error of a run is the maximum over the output times of |force - force_ref| over
max |force_ref| (and the same for each state); the time is the median of several runs
after a warm-up; a failed run is kept, marked failed.

What a user would otherwise write is here too: SciPy's ``solve_ivp`` (BDF, Radau,
LSODA) on the reduced ODE zdot = f(t, z), in which each right-hand side finds the
positions by a Newton solve of the force balance at fixed states (warm-started from the
previous call, with this package's own residual and Jacobian, to be fair to it) and
then the rates from r(l, z, zdot) = 0, which is affine in zdot for every law here.
"""

from dataclasses import dataclass, field
import math
import statistics
import time

import numpy as np

from ..api import simulate
from ..solvers.reduced_ode import ReducedODE


@dataclass
class Point:
    """One run of a work-precision diagram."""

    method: str
    setting: str                 # "rtol 1e-6", "dt 0.01", ...
    value: float                 # the tolerance or step
    status: str
    error: float                 # max |F - F_ref| / max |F_ref| (nan if failed)
    state_errors: dict = field(default_factory=dict)
    wall_s: float = math.nan     # median over the repeats
    walls: list = field(default_factory=list)
    steps: int = 0
    residual_evals: int = 0
    jacobian_evals: int = 0


def force_error(force, reference):
    return float(np.abs(np.asarray(force) - reference.force).max()
                 / np.abs(reference.force).max())


def state_errors(states, reference):
    out = {}
    for name, ref in reference.states.items():
        scale = max(np.abs(ref).max(), 1e-300)
        out[name] = float(np.abs(np.asarray(states[name]) - ref).max() / scale)
    return out


def timed(fn, repeats, warmup=None):
    """(last result, median wall, all walls): one warm-up call (of ``fn``, or of
    ``warmup`` when given: a cheaper run that compiles the same kernels), then
    ``repeats``."""
    result = (warmup or fn)()
    walls = []
    for _ in range(repeats):
        start = time.perf_counter()
        result = fn()
        walls.append(time.perf_counter() - start)
    return result, (statistics.median(walls) if walls else math.nan), walls


def daetissue_point(scene, reference, method, repeats=3, **options):
    """A Point for ``simulate(scene, method, **options)``."""
    setting = ", ".join(f"{k} {v:g}" if isinstance(v, float) else f"{k} {v}"
                        for k, v in options.items() if k != "atol")
    value = options.get("rtol", options.get("dt"))
    result, wall, walls = timed(lambda: simulate(scene, method, **options), repeats)
    ok = result.success and len(result.t) == len(reference.t)
    return Point(method if method != "theta" else f"theta {options.get('theta', 0.5):g}",
                 setting, value, result.status,
                 force_error(result.force, reference) if ok else math.nan,
                 state_errors(result.states, reference) if ok else {}, wall, walls,
                 result.steps, result.residual_evals, result.jacobian_evals)


def scipy_point(scene, reference, method, rtol, repeats=3, atol=None, budget=600.0):
    """A Point for SciPy's ``solve_ivp`` on the reduced ODE (failed if a run takes more
    than ``budget`` seconds)."""
    times = scene.output_times
    atol = rtol * 1e-3 if atol is None else atol
    ode = None

    def run():
        # the reduced model's construction is timed, as a simulate() call's is
        nonlocal ode
        ode = ReducedODE(scene)
        ode.deadline = time.perf_counter() + budget
        return ode.solve(times, method, rtol, atol)

    try:
        out, wall, walls = timed(run, repeats)
    except TimeoutError:
        return Point(f"scipy {method}", f"rtol {rtol:g}", rtol, f"over {budget:g} s",
                     math.nan, {}, math.nan, [], 0, ode.calls, 0)
    (solution, message, steps) = out
    if solution is None or len(solution[1]) != len(times):
        return Point(f"scipy {method}", f"rtol {rtol:g}", rtol, "failed", math.nan, {},
                     wall, walls, 0, ode.calls, 0)
    X, Z = solution
    force = ode.force(times, X, Z)
    return Point(f"scipy {method}", f"rtol {rtol:g}", rtol, "ok",
                 force_error(force, reference), state_errors(ode.states(Z), reference),
                 wall, walls, steps, ode.calls, 0)


def time_at_error(points, target, reach=3.0):
    """Wall time at a given error, interpolated log-log along a method's curve, or
    extrapolated along its end segment when the error lies within a factor ``reach``
    beyond the measured range: (wall time, extrapolated?), or (None, False) if the
    curve does not come that close."""
    good = sorted((p.error, p.wall_s) for p in points
                  if p.status == "ok" and math.isfinite(p.error) and p.error > 0
                  and math.isfinite(p.wall_s))
    if not good:
        return None, False
    errors = np.log([e for e, _ in good])
    walls = np.log([w for _, w in good])
    x = math.log(target)
    if errors[0] <= x <= errors[-1]:
        return float(np.exp(np.interp(x, errors, walls))), False
    if len(good) < 2 or not errors[0] - math.log(reach) <= x <= errors[-1] + math.log(reach):
        return None, False
    end = slice(0, 2) if x < errors[0] else slice(-2, None)
    slope = np.diff(walls[end])[0] / np.diff(errors[end])[0]
    x0, w0 = errors[end][0], walls[end][0]
    return float(np.exp(w0 + slope * (x - x0))), True


def run_bench(scene, methods=("ida", "theta", "scipy"), repeats=3, rtols=None, steps=None,
              reference_rtol=1e-11):
    """A work-precision diagram of ``scene``: (reference, points).  IDA over ``rtols``
    (atol = rtol/1000), the theta-scheme (theta = 1/2 and 1) over ``steps``, SciPy's
    LSODA, BDF and Radau on the reduced ODE over a few tolerances."""
    reference = simulate(scene, rtol=reference_rtol, atol=reference_rtol * 1e-3)
    if not reference.success:
        raise RuntimeError(f"the reference run failed: {reference.message}")
    rtols = rtols or (1e-4, 1e-6, 1e-8)
    steps = steps or (0.04, 0.02, 0.01)
    points = []
    if "ida" in methods:
        points += [daetissue_point(scene, reference, "ida", repeats, rtol=r, atol=r * 1e-3)
                   for r in rtols]
    if "theta" in methods:
        points += [daetissue_point(scene, reference, "theta", 1, dt=dt, theta=th)
                   for th in (0.5, 1.0) for dt in steps]
    if "scipy" in methods:
        points += [scipy_point(scene, reference, m, r, repeats) for m in
                   ("LSODA", "BDF", "Radau") for r in rtols]
    return reference, points


def write_bench(out, scene, points):
    """bench.csv and bench.png (error against wall time) in ``out``."""
    from pathlib import Path
    import csv as csv_module
    from matplotlib.figure import Figure

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    keys = ["method", "setting", "status", "error", "wall_s", "steps", "residual_evals",
            "jacobian_evals"]
    with open(out / "bench.csv", "w", newline="") as fh:
        writer = csv_module.writer(fh)
        writer.writerow(keys)
        for p in points:
            writer.writerow([getattr(p, k) for k in keys])
    fig = Figure(figsize=(7, 5), layout="constrained")
    ax = fig.subplots()
    for method in dict.fromkeys(p.method for p in points):
        good = sorted((p.error, p.wall_s) for p in points if p.method == method
                      and p.status == "ok" and math.isfinite(p.error) and p.error > 0)
        if good:
            ax.loglog([w for _, w in good], [e for e, _ in good], "o-", label=method)
    ax.set_xlabel("wall time (s), median")
    ax.set_ylabel("max relative force error")
    ax.set_title(scene.name)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.savefig(out / "bench.png", dpi=120)
