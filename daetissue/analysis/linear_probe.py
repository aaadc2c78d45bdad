"""Oscillatory rheometry from the linearised DAE (model.md 6, thesis 4.23).

At a state (y, ydot) of the tissue, a small harmonic stretch du e^{i omega t} of the
driven boundary gives the harmonic response dy e^{i omega t} of

    (dF/dy + i omega dF/dydot) dy = -(dF/du) du,

and the force responds by dforce = dforce/dy dy + dforce/du du.  The complex modulus
G* = dforce/deps = G' + i G'' of the whole sample follows (deps = du/H); for one bar of
unit length it is the material's.  Both matrices are the iteration matrix IDA uses,
J(cj) = dF/dy + cj dF/dydot, taken at cj = 0 and cj = 1 (it is linear in cj): no new
derivative of any law is written here.

The linearisation freezes the slowly evolving state (resting lengths, porosities)
over one cycle: it is the tissue's small-amplitude modulus at that state.  The
porosity law's c2(s) s is not smooth at s = 0, and a finite oscillation that makes s
change sign is not small in this sense: it ratchets P up on every cycle (c2_plus >
c2_minus), which no linearisation sees.
"""

import math

import casadi as ca
import numpy as np

from ..dae.condensation import Condensation, PositionsFactor, eliminate, per_bar
from ..dae.drive import C_FORCE, U_APPLIED
from ..model.codegen import mapped
from .moduli import moduli_series


class LinearProbe:
    """Complex moduli of a System at any state and frequency.

    Parameters
    ----------
    system : daetissue.dae.system.System
    """

    def __init__(self, system):
        s = self.system = system
        d = s.dim
        G, _ = mapped(s.bar.residual, s.nb, s.broadcast, compiled=False)(*s.bar_args)
        force = s.reaction(G)
        self.f_force = s.function("force_gradient",
                                  [ca.densify(ca.jacobian(force, s.sym["y"])),
                                   ca.densify(ca.jacobian(force, s.sym["drive"]))])
        self.condensation = con = Condensation(s, d * d) if s.n_x else None
        # every probe time and frequency factorises the same pattern: minimum degree on
        # A^T + A (the complex condensed matrix is symmetric, not Hermitian), ordered
        # once (COLAMD, used before, took 5x longer at 10,000 cells: studies/scale.py);
        # SciPy's pivot threshold 1.0, since the probe's solve is not corrected after
        self.factor = (PositionsFactor(con.rows, con.indptr, "reuse", pivot=1.0)
                       if s.n_x else None)

    def modulus(self, y, yd, drive, frequencies):
        """G* (complex, force per unit strain) at the state, for each frequency (Hz).

        The complex system is solved by static condensation, as IDA's real one is
        (daetissue.dae.condensation): each bar's states are eliminated with its own
        complex block Rz = dr/dz + i omega dr/dzd, and only the positions-only stiffness
        is factorised -- the whole complex matrix would fill in badly under pivoting."""
        s = self.system
        if s.force_control and drive[C_FORCE] != 0:
            raise ValueError("moduli are defined under strain control")
        F_u = s.drive_jacobian(y, yd, drive)[:, U_APPLIED]
        dforce_dy, dforce_du = self.f_force(y, yd, drive, s.modes, s.params)
        dforce_dy = np.array(dforce_dy).ravel()
        dforce_du = float(np.array(dforce_du).ravel()[U_APPLIED])
        if s.nb:
            K, Gz, Rx, Rz0 = s.blocks(y, yd, drive, 0.0)
            Rzd = s.blocks(y, yd, drive, 1.0)[3] - Rz0
        out = []
        for f in np.atleast_1d(frequencies):
            omega = 2 * math.pi * f
            response = dforce_du
            if s.n:
                dy = self._solve(K, Gz, Rx, Rz0 + 1j * omega * Rzd, -F_u.astype(complex),
                                 drive[C_FORCE])
                response = dforce_dy @ dy + dforce_du
            out.append(response * s.sign * s.H)
        return np.array(out)

    def _solve(self, K, Gz, Rx, Rz, r, c_force):
        """(K_xx - K_xz Rz^-1 K_zx) dx = r_x - K_xz Rz^-1 r_z, then dz, all complex."""
        s = self.system
        nx, nb, nz = s.n_x, s.nb, s.nz
        r_x, r_z = r[:nx], r[nx:].reshape(nb, nz)
        Kc, Wx, v = eliminate(K, Gz, Rx, Rz, r_z)
        dx = np.zeros(0, complex)
        if nx:
            con = self.condensation
            coupled = np.einsum("bij,bj->bi", Gz, v).ravel() if nz else np.zeros(nb * s.dim)
            rhs = con.reduce(r_x, coupled, c_force * s.sign)
            dx = self.factor(con.assemble(Kc, c_force).astype(complex)).solve(
                rhs.astype(complex))
        if not nz:
            return dx
        dz = v.T - per_bar(Wx.transpose(1, 2, 0), s.layout.relative_motion(dx))
        return np.concatenate([dx, dz.T.ravel()])


class ProbeTap:
    """The linear probe as a recorder tap: G* at every recorded state inside the
    oscillation window (``probe = "linear"``)."""

    def __init__(self, system):
        self.probe = LinearProbe(system)
        amplitude, self.frequency, self.start, self.end = system.scene.protocol.oscillation
        self.rows = []                                 # (t, G', G'')

    def take(self, t, y, yd, drive):
        if self.start <= t <= self.end:
            G = self.probe.modulus(y, yd, drive, self.frequency)[0]
            self.rows.append((t, G.real, G.imag))


def moduli_table(result, system, first_state, tap=None):
    """The moduli of a run with an oscillation, or None.

    From the signals over sliding windows of ``scene.moduli_cycles`` cycles (moved by
    one cycle), or, with the probe ``tap`` (``probe = "linear"``), the linearised moduli
    it recorded.  G'_n is G' over the linearised G' of the state the run started from
    (``first_state`` = (y, ydot, drive): at rest, or the prestressed state of
    ``initial``, with its consistent rates).

    Parameters
    ----------
    result : daetissue.results.result.Result
    system : daetissue.dae.system.System
    first_state : tuple of arrays
    tap : ProbeTap, optional
    """
    scene = system.scene
    osc = scene.protocol.oscillation
    if osc is None:
        return None
    amplitude, frequency, start, end = osc
    if tap is not None:
        rows = np.array(tap.rows) if tap.rows else np.zeros((0, 3))
        table = {"t": rows[:, 0], "G_storage": rows[:, 1], "G_loss": rows[:, 2]}
        table["delta"] = np.arctan2(table["G_loss"], table["G_storage"])
        reference = tap.probe
    else:
        end = min(end, result.t[-1]) if len(result.t) else start
        table = moduli_series(result.t, result.strain, result.force, frequency, start, end,
                              window_cycles=scene.moduli_cycles, step_cycles=1.0, t0=start)
        table.pop("amplitude")
        reference = LinearProbe(system)
    rest = reference.modulus(*first_state, frequency)[0]
    table["G_storage_n"] = table["G_storage"] / rest.real
    if scene.stress_scale is not None:        # the tissue's moduli in stress units
        table["E_storage"] = table["G_storage"] * scene.stress_scale
        table["E_loss"] = table["G_loss"] * scene.stress_scale
    return table


def rest_modulus(system, frequency):
    """G* of the tissue at rest (t = 0, no strain), the reference of G'_n."""
    y = system.layout.initial_y()
    return LinearProbe(system).modulus(y, np.zeros(system.n), np.zeros(3), frequency)[0]
