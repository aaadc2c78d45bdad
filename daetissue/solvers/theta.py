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

from ..dae.system import _dm, csc_assembler
from ..errors import SolverError
from ..model.kernels import Bound, mapped, theta_functions


class ThetaSystem:
    """The theta-step equations of a :class:`~daetissue.assembly.System`."""

    def __init__(self, system):
        s = self.system = system
        kern = self.kernel = theta_functions(s.law, s.dim)
        n, nb, nz, dim, nx = s.n, s.nb, s.nz, s.dim, s.n_x
        y1, y0 = ca.MX.sym("y1", n), ca.MX.sym("y0", n)
        drive1, drive0 = ca.MX.sym("drive1", 3), ca.MX.sym("drive0", 3)
        mode = ca.MX.sym("mode", nb * s.nsw)
        p = ca.MX.sym("p", s.bar.n_params)
        h, theta = ca.MX.sym("h"), ca.MX.sym("theta")
        _, Xi1, Xj1, Z1 = s.gather(y1, drive1)
        _, Xi0, Xj0, Z0 = s.gather(y0, drive0)
        l0 = ca.sqrt(ca.sum1((Xj0 - Xi0) ** 2))
        M = ca.reshape(mode, s.nsw, nb)
        out = mapped(kern.function, nb, [7, 8, 9])(Xi1, Xj1, _dm(s.L0[None, :]), Z1, Z0,
                                                   l0, M, p, h, theta)
        off = kern.offsets
        block = lambda name, rows: ca.vec(out[off[name]:off[name] + rows, :])
        A = _dm(s.A_force)
        F_x = s.force_control_row(ca.mtimes(A, block("g", dim)), y1, drive1)
        G_hat = s.force_control_row(ca.mtimes(A, block("gc", dim)), y1, drive1)
        F_z = block("fz", nz)

        # positions-only condensed matrix (4.21)-(4.22)
        rows, cols, src, sign = s.block_triplets(kern.size, {"K": off["Kc"]})
        self.rows_x, self.cols_x, self.indptr_x, A_K = csc_assembler(
            rows, cols, src, sign, nx, nb * kern.size)
        K_hat = s.force_control_matrix(ca.mtimes(_dm(A_K), ca.vec(out)), drive1,
                                       self.rows_x, self.cols_x)
        args = [y1, y0, drive1, drive0, mode, p, h, theta]
        self.f_step = ca.Function("theta_step", args,
                                  [F_x, F_z, G_hat, K_hat, block("w", nz),
                                   block("W", nz * dim), block("s", s.nsw)])
        # the full (uncondensed) Newton matrix (4.18)-(4.19), for verification
        offsets = {k: off[k] for k in ("K", "Gz", "Rx", "Rz")}
        rows, cols, src, sign = s.block_triplets(kern.size, offsets)
        self.rows_full, self.cols_full, self.indptr_full, A_full = csc_assembler(
            rows, cols, src, sign, n, nb * kern.size)
        J_full = s.force_control_matrix(ca.mtimes(_dm(A_full), ca.vec(out)), drive1,
                                        self.rows_full, self.cols_full)
        self.f_full = ca.Function("theta_full", args, [F_x, F_z, J_full])
        self.step_eval = Bound(self.f_step)
        self.full_eval = Bound(self.f_full)
        for b in (self.step_eval, self.full_eval):
            b.inputs[5][:] = s.params
        self.set_modes(s.modes)

    def set_modes(self, modes):
        for b in (self.step_eval, self.full_eval):
            b.inputs[4][:] = modes

    def _load(self, bound, y1, y0, drive1, drive0, h, theta):
        ins = bound.inputs
        ins[0][:], ins[1][:], ins[2][:], ins[3][:] = y1, y0, drive1, drive0
        ins[6][0], ins[7][0] = h, theta
        return bound()

    def condensed(self, y1, y0, drive1, drive0, h, theta):
        """F_x, F_z, the condensed residual and matrix, and the back-substitution."""
        F_x, F_z, G_hat, K_hat, w, W, self.switch = self._load(
            self.step_eval, y1, y0, drive1, drive0, h, theta)
        nx = self.system.n_x
        K = (sp.csc_matrix((K_hat.copy(), self.rows_x, self.indptr_x), shape=(nx, nx))
             if nx else None)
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
        F_x, F_z, G_hat, K, w, W = self.condensed(y1, y0, drive1, drive0, h, theta)
        if not math.isfinite(w.sum() + W.sum() + (K.data.sum() if s.n_x else 0.0)):
            raise _Singular("non-finite Newton matrix")
        if s.n_x:
            try:
                dx = spla.splu(K).solve(-G_hat)
            except RuntimeError:
                raise _Singular("the condensed stiffness is singular") from None
        else:
            dx = np.zeros(0)
        ext = np.append(dx, 0.0)                      # index -1: a prescribed coordinate
        rel = ext[s.gj] - ext[s.gi]                   # (nb, dim) relative end motion
        dz = -w.reshape(s.nb, s.nz) - np.einsum(
            "bcd,bd->bc", W.reshape(s.nb, s.dim, s.nz).transpose(0, 2, 1), rel)
        return np.concatenate([dx, dz.ravel()]), F_x, F_z

    def full_update(self, y1, y0, drive1, drive0, h, theta):
        """One uncondensed Newton update on (x, z) together (4.18)."""
        F_x, F_z, J = self.full(y1, y0, drive1, drive0, h, theta)
        return spla.splu(J).solve(-np.concatenate([F_x, F_z])), F_x, F_z


