"""IDA on the DAE augmented by its forward sensitivities (issue 14, docs/sensitivities.md).

scikit-sundae exposes IDA, not IDAS, so the sensitivities are integrated as part of one
larger DAE, y_aug = [y, s_1, ..., s_P], with residual rows

    F(t, y, ydot)  and  F_y s_k + F_ydot s_k' + F_p_k + F_drive d(drive)/dp_k

(daetissue.dae.sensitivity).  Every block of the linear algebra is the system's own
condensed solve (daetissue.dae.condensation.CondensedSolver): a parameter costs solves
with the factorisation already set up, never a factorisation of its own.  The
sensitivities are left out of IDA's error test (absolute tolerance HUGE), as IDAS does
with errconS = False; ``error_test=True`` includes them with IDAS's scaling,
atol / |p_k|.  scikit-sundae has one weight vector for the error test and for Newton's
and GMRES's norms, so out of the error test IDA's Newton iteration does not see the
sensitivities: on tissues (the block Newton matrix) their corrections are made by
:meth:`SensitivityIDA.block_psolve` -- converged, in IDAS's weighted norm, at the
corrected y -- and GMRES passes them through (before 24 Dec they were GMRES's leftovers,
and grew without bound: docs/sensitivities.md).  With the exact Newton matrix (in the
error test, and a bar's dense LU) GMRES or the LU solves the augmented system.

At every segment start (t = 0, a phase boundary) the sensitivities are made consistent:
the states' sensitivities carry over, with the event-time term (zdot- - zdot+) dt0/dp
when the segment's start time depends on the parameters (a phase that ended on a
condition, located at a root); the positions' from the differentiated equilibrium, the
rates from the differentiated rate laws.  The drive's own dependence on the parameters
(a phase continuing from the value its predecessor left at a parameter-dependent time,
a relative threshold, ``protocol.amplitude``) enters as d(drive)/dp.
"""

import math
from types import SimpleNamespace

import numpy as np
from sksundae.ida import IDAJacTimes

from ..dae.condensation import CondensedSolver, Singular
from ..dae.drive import F_TARGET, SIZE, U_APPLIED
from ..dae.sensitivity import AMPLITUDE, SensitivityGraph, consistent_sensitivities
from ..errors import DaetissueError, SolverError
from . import _sundials
from .base import Advance
from .ida import IDA

HUGE = 1e20                 # the absolute tolerance that excludes a component from the error test
# up to this many augmented unknowns n (P + 1), IDA's dense LU on the exact augmented
# matrix (filled at its setups) replaces GMRES: no Python per Newton iteration but the
# residual (Fig. 4.7 bar, n = 2, p = 6: about 2 plain runs, in or out of the error
# test, against 3.4 for GMRES; studies/sensitivity_cost.py).  Not beyond: on a 3 x 3
# grid (n = 30, p = 1) the exact matrix's second derivatives make it 4.6 runs against
# GMRES's 2.2-3.0
DENSE_AUGMENTED = 16


def small_augmented(n: int, P: int) -> bool:
    """Whether the augmented system of n unknowns and P sensitivities is small enough,
    n (P + 1) <= DENSE_AUGMENTED, for IDA's dense LU on its exact matrix (a bar)."""
    return n * (P + 1) <= DENSE_AUGMENTED


SMALL_SYSTEM = 40           # up to this many unknowns, the block matrix is dense
NEWTON = ("block", "exact")  # Newton's matrix for the augmented DAE (see block_psolve)
KRYLOV_DIM = 10             # GMRES with the exact matrix: the block preconditioner leaves
                            # the coupling terms
PASS_THROUGH_DIM = 1        # GMRES with the block matrix: psolve's direct solve passed
                            # through in one iteration (block_psolve)
# the sensitivities' corrector (the augmented DAE's block Newton and the staggered
# method): Newton's iterations on a system linear in the sensitivities, IDA's own test
NEWTON_ITERATIONS = 4       # iterations with one matrix before one of the step's own
NEWTON_TOL = 0.33           # converged: estimated error of at most this in IDAS's weighted
                            # norm (IDA's own epcon)
RATE_MAX = 0.9              # a slower contraction is a divergence (IDA's own)
RATE_MIN = 0.01             # the smallest rate kept from one solve to the next
ROUNDING = 1e-4             # a correction this far below NEWTON_TOL is converged (IDA's own)
IDA_START_SS = 20.0         # rate / (1 - rate) assumed after a setup (IDA's own start)
FRESH_SS = 0.05             # ... after a setup at the solve's own state and cj: exact but
                            # for the factor kept within REFACTOR_TOL = 1e-2 of Kc


SENTINEL_ATOL = 1.0         # the sentinel's absolute tolerance: its weight 1 / (rtol |w| + 1)
SENTINEL_STEP = 2.0         # its correction, in GMRES's tolerances delta, where the
                            # sensitivities' correction must not be discarded
