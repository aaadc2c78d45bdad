"""The thesis's fixed-step theta-scheme (4.17)-(4.22), the cross-check of IDA.

One step from t_n to t_{n+1} = t_n + h solves, for the unknowns at n+1,

    equilibrium at n+1:      sum_b N_b(l_{n+1}, z_{n+1}) dl_b/dx = 0
    every rate law at n+theta: h r(l_theta, z_theta, (z_{n+1} - z_n)/h) = 0,

``(.)_theta = (1 - theta)(.)_n + theta (.)_{n+1}``: theta = 1 is backward Euler (order 1),
theta = 1/2 the trapezoidal rule (order 2).  Newton-Raphson on (x, z) with the per-bar
states statically condensed (4.20)-(4.22): each bar's state block is eliminated in its
kernel, so the global linear solve is on the positions only; the states follow by
back-substitution, for all bars at once.  Without free positions (one bar between
prescribed nodes) a step is a Newton iteration on the states alone.

Steps land exactly on every protocol breakpoint and output time (the step is shortened
to reach them); between them the step is the user's ``dt``.  Newton converges when both
the residual (forces relative to the tissue's stiffness times its bar length, state
residuals relative to the states' scale) and the last increment (relative to the bar
length and the states' scale) are below ``tol``; after ``maxiter`` iterations the run
stops with the time, the step and the residual history.
"""

import math

import casadi as ca
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..dae.assembly import csc_assembler, dm
from ..dae.condensation import Condensation, Singular
from ..dae.diagnosis import domain_exit
from ..errors import SolverError
from ..model.codegen import BufferedFunction, mapped
from ..model.kernels import theta_functions
from .base import Advance, Integrator, measure

STEP_END_SLACK = 1e-9       # a step that ends within this fraction of dt of a stop ends on it
LOCATE_MAXITER = 60         # secant iterations locating a phase's end inside a step
LOCATE_TOL = 1e-12          # ... on the condition, relative to its value at the step start
LOCATE_SPAN = 1e-14         # ... or on the bracket, relative to the time
STEP_INPUTS = ("y1", "y0", "drive1", "drive0", "mode", "p", "h", "theta")