class _Singular(Exception):
    """The Newton matrix of a theta-step cannot be factorised."""


def integrate(system, recorder, dt=0.01, theta=0.5, tol=1e-10, maxiter=25):
    """Integrate the scene's protocol with the theta-scheme; returns a stats dict."""
    run = _ThetaRun(system, recorder, dt, theta, tol, maxiter)
    run.protocol()
    return run.stats


class _ThetaRun:
    def __init__(self, system, recorder, dt, theta, tol, maxiter):
        self.system, self.recorder = system, recorder
        self.ts = ThetaSystem(system)
        self.dt, self.theta, self.tol, self.maxiter = dt, theta, tol, maxiter
        self.stats = {"steps": 0, "residual_evals": 0, "jacobian_evals": 0,
                      "switches": 0}
        self.n_margins = len(system.bar.bound_names)

    def protocol(self):
        s, rec = self.system, self.recorder
        scene = s.scene
        phases, end, outputs = scene.protocol.phases, scene.protocol.end, scene.output_times
        first = phases[0]
        self.seg = first.start(0.0, 0.0 if first.value is None else first.value, end)
        y = s.equilibrate(s.initial_y(), s.drive(self.seg, 0.0), t=0.0)
        t, out_i, yd = 0.0, 0, None
        for k, phase in enumerate(phases):
            if t >= end:
                break
            if k > 0:
                force, strain = self.measure(t, y)
                self.seg = phase.start(t, force if phase.control == "force" else strain, end)
            seg = self.seg
            drive = s.drive(seg, t)
            y = s.equilibrate(y, drive, t=t)
            yd = s.rates(y, drive, s.drive_rate(seg, t))     # the predictor restarts
            self.condition = self.start_condition(seg, t, y)
            if k == 0:
                self.scales(y, yd, drive)
                self.switch_values = self.switches(t, y)
                rec.record(0.0, y, yd, drive, self.strain_at(t, y))
                out_i = 1
            stops = []
            while out_i < len(outputs) and outputs[out_i] <= seg.t1 * (1 + 1e-14):
                stops.append(float(outputs[out_i]))
                out_i += 1
            recorded = set(stops)
            if not stops or stops[-1] < seg.t1:
                stops.append(seg.t1)
            ended = False
            for stop in stops:
                while t < stop and not ended:
                    t1 = t + self.dt
                    if t1 >= stop - 1e-9 * self.dt:
                        t1 = stop
                    y1 = self.step(t, t1, y, yd)
                    if self.condition is not None and self.condition(t1, y1) <= 0:
                        t1, y1 = self.locate(t, t1, y, yd, y1)
                        ended = True
                    yd = (y1 - y) / (t1 - t)
                    self.after_step(t, t1, y, y1, yd)
                    y, t = y1, t1
                if ended:
                    rec.event(t, "phase", -1, f"phase {seg.index} ended: "
                                              f"{seg.condition.describe()}")
                    if t in recorded:
                        rec.record(t, y, yd, s.drive(seg, t), self.strain_at(t, y))
                    out_i = int(np.searchsorted(outputs, t, side="right"))
                    break
                if stop in recorded:
                    rec.record(t, y, yd, s.drive(seg, t), self.strain_at(t, y))
        if rec.last_time is not None and rec.last_time < t:
            rec.record(t, y, yd, s.drive(self.seg, t), self.strain_at(t, y))

    def scales(self, y, yd, drive):
        """Scales of the Newton convergence test (see the module docstring)."""
        s = self.system
        _, _, _, per_bar = s.observe(y, yd, drive)
        names = s.bar.observe_names
        stiffness = (np.abs(per_bar[:, names.index("effective_stiffness")]).max()
                     if s.nb else 1.0)
        self.force_scale = max(stiffness, 1e-300)
        self.length = float(np.mean(s.L0)) if s.nb else 1.0
        self.state_scale = 1.0 + (np.abs(s.z_rest_active).max()
                                  if s.z_rest_active.size else 0.0)

    def step(self, t, t1, y, yd):
        s, seg = self.system, self.seg
        h = t1 - t
        drive0, drive1 = s.drive(seg, t), s.drive(seg, t1)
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
        drive1 = s.drive(self.seg, t1)
        if s.nb:
            mon = s.monitor(y1, yd, drive1)
            margins = mon[:, :self.n_margins]
            if margins.min() < 0:
                k, c = np.unravel_index(np.argmin(margins), margins.shape)
                bar = s.bar_ids[k]
                i, j = s.scene.geometry.bars[bar]
                raise SolverError(f"bar {bar} (nodes {i}-{j}) left the admissible domain "
                                  f"in the step t = {t:.10g} -> {t1:.10g}: "
                                  f"{s.bar.bound_names[c]} no longer holds", t1)
            if s.nsw:
                new = mon[:, self.n_margins:].ravel()
                old = self.switch_values
                crossed = np.flatnonzero((old > 0) != (new > 0))
                for k in crossed:       # crossing time by linear interpolation in s
                    tc = t + (t1 - t) * old[k] / (old[k] - new[k])
                    rec.event(tc, "switch", s.bar_ids[k // s.nsw],
                              "c2_plus" if new[k] > 0 else "c2_minus")
                self.stats["switches"] += crossed.size
                self.switch_values = new
        self.stats["steps"] += 1
        rec.steps = self.stats["steps"]

    def switches(self, t, y):
        s = self.system
        if not (s.nb and s.nsw):
            return np.zeros(0)
        return s.monitor(y, np.zeros(s.n), s.drive(self.seg, t))[:, self.n_margins:].ravel()

    # -- phase conditions ---------------------------------------------------------------
    def start_condition(self, seg, t, y):
        """A function g(t, y) > 0 until the phase's condition is met, or None."""
        cond = seg.condition
        if cond is None:
            return None
        force, strain = self.measure(t, y)
        start = force if cond.quantity == "force" else strain
        threshold = seg.threshold = cond.resolve(start)
        sense = 1.0 if cond.sense == "below" else -1.0
        if sense * (start - threshold) <= 0:
            from .ida import ProtocolError
            raise ProtocolError(
                f"protocol.phase[{seg.index}]: the end condition {cond.describe()} is "
                f"already met at the phase start (t = {t:g}, {cond.quantity} = "
                f"{start:.6g}, threshold {threshold:.6g})", t)

        def g(tk, yk):
            force, strain = self.measure(tk, yk)
            return sense * ((force if cond.quantity == "force" else strain) - threshold)
        return g

    def locate(self, t, t1, y, yd, y1):
        """The end of the step in which the condition is met, found by the secant
        (Illinois) method on the step length: the phase ends where g = 0."""
        g0, g1 = self.condition(t, y), self.condition(t1, y1)
        a, b, ga, gb = t, t1, g0, g1
        tc, yc = t1, y1
        for _ in range(60):
            tc = b - gb * (b - a) / (gb - ga)
            yc = self.step(t, tc, y, yd)
            gc = self.condition(tc, yc)
            if abs(gc) <= 1e-12 * (1 + abs(g0)) or abs(b - a) <= 1e-14 * (1 + abs(t1)):
                break
            if gc > 0:
                a, ga = tc, gc
                gb *= 0.5
            else:
                b, gb = tc, gc
                ga *= 0.5
        return tc, yc

    def measure(self, t, y):
        s = self.system
        force, *_ = s.observe(y, np.zeros(s.n), s.drive(self.seg, t))
        return force, self.strain_at(t, y)

    def strain_at(self, t, y):
        return _strain(self.system, self.seg, t, y)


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


def _strain(system, seg, t, y):
    if seg.control == "force":
        return system.sign * y[system.u_index] / system.H
    return seg.value(t)
