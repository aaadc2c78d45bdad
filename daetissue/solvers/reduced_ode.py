"""The reduced ODE zdot = f(t, z) of a scene, for comparisons with SciPy's solve_ivp.

What a user would otherwise write: each right-hand side finds the positions by a
Newton solve of the force balance at fixed states (daetissue.dae.consistent, warm-
started from the previous call, with this package's own residual and Jacobian, to be
fair to it) and then the rates from r(l, z, zdot) = 0, which is affine in zdot for
every law here.  Integrated segment by segment: SciPy too is stopped at every kink.
"""

import math
import time

import numpy as np
from scipy.integrate import solve_ivp

from ..dae.consistent import equilibrate
from ..dae.system import System
from ..errors import SolverError
from .driver import SEGMENT_END_SLACK

INNER_MAXITER = 20          # Newton iterations of the positions per right-hand side
BUDGET_CHECK = 256          # right-hand sides between two looks at the wall clock


class ReducedODE:
    """zdot = f(t, z) of a scene: positions by Newton inside every right-hand side.

    Parameters
    ----------
    scene : daetissue.scene.Scene
        A strain-controlled table protocol (no force control, no phase conditions).
    """

    def __init__(self, scene):
        s = self.system = System(scene)
        if s.force_control or scene.protocol.has_conditions:
            raise ValueError("the reduced ODE is built for strain-controlled tables")
        self.drives = [s.drive_of(seg) for seg in scene.protocol.segments()]
        self.x = np.zeros(s.n_x)          # warm start of the inner Newton
        self.calls = 0
        self.deadline = math.inf          # a wall-clock budget (time.perf_counter)
        R = self._residual = s.residual_eval
        self._y, self._yd, self._drive = R.input("y"), R.input("yd"), R.input("drive")

    def drive_at(self, t):
        """The drive vector at t (of the segment that holds t)."""
        for drive in self.drives:
            if t <= drive.segment.t1 * (1 + SEGMENT_END_SLACK):
                return drive.at(t)
        return self.drives[-1].at(t)

    def rhs(self, t, z):
        """zdot at (t, z); raises TimeoutError past the deadline."""
        s = self.system
        self.calls += 1
        if not self.calls % BUDGET_CHECK and time.perf_counter() > self.deadline:
            raise TimeoutError
        drive = self.drive_at(t)
        if s.n_x == 0:                    # no positions: the residual buffers directly
            self._y[:] = z
            self._yd[:] = 0.0
            self._drive[:] = drive
            r0 = self._residual()[0].copy()
            self._yd[:] = 1.0
            return -r0 / (self._residual()[0] - r0)
        y = equilibrate(s, np.concatenate([self.x, z]), drive, t=t,
                        maxiter=INNER_MAXITER)
        self.x = y[:s.n_x].copy()
        zeros = np.zeros(s.n)
        r0 = s.residual(y, zeros, drive)[s.n_x:]
        ones = np.concatenate([np.zeros(s.n_x), np.ones(s.n - s.n_x)])
        r1 = s.residual(y, ones, drive)[s.n_x:]
        return -r0 / (r1 - r0)       # each state's residual is affine in its own rate

    def solve(self, times, method, rtol, atol):
        """Integrate segment by segment; returns ((X, Z) at the times, "ok", steps) or
        (None, message, steps)."""
        s = self.system
        self.x = np.zeros(s.n_x)
        self.calls = 0
        z = np.zeros(s.n - s.n_x)
        Z = [z.copy()]
        X = [self.x.copy()]
        steps = 0
        try:
            for drive in self.drives:
                seg = drive.segment
                inside = times[(times > seg.t0 + 1e-12)
                               & (times <= seg.t1 * (1 + SEGMENT_END_SLACK))]
                if seg.t1 <= seg.t0:
                    continue
                # dense output keeps the solver's own step times (sol.sol.ts)
                sol = solve_ivp(self.rhs, (seg.t0, seg.t1), z, method=method, rtol=rtol,
                                atol=atol, t_eval=inside if inside.size else None,
                                dense_output=bool(inside.size))
                if not sol.success:
                    return None, sol.message, steps
                steps += len(sol.sol.ts) - 1 if inside.size else len(sol.t) - 1
                for k in range(len(sol.t)):
                    self.rhs(sol.t[k], sol.y[:, k])          # positions at the output
                    Z.append(sol.y[:, k].copy())
                    X.append(self.x.copy())
                z = sol.y[:, -1] if inside.size and abs(inside[-1] - seg.t1) < 1e-12 else \
                    solve_ivp(self.rhs, (seg.t0, seg.t1), z, method=method, rtol=rtol,
                              atol=atol).y[:, -1]
        except SolverError as exc:
            return None, str(exc), steps
        return (np.array(X), np.array(Z)), "ok", steps

    def force(self, times, X, Z):
        """The reaction force at the output times for positions X and states Z."""
        s = self.system
        zeros = np.zeros(s.n)
        return np.array([s.observe(np.concatenate([x, z]), zeros, self.drive_at(t))[0]
                         for t, x, z in zip(times, X, Z)])

    def states(self, Z):
        """Every bar's states (name -> (times, bars)) from the unknowns' states Z."""
        L = self.system.layout
        out = {}
        for c, name in enumerate(self.system.law.states):
            a = np.repeat(L.z_rest[None, :, c], len(Z), axis=0)
            a[:, L.bar_ids] = (L.z_rest_active[None, :, c]
                               + Z.reshape(len(Z), L.nb, L.nz)[:, :, c])
            out[name] = a
        return out