class ThetaSystem:
    """The theta-step equations of a :class:`~daetissue.dae.system.System`."""

    def __init__(self, system):
        s = self.system = system
        L = s.layout
        kern = self.kernel = theta_functions(s.law, s.dim)
        n, nb, nz, dim = s.n, s.nb, s.nz, s.dim
        y1, y0 = ca.MX.sym("y1", n), ca.MX.sym("y0", n)
        drive1, drive0 = ca.MX.sym("drive1", 3), ca.MX.sym("drive0", 3)
        mode = ca.MX.sym("mode", nb * s.nsw)
        p = ca.MX.sym("p", s.bar.n_params)
        h, theta = ca.MX.sym("h"), ca.MX.sym("theta")
        _, Xi1, Xj1, Z1 = s.gather(y1, drive1)
        _, Xi0, Xj0, Z0 = s.gather(y0, drive0)
        l0 = ca.sqrt(ca.sum1((Xj0 - Xi0) ** 2))
        M = ca.reshape(mode, s.nsw, nb)
        shared = [8, 9] if s.bar_params is not None else [7, 8, 9]   # p per bar or shared
        p_bars = p if s.bar_params is None else s.bar_args[6]
        out = mapped(kern.function, nb, shared)(Xi1, Xj1, dm(L.L0[None, :]), Z1, Z0,
                                                l0, M, p_bars, h, theta)
        off = kern.offsets
        block = lambda name, rows: ca.vec(out[off[name]:off[name] + rows, :])
        F_x = s.equilibrium(out[off["g"]:off["g"] + dim, :], y1, drive1)
        G_hat = s.equilibrium(out[off["gc"]:off["gc"] + dim, :], y1, drive1)
        F_z = block("fz", nz)

        # positions-only condensed matrix (4.21)-(4.22)
        self.condensation = Condensation(s, kern.size, off["Kc"])
        K_hat = self.condensation.graph(out, drive1)
        args = [y1, y0, drive1, drive0, mode, p, h, theta]
        self.f_step = ca.Function("theta_step", args,
                                  [F_x, F_z, G_hat, K_hat, block("w", nz),
                                   block("W", nz * dim), block("s", s.nsw)], STEP_INPUTS,
                                  ["F_x", "F_z", "G_hat", "K_hat", "w", "W", "s"])
        # the full (uncondensed) Newton matrix (4.18)-(4.19), for verification
        offsets = {k: off[k] for k in ("K", "Gz", "Rx", "Rz")}
        rows, cols, src, sign = L.block_triplets(kern.size, offsets)
        self.rows_full, self.cols_full, self.indptr_full, A_full = csc_assembler(
            rows, cols, src, sign, n, nb * kern.size)
        J_full = s.force_control_matrix(ca.mtimes(dm(A_full), ca.vec(out)), drive1,
                                        self.rows_full, self.cols_full)
        self.f_full = ca.Function("theta_full", args, [F_x, F_z, J_full], STEP_INPUTS,
                                  ["F_x", "F_z", "J"])
        self.step_eval = BufferedFunction(self.f_step)
        self.full_eval = BufferedFunction(self.f_full)
        for b in (self.step_eval, self.full_eval):
            b.set(p=s.params)
        self.set_modes(s.modes)

    def set_modes(self, modes):
        for b in (self.step_eval, self.full_eval):
            b.input("mode")[:] = modes

    @staticmethod
    def _load(bound, y1, y0, drive1, drive0, h, theta):
        return bound(y1=y1, y0=y0, drive1=drive1, drive0=drive0, h=h, theta=theta)

    def condensed(self, y1, y0, drive1, drive0, h, theta):
        """F_x, F_z, the condensed residual and matrix, and the back-substitution
        blocks w = Rz^-1 fz, W = Rz^-1 Rx (flat, bar-major)."""
        F_x, F_z, G_hat, K_hat, w, W, self.switch = self._load(
            self.step_eval, y1, y0, drive1, drive0, h, theta)
        K = self.condensation.matrix(K_hat.copy()) if self.system.n_x else None
        return F_x.copy(), F_z.copy(), G_hat.copy(), K, w.copy(), W.copy()

    def full(self, y1, y0, drive1, drive0, h, theta):
        """F_x, F_z and the full Newton matrix (positions and states together)."""
        F_x, F_z, J = self._load(self.full_eval, y1, y0, drive1, drive0, h, theta)
        n = self.system.n
        return F_x.copy(), F_z.copy(), sp.csc_matrix((J.copy(), self.rows_full,
                                                      self.indptr_full), shape=(n, n))

    def condensed_update(self, y1, y0, drive1, drive0, h, theta):
        """One condensed Newton update (dx from the positions-only system, then dz)."""
        s = self.system
        nb, nz, dim = s.nb, s.nz, s.dim
        F_x, F_z, G_hat, K, w, W = self.condensed(y1, y0, drive1, drive0, h, theta)
        if not math.isfinite(w.sum() + W.sum() + (K.data.sum() if s.n_x else 0.0)):
            raise _Singular("non-finite Newton matrix")
        if s.n_x:
            try:
                dx = self.condensation.factorise(K, symmetric=False).solve(-G_hat)
            except Singular:
                raise _Singular("the condensed stiffness is singular") from None
        else:
            dx = np.zeros(0)
        # bars last: w (nz, nb), W (nz, dim, nb)
        v = -w.reshape(nb, nz).T
        Wx = W.reshape(nb, dim, nz).transpose(2, 1, 0)
        dz = self.condensation.states(dx, v, Wx)
        return np.concatenate([dx, dz.T.ravel()]), F_x, F_z

    def full_update(self, y1, y0, drive1, drive0, h, theta):
        """One uncondensed Newton update on (x, z) together (4.18)."""
        F_x, F_z, J = self.full(y1, y0, drive1, drive0, h, theta)
        return spla.splu(J).solve(-np.concatenate([F_x, F_z])), F_x, F_z


class _Singular(Exception):
    """The Newton matrix of a theta-step cannot be factorised."""


