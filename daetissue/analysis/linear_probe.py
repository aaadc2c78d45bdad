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
import scipy.sparse.linalg as spla

import scipy.sparse as sp

from ..dae.system import DRIVEN, System, _dm, csc_assembler
from ..model.kernels import mapped
from .moduli import moduli_series


class LinearProbe:
    """Complex moduli of a System at any state and frequency."""

    def __init__(self, system):
        s = self.system = system
        nb, dim = s.nb, s.dim
        y, yd = ca.MX.sym("y", s.n), ca.MX.sym("yd", s.n)
        drive = ca.MX.sym("drive", 3)
        mode = ca.MX.sym("mode", nb * s.nsw)
        p = ca.MX.sym("p", s.bar.n_params)
        _, Xi, Xj, Z = s.gather(y, drive)
        Zd = ca.reshape(yd[s.n_x:], s.nz, nb)
        G, _ = mapped(s.bar.residual, nb, [6], compiled=False)(
            Xi, Xj, _dm(s.L0[None, :]), Z, Zd, ca.reshape(mode, s.nsw, nb), p)
        rows = lambda nodes: np.where(
            (s.node_kind[nodes] == DRIVEN)[:, None] & (np.arange(dim) == s.axis)[None, :],
            0, -1)
        force = s.sign * ca.mtimes(_dm(s._force_scatter(rows, 1)), ca.vec(G))
        self.f_force = ca.Function("force_gradient", [y, yd, drive, mode, p],
                                   [ca.densify(ca.jacobian(force, y)),
                                    ca.densify(ca.jacobian(force, drive))])
        self._assemble = None

    def modulus(self, y, yd, drive, frequencies):
        """G* (complex, force per unit strain) at the state, for each frequency (Hz).

        The complex system is solved by static condensation, as IDA's real one is
        (daetissue.linalg): each bar's states are eliminated with its own complex
        block Rz = dr/dz + i omega dr/dzd, and only the positions-only stiffness is
        factorised -- the whole complex matrix would fill in badly under pivoting."""
        s = self.system
        if s.force_control and drive[2] != 0:
            raise ValueError("moduli are defined under strain control")
        F_u = s._eval(s.drive_eval, y, yd, drive).reshape(3, s.n).T[:, 0]
        dforce_dy, dforce_du = self.f_force(y, yd, drive, s.modes, s.params)
        dforce_dy = np.array(dforce_dy).ravel()
        dforce_du = float(np.array(dforce_du).ravel()[0])
        if s.nb:
            K, Gz, Rx, Rz0 = s.blocks(y, yd, drive, 0.0)
            Rzd = s.blocks(y, yd, drive, 1.0)[3] - Rz0
        out = []
        for f in np.atleast_1d(frequencies):
            omega = 2 * math.pi * f
            response = dforce_du
            if s.n:
                dy = self._solve(K, Gz, Rx, Rz0 + 1j * omega * Rzd, -F_u.astype(complex))
                response = dforce_dy @ dy + dforce_du
            out.append(response * s.sign * s.H)
        return np.array(out)

    def _solve(self, K, Gz, Rx, Rz, r):
        """(K_xx - K_xz Rz^-1 K_zx) dx = r_x - K_xz Rz^-1 r_z, then dz, all complex."""
        s = self.system
        nx, nb, nz, dim = s.n_x, s.nb, s.nz, s.dim
        r_x, r_z = r[:nx], r[nx:].reshape(nb, nz)
        if nz:
            solved = np.linalg.solve(Rz, np.concatenate([Rx, r_z[:, :, None]], axis=2))
            Wx, v = solved[:, :, :dim], solved[:, :, dim]
            Kc = K - np.einsum("bij,bjk->bik", Gz, Wx)
            rhs = r_x - s.A_force @ np.einsum("bij,bj->bi", Gz, v).ravel()
        else:
            Kc, rhs, v, Wx = K, r_x, np.zeros((nb, 0)), np.zeros((nb, 0, dim))
        dx = np.zeros(0, complex)
        if nx:
            if self._assemble is None:
                rows, cols, src, sign = s.block_triplets(dim * dim, {"K": 0})
                self._rows, _, self._indptr, self._assemble = csc_assembler(
                    rows, cols, src, sign, nx, nb * dim * dim)
            data = self._assemble @ Kc.transpose(0, 2, 1).reshape(-1)   # column-major
            M = sp.csc_matrix((data.astype(complex), self._rows, self._indptr),
                              shape=(nx, nx))
            dx = spla.splu(M).solve(rhs.astype(complex))
        ext = np.append(dx, 0.0)
        dz = v - np.einsum("bij,bj->bi", Wx, ext[s.gj] - ext[s.gi])
        return np.concatenate([dx, dz.ravel()])