SENTINEL_MARGIN = 4.0       # ... where y's part of the correction is below this times
                            # delta in IDA's weights as estimated at the iterate (IDA's
                            # own are those of the last step's end)


class SentinelIDA:
    """scikit-sundae's IDA with one unknown more than the augmented DAE's, the block
    corrector's sentinel w (:meth:`SensitivityIDA.block_psolve`), which its callers
    never see: appended (w = 0) to the states IDA starts from, removed from the states
    it returns."""

    def __init__(self, ida):
        self.ida = ida

    def init_step(self, t, y, yp):
        return _Stripped(self.ida.init_step(t, np.append(y, 0.0), np.append(yp, 0.0)))

    def step(self, *args, **kwargs):
        return _Stripped(self.ida.step(*args, **kwargs))

    def solve(self, tspan, y, yp):
        return _Stripped(self.ida.solve(tspan, np.append(y, 0.0), np.append(yp, 0.0)))


class _Stripped:
    """IDA's result without the sentinel's column."""

    def __init__(self, sol):
        self._sol = sol
        self.y, self.yp = np.asarray(sol.y)[..., :-1], np.asarray(sol.yp)[..., :-1]

    def __getattr__(self, name):
        return getattr(self._sol, name)


def newton_columns(residual, solve, norm, X, ss):
    """Newton's iterations X <- X - solve(residual(X)) on a residual linear in the
    columns X, with IDA's convergence test ss ||delta|| <= NEWTON_TOL (ss = rate /
    (1 - rate), measured from the second iteration on, no lower than from RATE_MIN).

    Returns (X, ss, iterations, converged); not converged after NEWTON_ITERATIONS or
    at a rate above RATE_MAX (the caller sets up a matrix of its own and retries)."""
    first = None
    for m in range(NEWTON_ITERATIONS):
        delta = solve(residual(X))
        X = X - delta
        size = norm(delta, X)
        if m == 0:
            first = size
            if size <= ROUNDING * NEWTON_TOL:       # at rounding: converged
                return X, ss, 1, True
        else:
            rate = (size / first) ** (1.0 / m)
            if rate > RATE_MAX:
                return X, ss, m + 1, False
            # a rate measured down to rounding means nothing: kept no lower than
            # RATE_MIN (there is no error test to catch a correction accepted on a
            # rate too small)
            rate = max(rate, RATE_MIN)
            ss = rate / (1.0 - rate)
        if ss * size <= NEWTON_TOL:
            return X, ss, m + 1, True
    return X, ss, NEWTON_ITERATIONS, False


def stale_ss(cj, cj_setup):
    """rate / (1 - rate) of a correction by a matrix set up at cj_setup, scaled by
    2 / (1 + cj / cj_setup) as IDA scales its own, on the stiff (F_ydot) part:
    rate |1 - r| / (1 + r), r = cj / cj_setup (0 at the setup's cj)."""
    r = cj / cj_setup
    rate = abs(1.0 - r) / (1.0 + r)
    return rate / (1.0 - rate)


