"""SUNDIALS IDA (scikit-sundae) on the assembled DAE, adaptive in order and step.

The loop, and why it has this shape (see ../shared/spec/solver-notes.md):

* The protocol runs phase by phase; each phase is one smooth segment whose end is
  IDA's stop time, and the next phase restarts there from a consistent state
  (equilibrium re-solved, rates recomputed) -- IDA never steps across a kink.  A phase
  that ends on a condition (force below a threshold, ...) ends at the root of that
  condition, located by IDA.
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
* An IDA object with the sparse solver that never factorised crashes the interpreter
  when freed; such objects are kept alive.
"""

import contextlib
import inspect
import io
import math
import time
import warnings

import numpy as np
import sksundae as sun

from ..dae.diagnosis import singular_equilibrium
from ..errors import SolverError
from ..options import LINEAR_SOLVERS

_KEEP_ALIVE = []            # sparse IDA objects that must never be freed (see above)
DENSE_LIMIT = 40            # up to this many unknowns IDA's dense LU wins (measured)
SPARSE_LIMIT = 4000         # up to this many, SuperLU_MT on the whole matrix (measured)
SOLVE_CHUNK = 1000           # output times per solve() call without root functions
CHUNK_UNKNOWNS = 200        # ... for systems this small (larger: the steps dominate)
SWITCH_OFFSET = 1e-12       # hysteresis of the porosity-switch root functions (x P0)


class ProtocolError(SolverError):
    """A phase cannot run as written (its condition is already met at its start)."""


class _Counter:
    """Counts accepted steps from the root-function calls.

    IDA evaluates the root functions once at the end of every step, and also at the
    output times it interpolates to; evaluations at output times that are not stop
    times are excluded, as are evaluations at times already seen (root finding,
    re-evaluation after a root return).
    """

    __slots__ = ("t_last", "steps", "excluded")

    def __init__(self):
        self.t_last = -math.inf
        self.steps = 0
        self.excluded = set()


def describe_row(system, row):
    """Which bar or node a residual row belongs to, in words."""
    if row < system.n_free:
        node = int(np.argmax((system.dof == row).any(axis=1)))
        return f"node {node} ({'xyz'[row % system.dim]} equilibrium)"
    if row < system.n_x:
        return "the driven boundary's force balance"
    k = (row - system.n_x) // system.nz
    state = system.law.states[(row - system.n_x) % system.nz]
    bar = system.bar_ids[k]
    i, j = system.scene.geometry.bars[bar]
    return f"bar {bar} (nodes {i}-{j}), state {state}"


def integrate(system, recorder, rtol=1e-6, atol=1e-9, max_steps=100000,
              switching="continuous", profile=False, linear_solver="auto"):
    """Integrate the scene's protocol with IDA; returns a stats dict.

    Raises SolverError when the run cannot go on; everything recorded so far stays in
    ``recorder``.
    """
    if system.n == 0:
        return _without_unknowns(system, recorder)
    run = _Run(system, recorder, rtol, atol, max_steps, switching, profile, linear_solver)
    # SUNDIALS' own messages are printed (to stdout) by scikit-sundae: keep them for
    # the failure message instead of letting them interleave with the output
    run.sundials = io.StringIO()
    try:
        with contextlib.redirect_stdout(run.sundials):
            run.protocol()
    finally:
        run.finish()
    return run.stats


