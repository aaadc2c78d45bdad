"""Consistent states of the DAE: equilibrium positions and consistent rates.

At t = 0 and at every restart (a phase boundary, a topology change) the integrators
need (y, ydot) with F(t, y, ydot) = 0: the positions in equilibrium at the given
states (the algebraic rows (4.12) solved by Newton), and the rates from the rate laws
and from the time derivative of equilibrium.

Both solve with the positions' tangent stiffness K = dF_x/dx at fixed states.  From
LARGE_POSITIONS positions on (docs/performance.md, "Scale"), K is factorised with
minimum degree on K^T + K (SuperLU's symmetric mode; from PARDISO_FROM positions on,
where MKL loads, PARDISO's Cholesky in double precision, the preconditioner's rule;
the re-equilibration after a remodelling change by CHOLMOD below that,
CHOLMOD_POSITIONS, the preconditioner's rule there); the factor is kept across Newton
iterations while the residual contracts (modified Newton), and the rates solve with
the equilibrium's last factor (GMRES preconditioned by it, then refined) to the
accuracy of a fresh solve.
After a remodelling change the driver passes the factor of the rebuild's equilibrium
on to the rates (:func:`at_segment_start` ``kept``) and to IDA's first preconditioner
setup (``_Kept`` keeps the matrix it factorised).  Below, every solve factorises K
afresh by SciPy's default COLAMD, as before: small systems are bit-identical.
"""

import hashlib

import numpy as np
import scipy.sparse.linalg as spla

from ..errors import SolverError
from . import condensation
from .condensation import SYMMETRY_TOL, Condensation, Singular, _Cholesky, _Pardiso, mkl

EQUILIBRIUM_TOL = 1e-12      # Newton on the algebraic rows, relative to the largest parameter
EQUILIBRIUM_MAXITER = 30
RATE_TOL = 1e-14             # rate-law residuals after the rate solve
# from this many positions on: the symmetric ordering (at 100 x 100, 19,600 positions,
# 0.58x the fill and 0.53-0.58x the factorisation time of COLAMD), the kept factor
# and the refined rate solve; below, the old path (tests assert small systems' steps).
# An equilibrium of a 5%-stretched monolayer costs 0.41x / 0.36x as much this way at
# 1910 / 3896 positions (1000 / 2000 cells; studies/consistent_cost.py), the
# re-equilibration after each topology change of a remodelling run among them
LARGE_POSITIONS = 1000
CONTRACTION = 0.1            # a kept factor is refactorised when Newton's residual
                             # falls by less than this factor in one iteration
REFINE_TOL = 1e-15           # a solve with a kept factor is refined until max|b - K x|
                             # is below this times max(|K| |x|), the backward error of
REFINE_MAXITER = 4           # a fresh LU solve; failing that within these corrections
                             # (after GMRES, below), K is factorised afresh
REFINE_KRYLOV = 12           # GMRES iterations preconditioned by the kept factor before
                             # those corrections.  The rates after a remodelling change
                             # (the factor of Newton's first iterate) contract by only
                             # 0.003-0.05 a plain correction: 4 of them refactorised 147
                             # of 170 rate solves of a 1000-cell stretch; GMRES reaches
                             # the accuracy in 3-8 iterations (every one of 101 solves,
                             # a 1000-cell stretch to t = 3 s)
# the large path's factors by PARDISO in double precision where MKL loads (from the
# preconditioner's PARDISO_FROM positions on): at the 10,000-cell run's 19,600
# positions 38-52 ms a factor with the kept order against SuperLU's 96-105 ms, the
# solves 2.0 against 3.9 ms; in the whole run the rates' rounding-level change moves
# the step sequence, which costs about what this saves (studies/scale.py, part
# "levers", lever "exact"; docs/performance.md, "Scale", 24 Dec, later)
EXACT_PARDISO = True
# the re-equilibration after a remodelling change (``equilibrium(cholesky=True)``):
# below PARDISO's range, a symmetric K by CHOLMOD (cholespy, where installed; SuperLU
# where K is not positive definite), the preconditioner's own rule there: at 3896
# positions (2000 cells) its factor costs what SuperLU's does (12.5 against 12.9 ms of
# CPU) and its solves 0.33x (0.18 against 0.55 ms), and its factor can serve IDA's
# first preconditioner setup (CondensedSolver.setup, ``offered``).  Not elsewhere: the
# 2000-cell hold without remodelling took 211 IDA steps instead of 193 with it at t = 0
# (the equilibrium's rounding; 1.67 against 1.60 s of CPU)
CHOLMOD_POSITIONS = True


