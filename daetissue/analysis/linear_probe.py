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
from ..dae.layout import DRIVEN
from ..dae.sensitivity import SensitivityGraph, consistent_sensitivities, state_rates
from ..model.codegen import mapped
from .moduli import moduli_series


# a probe's complex condensed matrix within this (relative to its largest entry) of the
# last one factorised is solved with that factor and refined to PROBE_TOL, in at most
# PROBE_REFINEMENTS corrections (measured in studies/scale.py, part "probe")
PROBE_REUSE_TOL = 0.05
PROBE_TOL = 1e-13
PROBE_REFINEMENTS = 8


class LinearProbe:
    """Complex moduli of a System at any state and frequency.

    Parameters
    ----------
    system : daetissue.dae.system.System
    """

    def __init__(self, system):
        s = self.system = system
        L = s.layout
        self.condensation = con = Condensation(s, s.dim * s.dim) if s.n_x else None
        # every probe time and frequency factorises the same pattern: minimum degree on
        # A^T + A (the complex condensed matrix is symmetric, not Hermitian), ordered
        # once (COLAMD, used before, took 5x longer at 10,000 cells: studies/scale.py);
        # SciPy's pivot threshold 1.0, since the probe's solve is not corrected after
        self.factor = (PositionsFactor(con.rows, con.indptr, "reuse", pivot=1.0)
                       if s.n_x else None)
        self._kept = None                   # (matrix data, its factor) of the last probe
        self.factorisations = self.refinements = self.solves = 0   # counts
        # the force on the driven side, sign * sum_b w_b . g_b: each bar's weight w_b
        # (dim), only the bars that touch the driven boundary
        weights = np.asarray(L.boundary_scatter(DRIVEN).todense()).reshape(s.nb, s.dim)
        self._touching = np.flatnonzero(np.abs(weights).sum(axis=1))
        self._weights = weights[self._touching]
        self._graphs, self._derivatives = {}, {}     # per names / P: dG*/dp, on demand

    def force_gradient(self, K, Gz):
        """d(force)/dy (n,) and d(force)/du_applied from the bars' blocks K = dg/dxj,
        Gz = dg/dz (the force is the reaction on the driven side, System.reaction):
        only the bars touching the driven boundary contribute, no CasADi Jacobian of
        the whole tissue (62 ms per probe at 2,500 cells, against 0.3 ms here)."""
        s = self.system
        L, b, w = s.layout, self._touching, self._weights
        dim, nz = s.dim, s.nz
        wK = np.einsum("ba,bac->bc", w, K[b])                  # w_b . dg_b/dx_j
        grad = np.zeros(L.n_nodes * dim)                        # over every coordinate
        np.add.at(grad, L.j_coord.reshape(s.nb, dim)[b], wK)
        np.add.at(grad, L.i_coord.reshape(s.nb, dim)[b], -wK)
        dy = L.S.T @ grad
        if nz:
            rows = s.n_x + b[:, None] * nz + np.arange(nz)[None, :]
            dy[rows] += np.einsum("ba,bak->bk", w, Gz[b])
        return s.sign * dy, s.sign * float(grad @ L.D_flat)

    def drive_column(self, K, Rx, c_force):
        """dF/du_applied (n,) from the bars' blocks: the prescribed coordinates move by
        D (layout.D_flat), each bar's end force by K (D_j - D_i), its rate residual by
        Rx (D_j - D_i); under force control at weight c_force = 0 the driven row is
        u - u_applied (System.force_control_row)."""
        s = self.system
        L, nb, dim = s.layout, s.nb, s.dim
        moved = (L.D_flat[L.j_coord] - L.D_flat[L.i_coord]).reshape(nb, dim)
        out = np.empty(s.n)
        out[:s.n_x] = s.A_force @ np.einsum("bac,bc->ba", K, moved).ravel()
        out[s.n_x:] = np.einsum("bkc,bc->bk", Rx, moved).ravel()
        if s.force_control and s.n_x:
            u = L.u_index
            out[u] = c_force * s.sign * out[u] - (1 - c_force)
        return out

    def modulus(self, y, yd, drive, frequencies):
        """G* (complex, force per unit strain) at the state, for each frequency (Hz).

        The complex system is solved by static condensation, as IDA's real one is
        (daetissue.dae.condensation): each bar's states are eliminated with its own
        complex block Rz = dr/dz + i omega dr/dzd, and only the positions-only stiffness
        is factorised -- the whole complex matrix would fill in badly under pivoting."""
        s = self.system
        if s.force_control and drive[C_FORCE] != 0:
            raise ValueError("moduli are defined under strain control")
        if s.nb:
            K, Gz, Rx, Rz0 = s.blocks(y, yd, drive, 0.0)
            Rzd = s.blocks(y, yd, drive, 1.0)[3] - Rz0
            F_u = self.drive_column(K, Rx, drive[C_FORCE])
            dforce_dy, dforce_du = self.force_gradient(K, Gz)
        else:
            F_u = s.drive_jacobian(y, yd, drive)[:, U_APPLIED]
            dforce_dy, dforce_du = np.zeros(s.n), 0.0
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
        Kc, Wx, v = eliminate(K, Gz, Rx, Rz, r_z)           # Wx, v bars last
        dx = np.zeros(0, complex)
        if nx:
            con = self.condensation
            coupled = (per_bar(Gz.transpose(1, 2, 0), v).T.ravel() if nz
                       else np.zeros(nb * s.dim))
            rhs = con.reduce(r_x, coupled, c_force * s.sign)
            dx = self._positions_solve(con.assemble(Kc, c_force).astype(complex),
                                       rhs.astype(complex))
        if not nz:
            return dx
        dz = v - per_bar(Wx, s.layout.relative_motion(dx))      # (nz, nb)
        return np.concatenate([dx, dz.T.ravel()])

    def _positions_solve(self, data, rhs):
        """K x = rhs for the complex condensed matrix with CSC data ``data``.

        The probe's matrix moves little between probe times (the state relaxes over
        10 s): while it stays within PROBE_REUSE_TOL of the one factorised last, the
        solve is that factor's, refined (x += K_f^-1 (rhs - K x)) to a residual of
        PROBE_TOL -- a few triangular solves and products instead of a complex
        factorisation (studies/scale.py, part "probe"); otherwise, or if refinement
        does not get there in PROBE_REFINEMENTS corrections, it factorises.  (SciPy's
        GMRES with the kept factor as preconditioner took as many solves and missed
        the tolerance more often.)"""
        kept = self._kept
        if kept is not None and np.abs(data - kept[0]).max() <= PROBE_REUSE_TOL * \
                np.abs(data).max():
            K = self.condensation.matrix(data)
            scale = PROBE_TOL * np.linalg.norm(rhs)
            x = kept[1].solve(rhs)
            self.solves += 1
            for _ in range(PROBE_REFINEMENTS):
                r = rhs - K @ x
                if np.linalg.norm(r) <= scale:
                    self.refinements += 1
                    return x
                x = x + kept[1].solve(r)
                self.solves += 1
        factor = self.factor(data)
        self._kept = (data, factor)
        self.factorisations += 1
        self.solves += 1
        return factor.solve(rhs)

    # -- dG*/dp -------------------------------------------------------------------------
    def modulus_sensitivities(self, y, yd, drive, frequencies, names, S=None, Sd=None,
                              dd=None):
        """G* and dG*/dp at the state, for each frequency (Hz) and parameter name.

        Differentiates the complex solve of :meth:`modulus`: with A = dF/dy + i omega
        dF/dydot, A dy = -F_u and G* = sign H (g_y dy + g_u),

            dG*/dp = sign H (d(g_y v)/dp + g_y d(dy)/dp + dg_u/dp),
            A d(dy)/dp = -(d(A v)/dp + dF_u/dp),          v = dy held fixed,

        every d/dp the total derivative along the state's own sensitivity (S, Sd, and
        the drive's dd): d/dp = del/del p + del/del y S + del/del ydot Sd + del/del drive dd,
        taken by CasADi (second derivatives of the law's one definition) -- so dK/dp
        and dC/dp are never written.  One complex condensed solve per parameter and
        frequency, with the probe's own matrix.

        Parameters
        ----------
        y, yd, drive : arrays
            The state and its drive vector (strain control).
        frequencies : float or array
            Hz.
        names : sequence of str
            Sensitivity names (``law.k``, ...; daetissue.dae.sensitivity).
        S, Sd : arrays (n, P), optional
            d(y)/dp and d(ydot)/dp at the state, e.g. from a sensitivity run
            (``Result.final_sensitivities``).  Default: the state held fixed in its
            rate states (d z/dp = 0, right at rest), the positions following from the
            differentiated equilibrium and the states' rates from the differentiated
            rate laws.
        dd : array (3, P), optional
            d(drive)/dp (default 0).

        Returns
        -------
        G : complex array (nf,)
        dG : complex array (P, nf)
            Real parts dG'/dp, imaginary parts dG''/dp (force per unit strain per unit
            of the parameter).
        """
        s, names = self.system, tuple(names)
        n, nx, P = s.n, s.n_x, len(names)
        graph = self._graphs.get(names)
        if graph is None:
            graph = self._graphs[names] = SensitivityGraph(s, names)
        dd = np.zeros((3, P)) if dd is None else np.asarray(dd, float)
        if S is None:       # the rate states held: d z/dp = 0
            S, Sd, _ = consistent_sensitivities(s, graph, y, yd, drive, dd,
                                                np.zeros((n - nx, P)))
        elif Sd is None:
            Sd = state_rates(s, graph, y, yd, drive, dd, np.asarray(S, float))
        derivative = self._derivative_function(P)
        unit = graph.unit_directions()
        G = self.modulus(y, yd, drive, frequencies)
        K, Gz, Rx, Rz0 = s.blocks(y, yd, drive, 0.0) if s.nb else (None,) * 4
        Rzd = s.blocks(y, yd, drive, 1.0)[3] - Rz0 if s.nb else None
        F_u = (self.drive_column(K, Rx, drive[C_FORCE]) if s.nb
               else s.drive_jacobian(y, yd, drive)[:, U_APPLIED])
        dforce_dy = self.force_gradient(K, Gz)[0] if s.nb else np.zeros(n)
        dG = np.zeros((P, G.size), complex)
        for j, f in enumerate(np.atleast_1d(frequencies)):
            omega = 2 * math.pi * f
            Rz = Rz0 + 1j * omega * Rzd if s.nb else None
            dy = self._solve(K, Gz, Rx, Rz, -F_u.astype(complex), drive[C_FORCE])
            out = np.array(derivative(y, yd, drive, s.modes, s.params, dy.real, dy.imag,
                                      omega, S, Sd, dd, unit))
            dAv = out[:n] + 1j * out[n:2 * n]
            dF_u, dgv, dg_u = out[2 * n:3 * n], out[3 * n] + 1j * out[3 * n + 1], out[3 * n + 2]
            for k in range(P):
                ddy = self._solve(K, Gz, Rx, Rz, -(dAv[:, k] + dF_u[:, k]), drive[C_FORCE])
                dG[k, j] = (dgv[k] + dforce_dy @ ddy + dg_u[k]) * s.sign * s.H
        return G, dG

    def _derivative_function(self, P):
        """CasADi: the directional derivatives (along S, Sd, dd, the unit vectors of the
        parameters) of [Re A v, Im A v, F_u, g_y Re v, g_y Im v, g_u] at fixed v."""
        fn = self._derivatives.get(P)
        if fn is not None:
            return fn
        s, n = self.system, self.system.n
        sym = s.sym
        y, yd, drive, p = sym["y"], sym["yd"], sym["drive"], sym["p"]
        G, R = mapped(s.bar.residual, s.nb, s.broadcast, compiled=False)(*s.bar_args)
        res = ca.vertcat(s.equilibrium(G), ca.vec(R))
        force = s.reaction(G)
        vr, vi, omega = ca.MX.sym("vr", n), ca.MX.sym("vi", n), ca.MX.sym("omega")
        F_y = lambda w: ca.jtimes(res, y, w)
        F_yd = lambda w: ca.jtimes(res, yd, w)
        e_u = ca.DM.zeros(3)
        e_u[U_APPLIED] = 1.0
        h = ca.vertcat(F_y(vr) - omega * F_yd(vi), F_y(vi) + omega * F_yd(vr),
                       ca.jtimes(res, drive, e_u), ca.jtimes(force, y, vr),
                       ca.jtimes(force, y, vi), ca.jtimes(force, drive, e_u))
        S, Sd = ca.MX.sym("S", n, P), ca.MX.sym("Sd", n, P)
        dd, unit = ca.MX.sym("dd", 3, P), ca.MX.sym("unit", s.bar.n_params, P)
        dh = ca.jtimes(h, ca.vertcat(y, yd, drive, p), ca.vertcat(S, Sd, dd, unit))
        fn = self._derivatives[P] = ca.Function(
            "modulus_derivative", [y, yd, drive, sym["mode"], p, vr, vi, omega, S, Sd, dd,
                                   unit], [ca.densify(dh)])
        return fn


class ProbeTap:
    """The linear probe as a recorder tap: G* at every recorded state inside the
    oscillation window (``probe = "linear"``).

    Remodelling rebuilds the System with another list of bars mid-run; the recorder
    then calls :meth:`rebuilt` and the states that follow are probed with the new
    system.  ``reference`` stays the probe of the system the run started with: the
    state of G'_n's reference (``first_state``) is laid out in it."""

    def __init__(self, system):
        self.probe = self.reference = LinearProbe(system)
        amplitude, self.frequency, self.start, self.end = system.scene.protocol.oscillation
        self.rows = []                                 # (t, G', G'')

    def rebuilt(self, system):
        """Probe the states recorded from now on with ``system`` (the same scene with
        another list of bars); the rows taken so far are kept."""
        self.probe = LinearProbe(system)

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
        reference = tap.reference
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