class _Run:
    """The state of one IDA run: the callbacks, the modes, and the loop."""

    def __init__(self, system, recorder, rtol, atol, max_steps, switching, profile,
                 linear_solver="auto"):
        s = self.system = system
        self.linear_solver = choose_linear_solver(
            s, linear_solver, switching if s.nsw else "continuous")

        self.recorder = recorder
        self.max_steps = max_steps
        self.switching = switching if s.nsw else "continuous"
        self.stats = {"steps": 0, "residual_evals": 0, "jacobian_evals": 0,
                      "restarts": 0, "switches": 0}
        self.timing = {"residual": 0.0, "jacobian": 0.0, "events": 0.0,
                       "solve": 0.0} if profile else None
        self.counter = _Counter()
        self.seg = None
        self.threshold = math.nan             # the current phase's condition, absolute
        self.condition_force = True
        # one root per porous bar's switch function, for "recorded" and "exact"
        self.n_switch_roots = s.nb * s.nsw if self.switching != "continuous" else 0
        self.side = np.zeros(self.n_switch_roots)        # mu_b: +1 / -1
        # Root functions cost a callback at every step (a third of a one-bar run): they
        # are attached only when the scene needs them (phase conditions, recorded or
        # exact switching).  Otherwise the domain is checked at every output, an exit
        # is located afterwards by a watching solver, and steps are counted from the
        # residual's time sequence.
        self.watching = (s.scene.protocol.has_conditions or self.n_switch_roots > 0)
        self.tolerances = (rtol, atol)
        self.solvers = []                     # (IDA object, its Jacobian call count)
        self.ida = self._make_solver(rtol, atol, roots=self.watching)
        self.watch = None

    # -- callbacks ----------------------------------------------------------------------
    @property
    def seg(self):
        return self._seg

    @seg.setter
    def seg(self, seg):
        """The running segment; its drive's constants are kept flat for the callbacks."""
        self._seg = seg
        if seg is not None:
            scale = 1.0 if seg.control == "force" else self.system.sign * self.system.H
            self._drive = (seg.value0 * scale, seg.rate * scale, seg.t0,
                           seg.amplitude * scale, seg.omega, seg.phase_t0,
                           1 if seg.control == "force" else 0)

    def _drive_into(self, arr, t):
        v0, rate, t0, amplitude, omega, phase_t0, slot = self._drive
        v = v0 + rate * (t - t0)
        if amplitude:
            v += amplitude * math.sin(omega * (t - phase_t0))
        arr[0] = arr[1] = 0.0
        arr[slot] = v
        arr[2] = slot

    def _make_solver(self, rtol, atol, roots):
        s = self.system
        drive_into = self._drive_into
        R = s.residual_eval
        r_y, r_yd, r_drive = R.inputs[0], R.inputs[1], R.inputs[2]
        r_out, r_trigger = R.outputs[0], R._trigger
        counter = self.counter
        small = s.n <= 64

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
            drive_into(r_drive, t)
            r_trigger()
            # a sum, not a dot: BLAS's threaded dot costs 100x more on large vectors;
            # for a few unknowns Python's sum of a list is 4x cheaper than numpy's
            if not math.isfinite(sum(r_out.tolist()) if small else r_out.sum()):
                bad = int(np.flatnonzero(~np.isfinite(r_out))[0])
                raise SolverError(f"non-finite residual at t = {t:.10g} in "
                                  f"{describe_row(s, bad)}: the state left the model's "
                                  f"domain", t)
            res[:] = r_out

        J = s.jacobian_eval
        j_y, j_yd, j_drive, j_cj = J.inputs[0], J.inputs[1], J.inputs[2], J.inputs[5]
        j_out, j_trigger = J.outputs[0], J._trigger
        self.dense = dense = self.linear_solver == "dense"
        rows, cols = s.pattern_rows, s.pattern_cols
        jac_calls = [0]

        def jacfn(t, y, yp, res, cj, JJ):
            j_y[:] = y
            j_yd[:] = yp
            drive_into(j_drive, t)
            j_cj[0] = cj
            j_trigger()
            if dense:
                JJ[rows, cols] = j_out
            else:
                JJ[:] = j_out
            jac_calls[0] += 1

        E = s.events_eval
        e_y, e_yd, e_drive = E.inputs[0], E.inputs[1], E.inputs[2]
        e_out, e_trigger = E.outputs[0], E._trigger
        excluded = self.counter.excluded
        n_roots = self.n_switch_roots
        side = self.side
        u_index, sign, H = s.u_index, s.sign, s.H
        run = self

        def eventsfn(t, y, yp, ev):
            if t > counter.t_last:
                counter.t_last = t
                if t not in excluded:
                    counter.steps += 1
            e_y[:] = y
            e_yd[:] = yp
            drive_into(e_drive, t)
            e_trigger()
            ev[0] = e_out[0]
            if run.seg.condition is None:
                ev[1] = 1.0
            elif run.condition_force:
                ev[1] = e_out[1] - run.threshold
            elif run.seg.control == "force":
                ev[1] = sign * y[u_index] / H - run.threshold
            else:
                ev[1] = run.seg.value(t) - run.threshold
            if n_roots:
                ev[2:] = e_out[2:] + SWITCH_OFFSET * side

        n_events = 2 + n_roots
        # the phase condition (root 1) is not met at its phase's start, so its first
        # crossing in either direction is the condition being met (IDA reads the
        # directions once, at its first initialisation)
        eventsfn.terminal = [True, True] + [False] * n_roots
        eventsfn.direction = [-1, 0] + [0] * n_roots
        if self.timing is not None:
            resfn = _timed(resfn, self.timing, "residual")
            jacfn = _timed(jacfn, self.timing, "jacobian")
            eventsfn = _timed(eventsfn, self.timing, "events", copy_from=eventsfn)
        options = dict(rtol=rtol, atol=atol, max_num_steps=int(self.max_steps),
                       algebraic_idx=list(range(s.n_x)) or None)
        if roots:
            self.eventsfn = eventsfn
            options.update(eventsfn=eventsfn, num_events=n_events)
        if self.linear_solver == "condensed":
            options.update(linsolver="gmres", krylov_dim=5,
                           precond=self._condensed_preconditioner(jac_calls))
        elif dense:
            options.update(linsolver="dense", jacfn=jacfn)
        else:
            options.update(linsolver="sparse", sparsity=s.sparsity(), jacfn=jacfn)
        with warnings.catch_warnings():
            # sksundae says its own sparse finite differences are unused: that is the point
            warnings.simplefilter("ignore", UserWarning)
            solver = sun.ida.IDA(resfn, **options)
        self.solvers.append((solver, jac_calls))
        return solver

    def _condensed_preconditioner(self, setups):
        """IDA's GMRES, preconditioned by the exact condensed solve (daetissue.linalg)."""
        from ..dae.condensation import CondensedSolver

        solver = self.condensed = CondensedSolver(self.system)
        drive = np.zeros(3)
        timing = self.timing

        def psetup(t, y, yp, res, cj):
            start = time.perf_counter() if timing is not None else 0.0
            self._drive_into(drive, t)
            solver.setup(y, yp, drive, cj)
            setups[0] += 1
            if timing is not None:
                timing["jacobian"] += time.perf_counter() - start

        def psolve(t, y, yp, res, rvec, zvec, cj, delta):
            zvec[:] = solver.solve(rvec)

        return sun.ida.IDAPrecond(psetup, psolve)

    # -- the protocol, phase by phase ------------------------------------------------------
    def protocol(self):
        s, rec = self.system, self.recorder
        scene = s.scene
        phases = scene.protocol.phases
        end = scene.protocol.end
        outputs = scene.output_times
        t = 0.0
        y = s.initial_y()
        self.seg = phases[0].start(0.0, 0.0 if phases[0].value is None else phases[0].value,
                                   end)
        y = s.equilibrate(y, s.drive(self.seg, 0.0), t=0.0)
        out_i = 0
        for k, phase in enumerate(phases):
            if t >= end:
                break
            if k > 0:
                force, strain = self.measure(t, y, yd)
                self.seg = phase.start(t, force if phase.control == "force" else strain, end)
            seg = self.seg
            drive = s.drive(seg, t)
            y = s.equilibrate(y, drive, t=t)
            yd = s.rates(y, drive, s.drive_rate(seg, t))
            self.start_condition(seg, t, y, yd)
            if k == 0:
                self.set_sides(t, y, yd, initial=True)
                rec.record(0.0, y, yd, drive, self.strain_at(t, y))
                out_i = 1
            else:
                self.stats["restarts"] += 1
            targets = []
            while out_i < len(outputs) and outputs[out_i] <= seg.t1 * (1 + 1e-14):
                targets.append(float(outputs[out_i]))
                out_i += 1
            self.counter.excluded.clear()
            self.counter.excluded.update(tk for tk in targets if tk != seg.t1)
            t, y, yd, ended = self.segment(t, y, yd, targets)
            if ended:
                # the phase ended on its condition: outputs after it belong to the next
                out_i = int(np.searchsorted(outputs, t, side="right"))
        if rec.last_time is not None and rec.last_time < t:
            rec.record(t, y, yd, s.drive(self.seg, t), self.strain_at(t, y))

    def start_condition(self, seg, t, y, yd):
        cond = seg.condition
        self.condition_force = True
        if cond is None:
            return
        force, strain = self.measure(t, y, yd)
        start = force if cond.quantity == "force" else strain
        self.threshold = seg.threshold = cond.resolve(start)
        self.condition_force = cond.quantity == "force"
        met = start <= self.threshold if cond.sense == "below" else start >= self.threshold
        if met:
            raise ProtocolError(
                f"protocol.phase[{seg.index}]: the end condition {cond.describe()} is "
                f"already met at the phase start (t = {t:g}, {cond.quantity} = "
                f"{start:.6g}, threshold {self.threshold:.6g})", t)

    def measure(self, t, y, yd):
        force, *_ = self.system.observe(y, yd, self.system.drive(self.seg, t))
        return force, self.strain_at(t, y)

    def strain_at(self, t, y):
        """The strain at time t for state y -- or at an array of times for the rows
        of y."""
        s = self.system
        if self.seg.control == "force":
            return s.sign * y[..., s.u_index] / s.H
        return self.seg.values(t) if np.ndim(t) else self.seg.value(t)

    def set_sides(self, t, y, yd, initial=False):
        """mu_b from the sign of each bar's switch function (s <= 0: c2_minus)."""
        if not self.n_switch_roots:
            return
        s = self.system
        switch = s.monitor(y, yd, s.drive(self.seg, t))[:, len(s.bar.bound_names):].ravel()
        self.side[:] = np.where(switch > 0, 1.0, -1.0)
        if self.switching == "exact":
            s.set_modes(self.side)

    # -- one segment: step() to every output time ------------------------------------------
    def segment(self, t, y, yd, targets):
        seg = self.seg
        if seg.t1 <= t:
            return t, y, yd, False
        recorded = set(targets)
        if not targets or targets[-1] < seg.t1:
            targets = targets + [seg.t1]
        if not self.watching and len(targets) >= 2 and self.system.n <= CHUNK_UNKNOWNS:
            return self.chunked(t, y, yd, targets, recorded)
        return self.step_loop(t, y, yd, targets, recorded)

    def step_loop(self, t, y, yd, targets, recorded):
        """One ``step`` per output time, from (t, y, yd); roots handled on return."""
        s, rec, seg = self.system, self.recorder, self.seg
        ida = self.ida
        self.init(t, y, yd)
        last = (t, y, yd)                       # the last state known to be admissible
        for target in targets:
            while True:
                start = time.perf_counter()
                try:
                    sol = ida.step(target, "normal", tstop=seg.t1)
                except SolverError:
                    if not self.watching:       # a NaN: did a bar leave its domain first?
                        self.locate_exit(last, target)
                    raise
                if self.timing is not None:
                    self.timing["solve"] += time.perf_counter() - start
                self.count(sol)
                if sol.status < 0:
                    t_fail = float(sol.t)
                    if not self.watching:
                        self.locate_exit(last, t_fail)
                    raise SolverError(self.failure_message(sol, t_fail), t_fail)
                t_now, y, yd = float(sol.t), sol.y.copy(), sol.yp.copy()
                if not self.watching:
                    if self.smallest_margin(t_now, y, yd) < 0:
                        self.locate_exit(last, t_now)
                    last = (t_now, y, yd)
                if sol.status != 2:
                    break
                which = self.roots_found()
                if which[0]:
                    raise SolverError(self.domain_message(y, yd, t_now), t_now)
                if which[1]:
                    rec.event(t_now, "phase", -1, f"phase {seg.index} ended: "
                                                  f"{seg.condition.describe()}")
                    if t_now in recorded:
                        rec.record(t_now, y, yd, s.drive(seg, t_now), self.strain_at(t_now, y))
                    return t_now, y, yd, True
                self.switch(t_now, y, yd, which[2:])
            if target in recorded:
                rec.record(t_now, y, yd, s.drive(seg, t_now), self.strain_at(t_now, y))
        return t_now, y, yd, False

    def count(self, sol):
        """Solver counts after a return of IDA (its counters restart at every init)."""
        self.stats["residual_evals"] = self.evals_before[0] + int(sol.nfev)
        self.stats["jacobian_evals"] = (self.evals_before[1] + int(sol.njev)
                                        if self.linear_solver != "condensed" else
                                        sum(c[0] for _, c in self.solvers))
        self.recorder.steps = self.counter.steps

    def chunked(self, t, y, yd, targets, recorded):
        """A segment without root functions, by ``solve`` over chunks of SOLVE_CHUNK
        output times: a chunk's outputs come from scikit-sundae's C loop, without
        Python per output but the recording (a third of a one-bar run's wall time
        otherwise).  Each chunk re-initialises IDA (a few extra steps).  The domain
        is checked at the chunk's outputs; if it fails there, or IDA fails, the chunk
        is replayed output by output (``step_loop``), which records every output
        before the failure and locates it."""
        s, rec, seg = self.system, self.recorder, self.seg
        i = 0
        while len(targets) - i >= 2:
            chunk = targets[i:i + SOLVE_CHUNK]
            if len(chunk) < 2:
                break
            start = time.perf_counter()
            self.init(t, y, yd)
            try:
                sol = self.ida.solve(np.array([t] + chunk), y, yd)
            except SolverError:
                return self.step_loop(t, y, yd, targets[i:], recorded)
            if self.timing is not None:
                self.timing["solve"] += time.perf_counter() - start
            self.count(sol)
            ts, Y, YD = sol.t[1:], sol.y[1:], sol.yp[1:]
            if sol.status < 0 or len(ts) != len(chunk):
                return self.step_loop(t, y, yd, targets[i:], recorded)
            drives = s.drives(seg, ts)
            if s.evaluate_many(s.f_events, Y, YD, drives)[:, 0].min() < 0:
                return self.step_loop(t, y, yd, targets[i:], recorded)
            keep = np.array([tk in recorded for tk in chunk])
            if keep.any():
                rec.record_many(ts[keep], Y[keep], YD[keep], drives[keep],
                                self.strain_at(ts[keep], Y[keep]))
            t, y, yd = float(ts[-1]), Y[-1].copy(), YD[-1].copy()
            i += len(chunk)
        if i < len(targets):
            return self.step_loop(t, y, yd, targets[i:], recorded)
        return t, y, yd, False

    def smallest_margin(self, t, y, yd):
        E = self.system.events_eval
        E.inputs[0][:] = y
        E.inputs[1][:] = yd
        self._drive_into(E.inputs[2], t)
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
        _reset_events(self.eventsfn)
        try:
            sol = self.watch.step(t_end, "normal", tstop=self.seg.t1)
        except SolverError:
            return
        if sol.status == 2 and self.roots_found()[0]:
            t = float(sol.t)
            raise SolverError(self.domain_message(sol.y, sol.yp, t), t)

    def init(self, t, y, yd):
        self.counter.t_last = t
        self.evals_before = (self.stats["residual_evals"], self.stats["jacobian_evals"])
        self.ida.init_step(t, y, yd)

    def roots_found(self):
        fn = self.eventsfn
        found = np.any(np.asarray(fn._i), axis=0) if fn._i else np.zeros(1, bool)
        _reset_events(fn)
        out = np.zeros(2 + self.n_switch_roots, bool)
        out[:found.size] = found
        return out

    def switch(self, t, y, yd, crossed):
        """Bars whose switch function crossed zero: log them, flip their side."""
        s, rec = self.system, self.recorder
        hits = np.flatnonzero(crossed)
        self.side[hits] *= -1
        for k in hits:
            bar = s.bar_ids[k // s.nsw]
            rec.event(t, "switch", bar, "c2_plus" if self.side[k] > 0 else "c2_minus")
        self.stats["switches"] += hits.size
        if self.switching == "exact":
            # at the crossing s = -+1e-12, so the flipped c2 changes the porosity rate
            # by ~1e-14: IDA's ydot stays consistent and a re-initialisation is enough
            s.set_modes(self.side)
            self.init(t, y, yd)
            self.stats["restarts"] += 1

    # -- messages ---------------------------------------------------------------------------
    def domain_message(self, y, yd, t):
        s = self.system
        drive = s.drive(self.seg, t)
        mon = s.monitor(y, yd, drive)[:, :len(s.bar.bound_names)]
        k, c = np.unravel_index(np.argmin(mon), mon.shape)
        bar = s.bar_ids[k]
        i, j = s.scene.geometry.bars[bar]
        states = ", ".join(f"{name} = {v:.6g}"
                           for name, v in zip(s.law.states, s.states_of(y)[k]))
        return (f"bar {bar} (nodes {i}-{j}) left the admissible domain at t = {t:.10g}: "
                f"{s.bar.bound_names[c]} no longer holds"
                + (f" ({states})" if states else ""))

    def failure_message(self, sol, t):
        s = self.system
        status = int(sol.status)
        text = str(sol.message).rstrip(".")
        hint = {
            -1: f"more than max_steps = {self.max_steps} steps between two output times; "
                f"raise [solver] max_steps, output more often, or loosen rtol",
            -3: "error test failures: the solution is not smooth here or the tolerances "
                "are too tight for the problem's scale",
            -4: "Newton (corrector) failures: the equilibrium Jacobian may be singular "
                "(the DAE leaving index 1) or the state may have left the model's domain",
        }.get(status, "see the SUNDIALS message")
        diagnosis = ""
        if status in (-3, -4) and s.n_x:
            diagnosis = singular_equilibrium(s, np.asarray(sol.y), self.seg, t)
        said = [line.strip() for line in self.sundials.getvalue().splitlines()
                if line.strip()]
        step = ""
        if said and " and h = " in said[-1]:
            step = f" with step h = {said[-1].split(' and h = ')[1].split(',')[0]}"
        return (f"IDA failed at t = {t:.10g}{step}: {text} (status {status}); {hint}"
                + (f"; {diagnosis}" if diagnosis else ""))

    def finish(self):
        for solver, jac_calls in self.solvers:
            if not self.dense and jac_calls[0] == 0:
                _KEEP_ALIVE.append(solver)
        self.stats["steps"] = self.counter.steps
        self.recorder.steps = self.counter.steps
        self.stats["events"] = len(self.recorder.events)
        self.stats["linear_solver"] = self.linear_solver
        if self.timing is not None:
            self.stats["timing"] = self.timing


def choose_linear_solver(system, choice, switching="continuous"):
    """The linear solver for a system: ``choice``, or by size for "auto".

    Measured on porous grids (docs/performance.md, studies/linear_solvers.py): IDA's
    dense LU is fastest up to a few tens of unknowns and falls far behind above (65 s
    against 0.34 s at 2310); SuperLU_MT on the whole matrix ("sparse") is fastest up to
    about 4000 unknowns on oscillation runs, thousands of short steps (1.6x the
    condensed path at 646 unknowns, 1.5x at 2886) -- recovery runs cross over lower,
    near 2300, but cost far less; the condensed path (GMRES preconditioned by the exact
    solve through the positions) wins above (1.3-1.6x at 7686, 2.6x at 24,198, 3.8x
    at 78,406 unknowns).  Exact switching re-initialises IDA at every switch,
    which SuperLU_MT leaks memory on: it takes the condensed path instead."""
    if choice not in LINEAR_SOLVERS:
        raise ValueError(f"linear_solver {choice!r}: one of {', '.join(LINEAR_SOLVERS)}")
    if choice != "auto":
        return choice
    if system.n <= DENSE_LIMIT:
        return "dense"
    if system.n <= SPARSE_LIMIT and switching != "exact":
        return "sparse"
    return "condensed"


def _without_unknowns(system, recorder):
    """A scene with nothing to integrate (elastic bars between prescribed nodes): the
    solution is the protocol itself, evaluated at the output times."""
    empty = np.zeros(0)
    protocol = system.scene.protocol
    segments = protocol.segments()
    if protocol.has_conditions or "force" in protocol.controls:
        raise SolverError("a scene without unknowns cannot end phases on conditions "
                          "or prescribe forces")
    for t in system.scene.output_times:
        seg = next(s for s in segments if t <= s.t1 * (1 + 1e-14))
        drive = system.drive(seg, t)
        margins = system.monitor(empty, empty, drive)[:, :len(system.bar.bound_names)]
        if margins.size and margins.min() < 0:
            k = int(np.argmin(margins.min(axis=1)))
            raise SolverError(f"bar {system.bar_ids[k]} left the admissible domain at "
                              f"t = {t:.10g}", t)
        recorder.record(t, empty, empty, drive, seg.value(t))
    return {"steps": 0, "residual_evals": 0, "jacobian_evals": 0}


def _reset_events(fn):
    """Forget recorded events: scikit-sundae accumulates them on the function object
    (and a past terminal event would stop every later call at once)."""
    for name in ("_i", "_t", "_y", "_yp"):
        getattr(fn, name, []).clear()
    if hasattr(fn, "_i_cnt"):
        fn._i_cnt[:] = 0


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
