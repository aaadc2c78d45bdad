"""What the protocol imposes on the DAE at time t: the drive vector (model.md 5).

Every graph of a system takes the protocol through one small vector,

    drive = [u_applied, F_target, c_force]

``u_applied`` -- the displacement of the driven nodes along the stretch direction
(strain control: eps(t) H times the side's sign); ``F_target`` -- the total reaction
force prescribed under force control; ``c_force`` -- 1 in force-controlled phases, 0 in
strain-controlled ones (the driven boundary's row switches between force balance and
the prescribed displacement, see :meth:`daetissue.dae.system.System.force_control_row`).

:class:`SegmentDrive` is that vector for one protocol segment: at a time, for many
times, its rate, and -- on the integrators' hot path -- filled into a buffer in place.
"""

import math

import numpy as np

U_APPLIED, F_TARGET, C_FORCE = 0, 1, 2      # the slots of the drive vector
SIZE = 3


class SegmentDrive:
    """The drive vector of one protocol segment.

    Parameters
    ----------
    segment : daetissue.scene.protocol.Segment
        The running phase: value(t) = value0 + rate (t - t0) + amplitude sin(...).
    sign, H : float
        Side of the driven boundary (+1 at the larger coordinate) and the reference
        distance fixed -> driven, length units: u_applied = sign H eps(t).
    u_index : int or None
        Under force control, the unknown of the driven boundary's displacement.
    """

    __slots__ = ("segment", "sign", "H", "u_index", "force", "scale", "constants")

    def __init__(self, segment, sign, H, u_index=None):
        self.segment, self.sign, self.H, self.u_index = segment, sign, H, u_index
        self.force = segment.control == "force"
        self.scale = 1.0 if self.force else sign * H
        s = segment
        # kept flat for the callbacks (read once per residual evaluation)
        self.constants = (s.value0 * self.scale, s.rate * self.scale, s.t0,
                          s.amplitude * self.scale, s.omega, s.phase_t0,
                          F_TARGET if self.force else U_APPLIED)

    def at(self, t):
        """The drive vector at time t, shape (3,)."""
        v = self.segment.value(t)
        if self.force:
            return np.array([0.0, v, 1.0])
        return np.array([self.scale * v, 0.0, 0.0])

    def many(self, times):
        """The drive vectors at an array of times, shape (len(times), 3)."""
        v = self.segment.values(times)
        out = np.zeros((v.size, SIZE))
        if self.force:
            out[:, F_TARGET], out[:, C_FORCE] = v, 1.0
        else:
            out[:, U_APPLIED] = self.scale * v
        return out

    def rate(self, t):
        """d(drive)/dt at time t."""
        dv = self.segment.value_rate(t)
        if self.force:
            return np.array([0.0, dv, 0.0])
        return np.array([self.scale * dv, 0.0, 0.0])

    def fill(self, arr, t):
        """Write the drive vector at t into ``arr`` in place (the callbacks' path)."""
        v0, rate, t0, amplitude, omega, phase_t0, slot = self.constants
        v = v0 + rate * (t - t0)
        if amplitude:
            v += amplitude * math.sin(omega * (t - phase_t0))
        arr[0] = arr[1] = 0.0
        arr[slot] = v
        arr[2] = slot

    def strain(self, t, y):
        """The applied strain at time t for state y -- or at an array of times for the
        rows of y.  Under force control it is the driven boundary's displacement over H."""
        if self.force:
            return self.sign * y[..., self.u_index] / self.H
        return self.segment.values(t) if np.ndim(t) else self.segment.value(t)