class Theta(Integrator):
    """The theta-scheme over protocol segments (the contract: daetissue.solvers.base).

    Parameters
    ----------
    system : daetissue.dae.system.System
    recorder : the run's recorder
    dt : float
        The step (s); shortened to land on every breakpoint and output time.
    theta : float
        The weight: 1 backward Euler (order 1), 1/2 the trapezoidal rule (order 2).
    tol : float
        Newton's tolerance on the scaled residual and increment.
    maxiter : int
        Newton iterations per step before the run stops.
    """

    def __init__(self, system, recorder, dt=0.01, theta=0.5, tol=1e-10, maxiter=25):
        super().__init__(system, recorder)
        self.ts = ThetaSystem(system)
        self.dt, self.theta, self.tol, self.maxiter = dt, theta, tol, maxiter
        self.stats.update(switches=0)
        self.n_margins = len(system.bar.bound_names)

    def begin(self, t, y, yd, drive):
        self.drive = drive
        self.scales(y, yd, drive.at(t))
        self.switch_values = self.switches(t, y)

    def advance(self, run, t, y, yd, targets):
        """Fixed steps from (t, y, yd) to every output time and the segment's end."""
        self.drive = run.drive
        self.condition = None if run.condition is None else self._condition(run.condition)
        stops = list(targets)
        recorded = set(stops)
        if not stops or stops[-1] < run.t1:
            stops.append(run.t1)
        for stop in stops:
            while t < stop:
                t1 = t + self.dt
                if t1 >= stop - STEP_END_SLACK * self.dt:
                    t1 = stop
                y1 = self.step(t, t1, y, yd)
                ended = self.condition is not None and self.condition(t1, y1) <= 0
                if ended:
                    t1, y1 = self.locate(t, t1, y, yd, y1)
                yd = (y1 - y) / (t1 - t)
                self.after_step(t, t1, y, y1, yd)
                y, t = y1, t1
                if ended:
                    return Advance(t, y, yd, ended=True)
            if stop in recorded:
                self.record(t, y, yd)
        return Advance(t, y, yd)

    def record(self, t, y, yd):
        """Record the state at an output time (a hook: the sensitivities' too)."""
        self.recorder.record(t, y, yd, self.drive.at(t), self.drive.strain(t, y))

    def scales(self, y, yd, drive):
        """Scales of the Newton convergence test (see the module docstring)."""
        s = self.system
        _, _, _, per_bar = s.observe(y, yd, drive)
        names = s.bar.observe_names
        stiffness = (np.abs(per_bar[:, names.index("effective_stiffness")]).max()
                     if s.nb else 1.0)
        self.force_scale = max(stiffness, 1e-300)
        self.length = float(np.mean(s.layout.L0)) if s.nb else 1.0
        z = s.layout.z_rest_active
        self.state_scale = 1.0 + (np.abs(z).max() if z.size else 0.0)

    def step(self, t, t1, y, yd):
        h = t1 - t
        drive0, drive1 = self.drive.at(t), self.drive.at(t1)
        # predictor: the previous step's rate (converged answers do not depend on it,
        # the number of Newton iterations does)
        y1, history, why = _newton(self.ts, y, y + h * yd, drive1, drive0, h, self.theta,
                                   self.tol, self.maxiter, self.force_scale, self.length,
                                   self.state_scale, self.stats)
        if y1 is None:
            shown = history if len(history) <= 6 else history[:3] + history[-3:]
            text = ", ".join(f"{r:.2e}" for r in shown)
            if len(history) > 6:
                text = text.replace(f"{shown[2]:.2e}, ", f"{shown[2]:.2e}, ..., ", 1)
            raise SolverError(
                f"theta-scheme Newton failed in the step t = {t:.10g} -> {t1:.10g} "
                f"(dt = {h:.4g}, theta = {self.theta:g}): {why} (residuals {text}); a "
                f"smaller dt may converge", t)
        return y1

    def after_step(self, t, t1, y, y1, yd):
        """Check the admissible domain, log porosity switches, count the step."""
        s, rec = self.system, self.recorder
        drive1 = self.drive.at(t1)
        if s.nb:
            mon = s.monitor(y1, yd, drive1)
            if mon[:, :self.n_margins].min() < 0:
                raise SolverError(domain_exit(s, y1, yd, drive1, t1, t_from=t), t1)
            if s.nsw:
                new = mon[:, self.n_margins:].ravel()
                old = self.switch_values
                crossed = np.flatnonzero((old > 0) != (new > 0))
                for k in crossed:       # crossing time by linear interpolation in s
                    tc = t + (t1 - t) * old[k] / (old[k] - new[k])
                    rec.event(tc, "switch", s.layout.bar_ids[k // s.nsw],
                              "c2_plus" if new[k] > 0 else "c2_minus")
                self.stats["switches"] += crossed.size
                self.switch_values = new
        self.stats["steps"] += 1
        rec.steps = self.stats["steps"]

    def switches(self, t, y):
        s = self.system
        if not (s.nb and s.nsw):
            return np.zeros(0)
        return s.switches(y, np.zeros(s.n), self.drive.at(t))

    # -- phase conditions ---------------------------------------------------------------
    def _condition(self, condition):
        """g(t, y) > 0 until the phase's condition is met."""
        zeros = np.zeros(self.system.n)
        return lambda tk, yk: condition.margin(*measure(self.system, self.drive, tk, yk,
                                                        zeros))

    def locate(self, t, t1, y, yd, y1):
        """The end of the step in which the condition is met, found by the secant
        (Illinois) method on the step length: the phase ends where g = 0."""
        g0, g1 = self.condition(t, y), self.condition(t1, y1)
        a, b, ga, gb = t, t1, g0, g1
        tc, yc = t1, y1
        for _ in range(LOCATE_MAXITER):
            tc = b - gb * (b - a) / (gb - ga)
            yc = self.step(t, tc, y, yd)
            gc = self.condition(tc, yc)
            if abs(gc) <= LOCATE_TOL * (1 + abs(g0)) or abs(b - a) <= LOCATE_SPAN * (1 + abs(t1)):
                break
            if gc > 0:
                a, ga = tc, gc
                gb *= 0.5
            else:
                b, gb = tc, gc
                ga *= 0.5
        return tc, yc


def _newton(ts, y0, guess, drive1, drive0, h, theta, tol, maxiter, force_scale, length,
            state_scale, stats):
    """Newton iterations of one step from y0.

    Returns (y1, residual history, "") or (None, history, why it failed)."""
    s = ts.system
    nx = s.n_x
    y1 = guess.copy()
    history = []
    increment = math.inf
    sides = []                       # the side of every switch function, per iterate
    frozen = None
    why = f"no convergence in {maxiter} iterations"
    try:
        for it in range(maxiter + 1):
            try:
                dy, F_x, F_z = ts.condensed_update(y1, y0, drive1, drive0, h, theta)
            except _Singular as exc:
                why = str(exc)
                break
            if s.nsw:
                frozen = _freeze_chattering(ts, sides, frozen)
            stats["residual_evals"] += 1
            stats["jacobian_evals"] += 1 if nx else 0
            residual = max(np.abs(F_x).max(initial=0.0) / force_scale,
                           np.abs(F_z).max(initial=0.0) / state_scale)
            history.append(residual)
            if not math.isfinite(residual):
                why = "a non-finite residual"
                break
            if residual <= tol and (increment <= tol or residual <= 1e-3 * tol):
                return y1, history, ""
            if it == maxiter:
                break
            y1 = y1 + dy
            increment = max(np.abs(dy[:nx]).max(initial=0.0) / length,
                            np.abs(dy[nx:]).max(initial=0.0) / state_scale)
    finally:
        if frozen is not None:
            ts.set_modes(s.modes)
        stats["max_newton_evals"] = max(stats.get("max_newton_evals", 0), len(history))
    return None, history, why


def _freeze_chattering(ts, sides, frozen):
    """Freeze the porosity mode of a bar whose switch function went back to the side it
    had two iterates earlier (Newton jumping across the kink of c2(s) s and back): for
    the rest of the step it keeps the side it has now.  Returns the frozen modes."""
    side = np.where(ts.switch > 0, 1.0, -1.0)
    sides.append(side)
    if len(sides) >= 3:
        chatter = (sides[-1] == sides[-3]) & (sides[-1] != sides[-2])
        if np.any(chatter):
            frozen = np.zeros_like(side) if frozen is None else frozen
            frozen[chatter] = side[chatter]
            ts.set_modes(frozen)
    return frozen
