"""SUNDIALS IDA (scikit-sundae) on the assembled DAE, adaptive in order and step.

An :class:`~daetissue.solvers.base.Integrator`: the protocol driver hands it one smooth
segment at a time, whose end is IDA's stop time (IDA never steps across a kink); a
phase that ends on a condition ends at the root of that condition, located by IDA.
How a segment is integrated, and why it has this shape (docs/integrators.md):

* Without root functions, in small systems (where Python's cost per output matters),
  a segment's outputs come from ``solve`` over chunks of SOLVE_CHUNK output times
  (scikit-sundae's C loop; a two-point ``solve`` would store every internal step);
  with root functions, and to replay a failed chunk, ``step()`` is called once per
  output time, so a failure keeps every output before it.
* Root functions are attached only when the scene needs them (phase conditions,
  recorded or exact switching); root 0, the smallest admissibility margin, comes with
  them.  Otherwise the domain is checked at the outputs and an exit is located by a
  watching solver; steps are counted from the residual's time sequence.
* Porosity switches (model.md 2) are treated in one of three ways, ``switching``:
  "continuous" steps over the kink of c2(s) s under error control; "recorded" adds a
  root function s_b + mu_b eps per porous bar and logs every crossing without
  restarting; "exact" also fixes each bar's c2 to its side and, at each crossing,
  flips that bar's mode and re-initialises IDA.  The offset mu_b eps (mu_b the side the
  bar is on, eps = 1e-12) keeps every root function away from an exact zero: at rest
  s = 0 identically, and SUNDIALS ignores roots that are zero at the start and stops
  with "root found at and very near t" when one is zero at two nearby times.
* A NaN in the residual can make IDA spin without advancing, so non-finite residuals
  raise at once, naming the bar and the time.
* Remodelling (``scene.remodelling``): the topology's root functions (in-circle
  determinants, r/R margins; daetissue.dae.topology) follow the others, in a fixed
  number of slots (TOPOLOGY_SLOTS per node, the unused ones at 1), so that a new
  topology with the same bars keeps the IDA object, which goes on from its own state
  (``retopologised``); a root ends the advance with ``remodel`` and the driver
  rebuilds; after ``rebuilt(system)`` the next advance makes a new IDA object whose
  first step is the last one before the stop (RESTART_STEP).
  Like the switch roots they carry an offset (TOPOLOGY_OFFSET): right after a change
  the new topology's root is zero to rounding, and would fire again at once.

Every workaround for scikit-sundae's own behaviour lives in daetissue.solvers._sundials.
"""

import inspect
import math
import time

import numpy as np

from ..dae.diagnosis import domain_exit, singular_equilibrium
from ..errors import SolverError
from ..options import LINEAR_SOLVERS
from . import _sundials
from .base import Advance, Integrator

DENSE_LIMIT = 40            # up to this many unknowns IDA's dense LU wins (measured)
SPARSE_LIMIT = 4000         # up to this many, SuperLU_MT on the whole matrix (measured)
SOLVE_CHUNK = 1000           # output times per solve() call without root functions
CHUNK_UNKNOWNS = 200        # ... for systems this small (larger: the steps dominate)
SWITCH_OFFSET = 1e-12       # hysteresis of the porosity-switch root functions (x P0)
LIST_SUM_LIMIT = 64         # up to this many unknowns, Python's sum of a list checks NaNs
TOPOLOGY_OFFSET = 1e-12     # the topology roots fire at -this: at a restart after a change
                            # the new topology's roots are zero to rounding (the centres
                            # are cocircular there), and must not fire again at once
RESTART_STEP = 1.0          # after a change of the bars IDA restarts (order 1) with this
                            # times the last step before the stop as its first step,
                            # not from its own estimate (~1e-6 s), which it creeps up
                            # from over ~20 steps (studies/remodelling.py)
RESTART_FACTOR = True       # the new IDA object's condensed preconditioner takes the
                            # change's equilibrium factor of the positions' stiffness
                            # as its first, where that is within REFACTOR_TOL of Kc
                            # (offer_factor; CondensedSolver.setup, ``offered``)
