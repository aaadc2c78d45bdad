"""Forward sensitivities on IDA's own steps, staggered (issue 14, docs/sensitivities.md).

IDA integrates the DAE alone -- the same integration as a run without sensitivities on
the condensed path -- and after every internal step it accepts, the sensitivities are
advanced to that step by the backward-differentiation formula on the steps taken so
far (IDAS's staggered corrector, out of the error test):

    F_y s_k + F_ydot s_k' + F_p_k + F_drive d(drive)/dp_k = 0  at t_n,
    s_k'(t_n) = sum_j a_j s_k(t_{n-j})   (the derivative at t_n of the polynomial
                                          through the last q + 1 nodes, j = 0..q)

a linear system in s_k(t_n) with the matrix F_y + a_0 F_ydot: the system's own
iteration matrix, solved by a few Newton iterations with IDA's own condensed solve
(daetissue.dae.condensation.CondensedSolver, set up at IDA's cj, or at the step's own
state and a_0 when the kept matrix converges slowly) -- no parameter costs a
factorisation of its own, and all parameters' columns are solved in one pass
(:func:`~daetissue.solvers.sensitivity.solve_columns`), and a residual of the
sensitivities per iteration, against the augmented DAE's residuals and block solves
in every GMRES iteration (daetissue.solvers.sensitivity.SensitivityIDA).  The order q
is IDA's own on that step, read off the cj of its last Newton iteration (its leading
coefficient, sum_{j<=q} 1 / (t_n - t_{n-j}) on its steps), so that the formula is
the one whose stability IDA's own order selection looks after.  Outputs between two
steps take the polynomial through the last nodes.

Used for tissues out of the error test without root functions (no phase conditions,
no recorded or exact switching): a root's return would need the sensitivities at the
root before the step's end is known.  The rest (the error test, root functions, small
systems) is the augmented DAE's.
"""

import numpy as np

from ..errors import DaetissueError, SolverError
from .base import Advance
from .ida import IDA
from .sensitivity import (FRESH_SS, IDA_START_SS, SegmentSensitivities, SensitivityIDA,
                          newton_columns, solve_columns)
from .casadi_sensitivity import CompiledSensitivityIDA

MAX_ORDER = 5               # IDA's own maximum BDF order
# the corrector's constants (NEWTON_TOL, RATE_MIN, IDA_START_SS, FRESH_SS, ...) are the
# augmented DAE's block corrector's too: daetissue.solvers.sensitivity
RESETUP_SS = 0.1            # a setup of the step's own when the kept rate is slower
                            # (rate 0.09): a fresh matrix converges in one iteration where
                            # a kept one at rate 0.2 needs three (iterations per step:
                            # ``sensitivity_iterations`` in studies/sensitivity_cost.py)
STAGGERED_FROM = 390        # unknowns (an 8 x 8 grid): below, the default is the augmented
                            # DAE, cheaper there since its corrector converges the
                            # sensitivities (CPU over the plain run, p = 1/2/6, augmented
                            # against staggered: 5 x 5 grid, 126 unknowns, 3.03/3.71/4.44
                            # against 4.31/5.23/5.01; 8 x 8, 390, 1.38/1.89/2.78 against
                            # 1.25/1.50/2.41; the 300-cell monolayer, 2176, p = 2 2.62
                            # against 2.27; studies/sensitivity_cost.py --corrector,
                            # docs/sensitivities.md)


def _products(nodes, t):
    """(prod_{m != j} (t - nodes_m), prod_{m != j} (nodes_j - nodes_m)) for every j."""
    n = np.asarray(nodes, float)
    off = ~np.eye(n.size, dtype=bool)
    num = np.where(off, t - n[None, :], 1.0).prod(axis=1)
    den = np.where(off, n[:, None] - n[None, :], 1.0).prod(axis=1)
    return num, den


