"""Forward sensitivities of the theta-scheme: its discrete steps differentiated (issue 14).

A theta-step (daetissue.solvers.theta, thesis (4.17)-(4.22)) solves Phi(y1; y0, drive1,
drive0, p, h) = 0 -- the equilibrium at n+1 and every rate law at n+theta.  Its exact
derivative with respect to a parameter p_k, at the converged y1, is

    Phi_y1 S1 = -(Phi_y0 S0 + Phi_drive1 dd1 + Phi_drive0 dd0 + Phi_p_k),

one linear solve per parameter with Newton's own matrix Phi_y1 (the full matrix
(4.18)-(4.19) at y1), all parameters in one multi-column solve.  The right-hand side
is CasADi's forward derivative of the same step graph (the law's one definition),
all parameters at once.  The sensitivities so obtained are those of the discrete
solution: they converge to the DAE's (daetissue.solvers.sensitivity) at the scheme's
order as dt shrinks (tests/test_sensitivity_theta.py).

Segment starts, the drive's dependence on the parameters and the event-time terms at a
condition's root are the IDA integrator's (:class:`SegmentSensitivities`); at a root
the end time's derivative uses the last step's rate (first order in dt).
"""

import casadi as ca
import numpy as np
import scipy.sparse.linalg as spla

from ..dae.assembly import dm
from ..dae.drive import SIZE
from ..errors import SolverError
from ..model.codegen import mapped
from .sensitivity import SegmentSensitivities
from .theta import Theta


class ThetaSensitivity(SegmentSensitivities, Theta):
    """:class:`~daetissue.solvers.theta.Theta` with the forward sensitivities of
    ``names`` (dotted scene keys, as :class:`~daetissue.solvers.sensitivity.SensitivityIDA`).

    Parameters
    ----------
    system : daetissue.dae.system.System
    recorder : the run's recorder
    names : sequence of str
    **options
        The theta-scheme's options (dt, theta, tol, maxiter).
    """

    def __init__(self, system, recorder, names, **options):
        self.setup_sensitivities(system, names)
        super().__init__(system, recorder, **options)
        self.rhs_eval = system.evaluator(self.step_derivative())
        self.S = None
        self.stats.update(sensitivities=self.P, sensitivity_error_test=False,
                          sensitivity_phase_ends=self.phase_ends)

    def step_derivative(self):
        """CasADi: Phi_y0 S0 + Phi_drive1 dd1 + Phi_drive0 dd0 + Phi_p (n x P), the
        forward derivative of the step residual [F_x; F_z] (its uncompiled kernel:
        CasADi differentiates it)."""
        s, L, kern, P = self.system, self.system.layout, self.ts.kernel, self.P
        n, nb, nz, dim = s.n, s.nb, s.nz, s.dim
        sym = s.sym
        y1, y0 = ca.MX.sym("y1", n), ca.MX.sym("y0", n)
        drive1, drive0 = ca.MX.sym("drive1", SIZE), ca.MX.sym("drive0", SIZE)
        h, theta = ca.MX.sym("h"), ca.MX.sym("theta")
        S0 = ca.MX.sym("S0", n, P)
        dd1, dd0 = ca.MX.sym("dd1", SIZE, P), ca.MX.sym("dd0", SIZE, P)
        _, Xi1, Xj1, Z1 = s.gather(y1, drive1)
        _, Xi0, Xj0, Z0 = s.gather(y0, drive0)
        l0 = ca.sqrt(ca.sum1((Xj0 - Xi0) ** 2))
        M = ca.reshape(sym["mode"], s.nsw, nb)
        out = mapped(kern.function, nb, [7, 8, 9], compiled=False)(
            Xi1, Xj1, dm(L.L0[None, :]), Z1, Z0, l0, M, sym["p"], h, theta)
        off = kern.offsets
        F_x = s.equilibrium(out[off["g"]:off["g"] + dim, :], y1, drive1)
        F_z = ca.vec(out[off["fz"]:off["fz"] + nz, :])
        unit = self.graph.unit_directions()
        rhs = ca.jtimes(ca.vertcat(F_x, F_z), ca.vertcat(y0, drive1, drive0, sym["p"]),
                        ca.vertcat(S0, dd1, dd0, dm(unit)))
        names = ["y1", "y0", "drive1", "drive0", "mode", "p", "h", "theta", "S0", "dd1",
                 "dd0"]
        return ca.Function("theta_step_derivative",
                           [y1, y0, drive1, drive0, sym["mode"], sym["p"], h, theta, S0,
                            dd1, dd0], [ca.densify(rhs)], names, ["o0"])

    def step_sensitivity(self, t, t1, y, y1, S):
        """S at t1 from S at t through the converged step y -> y1 (see the module
        docstring)."""
        n, P, drive = self.system.n, self.P, self.drive
        h = t1 - t
        drive0, drive1 = drive.at(t), drive.at(t1)
        rhs = self.rhs_eval(y1=y1, y0=y, drive1=drive1, drive0=drive0, h=h,
                            theta=self.theta, S0=S.T.ravel(),
                            dd1=self.drive_sensitivity(t1).T.ravel(),
                            dd0=self.drive_sensitivity(t).T.ravel())[0]
        _, _, J = self.ts.full(y1, y, drive1, drive0, h, self.theta)
        try:
            lu = spla.splu(J.tocsc())
        except RuntimeError:
            raise SolverError(f"theta-scheme sensitivities: Newton's matrix is singular "
                              f"in the step t = {t:.10g} -> {t1:.10g}", t) from None
        return -lu.solve(rhs.reshape(P, n).T)

    # -- the contract -----------------------------------------------------------------------
    def begin(self, t, y, yd, drive):
        super().begin(t, y, yd, drive)
        self.begin_sensitivities(t, y, yd, drive)

    def advance(self, run, t, y, yd, targets):
        self.S, _ = self.start(run, t, y, yd)
        stop = super().advance(run, t, y, yd, targets)
        self.final = (self.S, None, self.drive_sensitivity(stop.t).copy())
        self.keep(stop.t, stop.y, stop.yd, self.S)
        self.end(run, stop.t, stop.y, stop.yd, self.S, stop.ended)
        return stop

    def after_step(self, t, t1, y, y1, yd):
        super().after_step(t, t1, y, y1, yd)
        self.S = self.step_sensitivity(t, t1, y, y1, self.S)

    def record(self, t, y, yd):
        self.keep(t, y, yd, self.S)
        super().record(t, y, yd)