# the condensed path's Jacobian-vector product: "difference" is IDA's difference
# quotient of the residual (a residual per GMRES iteration, the Jacobian always
# current); "preconditioner" the product with the preconditioner's matrix, so that
# GMRES returns the preconditioner's solve (IDA's modified Newton with the matrix of
# the last setup, one condensed solve and no residual per Newton iteration); "scaled"
# and "divided" that product times s = (1 + cj / cj_setup) / 2, GMRES returning the
# solve times s ("scaled", the preconditioner's memo of its product: a correction of
# its own) or divided by s ("divided": the correction for a changed cj that IDA
# applies to its direct solvers' solutions, IDASetLinearSolutionScaling); see
# CondensedSolver.product
JV_PRODUCTS = ("difference", "preconditioner", "scaled", "divided")
JV_PRODUCT = "difference"
# the positions' absolute tolerance as a multiple of atol (a measured lever, not taken:
# on the 20 x 20 oscillating grid x100 took 3285 instead of 4573 steps at rtol 1e-6 for
# the same force error, but the gain scattered from 7% to 40% between tolerances, and the
# weight also loosens Newton's test on the positions; studies/grid_levers.py)
POSITIONS_ATOL = 1.0
TOPOLOGY_SLOTS = 5          # topology roots per node: a planar Delaunay triangulation of
                            # n points has at most 3n - 6 edges and 2n - 5 triangles


class _Counter:
    """Counts accepted steps from the root-function calls.

    IDA evaluates the root functions once at the end of every step, and also at the
    output times it interpolates to; evaluations at output times that are not stop
    times are excluded, as are evaluations at times already seen (root finding,
    re-evaluation after a root return).
    """

    __slots__ = ("t_last", "steps", "excluded", "t_step", "h")

    def __init__(self):
        self.t_last = -math.inf
        self.steps = 0
        self.excluded = set()
        self.t_step = -math.inf     # the end of the last counted step (or the init time)
        self.h = 0.0                # the size of the last counted step (restart hint)