class SegmentSensitivities:
    """What every sensitivity integrator shares (IDA's augmented DAE, the theta-scheme's
    differentiated steps): the names, the drive's dependence on the parameters in the
    running segment, consistent sensitivities at every segment start, the event-time
    terms at a condition's root, and the output table.  A subclass calls
    :meth:`setup_sensitivities` first, :meth:`begin_sensitivities` at t = 0,
    :meth:`start` / :meth:`end` around every segment and :meth:`keep` at every output."""

    def setup_sensitivities(self, system, names):
        self.graph = SensitivityGraph(system, names)
        self.names, self.P = tuple(names), self.graph.P
        # IDAS's scaling: s_k p_k is of the size of y (1 for protocol.amplitude)
        self.param_scale = np.array([1.0 if k < 0 else abs(system.params[k]) or 1.0
                                     for k in self.graph.index])
        self.amplitude = np.array([n == AMPLITUDE for n in self.names])
        self.outputs = {}            # t -> [d force/dp (P), d mean states/dp (nz x P)]
        self.phase_ends = []         # {"phase", "t", "d(t)/d(name)"...} at every condition
        self.prev = None             # the last segment's end, for the next start
        self.coef = np.zeros((4, self.P))   # the drive's sensitivity in the running segment
        self.coef_any = False
        self.segment = None
        self.zero_drive = np.zeros((SIZE, self.P))
        self.final = None            # (S, Sd, dd) where the last segment ended

    def begin_sensitivities(self, t, y, yd, drive):
        """The sensitivities at t = 0 (zero for the states, the positions' consistent)."""
        self.drive = drive
        self.segment = drive.segment
        self.set_segment(SimpleNamespace(segment=drive.segment), np.zeros(self.P),
                         np.zeros(self.P))
        S, _ = self.consistent(t, y, yd, np.zeros((self.system.n - self.system.n_x, self.P)))
        self.keep(t, y, yd, S)

    def sensitivity_norm(self, delta, S):
        """IDAS's weighted RMS norm of a correction (n x P): weights 1 / (rtol |S| +
        atol / |p_k|)."""
        rtol, atol = self.tolerances
        weights = rtol * np.abs(S) + atol / self.param_scale[None, :]
        return float(np.sqrt(np.mean((delta / weights) ** 2)))

    def drive_sensitivity(self, t):
        """d(drive)/dp at t in the running segment, (3, P)."""
        seg, c = self.segment, self.coef
        if seg is None or not self.coef_any:
            return self.zero_drive
        out = np.zeros((SIZE, self.P))
        phase = seg.omega * (t - seg.phase_t0)
        value = c[0] + c[1] * (t - seg.t0) + c[2] * math.cos(phase) + c[3] * math.sin(phase)
        out[F_TARGET if self.drive.force else U_APPLIED] = self.drive.scale * value
        return out

    def set_segment(self, run, dt0, dv0):
        """The coefficients of d(value)/dp = c0 + c1 (t - t0) + c2 cos + c3 sin in a
        segment started at a time t0 with d(t0)/dp = dt0, at a value with
        d(value0)/dp = dv0 (value(t) = value0 + rate (t - t0) + a sin(w (t - t_phase)))."""
        seg = self.segment = run.segment
        phase = self.system.scene.protocol.phases[seg.index]
        c = np.zeros((4, self.P))
        duration = phase.duration if phase.target is not None else None
        dphase = dt0 if phase.oscillation_t0 is None else 0.0
        c[0] = dv0 - seg.rate * dt0
        c[1] = -dv0 / duration if duration else 0.0
        c[2] = -seg.amplitude * seg.omega * dphase
        # protocol.amplitude scales the table's values: d(value)/da = value
        amp = self.amplitude
        c[:, amp] = np.array([[seg.value0], [seg.rate], [0.0], [seg.amplitude]])
        self.coef, self.coef_any = c, bool(c.any())

    def quantity(self, kind, t, y, yd, S):
        """The controlled or conditioned quantity's sensitivity at fixed t and its time
        derivative: (d q/dp (P,), dq/dt) for q = "force" or "strain"."""
        s, drive = self.system, self.drive
        if kind == "force":
            vector = drive.at(t)
            return (self.graph.force(y, yd, vector, S, self.drive_sensitivity(t)),
                    self.graph.force_rate(y, yd, vector, drive.rate(t)))
        if drive.force:
            u = s.layout.u_index
            return s.sign * S[u] / s.H, s.sign * yd[u] / s.H
        return (self.drive_sensitivity(t)[U_APPLIED] / drive.scale,
                drive.segment.value_rate(t))

    # -- consistent sensitivities ----------------------------------------------------------
    def consistent(self, t, y, yd, Sz):
        """(S, Sd) consistent at (t, y, ydot) for the states' sensitivities Sz
        (daetissue.dae.sensitivity.consistent_sensitivities), with the positions' rates
        from the time derivative of the differentiated equilibrium (central differences
        along the solution: they only start IDA's predictor)."""
        g, nx = self.graph, self.system.n_x
        S, Sd, lu = consistent_sensitivities(self.system, g, y, yd, self.drive.at(t),
                                             self.drive_sensitivity(t), Sz)
        if nx:
            h = 1e-6 * max(self.segment.t1 - self.segment.t0, 1e-3)
            zero = np.zeros_like(S)
            G = [g.residual(y + e * h * yd, yd, self.drive.at(t + e * h), S + e * h * Sd,
                            zero, self.drive_sensitivity(t + e * h))[:nx] for e in (1, -1)]
            Sd[:nx] = -lu.solve((G[0] - G[1]) / (2 * h))
        return S, Sd

    def start(self, run, t, y, yd):
        """Consistent (S, Sd) at the start of ``run``, and the drive's and the
        condition's dependence on the parameters there."""
        s, P, nx = self.system, self.P, self.system.n_x
        prev = self.prev
        self.drive = run.drive
        phase = s.scene.protocol.phases[run.segment.index]
        if prev is None:
            dt0, dv0, Sz = np.zeros(P), np.zeros(P), np.zeros((s.n - nx, P))
        else:
            dt0 = prev["dt_end"]
            # the states are continuous in time: z(t0(p), p) from both sides
            Sz = prev["S"][nx:] + (prev["yd"][nx:] - yd[nx:])[:, None] * dt0[None, :]
            dv0 = np.zeros(P)
            if phase.value is None:      # continues from the value its predecessor left
                dv0 = prev["q"][run.segment.control]
        self.set_segment(run, dt0, dv0)
        S, Sd = self.consistent(t, y, yd, Sz)
        cond, self.dthreshold = run.segment.condition, np.zeros(P)
        if cond is not None and cond.relative:
            dq, rate = self.quantity(cond.quantity, t, y, yd, S)
            self.dthreshold = cond.threshold * (dq + rate * dt0)
        self.dt0 = dt0
        return S, Sd

    def end(self, run, t, y, yd, S, ended):
        """What the next segment needs: d(t_end)/dp (the event-time term at a condition's
        root), and both quantities' total derivatives there."""
        seg, phase = run.segment, self.system.scene.protocol.phases[run.segment.index]
        if ended:
            cond = seg.condition
            dq, rate = self.quantity(cond.quantity, t, y, yd, S)
            dt_end = -(dq - self.dthreshold) / rate
            self.phase_ends.append({"phase": seg.index, "t": t, **{
                f"d(t)/d({name})": float(v) for name, v in zip(self.names, dt_end)}})
        elif phase.duration is not None and seg.t0 + phase.duration < \
                self.system.scene.protocol.end:
            dt_end = self.dt0                 # t1 = t0 + duration
        else:
            dt_end = np.zeros(self.P)         # the protocol's end: a fixed time
        q = {}
        for kind in ("force", "strain"):
            dq, rate = self.quantity(kind, t, y, yd, S)
            q[kind] = dq + rate * dt_end
        self.prev = {"S": S, "yd": yd, "dt_end": dt_end, "q": q}

    def keep(self, t, y, yd, S):
        """The output sensitivities at t: force, then the mean of every state."""
        dforce = self.graph.force(y, yd, self.drive.at(t), S, self.drive_sensitivity(t))
        self.outputs[float(t)] = np.concatenate([dforce, self.graph.means(S).ravel()])

    def keep_many(self, ts, Y, YD, drives, S, dd):
        """The output sensitivities at many times by one batched evaluation: rows of
        Y, YD, drives (k, 3), S (k, n P: column k's n entries after each other, as
        integrated) and dd (k, 3 P)."""
        s, P, k = self.system, self.P, len(ts)
        dforce = self.graph.force_many(Y, YD, drives, S, dd)
        means = (S.reshape(k, P, s.n)[:, :, s.n_x:].reshape(k, P, s.nb, s.nz)
                 .mean(axis=2).transpose(0, 2, 1).reshape(k, -1) if s.nb
                 else np.zeros((k, s.nz * P)))
        for t, row in zip(ts, np.hstack([dforce, means])):
            self.outputs[float(t)] = row

    def table(self, times):
        """{name: {"force": array, "mean_<state>": array}} over ``times`` (NaN where
        no sensitivity was kept)."""
        P, states = self.P, self.system.law.states
        missing = np.full(P * (1 + len(states)), np.nan)
        get = self.outputs.get
        rows = np.array([get(float(t), missing) for t in times]).reshape(
            len(times), 1 + len(states), P)
        return {name: {"force": rows[:, 0, k].copy(),
                       **{f"mean_{st}": rows[:, 1 + j, k].copy()
                          for j, st in enumerate(states)}}
                for k, name in enumerate(self.names)}


