"""SUNDIALS IDA (scikit-sundae) on the assembled DAE, adaptive in order and step.

The loop, and why it has this shape (see ../shared/spec/solver-notes.md):

* The protocol is cut at its breakpoints; each smooth segment is integrated with the
  breakpoint as IDA's stop time, and the next one restarts there from a consistent
  state (equilibrium re-solved, rates recomputed) -- IDA never steps across a kink.
* Within a segment, ``solve()`` is called on chunks of output times: ``solve`` with a
  two-point span stores every internal step (a memory trap), and a chunk holding all
  outputs of a long segment would neither stream to disk nor fit in memory for large
  tissues.  The chunk length adapts to about a second of wall time and a memory cap.
* IDA exposes no step counter, so one root function is always present: it counts
  accepted steps (it is evaluated once at the end of each step) and watches the
  admissible domain of every bar (length, resting length, porosity range), stopping
  the run exactly where a bar leaves it.
* A NaN in the residual can make IDA spin without advancing, so non-finite residuals
  raise at once, naming the bar and the time.
* An IDA object with the sparse solver that never factorised crashes the interpreter
  when freed; such objects are kept alive.
"""

import math
import time
import warnings

import numpy as np
import sksundae as sun

from ..diagnose import singular_equilibrium
from ..errors import SolverError

_KEEP_ALIVE = []            # sparse IDA objects that must never be freed (see above)
DENSE_LIMIT = 40            # up to this many unknowns the dense LAPACK-free solver wins
MEMORY_CAP = 64e6           # bytes of y and y' that one solve() may hold


class _Interrupted(Exception):
    pass


