"""Forward sensitivities through CasADi's IDAS: the augmented DAE called from C.

The sensitivities of daetissue.solvers.sensitivity are one larger DAE for IDA,
y_aug = [y, s_1, ..., s_P]; on a small system scikit-sundae's Python callback per
residual, not the arithmetic, is what that costs (docs/performance.md, "The bar's floor").
Here the same augmented DAE is written in the semi-explicit form of
daetissue.solvers.casadi_ida and integrated by IDAS as a plain DAE: for each parameter
p_k, with the states x (differential), the free positions z (algebraic), the drive d(t)
and the law's parameters,

    s_x,k' = ode_x s_x,k + ode_z s_z,k + ode_p e_k + ode_d dd_k(t),
    0      = alg_x s_x,k + alg_z s_z,k + alg_p e_k + alg_d dd_k(t),

every derivative CasADi's of the one law definition (the system's residual expanded),
dd_k(t) = d(drive)/dp_k in the running segment as SegmentSensitivities gives it (its
four coefficients, ``protocol.amplitude`` included).  IDAS's Newton matrix is the exact
Jacobian of this augmented DAE (CasADi's, with the second derivatives of the law in
the coupling), factorised by its sparse QR.  The sensitivities enter IDAS's error test
with IDAS's scaling, atol / |p_k| (``error_test=True``, what ``fit`` asks for on small
systems), or are kept out of it by an absolute tolerance of HUGE, as the scikit-sundae
path does (daetissue.solvers.sensitivity).

Everything else -- the consistent sensitivities at every segment start, the output
table, the fallback to scikit-sundae's augmented IDA from the segment start where IDAS
fails or the domain is left -- is SensitivityIDA's and CompiledIDA's.
"""

import casadi as ca
import numpy as np

from ..dae.drive import F_TARGET, U_APPLIED
from .casadi_ida import SEGMENT_SLOTS, CompiledIDA, drive_free_form, segment_drive
from .sensitivity import HUGE, SensitivityIDA


def augmented_semi_explicit(system, index):
    """The augmented DAE for IDAS, or None where the system's is not of the form
    :func:`~daetissue.solvers.casadi_ida.drive_free_form` takes.

    Parameters
    ----------
    system : daetissue.dae.system.System
    index : sequence of int
        For each sensitivity, the index of its parameter among the law's, or -1 for
        ``protocol.amplitude`` (which enters through the drive only).

    Returns a dict as :func:`~daetissue.solvers.casadi_ida.semi_explicit`'s: ``x`` =
    [states, vec(S_x)], ``z`` = [positions, vec(S_z)] (column k after column k - 1),
    ``p`` = [the segment's SEGMENT_SLOTS constants, the law's parameters, the drive's
    sensitivity coefficients (4 x P, column-major, scaled as the drive)], ``ode``,
    ``alg``.  Kept on the system per ``index``.
    """
    key = tuple(int(k) for k in index)
    cache = system.__dict__.setdefault("_augmented_semi_explicit", {})
    if key not in cache:
        cache[key] = _augmented(system, key)
    return cache[key]


def _augmented(system, index):
    parts = drive_free_form(system)
    if parts is None:
        return None
    # columns, also where empty (CasADi's slice of no rows can be 1 x 0)
    x, z, drive, params, ode, alg = (ca.reshape(parts[k], parts[k].numel(), 1) for k in
                                     ("x", "z", "drive", "params", "ode", "alg"))
    P = len(index)
    Sx, Sz = ca.SX.sym("Sx", x.shape[0], P), ca.SX.sym("Sz", z.shape[0], P)
    t, segment = ca.SX.sym("t"), ca.SX.sym("segment", SEGMENT_SLOTS)
    coef = ca.SX.sym("coef", 4, P)
    _, _, t0, _, omega, phase_t0, w_u, w_F, _ = ca.vertsplit(segment)
    phase = omega * (t - phase_t0)
    # d(value)/dp_k = c0 + c1 (t - t0) + c2 cos + c3 sin (SegmentSensitivities.set_segment)
    dvalue = (coef[0, :] + coef[1, :] * (t - t0) + coef[2, :] * ca.cos(phase)
              + coef[3, :] * ca.sin(phase))
    ddrive = ca.SX.zeros(3, P)
    ddrive[U_APPLIED, :], ddrive[F_TARGET, :] = w_u * dvalue, w_F * dvalue
    unit = ca.DM.zeros(params.shape[0], P)   # (a numpy array of no rows is not one)
    for k, i in enumerate(index):
        if i >= 0:
            unit[i, k] = 1.0

    def tangent(expr):
        out = ca.mtimes(ca.jacobian(expr, drive), ddrive)
        for unknown, direction in ((x, Sx), (z, Sz), (params, unit)):
            if unknown.shape[0]:
                out += ca.mtimes(ca.jacobian(expr, unknown), direction)
        return out

    at = segment_drive(t, segment)
    ode_aug = ca.substitute(ca.vertcat(ode, ca.vec(tangent(ode))), drive, at)
    alg_aug = ca.substitute(ca.vertcat(alg, ca.vec(tangent(alg))), drive, at)
    return {"x": ca.vertcat(x, ca.vec(Sx)), "z": ca.vertcat(z, ca.vec(Sz)), "t": t,
            "p": ca.vertcat(segment, params, ca.vec(coef)), "ode": ode_aug,
            "alg": alg_aug, "n_x": system.n_x}