def derivative_weights(nodes):
    """a_j with p'(nodes[0]) = sum_j a_j p(nodes[j]) for the polynomial p through the
    nodes (distinct times, the new one first): a_0 = sum_{m > 0} 1 / (t_0 - t_m), and
    for j > 0 l_j'(t_0) = prod_{m != 0, j} (t_0 - t_m) / prod_{m != j} (t_j - t_m)."""
    t = np.asarray(nodes, float)
    d = t[0] - t[1:]
    _, den = _products(t, t[0])
    return np.concatenate([[np.sum(1.0 / d)], np.prod(d) / d / den[1:]])


def value_weights(nodes, t):
    """w_j with p(t) = sum_j w_j p(nodes[j]) (Lagrange's basis at t)."""
    num, den = _products(nodes, t)
    return num / den


def slope_weights(nodes, t):
    """w_j with p'(t) = sum_j w_j p(nodes[j]): l_j'(t) = sum_{m != j}
    prod_{k != j, m} (t - n_k) / prod_{m != j} (n_j - n_m)."""
    n = np.asarray(nodes, float)
    _, den = _products(n, t)
    w = np.zeros(n.size)
    for j in range(n.size):
        others = np.delete(n, j)
        for m in range(others.size):
            w[j] += np.prod(t - np.delete(others, m))
    return w / den