class _Kept:
    """The factor of one positions' stiffness K_f, solving with another K close to it:
    GMRES preconditioned by K_f (REFINE_KRYLOV iterations at most), then iterative
    refinement x += K_f^-1 (b - K x) to REFINE_TOL (a fresh factorisation if that
    fails)."""

    def __init__(self, K, cholesky=False):
        self.cholesky = cholesky
        self._factor(K)

    def _factor(self, K):
        self.lu = _factorise(K, self.cholesky)
        # the matrix factorised, for another user of the factor to compare its own
        # matrix with (IDA's first preconditioner setup after a remodelling change)
        self.indptr, self.indices, self.data = K.indptr, K.indices, K.data.copy()

    def solve(self, K, b):
        x = self.lu.solve(b)
        absK = abs(K)
        accurate = lambda x, r: np.abs(r).max() <= REFINE_TOL * (absK @ np.abs(x)).max()
        if not accurate(x, b - K @ x):
            # K - K_f is mostly the few bars' worth of change: a Krylov space of the
            # preconditioned K captures it in a few iterations, where the plain
            # corrections below contract slowly
            M = spla.LinearOperator(K.shape, self.lu.solve)
            x, _ = spla.gmres(K, b, x0=x, M=M, rtol=REFINE_TOL, atol=0.0,
                              restart=REFINE_KRYLOV, maxiter=1)
        for _ in range(REFINE_MAXITER):
            residual = b - K @ x
            if accurate(x, residual):
                return x
            x = x + self.lu.solve(residual)
        self._factor(K)
        return self.lu.solve(b)


def _factorise(K, cholesky=False):
    """A factor of K with ``solve(b)``: SuperLU with minimum degree on K^T + K from
    LARGE_POSITIONS on, COLAMD below; from condensation.PARDISO_FROM positions on,
    where MKL loads and K is symmetric, PARDISO's Cholesky in double precision
    (EXACT_PARDISO; SuperLU where PARDISO refuses K: not positive definite), below
    that with ``cholesky`` CHOLMOD's where cholespy is installed (CHOLMOD_POSITIONS;
    SuperLU where it refuses K); RuntimeError (SciPy's) if K is singular.  K's
    indices are sorted in place."""
    n = K.shape[0]
    if n < LARGE_POSITIONS:
        return spla.splu(K)
    pardiso = EXACT_PARDISO and n >= condensation.PARDISO_FROM and mkl() is not None
    cholmod = (cholesky and not pardiso and CHOLMOD_POSITIONS
               and condensation.cholespy is not None and n <= condensation.CHOLMOD_LIMIT)
    if (pardiso or cholmod) and _symmetric(K):
        K.sort_indices()
        try:
            return _pardiso(K) if pardiso else _Cholesky(K)
        except ValueError:
            pass
    try:
        return Condensation.factorise(K)
    except Singular:
        raise RuntimeError("singular") from None


def _symmetric(K):
    """Whether K = K^T to SYMMETRY_TOL of its largest entry (K in CSC)."""
    scale = abs(K).max() if K.nnz else 0.0
    return abs(K - K.T).max() <= SYMMETRY_TOL * scale