class _Counter:
    """Counts accepted steps from the root-function calls.

    IDA evaluates the root functions once at the end of every step, and also at the
    output times it interpolates to (and at the start); those are excluded.  Each
    ``solve()`` ends with a step landing exactly on its stop time, an output time
    itself, which is added when the solve completes.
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


def integrate(system, recorder, rtol=1e-6, atol=1e-9, max_steps=100000, profile=False):
    """Integrate the scene's protocol with IDA; returns a stats dict.

    Raises SolverError when the run cannot go on; everything recorded so far stays in
    ``recorder``.
    """
    scene = system.scene
    segments = scene.protocol.segments()
    outputs = scene.output_times
    n, nx = system.n, system.n_x
    if n == 0:
        return _without_unknowns(system, recorder, segments, outputs)
    counter = _Counter()
    stats = {"steps": 0, "residual_evals": 0, "jacobian_evals": 0, "restarts": 0}
    timing = {"residual": 0.0, "jacobian": 0.0, "events": 0.0} if profile else None

    # -- the segment whose drive the callbacks see --------------------------------------
    current = {"seg": segments[0]}

    def strain_of(seg, t, y):
        if seg.control == "force":
            return system.sign * y[system.u_index] / system.H
        return seg.value(t)

    def drive_into(arr, t):
        seg = current["seg"]
        v = seg.value0 + seg.rate * (t - seg.t0)
        if seg.amplitude:
            v += seg.amplitude * math.sin(seg.omega * (t - seg.phase_t0))
        if seg.control == "force":
            arr[0], arr[1], arr[2] = 0.0, v, 1.0
        else:
            arr[0], arr[1], arr[2] = system.sign * system.H * v, 0.0, 0.0

    # -- callbacks ---------------------------------------------------------------------
    R = system.residual_eval
    r_y, r_yd, r_drive = R.inputs[0], R.inputs[1], R.inputs[2]
    r_out, r_trigger = R.outputs[0], R._trigger

    def resfn(t, y, yp, res):
        r_y[:] = y
        r_yd[:] = yp
        drive_into(r_drive, t)
        r_trigger()
        if not math.isfinite(r_out.dot(r_out)):
            bad = int(np.flatnonzero(~np.isfinite(r_out))[0])
            raise SolverError(f"non-finite residual at t = {t:.10g} in "
                              f"{describe_row(system, bad)}: the state left the model's "
                              f"domain", t)
        res[:] = r_out

    J = system.jacobian_eval
    j_y, j_yd, j_drive, j_cj = J.inputs[0], J.inputs[1], J.inputs[2], J.inputs[5]
    j_out, j_trigger = J.outputs[0], J._trigger
    dense = n <= DENSE_LIMIT
    rows, cols = system.pattern_rows, system.pattern_cols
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

    E = system.events_eval
    e_y, e_yd, e_drive = E.inputs[0], E.inputs[1], E.inputs[2]
    e_out, e_trigger = E.outputs[0], E._trigger
    excluded = counter.excluded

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

    eventsfn.terminal = [True]
    eventsfn.direction = [-1]

    if profile:
        resfn, jacfn, eventsfn = _timed(resfn, timing, "residual"), \
            _timed(jacfn, timing, "jacobian"), _timed_events(eventsfn, timing)

    options = dict(rtol=rtol, atol=atol, max_num_steps=int(max_steps),
                   algebraic_idx=list(range(nx)) or None, jacfn=jacfn,
                   eventsfn=eventsfn, num_events=1)
    if dense:
        options["linsolver"] = "dense"
    else:
        options.update(linsolver="sparse", sparsity=system.sparsity())
    with warnings.catch_warnings():
        # sksundae says its own sparse finite differences are unused: that is the point
        warnings.simplefilter("ignore", UserWarning)
        solver = sun.ida.IDA(resfn, **options)

    def keep_if_unfactorised():
        if not dense and jac_calls[0] == 0:
            _KEEP_ALIVE.append(solver)

    # -- consistent start ----------------------------------------------------------------
    seg = segments[0]
    current["seg"] = seg
    drive = system.drive(seg, 0.0)
    y = system.equilibrate(system.initial_y(), drive, t=0.0)
    yd = system.rates(y, drive, system.drive_rate(seg, 0.0))
    recorder.record(0.0, y, yd, drive, strain_of(seg, 0.0, y))
    out_i = 1
    t = 0.0
    chunk = 8
    cap = max(2, int(MEMORY_CAP / (16 * max(n, 1))))

    try:
        for k_seg, seg in enumerate(segments):
            current["seg"] = seg
            if k_seg > 0:
                drive = system.drive(seg, t)
                y = system.equilibrate(y, drive, t=t)
                yd = system.rates(y, drive, system.drive_rate(seg, t))
                stats["restarts"] += 1
            # output times inside this segment (the segment end closes it)
            targets = []
            while out_i < len(outputs) and outputs[out_i] <= seg.t1 * (1 + 1e-14):
                targets.append(float(outputs[out_i]))
                out_i += 1
            recorded = set(targets)
            if not targets or targets[-1] < seg.t1:
                targets.append(seg.t1)
            pos = 0
            while pos < len(targets):
                part = targets[pos:pos + chunk]
                pos += len(part)
                span = [t] + part
                if len(span) == 2:                     # a 2-point span means "store every step"
                    span = [t, 0.5 * (t + span[1]), span[1]]
                excluded.clear()
                excluded.update(span)
                wall = time.perf_counter()
                sol = solver.solve(np.array(span), y, yd)
                wall = time.perf_counter() - wall
                if timing is not None:
                    timing["solve"] = timing.get("solve", 0.0) + wall
                if sol.success and sol.status != 2:
                    counter.steps += 1
                stats["residual_evals"] += int(sol.nfev)
                stats["jacobian_evals"] += int(sol.njev)
                recorder.steps = counter.steps
                _reset_events(eventsfn)
                for tk, yk, ypk in zip(sol.t[1:], sol.y[1:], sol.yp[1:]):
                    if tk in recorded:
                        drive_into(r_drive, tk)
                        recorder.record(tk, yk, ypk, r_drive.copy(), strain_of(seg, tk, yk))
                if sol.status == 2:                    # admissibility root: terminal
                    y_ev, yp_ev, t_ev = sol.y[-1], sol.yp[-1], float(sol.t[-1])
                    raise SolverError(_domain_message(system, y_ev, yp_ev, t_ev, current),
                                      t_ev)
                if not sol.success:
                    t_fail = float(sol.t[-1])
                    raise SolverError(_failure_message(system, sol, t_fail, max_steps,
                                                       sol.y[-1], current), t_fail)
                t, y, yd = float(sol.t[-1]), sol.y[-1].copy(), sol.yp[-1].copy()
                # about one second of wall per chunk, within the memory cap
                rate = chunk / max(wall, 1e-6)
                chunk = int(min(cap, max(2, min(4 * chunk, rate * 1.0))))
    finally:
        keep_if_unfactorised()
        stats["steps"] = counter.steps
        recorder.steps = counter.steps
    if timing is not None:
        stats["timing"] = timing
    return stats


def _without_unknowns(system, recorder, segments, outputs):
    """A scene with nothing to integrate (elastic bars between prescribed nodes): the
    solution is the protocol itself, evaluated at the output times."""
    empty = np.zeros(0)
    for t in outputs:
        seg = next(s for s in segments if t <= s.t1 * (1 + 1e-14))
        drive = system.drive(seg, t)
        margins = system.monitor(empty, empty, drive)[:, :len(system.bar.bound_names)]
        if margins.size and margins.min() < 0:
            raise SolverError(_domain_message(system, empty, empty, t, {"seg": seg}), t)
        recorder.record(t, empty, empty, drive, seg.value(t))
    return {"steps": 0, "residual_evals": 0, "jacobian_evals": 0}


def _reset_events(fn):
    """Forget recorded events: scikit-sundae accumulates them on the function object,
    and a past terminal event would otherwise stop every later solve at once."""
    for name in ("_i", "_t", "_y", "_yp"):
        getattr(fn, name, []).clear()
    if hasattr(fn, "_i_cnt"):
        fn._i_cnt[:] = 0


def _domain_message(system, y, yp, t, current):
    drive = system.drive(current["seg"], t)
    mon = system.monitor(y, yp, drive)[:, :len(system.bar.bound_names)]
    k, c = np.unravel_index(np.argmin(mon), mon.shape)
    bar = system.bar_ids[k]
    i, j = system.scene.geometry.bars[bar]
    states = ", ".join(f"{name} = {v:.6g}" for name, v in
                       zip(system.law.states, system.states_of(y)[k]))
    return (f"bar {bar} (nodes {i}-{j}) left the admissible domain at t = {t:.10g}: "
            f"{system.bar.bound_names[c]} no longer holds"
            + (f" ({states})" if states else ""))


def _failure_message(system, sol, t, max_steps, y, current):
    status = int(sol.status)
    text = str(sol.message).rstrip(".")
    hint = {
        -1: f"more than max_steps = {max_steps} steps between two output times; raise "
            f"[solver] max_steps, output more often, or loosen rtol",
        -3: "error test failures: the solution is not smooth here or the tolerances are "
            "too tight for the problem's scale",
        -4: "Newton (corrector) failures: the equilibrium Jacobian may be singular "
            "(the DAE leaving index 1) or the state may have left the model's domain",
    }.get(status, "see the SUNDIALS message")
    diagnosis = ""
    if status in (-3, -4) and system.n_x:
        diagnosis = singular_equilibrium(system, y, current["seg"], t)
    return (f"IDA failed at t = {t:.10g}: {text} (status {status}); {hint}"
            + (f"; {diagnosis}" if diagnosis else ""))


def _timed(fn, timing, key):
    clock = time.perf_counter

    def wrapped(*args):
        start = clock()
        fn(*args)
        timing[key] += clock() - start

    import inspect
    wrapped.__signature__ = inspect.signature(fn)
    return wrapped


def _timed_events(fn, timing):
    wrapped = _timed(fn, timing, "events")
    wrapped.terminal, wrapped.direction = fn.terminal, fn.direction
    return wrapped