class StaggeredSensitivityIDA(SegmentSensitivities, IDA):
    """IDA on the DAE, the forward sensitivities of ``names`` advanced after each of its
    steps (see the module docstring).

    Parameters
    ----------
    system : daetissue.dae.system.System
    recorder : the run's recorder
    names : sequence of str
        Dotted scene keys (as :class:`~daetissue.solvers.sensitivity.SensitivityIDA`).
    **options
        IDA's options (rtol, atol, max_steps, switching, profile); the linear solver
        is the condensed path, whose solve the sensitivities share.
    """

    def __init__(self, system, recorder, names, **options):
        options.pop("linear_solver", None)
        self.setup_sensitivities(system, names)
        super().__init__(system, recorder, linear_solver="condensed", **options)
        if self.watching:
            raise SolverError("staggered sensitivities need a run without root "
                              "functions (use SensitivityIDA)", 0.0)
        self.one_step = True
        # rate / (1 - rate) of the condensed solve's matrix, and the solver's setup
        # count it belongs to (a setup of IDA's since: a new matrix, its rate unknown)
        self.ss, self.ss_setup = IDA_START_SS, self.condensed.setups
        self.nodes, self.values = [], []              # newest first
        self.stats.update(sensitivities=self.P, sensitivity_error_test=False,
                          sensitivity_phase_ends=self.phase_ends,
                          sensitivity_method="staggered", sensitivity_iterations=0,
                          sensitivity_setups=0)

    def begin(self, t, y, yd, drive):
        super().begin(t, y, yd, drive)
        self.begin_sensitivities(t, y, yd, drive)

    # -- the contract -----------------------------------------------------------------------
    def advance(self, run, t, y, yd, targets):
        S, Sd = self.start(run, t, y, yd)
        self.nodes, self.values = [float(t)], [S]
        self.slope0 = Sd
        self.pending = []
        try:
            stop = super().advance(run, t, y, yd, targets)
        finally:                        # a failure keeps the outputs recorded before it
            self.keep_pending()
        S1, Sd1 = self.at(stop.t), self.slope_at(stop.t)
        self.final = (S1, Sd1, self.drive_sensitivity(stop.t).copy())
        self.keep(stop.t, stop.y, stop.yd, S1)
        self.end(run, stop.t, stop.y, stop.yd, S1, stop.ended)
        return Advance(stop.t, stop.y, stop.yd, stop.ended)

    def record(self, t, y, yd):
        self.pending.append((float(t), y, yd, self.drive.at(t).copy(),
                             self.at(t).T.ravel(), self.drive_sensitivity(t).T.ravel()))
        super().record(t, y, yd)

    def keep_pending(self):
        """The outputs' sensitivities of the segment so far, by one batched evaluation
        of d(force)/dp (one call per output costs 1.4 ms on the 300-cell monolayer)."""
        if not self.pending:
            return
        rows = [np.array(v) for v in zip(*self.pending)]
        self.pending = []
        self.keep_many(*rows)

    # -- the staggered step ---------------------------------------------------------------
    def order(self, t):
        """IDA's BDF order on its step to t: the q whose leading coefficient
        sum_{j <= q} 1 / (t - t_{n-j}) on the nodes is nearest IDA's last cj (its
        alpha_s / h, the same sum on its own steps; 1 at a segment's first step)."""
        cj = getattr(self, "last_cj", None)
        q_max = min(len(self.nodes), MAX_ORDER)
        if cj is None or q_max == 1:
            return 1
        lead = np.cumsum(1.0 / (t - np.asarray(self.nodes[:q_max])))
        return int(np.argmin(np.abs(lead - cj))) + 1

    def accepted(self, t, y, yd):
        """IDA accepted a step to t: the sensitivities there, by the BDF formula of
        :meth:`order` and Newton's iterations with the condensed solve."""
        if t <= self.nodes[0]:
            return
        q = self.order(t)
        nodes = [t] + self.nodes[:q]
        a = derivative_weights(nodes)
        old = self.values[:q]
        base = sum(a[j + 1] * old[j] for j in range(q))
        # the predictor: the polynomial through the last nodes (one more than the order
        # where there are, for a predictor of the corrector's order)
        S = self.through(q + 1, t, value_weights)
        S = self.correct(t, y, yd, S, a[0], base)
        self.nodes.insert(0, float(t))
        self.values.insert(0, S)
        del self.nodes[MAX_ORDER + 2:], self.values[MAX_ORDER + 2:]

    def correct(self, t, y, yd, S, a0, base):
        """Newton's iterations on F_y S + F_ydot (a0 S + base) + F_p + F_drive dd = 0
        from the predictor S, with the condensed solve of IDA's last setup, or one of
        this step's own where that converges slowly (RESETUP_SS) or not at all.

        The convergence test is IDA's: ss ||delta|| <= NEWTON_TOL with ss = rate /
        (1 - rate) measured from the iterations and kept from step to step until the
        matrix changes; after IDA's setups ss = 20 (IDA's own start), after this
        integrator's -- at this state and cj = a0, exact but for the factor kept within
        REFACTOR_TOL -- ss = FRESH_SS."""
        g, drive = self.graph, self.drive
        vector, dd = drive.at(t), self.drive_sensitivity(t)
        solver = self.condensed
        if solver.setups != self.ss_setup:      # IDA set its matrix up since
            self.ss, self.ss_setup = IDA_START_SS, solver.setups
        if self.ss > RESETUP_SS:
            self.own_setup(y, yd, vector, a0)
        for _ in range(2):
            # IDA's scaling of a correction by a matrix set up at another cj (its
            # stiff part is off by cj / a0): 2 / (1 + a0 / cj)
            scale = 2.0 / (1.0 + a0 / solver.cj)
            X, self.ss, its, converged = newton_columns(
                lambda X: g.residual(y, yd, vector, X, a0 * X + base, dd),
                lambda R: scale * solve_columns(solver, R), self.sensitivity_norm,
                S, self.ss)
            self.stats["sensitivity_iterations"] += its
            if converged:
                return X
            # not converging with this matrix: one of this step's own
            self.own_setup(y, yd, vector, a0)
        raise SolverError(f"the sensitivities' corrector did not converge at t = "
                          f"{t:.10g}", t)

    def own_setup(self, y, yd, vector, a0):
        """The condensed solve set up at this step's state and cj = a0 (IDA's next
        preconditioner solves use it too: it is IDA's matrix at its current cj)."""
        self.condensed.setup(y, yd, vector, a0)
        self.ss, self.ss_setup = FRESH_SS, self.condensed.setups
        self.stats["sensitivity_setups"] += 1

    def at(self, t):
        """S at t within the nodes' span: the polynomial through the last MAX_ORDER + 1
        nodes (the one node of a segment's start: its S)."""
        return self.through(MAX_ORDER + 1, t, value_weights)

    def slope_at(self, t):
        """Sd at t, the same polynomial's slope (a segment's start: its consistent Sd)."""
        if len(self.nodes) == 1:
            return self.slope0
        return self.through(MAX_ORDER + 1, t, slope_weights)

    def through(self, count, t, weights):
        """sum_j w_j S(nodes[j]) over the last ``count`` nodes, w = weights(nodes, t)
        (:func:`value_weights` or :func:`slope_weights`)."""
        nodes = self.nodes[:count]
        w = weights(nodes, t)
        return sum(w[j] * self.values[j] for j in range(len(nodes)))