class SensitivityIDA(SegmentSensitivities, IDA):
    """:class:`~daetissue.solvers.ida.IDA` with the forward sensitivities of ``names``.

    Parameters
    ----------
    system : daetissue.dae.system.System
    recorder : the run's recorder
    names : sequence of str
        Dotted scene keys: ``law.k``, ``law.branch[1].gamma``, ``protocol.amplitude``.
    error_test : bool, optional
        Include the sensitivities in IDA's local error test (IDAS's errconS); default
        False (IDAS's default too): IDA's steps are those of the run without them.
    newton : {"block", "exact"}, optional
        Newton's matrix: block diagonal with the system's own iteration matrix in every
        block (IDAS's simultaneous corrector, its sensitivities converged at every
        Newton iteration by :meth:`block_psolve`; the default out of the error test on
        tissues), or the exact augmented Jacobian (its products by CasADi's second
        derivatives; the default in the error test and on small systems,
        n (P + 1) <= DENSE_AUGMENTED, where IDA's dense LU factorises it).
    **options
        IDA's options (rtol, atol, max_steps, switching, profile); the linear solver is
        the dense LU of the augmented matrix for small systems, GMRES (with the block
        preconditioner, or passing block_psolve's correction through) otherwise.
    """

    def __init__(self, system, recorder, names, error_test=None, newton=None,
                 **options):
        if options.get("switching") == "exact" and system.nsw:
            raise DaetissueError("sensitivities with switching 'exact' are not supported "
                                 "yet: use 'continuous' or 'recorded'")
        options.pop("linear_solver", None)
        self.setup_sensitivities(system, names)
        small = small_augmented(system.n, self.P)
        self.error_test = bool(error_test)
        # in the error test the sensitivities are in Newton's convergence test too, which
        # the block matrix with GMRES's corrections failed at every step on an 8 x 8
        # grid; block_psolve's converge there (24 Dec, 4 x 4 grid, p = 2: 1394 steps,
        # 1.04 s, against the exact matrix's 1166 steps, 1.05 s): the exact matrix stays
        # the default there, and on small systems, whose dense LU of it costs less
        # than GMRES's Python
        newton = newton or ("exact" if self.error_test or small else "block")
        if newton not in NEWTON:
            raise DaetissueError(f"newton {newton!r}: one of {', '.join(NEWTON)}")
        self.newton = newton
        # the dense LU needs the exact matrix: with the block one, setups at a cj up to
        # 40-67% off IDA's (its dense solve rescales instead) leave the sensitivities
        # unconverged out of the error test (measured: 2e-5 relative on the porous bar
        # at rtol 1e-9, against 5e-7 with GMRES, whose J v has the current cj)
        self.dense_augmented = small and self.newton == "exact"
        if self.newton == "exact" and not self.error_test and not self.dense_augmented:
            # GMRES's norm sees y only out of the error test: the sensitivities' part
            # of its solution would be unchecked (the 24 Dec bug, docs/sensitivities.md)
            raise DaetissueError("newton 'exact' out of the error test needs IDA's dense "
                                 "LU (n (P + 1) <= 16): GMRES's norm does not see the "
                                 "sensitivities; use newton 'block' or the error test")
        # the block Newton matrix of a small system as dense arrays (GMRES's J v and
        # psolve: one small product each, instead of sparse and condensed solves)
        self.small = system.n <= SMALL_SYSTEM and self.newton == "block"
        # the block corrector's sentinel unknown after the augmented ones (block_psolve)
        self.sentinel = self.newton == "block" and not self.dense_augmented
        super().__init__(system, recorder, linear_solver="dense" if self.dense_augmented
                         else "condensed", **options)
        self.ss = IDA_START_SS      # the block corrector's rate / (1 - rate) (block_psolve)
        self._krylov = False        # a product of _pass_through is GMRES's next solve
        self._pending = None        # (size, t) of block_psolve's correction until applied
        self.stats.update(sensitivities=self.P, sensitivity_error_test=self.error_test,
                          sensitivity_phase_ends=self.phase_ends,   # grows as it runs
                          sensitivity_method="augmented", sensitivity_iterations=0,
                          sensitivity_setups=0, sensitivity_sentinel=0)

    # -- the augmented callbacks --------------------------------------------------------
    def _make_solver(self, rtol, atol, roots, first_step=0.0):
        solver = super()._make_solver(rtol, atol, roots, first_step)
        return SentinelIDA(solver) if self.sentinel else solver

    def wrap_callbacks(self, resfn, eventsfn):
        n, graph, this = self.system.n, self.graph, self
        R = graph.residual_eval
        r_y, r_yd, r_drive = R.input("y"), R.input("yd"), R.input("drive")
        r_S, r_Sd, r_dd = R.input("S"), R.input("Sd"), R.input("dd")
        r_out, r_trigger = R.outputs[0], R.trigger

        if self.newton == "block" and not self.dense_augmented:
            # the block corrector makes the sensitivities' corrections itself, from
            # their residual at the corrected y (block_psolve): IDA reads their rows
            # of its residual nowhere else, so they are not evaluated

            def block(t, y, yp, res):
                resfn(t, y[:n], yp[:n], res[:n])
                res[n:] = 0.0

            return block, self._events(eventsfn)

        def augmented(t, y, yp, res):
            resfn(t, y[:n], yp[:n], res[:n])
            r_y[:] = y[:n]
            r_yd[:] = yp[:n]
            this.drive.fill(r_drive, t)
            r_S[:] = y[n:]
            r_Sd[:] = yp[n:]
            r_dd[:] = this.drive_sensitivity(t).T.ravel()
            r_trigger()
            res[n:] = r_out

        return augmented, self._events(eventsfn)

    def _events(self, eventsfn):
        """The system's root functions on the augmented unknowns."""
        n = self.system.n

        def events(t, y, yp, ev):
            eventsfn(t, y[:n], yp[:n], ev)

        events.terminal, events.direction = eventsfn.terminal, eventsfn.direction
        return events

    def solver_options(self, options):
        n = self.system.n
        rtol, atol = self.tolerances
        if self.error_test:    # IDAS's default scaling: s_k p_k is of the size of y
            atol_s = np.repeat(atol / self.param_scale, n)
        else:
            atol_s = np.full(n * self.P, HUGE)
        sentinel = [SENTINEL_ATOL] if self.sentinel else []
        options = {**options, "atol": np.concatenate([np.full(n, atol), atol_s, sentinel]),
                   "algebraic_idx": None}
        if self.dense_augmented:
            return {**options, "jacfn": self.dense_jacobian()}
        if self.newton == "exact":
            return {**options, "krylov_dim": KRYLOV_DIM,
                    "jactimes": IDAJacTimes(None, self.exact_jtimes())}
        return {**options, "krylov_dim": PASS_THROUGH_DIM,
                "jactimes": IDAJacTimes(None, self._pass_through)}

    def dense_jacobian(self):
        """IDA's dense Jacobian callback for the augmented system: the exact matrix
        (``newton = "exact"``) or the system's own matrix in every diagonal block."""
        s, n, blocks, this = self.system, self.system.n, self.P + 1, self
        if self.newton == "exact":
            J = self.graph.augmented_jacobian_eval
            size = n * blocks
        else:
            J = s.jacobian_eval
            rows = np.concatenate([s.pattern_rows + k * n for k in range(blocks)])
            cols = np.concatenate([s.pattern_cols + k * n for k in range(blocks)])
        j_y, j_yd, j_drive, j_cj = J.input("y"), J.input("yd"), J.input("drive"), J.input("cj")
        j_out, j_trigger = J.outputs[0], J.trigger
        exact = self.newton == "exact"
        if exact:
            j_S, j_Sd, j_dd = J.input("S"), J.input("Sd"), J.input("dd")

        def jacfn(t, y, yp, res, cj, JJ):
            j_y[:] = y[:n]
            j_yd[:] = yp[:n]
            this.drive.fill(j_drive, t)
            j_cj[0] = cj
            if exact:
                j_S[:] = y[n:]
                j_Sd[:] = yp[n:]
                j_dd[:] = this.drive_sensitivity(t).T.ravel()
                j_trigger()
                JJ[:, :] = j_out.reshape(size, size).T
            else:
                j_trigger()
                JJ[rows, cols] = np.tile(j_out, blocks)

        return jacfn

    def exact_jtimes(self):
        """J_aug v, exactly: CasADi's forward derivatives of the augmented residual
        (with the second derivatives of F in the coupling of s_k to y)."""
        n = self.system.n
        J = self.graph.jtimes_eval
        j_y, j_yd, j_drive, j_cj = J.input("y"), J.input("yd"), J.input("drive"), J.input("cj")
        j_S, j_Sd, j_dd, j_v = J.input("S"), J.input("Sd"), J.input("dd"), J.input("v")
        j_out, j_trigger = J.outputs[0], J.trigger
        this = self

        def jtimes(t, y, yp, res, v, Jv, cj):
            j_y[:] = y[:n]
            j_yd[:] = yp[:n]
            this.drive.fill(j_drive, t)
            j_S[:] = y[n:]
            j_Sd[:] = yp[n:]
            j_dd[:] = this.drive_sensitivity(t).T.ravel()
            j_v[:] = v
            j_cj[0] = cj
            j_trigger()
            Jv[:] = j_out

        return jtimes

    def _condensed_preconditioner(self, setups):
        """Block diagonal: the system's own solve (condensed, or the dense inverse of a
        small system) for y and for every s_k; with the block matrix, the corrector of
        :meth:`block_psolve` behind it."""
        solver = self.condensed = CondensedSolver(self.system)
        drive, n, blocks = np.zeros(SIZE), self.system.n, self.P + 1
        s, parts, dense = self.system, self.graph.jacobian_parts_eval, {}

        def setup_at(t, y, yp, cj):
            """The system's matrix F_y + cj F_ydot at (t, y, yp), ready to solve."""
            self.drive.fill(drive, t)
            if not self.small:
                solver.setup(y, yp, drive, cj)
                return
            J0, Jd = parts(y=y, yd=yp, drive=drive)
            M = s.matrix(J0.copy()).toarray() + cj * s.matrix(Jd.copy()).toarray()
            try:                    # dense n x n: the inverse's product, transposed
                dense["inverse"] = np.linalg.inv(M).T.copy()
            except np.linalg.LinAlgError:
                raise Singular("the iteration matrix is singular (the DAE is "
                               "leaving index 1)") from None
            dense["cj"] = cj

        def solve(R):
            """The columns R (n, m) solved with the matrix of the last setup."""
            if self.small:
                return (R.T @ dense["inverse"]).T
            return solve_columns(solver, R)

        def psetup(t, y, yp, res, cj):
            setup_at(t, y[:n], yp[:n], cj)
            self.ss = IDA_START_SS              # a new matrix: its rate unknown
            setups[0] += 1

        if self.newton == "block":
            cj_of = (lambda: dense["cj"]) if self.small else (lambda: solver.cj)
            return _sundials.preconditioner(psetup, self.block_psolve(setup_at, solve,
                                                                      cj_of))

        def psolve(t, y, yp, res, rvec, zvec, cj, delta):
            zvec[:] = solve(rvec.reshape(blocks, n).T).T.ravel()

        return _sundials.preconditioner(psetup, psolve)

    def _pass_through(self, t, y, yp, res, v, Jv, cj):
        """GMRES's product with the block corrector: the identity, as block_psolve's
        on what it returns (GMRES's one Krylov vector then is its solve's own)."""
        Jv[:] = v
        self._krylov = True

    def block_psolve(self, setup_at, solve, cj_of):
        """IDA's psolve for the block Newton matrix: the whole Newton correction, made
        here, which GMRES passes through in one iteration.

        The sensitivities are out of IDA's norms (their weights vanish, HUGE), so
        GMRES stops when y's part is solved and Newton when y's corrections are small:
        before 24 Dec their corrections were whatever GMRES's Krylov combination
        fitted to y's left, one per step (IDA's Newton converges y in one iteration),
        and on a 5 x 5 porous grid with six parameters they grew to 1e7 times their
        size (docs/sensitivities.md, "24 Dec").  Now, on the right-hand side (IDA's
        residual): y's correction is the system's solve, scaled by 2 / (1 + cj /
        cj_setup) as IDA scales its direct solves (modified Newton, as the plain
        condensed run with the preconditioner's product); the sensitivities'
        correction is their own corrector at the corrected y, converged in IDAS's
        weighted norm by :func:`newton_columns` with the same solve (a setup of its
        own at this state and cj where that is slow), or refused.  The product is the
        identity and so is this solve on the vector it returns, so GMRES's one Krylov
        vector is this correction, returned unchanged (P^-1 P = I).

        GMRES still returns zero where y's part is below its tolerance delta (its norm
        sees y and the sentinel w only): where the sensitivities' correction matters
        there, w takes a correction of SENTINEL_STEP delta in its weight.  w's residual
        is 0 and it is otherwise never corrected, so it follows IDA's predictor (its
        history a polynomial: nothing in the error test or Newton's norm); it restarts
        from 0 at every initialisation."""
        n, P, graph, this = self.system.n, self.P, self.graph, self
        stats, m = self.stats, self.system.n * (self.P + 1)     # m: the sentinel's index
        rtol, atol = self.tolerances

        def psolve(t, y, yp, res, rvec, zvec, cj, delta):
            if not this._krylov:
                this.check_discarded(t)
            if np.array_equal(rvec[:n], -res[:n]):
                sign = 1.0                      # J x = -F: y <- y + x
            elif np.array_equal(rvec[:n], res[:n]):
                sign = -1.0                     # J x = F: y <- y - x
            elif this._krylov:                  # GMRES's Krylov vector: P^-1 P v = v
                this._krylov, this._pending = False, None   # the correction applied
                zvec[:] = rvec
                return
            else:                               # not a vector this corrector knows
                raise SolverError("the sensitivities' block corrector was asked to solve "
                                  "neither IDA's residual nor GMRES's product", t)
            scale = 2.0 / (1.0 + cj / cj_of())
            zvec[:n] = scale * solve(rvec[:n, None])[:, 0]
            dy = sign * zvec[:n]
            y1, yp1 = y[:n] + dy, yp[:n] + cj * dy
            S0, Sd0 = y[n:m].reshape(P, n).T, yp[n:m].reshape(P, n).T
            vector, dd = this.drive.at(t), this.drive_sensitivity(t)

            def residual(X):
                return graph.residual(y1, yp1, vector, X, Sd0 + cj * (X - S0), dd)

            ss = max(this.ss, stale_ss(cj, cj_of()))
            X, ss, its, converged = newton_columns(
                residual, lambda R: scale * solve(R), this.sensitivity_norm, S0, ss)
            stats["sensitivity_iterations"] += its
            if not converged:                   # a matrix of this state and cj
                setup_at(t, y1, yp1, cj)
                stats["sensitivity_setups"] += 1
                X, ss, its, converged = newton_columns(residual, solve,
                                                       this.sensitivity_norm, X, FRESH_SS)
                stats["sensitivity_iterations"] += its
                if not converged:
                    raise SolverError(f"the sensitivities' corrector did not converge "
                                      f"at t = {t:.10g}", t)
            this.ss = ss
            zvec[n:m] = (sign * (X - S0)).T.ravel()
            size = this.sensitivity_norm(X - S0, X)
            # the sentinel w (residual 0) is left as IDA predicts it (its history a
            # polynomial, nothing in IDA's error test or Newton's norm), but where the
            # sensitivities' correction matters (above NEWTON_TOL, where IDAS's own
            # test would iterate on) and y's part may be below GMRES's tolerance: then
            # a correction of SENTINEL_STEP delta in its weight, so that GMRES, whose
            # norm sees y and w only, cannot return zero
            w, dw = y[m], 0.0
            if size > NEWTON_TOL and np.linalg.norm(zvec[:n] / (rtol * np.abs(y1) + atol)) \
                    <= SENTINEL_MARGIN * delta:
                dw = SENTINEL_STEP * delta * (rtol * abs(w) + SENTINEL_ATOL)
                stats["sensitivity_sentinel"] += 1
            zvec[m] = sign * dw
            this._pending = (size, t)

        return psolve

    def check_discarded(self, t):
        """Refuse where GMRES discarded a sensitivities' correction that mattered.

        GMRES returns zero, without a Krylov vector, where y's part of psolve's
        correction is below its tolerance (y converged at the iterate): the
        sensitivities keep the iterate's values.  Without the sentinel, on the 5 x 5
        grid with six parameters: 1.6% of the corrections, at most 0.27 in IDAS's
        norm (below NEWTON_TOL: IDAS's own test would accept them), but 95.7 once on
        the tests' 12-cell tissue at rtol 1e-9.  The sentinel prevents those above
        NEWTON_TOL; should one be discarded all the same, the run fails in one line."""
        pending = self._pending
        self._pending = None
        if pending is not None and pending[0] > NEWTON_TOL:
            raise SolverError(f"the sensitivities' correction at t = {pending[1]:.10g} "
                              f"(IDAS's weighted norm {pending[0]:.3g}) was discarded by "
                              f"GMRES, y being converged: use sensitivity_method "
                              f"'staggered' or the error test", pending[1])

    def begin(self, t, y, yd, drive):
        super().begin(t, y, yd, drive)
        self.begin_sensitivities(t, y, yd, drive)

    # -- the contract -----------------------------------------------------------------------
    def advance(self, run, t, y, yd, targets):
        n, P = self.system.n, self.P
        S, Sd = self.start(run, t, y, yd)
        stop = super().advance(run, t, np.concatenate([y, S.T.ravel()]),
                               np.concatenate([yd, Sd.T.ravel()]), targets)
        self.check_discarded(stop.t)            # the segment's last step's
        y1, yd1 = stop.y[:n].copy(), stop.yd[:n].copy()
        S1 = stop.y[n:].reshape(P, n).T.copy()
        self.final = (S1, stop.yd[n:].reshape(P, n).T.copy(),
                      self.drive_sensitivity(stop.t).copy())
        self.keep(stop.t, y1, yd1, S1)
        self.end(run, stop.t, y1, yd1, S1, stop.ended)
        return Advance(stop.t, y1, yd1, stop.ended)

    def record(self, t, y, yd):
        n = self.system.n
        self.keep(t, y[:n], yd[:n], y[n:].reshape(self.P, n).T)
        super().record(t, y[:n], yd[:n])

    def record_many(self, ts, Y, YD, drives):
        """A chunk's outputs (``solve``'s C loop), their sensitivities by one batched
        evaluation."""
        n, P = self.system.n, self.P
        dd = np.array([self.drive_sensitivity(t).T.ravel() for t in ts]) \
            if self.coef_any else np.zeros((len(ts), SIZE * P))
        self.keep_many(ts, Y[:, :n], YD[:, :n], drives, Y[:, n:], dd)
        super().record_many(ts, Y[:, :n], YD[:, :n], drives)

    def system_part(self, Y):
        return Y[:, :self.system.n]

    # -- the base class's views of the state ------------------------------------------------
    def smallest_margin(self, t, y, yd):
        n = self.system.n
        return super().smallest_margin(t, y[:n], yd[:n])

    def domain_message(self, y, yd, t):
        n = self.system.n
        return super().domain_message(y[:n], yd[:n], t)

    def failure_message(self, sol, t):
        n = self.system.n
        return super().failure_message(SimpleNamespace(
            status=sol.status, message=sol.message, y=np.asarray(sol.y)[:n]), t)