class CompiledSensitivityIDA(SensitivityIDA, CompiledIDA):
    """SensitivityIDA whose smooth segments run through CasADi's IDAS (the module
    docstring); the parameters are SensitivityIDA's."""

    def __init__(self, system, recorder, names, error_test=None, newton=None, **options):
        super().__init__(system, recorder, names, error_test, newton, **options)
        self.augmented = augmented_semi_explicit(system, self.graph.index)

    def _integrate(self, t, y, targets):
        """(times, Y, YD) of the augmented unknowns at ``targets`` from (t, y), or
        None where IDAS fails; the sensitivities' rates in YD are left zero but at the
        last output (nothing reads them elsewhere)."""
        s, P = self.system, self.P
        n, n_x = s.n, s.n_x
        S = y[n:].reshape(P, n).T
        x0 = np.concatenate([y[n_x:n], S[n_x:].T.ravel()])
        z0 = np.concatenate([y[:n_x], S[:n_x].T.ravel()])
        segment = self._segment_constants()
        coef = self.coef * self.drive.scale
        p = np.concatenate([segment, s.params, coef.T.ravel()])
        found = self.idas(self.augmented, t, targets, x0, z0, p, self._abstol())
        if found is None:
            return None
        X, Z = found
        n_states = n - n_x
        ts, k = np.asarray(targets, float), len(targets)
        Sx = X[n_states:].reshape(P, n_states, k)
        Sz = Z[n_x:].reshape(P, n_x, k)
        Y = np.empty((k, n * (P + 1)))
        Y[:, :n_x], Y[:, n_x:n] = Z[:n_x].T, X[:n_states].T
        blocks = Y[:, n:].reshape(k, P, n)
        blocks[:, :, :n_x] = Sz.transpose(2, 0, 1)
        blocks[:, :, n_x:] = Sx.transpose(2, 0, 1)
        YD = np.zeros_like(Y)
        YD[:, :n] = self._rates_at(ts, Z[:n_x], X[:n_states],
                                   np.concatenate([segment, s.params]))
        # the last output's sensitivity rates, consistent: final_sensitivities reads
        # them (the next segment's start makes its own)
        S_end = blocks[-1].T
        _, Sd = self.consistent(ts[-1], Y[-1, :n], YD[-1, :n], S_end[n_x:])
        YD[-1, n:] = Sd.T.ravel()
        return ts, Y, YD

    def _abstol(self):
        """IDAS's absolute tolerances, x then z: atol for the system's unknowns; for
        the sensitivities of p_k atol / |p_k| in the error test (IDAS's scaling), HUGE
        out of it (their weights vanish)."""
        s, P = self.system, self.P
        atol = self.tolerances[1]
        n_states = s.n - s.n_x
        if self.error_test:
            sens_x = np.repeat(atol / self.param_scale, n_states)
            sens_z = np.repeat(atol / self.param_scale, s.n_x)
        else:
            sens_x, sens_z = np.full(n_states * P, HUGE), np.full(s.n_x * P, HUGE)
        return np.concatenate([np.full(n_states, atol), sens_x, np.full(s.n_x, atol),
                               sens_z])
