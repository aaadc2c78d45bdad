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
import scipy.sparse.linalg as spla
from scipy.integrate import solve_ivp

from ..dae.system import System
from ..api import simulate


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


class ReducedODE:
    """zdot = f(t, z) of a scene: positions by Newton inside every right-hand side."""

    def __init__(self, scene):
        s = self.system = System(scene)
        if s.force_control or scene.protocol.has_conditions:
            raise ValueError("the reduced ODE is built for strain-controlled tables")
        self.segments = scene.protocol.segments()
        self.x = np.zeros(s.n_x)          # warm start of the inner Newton
        self.calls = 0
        self.deadline = math.inf          # a wall-clock budget (time.perf_counter)
        R = s.residual_eval
        self._r_in, self._r_out, self._trigger = R.inputs, R.outputs[0], R._trigger

    def segment_at(self, t):
        for seg in self.segments:
            if t <= seg.t1 * (1 + 1e-14):
                return seg
        return self.segments[-1]

    def rhs(self, t, z):
        s = self.system
        self.calls += 1
        if not self.calls % 256 and time.perf_counter() > self.deadline:
            raise TimeoutError
        if s.n_x == 0:                    # no positions: the residual buffers directly
            y, yd, drive = self._r_in[0], self._r_in[1], self._r_in[2]
            y[:] = z
            yd[:] = 0.0
            drive[:] = s.drive(self.segment_at(t), t)
            self._trigger()
            r0 = self._r_out.copy()
            yd[:] = 1.0
            self._trigger()
            return -r0 / (self._r_out - r0)
        drive = s.drive(self.segment_at(t), t)
        y = np.concatenate([self.x, z])
        if s.n_x:
            for _ in range(20):
                r = s.residual(y, np.zeros(s.n), drive)[:s.n_x]
                if np.abs(r).max() <= 1e-12 * max(1.0, np.abs(s.params).max()):
                    break
                K = s.jacobian(y, np.zeros(s.n), drive, 0.0)[:s.n_x, :s.n_x].tocsc()
                y[:s.n_x] -= spla.splu(K).solve(r)
            self.x = y[:s.n_x].copy()
        zeros = np.zeros(s.n)
        r0 = s.residual(y, zeros, drive)[s.n_x:]
        ones = np.concatenate([np.zeros(s.n_x), np.ones(s.n - s.n_x)])
        r1 = s.residual(y, ones, drive)[s.n_x:]
        return -r0 / (r1 - r0)       # each state's residual is affine in its own rate

    def solve(self, times, method, rtol, atol):
        """Integrate segment by segment (SciPy too is stopped at every kink)."""
        s = self.system
        self.x = np.zeros(s.n_x)
        self.calls = 0
        z = np.zeros(s.n - s.n_x)
        Z = [z.copy()]
        X = [self.x.copy()]
        steps = 0
        for seg in self.segments:
            inside = times[(times > seg.t0 + 1e-12) & (times <= seg.t1 * (1 + 1e-14))]
            if seg.t1 <= seg.t0:
                continue
            # dense_output keeps the step boundaries (sol.sol.ts) that t_eval hides
            sol = solve_ivp(self.rhs, (seg.t0, seg.t1), z, method=method, rtol=rtol,
                            atol=atol, t_eval=inside if inside.size else None,
                            dense_output=True)
            if not sol.success:
                return None, sol.message, steps
            steps += len(sol.sol.ts) - 1
            for k in range(len(sol.t)):
                self.rhs(sol.t[k], sol.y[:, k])          # positions at the output
                Z.append(sol.y[:, k].copy())
                X.append(self.x.copy())
            z = sol.y[:, -1] if inside.size and abs(inside[-1] - seg.t1) < 1e-12 else \
                solve_ivp(self.rhs, (seg.t0, seg.t1), z, method=method, rtol=rtol,
                          atol=atol).y[:, -1]
        return (np.array(X), np.array(Z)), "ok", steps

    def force(self, times, X, Z):
        s = self.system
        out = []
        for t, x, z in zip(times, X, Z):
            y = np.concatenate([x, z])
            out.append(s.observe(y, np.zeros(s.n), s.drive(self.segment_at(t), t))[0])
        return np.array(out)

    def states(self, Z):
        s = self.system
        out = {}
        for c, name in enumerate(s.law.states):
            a = np.repeat(s.z_rest[None, :, c], len(Z), axis=0)
            a[:, s.bar_ids] = (s.z_rest_active[None, :, c]
                               + Z.reshape(len(Z), s.nb, s.nz)[:, :, c])
            out[name] = a
        return out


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