def per_bar_columns(M, V):
    """M_b V_b for every bar b and column: M (rows, k, nb) bars last, V (k, nb, m);
    returns (rows, nb, m).  A sum over the small inner size k (the states or the
    dimension): 3-4x faster than einsum's generic loop on a 20 x 20 grid."""
    out = M[:, 0, :, None] * V[0][None]
    for j in range(1, M.shape[1]):
        out += M[:, j, :, None] * V[j][None]
    return out


def solve_columns(solver, R):
    """CondensedSolver.solve for the columns of R (n, m) at once: the per-bar products
    for all right-hand sides in one pass, one triangular solve with m columns (one
    column at a time costs ~100 us of Python per column on a small system)."""
    s = solver.system
    L, nx, nb, nz, dim = s.layout, s.n_x, s.nb, s.nz, s.dim
    m = R.shape[1]
    if nz == 0:
        v = np.zeros((0, nb, m))
        coupled = np.zeros((nb * dim, m))
    else:
        v = per_bar_columns(solver.Wz, R[nx:].reshape(nb, nz, m).transpose(1, 0, 2))
        coupled = per_bar_columns(solver.Gz, v).transpose(1, 0, 2).reshape(nb * dim, m)
    rhs = solver.condensation.reduce(R[:nx], coupled, solver.u_scale)
    dx = solver.lu.solve(rhs) if nx else np.zeros((0, m))
    if nz == 0:
        return dx
    ext = np.vstack([dx, np.zeros((1, m))])      # index -1: a prescribed coordinate
    moved = (ext[L.gj] - ext[L.gi]).transpose(1, 0, 2)               # (dim, nb, m)
    dz = v - per_bar_columns(solver.Wx, moved) if dim else v
    return np.vstack([dx, dz.transpose(1, 0, 2).reshape(nb * nz, m)])