def staggered_applies(system, names, error_test=None, switching="continuous",
                      small=False) -> bool:
    """Whether the sensitivities of ``names`` are staggered on IDA's steps by default:
    out of the error test, without root functions, and (unless ``small``) on a system
    of at least STAGGERED_FROM unknowns (below, the augmented DAE costs less: its
    dense LU on a bar, the per-step Python of the one-step mode on small tissues)."""
    s = system
    roots = (s.scene.protocol.has_conditions
             or (switching not in (None, "continuous") and s.nsw > 0)
             or getattr(s.scene, "remodelling", None) is not None)
    return (not error_test and not roots and s.n > 0
            and (small or s.n >= STAGGERED_FROM))


SENSITIVITY_METHODS = ("staggered", "augmented")


def sensitivity_integrator(system, recorder, names, error_test=None, method=None,
                           engine="scikit-sundae", **options):
    """The IDA integrator of the sensitivities of ``names``: staggered on IDA's steps
    (:class:`StaggeredSensitivityIDA`) or the augmented DAE
    (:class:`~daetissue.solvers.sensitivity.SensitivityIDA`).

    Parameters
    ----------
    system : daetissue.dae.system.System
    recorder : the run's recorder
    names : sequence of str
        Dotted scene keys.
    error_test : bool, optional
        The sensitivities in IDA's error test (IDAS's errconS; default False).
    method : {"staggered", "augmented"}, optional
        Default: staggered where :func:`staggered_applies`, else augmented.
        "staggered" where it does not apply (the error test, root functions) is
        refused in one line.
    engine : {"scikit-sundae", "casadi"}, optional
        "casadi": the augmented DAE through CasADi's IDAS
        (:class:`~daetissue.solvers.casadi_sensitivity.CompiledSensitivityIDA`; the
        engine is chosen by daetissue.solvers.casadi_ida.choose_engine).
    **options
        IDA's options (rtol, atol, max_steps, switching, profile).
    """
    if method is not None and method not in SENSITIVITY_METHODS:
        raise DaetissueError(f"sensitivity_method {method!r}: one of "
                             f"{', '.join(map(repr, SENSITIVITY_METHODS))}")
    if method == "staggered" and (error_test or not staggered_applies(
            system, names, False, options.get("switching"), small=True)):
        raise DaetissueError("sensitivity_method 'staggered' needs the sensitivities out "
                             "of the error test and a run without root functions (no "
                             "phase ended by a condition, switching 'continuous', no "
                             "remodelling): use 'augmented'")
    if method == "staggered" or (method is None and staggered_applies(
            system, names, error_test, options.get("switching"))):
        return StaggeredSensitivityIDA(system, recorder, names, **options)
    if engine == "casadi":
        return CompiledSensitivityIDA(system, recorder, names, error_test, **options)
    return SensitivityIDA(system, recorder, names, error_test, **options)
