"""The contract between the protocol driver and an integrator.

The driver (daetissue.solvers.driver) owns the protocol: phases, breakpoints, the
consistent (re)start at every segment, phase-end conditions, output times, the
record of the start and of the end.  An integrator owns only the time stepping inside
one smooth segment.  A new integrator implements :class:`Integrator`:

1. ``__init__(system, recorder, **options)``: ``system`` is the assembled DAE
   (daetissue.dae.system.System), ``recorder`` takes states with
   ``recorder.record(t, y, yd, drive_vector, strain)``, logs events with
   ``recorder.event(t, kind, bar, detail)`` and shows progress from ``recorder.steps``.
2. ``begin(t, y, yd, drive)`` is called once, at t = 0, with the consistent start of
   the first segment, before anything is recorded.
3. ``advance(run, t, y, yd, targets)`` integrates from the consistent state
   (t, y, yd) over ``run`` (a :class:`Running` segment: the protocol segment, its
   drive and its resolved end condition or None) and returns an :class:`Advance`:
   * it records the state at every time of ``targets`` (sorted, in (t, run.t1]) that
     it reaches, and nothing else;
   * it stops at ``run.t1``, or at the first time where ``run.condition`` is met,
     located to the integrator's accuracy (``Advance.ended`` True; the driver logs
     the event and records the state there if that time is a target);
   * it never steps across ``run.t1``: the next segment may start with a kink;
   * on failure it raises SolverError with the time; what it recorded stays;
   * with remodelling (``scene.remodelling``), it stops where the bars of the rule may
     have changed (``Advance.remodel`` True, the target there not recorded): IDA at a
     root of ``remodeller.topology.roots``, the theta-scheme after the step at whose
     end the filtered Delaunay triangulation differs (the thesis's staggered update).
     The driver then rebuilds the system and calls ``rebuilt(system)``.
   Each call starts from the state it is given: nothing carries over between calls
   except the integrator's own counters (a restart is a new call).
4. ``stats`` is a dict with at least ``steps``, ``residual_evals`` and
   ``jacobian_evals``, kept current while the run goes (a failed run reports them).
5. ``finish()`` is called whatever happened, after the last call.
6. With remodelling, the driver sets ``remodeller`` (daetissue.solvers.driver.Remodeller)
   before ``begin`` and calls ``rebuilt(system)`` after every change of the bars (and
   ``retopologised()`` after a stop at which they did not change): the integrator
   continues with the new system, its counters carried over.
"""

from dataclasses import dataclass

import numpy as np

from ..errors import SolverError


class ProtocolError(SolverError):
    """A phase cannot run as written (its condition is already met at its start)."""


@dataclass
class Condition:
    """A running phase's end condition with its threshold resolved: the phase ends
    where ``margin`` (positive until then) reaches zero."""

    quantity: str           # "force" | "strain"
    sense: float            # +1: ends below the threshold; -1: above
    threshold: float
    text: str               # as the scene says it, for messages

    def margin(self, force, strain):
        return self.sense * ((force if self.quantity == "force" else strain)
                             - self.threshold)


@dataclass
class Running:
    """One protocol segment as it runs: the segment, its drive, its end condition."""

    segment: object          # daetissue.scene.protocol.Segment
    drive: object            # daetissue.dae.drive.SegmentDrive
    condition: Condition | None

    @property
    def t1(self):
        return self.segment.t1


@dataclass
class Advance:
    """Where an integrator stopped: the state there, whether the condition ended the
    segment, and whether the bars may have changed there (remodelling)."""

    t: float
    y: np.ndarray
    yd: np.ndarray
    ended: bool = False
    remodel: bool = False


class Integrator:
    """Base class of the integrators (see the module docstring for the contract)."""

    remodeller = None        # set by the driver when the scene remodels

    def __init__(self, system, recorder):
        self.system, self.recorder = system, recorder
        self.stats = {"steps": 0, "residual_evals": 0, "jacobian_evals": 0}

    def begin(self, t, y, yd, drive):
        """Called once at t = 0 with the consistent start, before the first record."""

    def advance(self, run, t, y, yd, targets):
        raise NotImplementedError

    def rebuilt(self, system):
        """Continue with ``system`` (the same nodes, other bars) from the next advance."""
        self.system = system

    def retopologised(self):
        """The topology's root functions changed, the bars did not."""

    def finish(self):
        """Called after the last advance, whatever happened."""


def measure(system, drive, t, y, yd):
    """The force on the driven boundary and the applied strain at (t, y, ydot)."""
    force, *_ = system.observe(y, yd, drive.at(t))
    return force, drive.strain(t, y)