def moduli_table(recorder):
    """The moduli of a finished run with an oscillation, or None: from the signals over
    sliding windows of ``scene.moduli_cycles`` cycles (moved by one cycle), or, with
    ``probe = "linear"``, the linearised moduli recorded at the output times.  G'_n is
    G' over the linearised G' of the state the run started from (before the stretch:
    at rest, or the prestressed state of ``initial``)."""
    scene = recorder.system.scene
    osc = scene.protocol.oscillation
    if osc is None:
        return None
    amplitude, frequency, start, end = osc
    if scene.protocol.probe == "linear":
        rows = np.array(recorder.linear_moduli) if recorder.linear_moduli else \
            np.zeros((0, 3))
        table = {"t": rows[:, 0], "G_storage": rows[:, 1], "G_loss": rows[:, 2]}
        table["delta"] = np.arctan2(table["G_loss"], table["G_storage"])
    else:
        end = min(end, recorder.t[-1]) if recorder.t else start
        table = moduli_series(np.array(recorder.t), np.array(recorder.strain),
                              np.array(recorder.force), frequency, start, end,
                              window_cycles=scene.moduli_cycles, step_cycles=1.0, t0=start)
        table.pop("amplitude")
    # the reference is the tissue as the run started (at rest, or the prestressed
    # state of `initial`), with its consistent rates
    y0, yd0, drive0 = recorder.first_state
    rest = LinearProbe(recorder.system).modulus(y0, yd0, drive0, frequency)[0]
    table["G_storage_n"] = table["G_storage"] / rest.real
    return table


def rest_modulus(system, frequency):
    """G* of the tissue at rest (t = 0, no strain), the reference of G'_n."""
    y = system.initial_y()
    drive = np.zeros(3)
    yd = np.zeros(system.n)
    return LinearProbe(system).modulus(y, yd, drive, frequency)[0]


def frequency_sweep(scene, frequencies, t=0.0, rtol=1e-8):
    """G'(f), G''(f) of ``scene`` at time ``t`` of its protocol (the oscillation, if
    any, left out up to there).  Returns (G_storage, G_loss, delta) arrays."""
    from ..api import simulate

    frequencies = np.asarray(frequencies, float)
    base = scene.updated({"protocol.oscillation": None}) if \
        "oscillation" in scene.raw.get("protocol", {}) else scene
    system = System(base)
    probe = LinearProbe(system)
    if t > 0:
        run = base.updated({"protocol.end": t, "output.times": [t], "output.every": None})
        result = simulate(run, rtol=rtol, atol=rtol * 1e-3, keep_state=True)
        if not result.success:
            raise RuntimeError(result.message)
        y, yd, drive = result.final_state
    else:
        seg = base.protocol.phases[0].start(0.0, 0.0, base.protocol.end)
        drive = system.drive(seg, 0.0)
        y = system.equilibrate(system.initial_y(), drive)
        yd = system.rates(y, drive, system.drive_rate(seg, 0.0))
    G = probe.modulus(y, yd, drive, frequencies)
    return G.real, G.imag, np.arctan2(G.imag, G.real)


def write_sweep(out, frequencies, G_storage, G_loss, delta, title=""):
    """sweep.csv and sweep.png (moduli and phase angle against frequency) in ``out``."""
    from pathlib import Path
    from matplotlib.figure import Figure

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    np.savetxt(out / "sweep.csv", np.column_stack([frequencies, G_storage, G_loss, delta]),
               delimiter=",", header="frequency,G_storage,G_loss,delta", comments="",
               fmt="%.12g")
    fig = Figure(figsize=(7, 5), layout="constrained")
    top, bottom = fig.subplots(2, 1, sharex=True)
    top.loglog(frequencies, G_storage, label="G'")
    top.loglog(frequencies, G_loss, label="G''")
    top.set_ylabel("modulus")
    top.legend()
    top.set_title(title)
    bottom.semilogx(frequencies, delta)
    bottom.set_ylabel("delta (rad)")
    bottom.set_xlabel("frequency (Hz)")
    fig.savefig(out / "sweep.png", dpi=120)
