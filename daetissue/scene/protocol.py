"""Stretch protocols (model.md 5): what the driven boundary does, phase by phase.

A protocol is a list of :class:`Phase` objects.  Each phase controls either the applied
strain of the driven boundary (it moves rigidly by eps(t) H along the stretch
direction) or the total reaction force on it (the boundary is then free along the
direction, one extra unknown); its value starts where the previous phase left it (or
jumps to ``value``), changes at ``rate`` (or ramps to ``target``), may carry a
sinusoid, and ends after ``duration`` or when a condition on the force or strain is met
(``until``) -- at the root-found time.

The interface page's tables are phases too: ``strain = [[t, eps], ...]`` (or
``force = [[t, F], ...]``) gives one phase per knot interval with the knot values, a
hold to ``end``, and the ``oscillation`` window cuts them where it starts and ends.
Every phase boundary is a breakpoint: the integrators stop there and restart; they
never step across a kink.
"""

from dataclasses import dataclass
import math

import numpy as np

QUANTITIES = ("force", "strain")


@dataclass
class Condition:
    """End a phase when ``quantity`` falls below / rises above ``threshold``.

    With ``relative``, the threshold is a fraction of the quantity's value at the
    phase start ("hold until the force has fallen to 50%": force_below 0.5 relative).
    """

    quantity: str
    sense: str          # "below" | "above"
    threshold: float
    relative: bool = False

    def resolve(self, start_value):
        return self.threshold * start_value if self.relative else self.threshold

    def describe(self):
        how = "of its value at the phase start" if self.relative else "(absolute)"
        return f"{self.quantity}_{self.sense} {self.threshold:g} {how}"


@dataclass
class Segment:
    """One phase as it runs, on [t0, t1]:

    value(t) = value0 + rate (t - t0) + amplitude sin(omega (t - phase_t0))

    ``control`` says what the value is ("strain" or "force"); ``condition`` (with
    its ``threshold`` resolved to an absolute value) may end it before t1.
    """

    t0: float
    t1: float
    control: str = "strain"
    value0: float = 0.0
    rate: float = 0.0
    amplitude: float = 0.0
    omega: float = 0.0
    phase_t0: float = 0.0
    index: int = 0
    condition: Condition | None = None
    threshold: float = math.nan

    def value(self, t):
        v = self.value0 + self.rate * (t - self.t0)
        if self.amplitude:
            v += self.amplitude * math.sin(self.omega * (t - self.phase_t0))
        return v

    def values(self, t):
        """value(t) for an array of times."""
        t = np.asarray(t, float)
        v = self.value0 + self.rate * (t - self.t0)
        if self.amplitude:
            v = v + self.amplitude * np.sin(self.omega * (t - self.phase_t0))
        return v

    def value_rate(self, t):
        d = self.rate
        if self.amplitude:
            d += self.amplitude * self.omega * math.cos(self.omega * (t - self.phase_t0))
        return d


@dataclass
class Phase:
    """One phase of a protocol (see the module docstring)."""

    index: int
    control: str = "strain"
    value: float | None = None          # at the start; None: continue from the current
    rate: float = 0.0
    target: float | None = None         # ramp to it over ``duration``
    duration: float | None = None
    until: Condition | None = None
    amplitude: float = 0.0
    frequency: float = 0.0
    oscillation_t0: float | None = None  # absolute phase origin; None: the phase start

    def start(self, t0, current, end):
        """The Segment this phase runs from t0, the controlled quantity being at
        ``current`` there (used unless ``value`` is given)."""
        value0 = current if self.value is None else self.value
        rate = self.rate
        if self.target is not None:
            rate = (self.target - value0) / self.duration
        t1 = end if self.duration is None else min(t0 + self.duration, end)
        seg = Segment(t0, t1, self.control, value0, rate, self.amplitude,
                      2 * math.pi * self.frequency,
                      t0 if self.oscillation_t0 is None else self.oscillation_t0,
                      self.index, self.until)
        return seg


@dataclass
class Protocol:
    phases: list
    end: float
    oscillation: tuple | None = None     # (amplitude, frequency, start, end) of a table
    probe: str = "signal"                # "signal" | "linear" (moduli without cycles)

    @property
    def controls(self):
        return {p.control for p in self.phases}

    @property
    def has_conditions(self):
        return any(p.until is not None for p in self.phases)

    def segments(self):
        """The segments of a protocol whose phases all have fixed times and values
        (a table protocol); phases that end on conditions need the run."""
        out, t = [], 0.0
        for phase in self.phases:
            if t >= self.end:
                break
            seg = phase.start(t, phase.value if phase.value is not None else 0.0, self.end)
            out.append(seg)
            t = seg.t1
        return out


def from_table(knots, end, control="strain", oscillation=None):
    """Phases of a piecewise-linear table (knots: (k, 2) times and values), held after
    the last knot until ``end``, with an optional oscillation (amplitude, frequency,
    start, end) added on its window."""
    knots = np.asarray(knots, float)
    cuts = set(knots[:, 0]) | {end}
    if oscillation is not None:
        cuts |= {oscillation[2], oscillation[3]}
    cuts = sorted(t for t in cuts if 0 <= t <= end)
    table = lambda t: float(np.interp(t, knots[:, 0], knots[:, 1]))
    phases = []
    for a, b in zip(cuts[:-1], cuts[1:]):
        phase = Phase(len(phases), control, value=table(a),
                      rate=(table(b) - table(a)) / (b - a), duration=b - a)
        if oscillation is not None:
            amp, freq, start, stop = oscillation
            if start <= 0.5 * (a + b) <= stop:
                phase.amplitude, phase.frequency, phase.oscillation_t0 = amp, freq, start
        phases.append(phase)
    if not phases:                       # a table that lasts no time at all
        phases.append(Phase(0, control, value=table(0.0), duration=0.0))
    return phases
