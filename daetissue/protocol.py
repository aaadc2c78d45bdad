"""Stretch protocols: the applied strain eps(t) of the driven boundary (model.md 5).

A protocol is cut at its breakpoints (every knot of the piecewise-linear table, and the
start and end of the oscillation window) into :class:`Segment` objects on which the drive
is smooth.  Integrators stop at every breakpoint and restart there; they never step
across a kink.
"""

from dataclasses import dataclass, field
import math

import numpy as np


@dataclass
class Segment:
    """Smooth piece of the drive on [t0, t1]:

    value(t) = value0 + rate (t - t0) + amplitude sin(omega (t - phase_t0))

    ``control`` says what the value is: "strain" (applied strain of the driven boundary)
    or "force" (total reaction force prescribed on it).
    """

    t0: float
    t1: float
    control: str = "strain"
    value0: float = 0.0
    rate: float = 0.0
    amplitude: float = 0.0
    omega: float = 0.0
    phase_t0: float = 0.0

    def value(self, t):
        v = self.value0 + self.rate * (t - self.t0)
        if self.amplitude:
            v += self.amplitude * math.sin(self.omega * (t - self.phase_t0))
        return v

    def value_rate(self, t):
        d = self.rate
        if self.amplitude:
            d += self.amplitude * self.omega * math.cos(self.omega * (t - self.phase_t0))
        return d


@dataclass
class Oscillation:
    amplitude: float
    frequency: float      # Hz
    start: float
    end: float

    @property
    def omega(self):
        return 2 * math.pi * self.frequency


@dataclass
class Protocol:
    """Piecewise-linear strain knots, held after the last knot until ``end``,
    plus an optional sinusoid on a time window."""

    knots: np.ndarray                     # (k, 2): time, strain
    end: float
    oscillation: Oscillation | None = None
    control: str = "strain"

    @property
    def breakpoints(self):
        """Times in (0, end) where the drive has a kink or a jump, sorted."""
        times = set(float(t) for t in self.knots[:, 0])
        if self.oscillation is not None:
            times |= {self.oscillation.start, self.oscillation.end}
        return sorted(t for t in times if 0 < t < self.end)

    def segments(self):
        """The protocol as a list of smooth segments covering [0, end]."""
        cuts = [0.0] + self.breakpoints + [self.end]
        out = []
        for a, b in zip(cuts[:-1], cuts[1:]):
            mid = 0.5 * (a + b)
            v0 = self._table(a)
            rate = (self._table(b) - v0) / (b - a)
            seg = Segment(a, b, self.control, v0, rate)
            osc = self.oscillation
            if osc is not None and osc.start <= mid <= osc.end:
                seg.amplitude, seg.omega, seg.phase_t0 = osc.amplitude, osc.omega, osc.start
            out.append(seg)
        return out

    def value(self, t):
        """eps(t) (or F(t) under force control); right-continuous where it jumps."""
        v = self._table(t)
        osc = self.oscillation
        if osc is not None and osc.start <= t < osc.end:
            v += osc.amplitude * math.sin(osc.omega * (t - osc.start))
        return v

    def _table(self, t):
        """The piecewise-linear table at t (continuous: knot times strictly increase)."""
        times, values = self.knots[:, 0], self.knots[:, 1]
        if t <= times[0]:
            return float(values[0])
        if t >= times[-1]:
            return float(values[-1])
        return float(np.interp(t, times, values))