def _pardiso(K):
    """PARDISO's double-precision factor of the symmetric K (CSC, sorted in place),
    with the fill-reducing order of the first factor of the same pattern (kept in
    _ORDERS: every equilibrium of a run factorises the one pattern of its System's
    positions; 0.4-0.6x SuperLU's time at 19,600 positions); ValueError if PARDISO
    refuses K."""
    K.sort_indices()
    key = hashlib.sha1(K.indptr.tobytes() + K.indices.tobytes()).hexdigest()
    factor = _Pardiso(K.indices, K.indptr, order=_ORDERS.get(key)).factorise(K.data)
    if key not in _ORDERS:
        if len(_ORDERS) >= MAX_ORDERS:
            _ORDERS.pop(next(iter(_ORDERS)))
        _ORDERS[key] = factor.perm.copy()
    return factor


_ORDERS = {}                # pattern -> PARDISO's fill-reducing order
MAX_ORDERS = 4              # patterns kept (a remodelling run moves to new ones)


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
    return equilibrium(system, y, drive, t, tol, maxiter)[0]


def equilibrium(system, y, drive, t=0.0, tol=EQUILIBRIUM_TOL, maxiter=EQUILIBRIUM_MAXITER,
                cholesky=False):
    """:func:`equilibrate`, and the last factor of the positions' stiffness (a
    :class:`_Kept` from LARGE_POSITIONS positions on, else None) to pass to
    :func:`at_segment_start` for the rates at the same state; ``cholesky``: a
    symmetric K by CHOLMOD below PARDISO's range (CHOLMOD_POSITIONS)."""
    y = y.copy()
    nx = system.n_x
    if nx == 0:
        return y, None
    yd = np.zeros(system.n)
    scale = max(1.0, np.abs(system.params).max())
    keep = nx >= LARGE_POSITIONS
    kept, history = None, []
    for _ in range(maxiter):
        r = system.residual(y, yd, drive)[:nx]
        history.append(float(np.abs(r).max()))
        if history[-1] <= tol * scale:
            return y, kept
        try:
            if kept is not None and history[-1] <= CONTRACTION * history[-2]:
                dx = kept.lu.solve(-r)              # modified Newton: the kept factor
            else:
                K = system.jacobian(y, yd, drive, 0.0)[:nx, :nx].tocsc()
                kept = _Kept(K, cholesky) if keep else None
                dx = (kept.lu if keep else _factorise(K)).solve(-r)
        except RuntimeError:
            raise SolverError(f"equilibrium at t = {t:g}: the tangent stiffness is "
                              f"singular (the DAE is not index 1 here)", t) from None
        y[:nx] += dx
        if not np.all(np.isfinite(y)):
            break
    raise SolverError(f"equilibrium at t = {t:g} not found: Newton residuals "
                      f"{', '.join(f'{h:.2e}' for h in history[-5:])}", t)


def rates(system, y, drive, drive_rate, kept=None):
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
    kept : _Kept, optional
        The factor of a positions' stiffness close to K (the equilibrium's last), to
        solve with by refinement.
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
            K = J0[:nx, :nx].tocsc()
            yd[:nx] = (kept.solve(K, -rhs) if kept is not None
                       else _factorise(K).solve(-rhs))
    except RuntimeError:
        raise SolverError("the rates are not determined by the state: a rate law "
                          "has no dependence on its state's derivative, or the "
                          "tangent stiffness is singular (the DAE is not index 1)"
                          ) from None
    if not np.all(np.isfinite(yd)):
        raise SolverError("non-finite rates: the state left the model's domain")
    return yd


def at_segment_start(system, y, drive, t, kept=None):
    """(y, ydot) consistent at time t of a segment with drive ``drive``
    (a :class:`~daetissue.dae.drive.SegmentDrive`): equilibrium, then rates.

    ``kept``: the factor of this system's positions' stiffness near y (the
    :func:`equilibrium` that brought y there), for the rates when y is already in
    equilibrium (no Newton iteration here, hence no factor of its own)."""
    vector = drive.at(t)
    y, own = equilibrium(system, y, vector, t)
    return y, rates(system, y, vector, drive.rate(t), own if own is not None else kept)