class IDA(Integrator):
    """SUNDIALS IDA over protocol segments (the contract: daetissue.solvers.base).

    Parameters
    ----------
    system : daetissue.dae.system.System
    recorder : the run's recorder
    rtol, atol : float
        IDA's tolerances (relative; absolute, in the units of the unknowns).
    max_steps : int
        Steps allowed between two output times.
    switching : {"continuous", "recorded", "exact"}
        Treatment of the porosity switches (see the module docstring).
    profile : bool
        Time the residual, Jacobian and event callbacks and IDA itself.
    linear_solver : {"auto", "dense", "sparse", "condensed"}
    """

    def __init__(self, system, recorder, rtol=1e-6, atol=1e-9, max_steps=100000,
                 switching="continuous", profile=False, linear_solver="auto"):
        super().__init__(system, recorder)
        s = system
        self.switching = switching if s.nsw else "continuous"
        self.remodelling = getattr(s.scene, "remodelling", None) is not None
        self.linear_choice = linear_solver
        self.linear_solver = choose_linear_solver(s, linear_solver, self.switching,
                                                  self.remodelling)
        self.max_steps = max_steps
        self.stats.update(restarts=0, switches=0, engine="scikit-sundae")
        self.timing = {"residual": 0.0, "jacobian": 0.0, "events": 0.0,
                       "solve": 0.0} if profile else None
        self.counter = _Counter()
        self.run = None                       # the running segment
        self.drive = None                     # its SegmentDrive
        self.fill = None                      # its fill(arr, t), read by the callbacks
        self.threshold = math.nan             # the current phase's condition, absolute
        self.condition_force = True
        self.advances = 0
        # one root per porous bar's switch function, for "recorded" and "exact"
        self.n_switch_roots = s.nb * s.nsw if self.switching != "continuous" else 0
        self.side = np.zeros(self.n_switch_roots)        # mu_b: +1 / -1
        # Root functions cost a callback at every step (a third of a one-bar run): they
        # are attached only when the scene needs them (phase conditions, recorded or
        # exact switching).  Otherwise the domain is checked at every output, an exit
        # is located afterwards by a watching solver, and steps are counted from the
        # residual's time sequence.
        self.n_topology_roots = TOPOLOGY_SLOTS * s.layout.n_nodes if self.remodelling else 0
        self.watching = (s.scene.protocol.has_conditions or self.n_switch_roots > 0
                         or self.remodelling)
        self.tolerances = (rtol, atol)
        self.solvers = []                     # (IDA object, its Jacobian call count)
        self.sundials = None                  # SUNDIALS' printed messages
        self._output = None
        self.ida = self._make_solver(rtol, atol, roots=self.watching)
        self.watch = None
        self.one_step = False                 # follow every internal step (step_loop)
        self.carry_on = False                 # the next advance continues IDA's own state
        self.offered = None                   # a factor for the next preconditioner (offer_factor)

    # -- callbacks ----------------------------------------------------------------------
    def _make_solver(self, rtol, atol, roots, first_step=0.0):
        s = self.system
        this = self             # the callbacks read the running segment from here
        R = s.residual_eval
        r_y, r_yd, r_drive = R.input("y"), R.input("yd"), R.input("drive")
        r_out, r_trigger = R.outputs[0], R.trigger
        counter = self.counter
        small = s.n <= LIST_SUM_LIMIT
        describe_row = s.layout.describe_row
        # an assembled System's residual in one C call, its first non-finite row or -1
        # (daetissue.dae.compiled_residual); None: trigger, then check here
        r_checked = getattr(R, "checked", None)

        def resfn(t, y, yp, res):
            # without root functions, steps are counted here: the Newton iterations of
            # an attempt share its t; a later t than the last attempt's starts a new one
            # (the last was accepted), an earlier t retries a rejected attempt, whose
            # count it inherits (steps after a rejection may stay below it)
            if not roots and t != counter.t_last:
                if t > counter.t_last:
                    counter.steps += 1
                counter.t_last = t
            r_y[:] = y
            r_yd[:] = yp
            this.fill(r_drive, t)
            if r_checked is not None:
                bad = r_checked()
            else:
                r_trigger()
                # a sum, not a dot: BLAS's threaded dot costs 100x more on large
                # vectors; for a few unknowns Python's sum of a list is 4x cheaper
                bad = -1 if math.isfinite(sum(r_out.tolist()) if small else
                                          r_out.sum()) else \
                    int(np.flatnonzero(~np.isfinite(r_out))[0])
            if bad >= 0:
                raise SolverError(f"non-finite residual at t = {t:.10g} in "
                                  f"{describe_row(bad)}: the state left the model's "
                                  f"domain", t)
            res[:] = r_out

        J = s.jacobian_eval
        j_y, j_yd, j_drive, j_cj = J.input("y"), J.input("yd"), J.input("drive"), J.input("cj")
        j_out, j_trigger = J.outputs[0], J.trigger
        self.dense = dense = self.linear_solver == "dense"
        rows, cols = s.pattern_rows, s.pattern_cols
        jac_calls = [0]

        def jacfn(t, y, yp, res, cj, JJ):
            j_y[:] = y
            j_yd[:] = yp
            this.fill(j_drive, t)
            j_cj[0] = cj
            j_trigger()
            if dense:
                JJ[rows, cols] = j_out
            else:
                JJ[:] = j_out
            jac_calls[0] += 1

        E = s.events_eval
        e_y, e_yd, e_drive = E.input("y"), E.input("yd"), E.input("drive")
        e_out, e_trigger = E.outputs[0], E.trigger
        excluded = self.counter.excluded
        n_roots = self.n_switch_roots
        side = self.side
        u_index, sign, H = s.layout.u_index, s.sign, s.H
        n_topology, at = self.n_topology_roots, 2 + n_roots
        L = s.layout
        X_flat, D_flat, S, shape = L.X_flat, L.D_flat, L.S, (L.n_nodes, L.dim)

        def eventsfn(t, y, yp, ev):
            if t > counter.t_last:
                counter.t_last = t
                if t not in excluded:
                    counter.steps += 1
                    counter.h = t - counter.t_step
                    counter.t_step = t
            e_y[:] = y
            e_yd[:] = yp
            this.fill(e_drive, t)
            e_trigger()
            ev[0] = e_out[0]
            if this.run.condition is None:
                ev[1] = 1.0
            elif this.condition_force:
                ev[1] = e_out[1] - this.threshold
            elif this.drive.force:
                ev[1] = sign * y[u_index] / H - this.threshold
            else:
                ev[1] = this.run.segment.value(t) - this.threshold
            if n_roots:
                ev[2:at] = e_out[2:] + SWITCH_OFFSET * side
            if n_topology:
                x = (X_flat + D_flat * e_drive[0] + S @ y).reshape(shape)
                r = this.remodeller.topology.roots(x)
                ev[at:at + r.size] = r + TOPOLOGY_OFFSET
                ev[at + r.size:] = 1.0

        n_events = 2 + n_roots + n_topology
        # the phase condition (root 1) is not met at its phase's start, so its first
        # crossing in either direction is the condition being met (IDA reads the
        # directions once, at its first initialisation)
        eventsfn.terminal = [True, True] + [False] * n_roots + [True] * n_topology
        eventsfn.direction = [-1, 0] + [0] * n_roots + [0] * n_topology
        resfn, eventsfn = self.wrap_callbacks(resfn, eventsfn)
        if self.timing is not None:
            resfn = _timed(resfn, self.timing, "residual")
            jacfn = _timed(jacfn, self.timing, "jacobian")
            eventsfn = _timed(eventsfn, self.timing, "events", copy_from=eventsfn)
        if POSITIONS_ATOL != 1.0 and s.n_x:
            atol = np.full(s.n, float(atol))
            atol[:s.n_x] *= POSITIONS_ATOL
        options = dict(rtol=rtol, atol=atol, max_num_steps=int(self.max_steps),
                       algebraic_idx=list(range(s.n_x)) or None,
                       first_step=float(first_step))
        if roots:
            self.eventsfn = eventsfn
            options.update(eventsfn=eventsfn, num_events=n_events)
        if self.linear_solver == "condensed":
            options.update(linsolver="gmres", krylov_dim=5,
                           precond=self._condensed_preconditioner(jac_calls))
            # a subclass with hooked solver options (the sensitivities) brings its own
            if JV_PRODUCT != "difference" and type(self).solver_options is \
                    IDA.solver_options:
                options.update(jactimes=self._preconditioner_product(JV_PRODUCT))
        elif dense:
            options.update(linsolver="dense", jacfn=jacfn)
        else:
            options.update(linsolver="sparse", sparsity=s.sparsity(), jacfn=jacfn)
        solver = _sundials.make_ida(resfn, **self.solver_options(options))
        self.solvers.append((solver, jac_calls))
        return solver

    def wrap_callbacks(self, resfn, eventsfn):
        """Hook for a subclass that integrates a larger system (the sensitivities,
        daetissue.solvers.sensitivity): the residual and event callbacks as IDA gets
        them; here unchanged."""
        return resfn, eventsfn

    def solver_options(self, options):
        """Hook: the options ``sksundae.ida.IDA`` is made with; here unchanged."""
        return options

    def _condensed_preconditioner(self, setups):
        """IDA's GMRES, preconditioned by the exact condensed solve."""
        solver = self.condensed = self.system.condensed_solver()
        drive = np.zeros(3)
        timing = self.timing

        def psetup(t, y, yp, res, cj):
            start = time.perf_counter() if timing is not None else 0.0
            self.drive.fill(drive, t)
            solver.setup(y, yp, drive, cj)
            setups[0] += 1
            if timing is not None:
                timing["jacobian"] += time.perf_counter() - start

        def psolve(t, y, yp, res, rvec, zvec, cj, delta):
            # the cj of IDA's last Newton iteration, alpha_s / h (read by the staggered
            # sensitivities: it names IDA's order)
            self.last_cj = cj
            solver.solve(rvec, zvec)

        return _sundials.preconditioner(psetup, psolve)

    def _preconditioner_product(self, product="preconditioner"):
        """IDA's Jacobian-vector product as the preconditioner's own matrix (J of the
        last setup, with the factorised Kc): GMRES then converges in one iteration
        and each Newton iteration is a solve with that matrix, as with a direct
        linear solver (see CondensedSolver.product); ``product`` "scaled" or
        "divided": times (1 + cj / cj_setup) / 2 (JV_PRODUCT)."""
        solver = self.condensed
        scaled, divided = product in ("scaled", "divided"), product == "divided"

        def jvsolve(t, y, yp, res, v, Jv, cj):
            solver.product(v, Jv, 0.5 * (1.0 + cj / solver.cj) if scaled else 1.0,
                           divided)

        return _sundials.jacobian_product(None, jvsolve)

    # -- the contract -----------------------------------------------------------------------
    def begin(self, t, y, yd, drive):
        self.drive, self.fill = drive, drive.fill
        self.set_sides(t, y, yd)

    def advance(self, run, t, y, yd, targets):
        """One segment from (t, y, yd): ``step()`` or chunked ``solve()`` to every
        output time; roots handled on return."""
        if self.advances:
            self.stats["restarts"] += 1
        self.advances += 1
        # the callbacks call self.fill: one attribute look-up per residual
        self.run, self.drive, self.fill = run, run.drive, run.drive.fill
        cond = run.condition
        self.condition_force = cond is None or cond.quantity == "force"
        self.threshold = cond.threshold if cond is not None else math.nan
        self.counter.excluded.clear()
        self.counter.excluded.update(tk for tk in targets if tk != run.t1)
        if run.t1 <= t:
            return Advance(t, y, yd)
        recorded = set(targets)
        if not targets or targets[-1] < run.t1:
            targets = targets + [run.t1]
        if self._output is None:
            self._output = _sundials.captured_output()
            self.sundials = self._output.__enter__()
        try:
            if not self.watching and not self.one_step:
                return self.whole_segment(t, y, yd, targets, recorded)
            return self.step_loop(t, y, yd, targets, recorded)
        finally:
            self.recorder.steps = self.counter.steps

    def set_sides(self, t, y, yd):
        """mu_b from the sign of each bar's switch function (s <= 0: c2_minus)."""
        if not self.n_switch_roots:
            return
        s = self.system
        switch = s.switches(y, yd, self.drive.at(t))
        self.side[:] = np.where(switch > 0, 1.0, -1.0)
        if self.switching == "exact":
            s.set_modes(self.side)

    def whole_segment(self, t, y, yd, targets, recorded):
        """A segment without root functions: chunked ``solve()`` for small systems
        with several outputs, one ``step()`` per output otherwise (a subclass may
        integrate it otherwise: daetissue.solvers.casadi_ida)."""
        if len(targets) >= 2 and self.system.n <= CHUNK_UNKNOWNS:
            return self.chunked(t, y, yd, targets, recorded)
        return self.step_loop(t, y, yd, targets, recorded)

    def record(self, t, y, yd):
        self.recorder.record(t, y, yd, self.drive.at(t), self.drive.strain(t, y))

    def record_many(self, ts, Y, YD, drives):
        """Record the states (rows of Y, YD) of a chunk at times ``ts``."""
        self.recorder.record_many(ts, Y, YD, drives, self.drive.strain(ts, Y))

    def system_part(self, Y):
        """Hook: the system's unknowns in IDA's states (rows of Y); here all of them
        (the sensitivity integrator's states are longer)."""
        return Y

    def step_loop(self, t, y, yd, targets, recorded):
        """One ``step`` per output time, from (t, y, yd); roots handled on return.

        With ``one_step`` (a subclass that follows every internal step), one ``step``
        per internal step instead, each handed to :meth:`accepted`, and the outputs
        interpolated by IDA within the last step."""
        if self.ida is None:            # the system was rebuilt: its solver, made now
            self.ida = self._make_solver(*self.tolerances, roots=self.watching,
                                         first_step=RESTART_STEP * self.counter.h)
            if self.offered is not None and self.linear_solver == "condensed":
                self.condensed.offered = self.offered
            self.offered = None
        if self.carry_on:
            # a topology stop that changed no bar: the DAE is the same, IDA goes on from
            # its own state and history (its root functions are re-evaluated at the
            # stop, so the new topology's roots take over there)
            self.carry_on = False
        else:
            self.init(t, y, yd)
        last = (t, y, yd)                       # the last state known to be admissible
        mode = "onestep" if self.one_step else "normal"
        t_step = t                              # the end of IDA's last internal step
        for target in targets:
            while True:
                inside = self.one_step and target <= t_step
                sol = self.checked_step(target, "normal" if inside else mode, last)
                t_now, y, yd = float(sol.t), sol.y.copy(), sol.yp.copy()
                # the domain at the outputs (as without one_step: a margin per output)
                if not self.watching and (inside or not self.one_step):
                    if self.smallest_margin(t_now, y, yd) < 0:
                        self.locate_exit(last, t_now)
                    last = (t_now, y, yd)
                if inside:
                    break
                if self.one_step and t_now > t_step:
                    t_step = t_now
                    self.accepted(t_now, y, yd)
                if sol.status != _sundials.ROOT_RETURN:
                    if self.one_step:
                        continue                # to the target, or interpolate there
                    break
                which = self.roots_found()
                if which[0]:
                    raise SolverError(self.domain_message(y, yd, t_now), t_now)
                if which[1]:
                    return Advance(t_now, y, yd, ended=True)
                if which[2 + self.n_switch_roots:].any():
                    return Advance(t_now, y, yd, remodel=True)
                self.switch(t_now, y, yd, which[2:2 + self.n_switch_roots])
            if target in recorded:
                self.record(t_now, y, yd)
        return Advance(t_now, y, yd)

    def accepted(self, t, y, yd):
        """Hook: IDA accepted an internal step ending at t (``one_step`` only)."""

    def checked_step(self, target, mode, last):
        """``ida.step(target, mode, tstop=t1)``, its counts; raises SolverError (at the
        domain exit located from ``last``, the last admissible (t, y, yd), if there is
        one before the failure) where IDA fails."""
        start = time.perf_counter()
        try:
            sol = self.ida.step(target, mode, tstop=self.run.t1)
        except SolverError:
            if not self.watching:       # a NaN: did a bar leave its domain first?
                self.locate_exit(last, target)
            raise
        except _sundials.WRAPPER_ERRORS as exc:
            raise SolverError(_sundials.wrapper_failure(exc, last[0]), last[0]) from None
        if self.timing is not None:
            self.timing["solve"] += time.perf_counter() - start
        self.count(sol)
        if sol.status < 0:
            t_fail = float(sol.t)
            if not self.watching:
                self.locate_exit(last, t_fail)
            raise SolverError(self.failure_message(sol, t_fail), t_fail)
        return sol

    def count(self, sol):
        """Solver counts after a return of IDA (its counters restart at every init)."""
        self.stats["residual_evals"] = self.evals_before[0] + int(sol.nfev)
        self.stats["jacobian_evals"] = (self.evals_before[1] + int(sol.njev)
                                        if self.linear_solver != "condensed" else
                                        sum(c[0] for _, c in self.solvers))
        self.stats["steps"] = self.recorder.steps = self.counter.steps

    def chunked(self, t, y, yd, targets, recorded):
        """A segment without root functions, by ``solve`` over chunks of SOLVE_CHUNK
        output times: a chunk's outputs come from scikit-sundae's C loop, without
        Python per output but the recording (a third of a one-bar run's wall time
        otherwise).  Each chunk re-initialises IDA (a few extra steps).  The domain
        is checked at the chunk's outputs; if it fails there, or IDA fails, the chunk
        is replayed output by output (``step_loop``), which records every output
        before the failure and locates it."""
        i = 0
        while len(targets) - i >= 2:
            chunk = targets[i:i + SOLVE_CHUNK]
            if len(chunk) < 2:
                break
            start = time.perf_counter()
            self.init(t, y, yd)
            try:
                sol = self.ida.solve(np.array([t] + chunk), y, yd)
            except (SolverError, *_sundials.WRAPPER_ERRORS):
                return self.step_loop(t, y, yd, targets[i:], recorded)
            if self.timing is not None:
                self.timing["solve"] += time.perf_counter() - start
            self.count(sol)
            ts, Y, YD = sol.t[1:], sol.y[1:], sol.yp[1:]
            if sol.status < 0 or len(ts) != len(chunk):
                return self.step_loop(t, y, yd, targets[i:], recorded)
            if not self.record_admissible(ts, Y, YD, chunk, recorded):
                return self.step_loop(t, y, yd, targets[i:], recorded)
            t, y, yd = float(ts[-1]), Y[-1].copy(), YD[-1].copy()
            i += len(chunk)
        if i < len(targets):
            return self.step_loop(t, y, yd, targets[i:], recorded)
        return Advance(t, y, yd)

    def record_admissible(self, ts, Y, YD, targets, recorded):
        """Record the states (rows of Y, YD) reached at the times ``ts`` of the output
        times ``targets`` that are in ``recorded``, if every one of them is in the
        model's domain; False (nothing recorded) if a bar left it at one of them."""
        s = self.system
        drives = self.drive.many(ts)
        if s.evaluate_many(s.f_events, self.system_part(Y), self.system_part(YD),
                           drives)[:, 0].min() < 0:
            return False
        keep = np.array([tk in recorded for tk in targets])
        if keep.any():
            self.record_many(ts[keep], Y[keep], YD[keep], drives[keep])
        return True

    def smallest_margin(self, t, y, yd):
        E = self.system.events_eval
        E.input("y")[:] = y
        E.input("yd")[:] = yd
        self.drive.fill(E.input("drive"), t)
        return E()[0][0]

    def locate_exit(self, last, t_end):
        """Re-integrate from the last admissible output with the domain's root function
        on; raise the domain message at the exact exit if there is one before t_end."""
        if self.watch is None:
            counter, self.counter = self.counter, _Counter()    # the watcher's own count
            try:
                self.watch = self._make_solver(*self.tolerances, roots=True)
            finally:
                self.counter = counter
        t0, y0, yd0 = last
        self.watch.init_step(t0, y0, yd0)
        _sundials.reset_events(self.eventsfn)
        try:
            sol = self.watch.step(t_end, "normal", tstop=self.run.t1)
        except (SolverError, *_sundials.WRAPPER_ERRORS):
            return
        if sol.status == _sundials.ROOT_RETURN and self.roots_found()[0]:
            t = float(sol.t)
            raise SolverError(self.domain_message(sol.y, sol.yp, t), t)

    def init(self, t, y, yd):
        self.counter.t_last = self.counter.t_step = t
        self.evals_before = (self.stats["residual_evals"], self.stats["jacobian_evals"])
        self.ida.init_step(t, y, yd)

    def roots_found(self):
        found = _sundials.events_found(self.eventsfn)
        out = np.zeros(2 + self.n_switch_roots + self.n_topology_roots, bool)
        out[:found.size] = found
        return out

    def switch(self, t, y, yd, crossed):
        """Bars whose switch function crossed zero: log them, flip their side."""
        s, rec = self.system, self.recorder
        hits = np.flatnonzero(crossed)
        self.side[hits] *= -1
        for k in hits:
            bar = s.layout.bar_ids[k // s.nsw]
            rec.event(t, "switch", bar, "c2_plus" if self.side[k] > 0 else "c2_minus")
        self.stats["switches"] += hits.size
        if self.switching == "exact":
            # at the crossing s = -+1e-12, so the flipped c2 changes the porosity rate
            # by ~1e-14: IDA's ydot stays consistent and a re-initialisation is enough
            s.set_modes(self.side)
            self.init(t, y, yd)
            self.stats["restarts"] += 1

    # -- remodelling ------------------------------------------------------------------------
    def rebuilt(self, system):
        """Continue with the rebuilt ``system``: a new IDA object, made at the next
        advance (a cascade of rebuilds at one instant makes one; its counters carry
        over), whose first step is the last step before the stop (RESTART_STEP).  The
        old objects are dropped once they have factorised (scikit-sundae frees them
        safely then; see _sundials.keep_alive), so that hundreds of rebuilds do not
        keep hundreds of solvers -- nor the Systems their callbacks hold."""
        if self.ida is not None:
            self.retire()
        self.system = system
        self.linear_solver = choose_linear_solver(system, self.linear_choice,
                                                  self.switching, self.remodelling)
        self.watch = None
        self.carry_on = False
        self.offered = None

    def offer_factor(self, factor):
        """The rebuilt system's equilibrium factor of the positions' stiffness
        (daetissue.dae.consistent's kept factor, read when the new IDA object is made,
        after the rates have used it), for the new preconditioner's first setup
        (RESTART_FACTOR)."""
        self.offered = factor if RESTART_FACTOR else None

    def retopologised(self):
        """The bars did not change at the stop: the next advance continues IDA from
        its own state (no re-initialisation, no restart at order 1); returns True."""
        self.carry_on = True
        return True

    def retire(self):
        """Release the IDA objects made so far (kept alive for ever if they never
        factorised), keeping their Jacobian counts."""
        kept = []
        for solver, jac_calls in self.solvers:
            if solver is not None:
                _sundials.keep_alive(solver, self.dense or jac_calls[0] > 0)
            kept.append((None, jac_calls))
        self.solvers = kept
        self.ida = None

    # -- messages ---------------------------------------------------------------------------
    def domain_message(self, y, yd, t):
        return domain_exit(self.system, y, yd, self.drive.at(t), t)

    def failure_message(self, sol, t):
        s = self.system
        status = int(sol.status)
        text = str(sol.message).rstrip(".")
        hint = _sundials.FAILURE_HINTS.get(status, _sundials.OTHER_FAILURE).format(
            max_steps=self.max_steps)
        diagnosis = ""
        if status in (_sundials.ERROR_TEST_FAILURES, _sundials.CONVERGENCE_FAILURES) \
                and s.n_x:
            diagnosis = singular_equilibrium(s, np.asarray(sol.y), self.drive.at(t), t)
        h = _sundials.last_step_size(self.sundials.getvalue()) if self.sundials else ""
        step = f" with step h = {h}" if h else ""
        return (f"IDA failed at t = {t:.10g}{step}: {text} (status {status}); {hint}"
                + (f"; {diagnosis}" if diagnosis else ""))

    def finish(self):
        if self._output is not None:
            self._output.__exit__(None, None, None)
            self._output = None
        for solver, jac_calls in self.solvers:
            if solver is not None:
                _sundials.keep_alive(solver, self.dense or jac_calls[0] > 0)
        self.stats["steps"] = self.recorder.steps = self.counter.steps
        self.stats["linear_solver"] = self.linear_solver
        if self.linear_solver == "condensed":
            self.stats["preconditioner_setups"] = self.condensed.setups
            self.stats["preconditioner_solves"] = self.condensed.solves
            self.stats["preconditioner_factorisations"] = self.condensed.factorisations
        if self.timing is not None:
            self.stats["timing"] = self.timing


def needs_callbacks(system, opts, profile=False):
    """Why a run needs scikit-sundae's step loop -- root functions, or our callbacks
    timed -- in a phrase, or None: the engines that run a segment in C without them
    (daetissue.solvers.casadi_ida, daetissue.solvers.native) refuse it for this."""
    s = system
    if profile:
        return "profile times the Python callbacks, which this engine does not call"
    if getattr(s.scene, "remodelling", None) is not None:
        return "remodelling stops at root functions, which need scikit-sundae's IDA"
    if s.scene.protocol.has_conditions:
        return "phases ending on conditions need root functions (scikit-sundae's IDA)"
    if s.nsw and opts["switching"] != "continuous":
        return (f"switching {opts['switching']!r} needs root functions "
                "(scikit-sundae's IDA)")
    return None


def choose_linear_solver(system, choice, switching="continuous", remodelling=False):
    """The linear solver for a system: ``choice``, or by size for "auto".

    "auto" follows the measured crossover (docs/performance.md,
    studies/linear_solvers.py): IDA's dense LU up to DENSE_LIMIT unknowns, SuperLU_MT on
    the whole iteration matrix up to SPARSE_LIMIT, the condensed path (GMRES
    preconditioned by the exact solve through the positions) above.  Exact switching
    re-initialises IDA at every switch, which SuperLU_MT leaks memory on: it takes the
    condensed path instead, and so does remodelling, which re-initialises at every
    topology root."""
    if choice not in LINEAR_SOLVERS:
        raise ValueError(f"linear_solver {choice!r}: one of {', '.join(LINEAR_SOLVERS)}")
    if choice != "auto":
        return choice
    if system.n <= DENSE_LIMIT:
        return "dense"
    if system.n <= SPARSE_LIMIT and switching != "exact" and not remodelling:
        return "sparse"
    return "condensed"


def _timed(fn, timing, key, copy_from=None):
    clock = time.perf_counter

    def wrapped(*args):
        start = clock()
        fn(*args)
        timing[key] += clock() - start

    wrapped.__signature__ = inspect.signature(fn)
    if copy_from is not None:
        wrapped.terminal, wrapped.direction = copy_from.terminal, copy_from.direction
    return wrapped
