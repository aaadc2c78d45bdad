"""The one protocol driver: phases, breakpoints, conditions, outputs, restarts.

The protocol runs phase by phase (daetissue.scene.protocol); each phase is one smooth
segment whose end is a breakpoint.  At every segment start the driver re-solves the
equilibrium and the consistent rates (daetissue.dae.consistent) and hands the segment
to the integrator (the contract in daetissue.solvers.base), which never steps across
its end.  A phase that ends on a condition (force below a threshold, ...) ends where
the integrator locates the condition; outputs after it belong to the next phase.
"""

from dataclasses import asdict

import numpy as np

from ..dae.consistent import at_segment_start, equilibrate
from ..dae.diagnosis import domain_exit
from ..errors import SolverError
from ..scene import protocol
from .base import Condition, ProtocolError, Running, measure

SEGMENT_END_SLACK = 1e-14   # an output within this relative distance of a segment's end
                            # belongs to it (outputs are typed, ends are computed)


def run_protocol(system, recorder, integrator, resume=None):
    """Run the scene's protocol with ``integrator``; returns the integrator's stats.

    ``resume`` = (context, t, y): continue from a checkpoint -- the phase described by
    ``context`` (as :func:`context_of` wrote it) from the state y at time t.  Raises
    SolverError when the run cannot go on; everything recorded so far stays in
    ``recorder``.  ``integrator.finish()`` is called whatever happens.
    """
    try:
        _phases(system, recorder, integrator, resume)
    finally:
        integrator.finish()
    return integrator.stats


def context_of(k, run):
    """The running phase as a JSON-able dict (for checkpoints)."""
    return {"phase": k, "segment": asdict(run.segment),
            "condition": None if run.condition is None else asdict(run.condition)}


def _restored(context):
    """(phase index, Segment, Condition or None) of a checkpoint's context."""
    seg = dict(context["segment"])
    if seg["condition"] is not None:
        seg["condition"] = protocol.Condition(**seg["condition"])
    cond = context["condition"]
    return (context["phase"], protocol.Segment(**seg),
            None if cond is None else Condition(**cond))


def _phases(system, recorder, integrator, resume=None):
    scene = system.scene
    phases, end = scene.protocol.phases, scene.protocol.end
    outputs = scene.output_times
    first = phases[0]
    segment = first.start(0.0, 0.0 if first.value is None else first.value, end)
    drive = system.drive_of(segment)
    t = 0.0
    yd = None
    out_i = 0
    start_k = 0
    if resume is None:
        y = equilibrate(system, system.layout.initial_y(), drive.at(0.0), t=0.0)
    else:
        context, t, y = resume
        start_k, segment, condition = _restored(context)
        drive = system.drive_of(segment)
        out_i = int(np.searchsorted(outputs, t, side="right"))
    for k, phase in enumerate(phases):
        if k < start_k:
            continue
        if t >= end:
            break
        resumed = resume is not None and k == start_k
        if k > 0 and not resumed:
            force, strain = measure(system, drive, t, y, yd)
            segment = phase.start(t, force if phase.control == "force" else strain, end)
            drive = system.drive_of(segment)
        y, yd = at_segment_start(system, y, drive, t)
        run = Running(segment, drive, condition if resumed else
                      start_condition(system, segment, drive, t, y, yd))
        recorder.phase(context_of(k, run))
        if k == start_k:                   # the first segment this call runs
            integrator.begin(t, y, yd, drive)
            if not resumed:
                recorder.record(0.0, y, yd, drive.at(t), drive.strain(t, y))
                out_i = 1
        targets = []
        while out_i < len(outputs) and outputs[out_i] <= segment.t1 * (1 + SEGMENT_END_SLACK):
            targets.append(float(outputs[out_i]))
            out_i += 1
        t_start = t
        stop = integrator.advance(run, t, y, yd, targets)
        t, y, yd = stop.t, stop.y, stop.yd
        if not stop.ended and t > t_start and t >= segment.t1:
            recorder.event(t, "phase", -1, f"phase {segment.index} ended: "
                                           + ("the end of the protocol" if t >= end
                                              else "its duration"))
        if stop.ended:
            recorder.event(t, "phase", -1, f"phase {segment.index} ended: "
                                           f"{segment.condition.describe()}")
            if t in targets:
                recorder.record(t, y, yd, drive.at(t), drive.strain(t, y))
            # the phase ended on its condition: outputs after it belong to the next
            out_i = int(np.searchsorted(outputs, t, side="right"))
    if recorder.last_time is not None and recorder.last_time < t:
        recorder.record(t, y, yd, drive.at(t), drive.strain(t, y))


def start_condition(system, segment, drive, t, y, yd):
    """The segment's end condition with its threshold resolved at the phase start, or
    None; ProtocolError if it is already met there."""
    cond = segment.condition
    if cond is None:
        return None
    force, strain = measure(system, drive, t, y, yd)
    start = force if cond.quantity == "force" else strain
    threshold = segment.threshold = cond.resolve(start)
    resolved = Condition(cond.quantity, 1.0 if cond.sense == "below" else -1.0,
                         threshold, cond.describe())
    if resolved.margin(force, strain) <= 0:
        raise ProtocolError(
            f"protocol.phase[{segment.index}]: the end condition {cond.describe()} is "
            f"already met at the phase start (t = {t:g}, {cond.quantity} = "
            f"{start:.6g}, threshold {threshold:.6g})", t)
    return resolved


def without_unknowns(system, recorder):
    """A scene with nothing to integrate (elastic bars between prescribed nodes): the
    solution is the protocol itself, evaluated at the output times."""
    empty = np.zeros(0)
    protocol = system.scene.protocol
    segments = protocol.segments()
    if protocol.has_conditions or "force" in protocol.controls:
        raise SolverError("a scene without unknowns cannot end phases on conditions "
                          "or prescribe forces")
    for t in system.scene.output_times:
        segment = next(s for s in segments if t <= s.t1 * (1 + SEGMENT_END_SLACK))
        drive = system.drive_of(segment)
        vector = drive.at(t)
        margins = system.margins(empty, empty, vector)
        if margins.size and margins.min() < 0:
            raise SolverError(domain_exit(system, empty, empty, vector, t), t)
        recorder.record(t, empty, empty, vector, segment.value(t))
    return {"steps": 0, "residual_evals": 0, "jacobian_evals": 0}
