"""Consistent states of the DAE: equilibrium positions and consistent rates.

At t = 0 and at every restart (a phase boundary, a topology change) the integrators
need (y, ydot) with F(t, y, ydot) = 0: the positions in equilibrium at the given
states (the algebraic rows (4.12) solved by Newton), and the rates from the rate laws
and from the time derivative of equilibrium.
"""

import numpy as np
import scipy.sparse.linalg as spla

from ..errors import SolverError

EQUILIBRIUM_TOL = 1e-12      # Newton on the algebraic rows, relative to the largest parameter
EQUILIBRIUM_MAXITER = 30
RATE_TOL = 1e-14             # rate-law residuals after the rate solve


def equilibrate(system, y, drive, t=0.0, tol=EQUILIBRIUM_TOL, maxiter=EQUILIBRIUM_MAXITER):
    """Positions (and u) in equilibrium at fixed states: Newton on the algebraic rows.

    Parameters
    ----------
    system : daetissue.dae.system.System
    y : (n,) array
        Unknowns; only the positions (the first ``n_x``) change.
    drive : (3,) array
        The drive vector at ``t`` (daetissue.dae.drive).
    t : float
        The time, for the message of a failure (s).

    Returns
    -------
    (n,) array
        A new y.  Raises SolverError naming the time if Newton fails.
    """
    y = y.copy()
    nx = system.n_x
    if nx == 0:
        return y
    yd = np.zeros(system.n)
    scale = max(1.0, np.abs(system.params).max())
    history = []
    for _ in range(maxiter):
        r = system.residual(y, yd, drive)[:nx]
        history.append(float(np.abs(r).max()))
        if history[-1] <= tol * scale:
            return y
        K = system.jacobian(y, yd, drive, 0.0)[:nx, :nx].tocsc()
        try:
            dx = spla.splu(K).solve(-r)
        except RuntimeError:
            raise SolverError(f"equilibrium at t = {t:g}: the tangent stiffness is "
                              f"singular (the DAE is not index 1 here)", t) from None
        y[:nx] += dx
        if not np.all(np.isfinite(y)):
            break
    raise SolverError(f"equilibrium at t = {t:g} not found: Newton residuals "
                      f"{', '.join(f'{h:.2e}' for h in history[-5:])}", t)


def rates(system, y, drive, drive_rate):
    """ydot consistent with y.

    The states' rates come from r(l, z, zdot) = 0, the positions' rates from the time
    derivative of equilibrium, K xdot = -(dF/dz zdot + dF/du udot).

    Parameters
    ----------
    system : daetissue.dae.system.System
    y : (n,) array
        A state in equilibrium.
    drive, drive_rate : (3,) arrays
        The drive vector and its time derivative.
    """
    nx, n = system.n_x, system.n
    yd = np.zeros(n)
    try:
        if n > nx:
            for _ in range(3):
                r = system.residual(y, yd, drive)[nx:]
                if np.abs(r).max() <= RATE_TOL * (1 + np.abs(yd[nx:]).max()):
                    break
                Jd = system.jacobian(y, yd, drive, 1.0) - system.jacobian(y, yd, drive, 0.0)
                yd[nx:] -= spla.splu(Jd[nx:, nx:].tocsc()).solve(r)
        if nx:
            J0 = system.jacobian(y, yd, drive, 0.0).tocsc()
            rhs = (J0[:nx, nx:] @ yd[nx:]
                   + system.drive_jacobian(y, yd, drive)[:nx] @ drive_rate)
            yd[:nx] = spla.splu(J0[:nx, :nx].tocsc()).solve(-rhs)
    except RuntimeError:
        raise SolverError("the rates are not determined by the state: a rate law "
                          "has no dependence on its state's derivative, or the "
                          "tangent stiffness is singular (the DAE is not index 1)"
                          ) from None
    if not np.all(np.isfinite(yd)):
        raise SolverError("non-finite rates: the state left the model's domain")
    return yd


def at_segment_start(system, y, drive, t):
    """(y, ydot) consistent at time t of a segment with drive ``drive``
    (a :class:`~daetissue.dae.drive.SegmentDrive`): equilibrium, then rates."""
    vector = drive.at(t)
    y = equilibrate(system, y, vector, t=t)
    return y, rates(system, y, vector, drive.rate(t))
