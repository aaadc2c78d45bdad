"""Static condensation of the per-bar states (the thesis's (4.20)-(4.22)), once.

Every linear system the integrators and the linear probe solve has the block form

    [ K_xx  K_xz ] [dx]   [r_x]
    [ K_zx  K_zz ] [dz] = [r_z]

where K_zz is block-diagonal: each bar's states couple only to that bar.  Eliminating
them bar by bar leaves the positions-only system

    (K_xx - K_xz K_zz^-1 K_zx) dx = r_x - K_xz K_zz^-1 r_z,

a stiffness matrix with the sparsity of the bar network (a fraction of the full
matrix's size and fill), and the states follow, dz_b = v_b - W_b (dx_j - dx_i) with
v_b = Rz_b^-1 r_z,b and W_b = Rz_b^-1 Rx_b.

:class:`Condensation` holds what all users share: the assembly of the per-bar
condensed blocks Kc_b = K_b - Gz_b W_b into the positions-only matrix (with the
force-control row), its factorisation, the reduced right-hand side and the
back-substitution.  :class:`PositionsFactor` factorises one pattern many times (IDA's
preconditioner setups) with the ordering computed once.  Its users differ only in where the per-bar blocks come from:

* IDA's preconditioner (:class:`CondensedSolver`): Kc, Gz and [W, Rz^-1] from the law's
  compiled ``condensed`` kernel at IDA's cj; the matrix is factorised once per
  preconditioner setup and reused by every solve until the next one;
* the theta-scheme's Newton (daetissue.solvers.theta): Kc, the condensed residual and
  the back-substitution blocks from its step kernel;
* the linear probe (daetissue.analysis.linear_probe): complex blocks
  Rz = dr/dz + i omega dr/dzd, eliminated here by :func:`eliminate`.

Per-bar arrays passed to :meth:`Condensation.states` are "bars last" (row, column,
bar): the per-bar products are then sums of contiguous rows (3x faster than einsum
over (bar, row, column) blocks).
"""

import ctypes
import glob
import site
import sys

import casadi as ca
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import SolverError
from ..model.codegen import BufferedFunction, address, mapped
from . import condensation_loops
from .assembly import csc_assembler, dm

# minimum degree on A^T + A: the matrix is (nearly) symmetric; half the fill and time
# of COLAMD on a 100 x 100 grid (78 ms against 160 ms)
SYMMETRIC_ORDERING = dict(permc_spec="MMD_AT_PLUS_A", options=dict(SymmetricMode=True))
# the factorisation of IDA's preconditioner (PositionsFactor), measured side by side in
# studies/scale.py: "reuse" orders once per pattern, "superlu" orders at every setup
# (the code before issue 18), "cholmod" is cholespy's Cholesky where the matrix is
# symmetric positive definite, SuperLU where it is not, "pardiso" MKL's PARDISO the
# same way ("pardiso_single": its factor in single precision, below); "auto" takes
# "pardiso_single" from PARDISO_FROM positions on where MKL loads, else "cholmod" up to
# CHOLMOD_LIMIT positions when cholespy is installed, else "reuse"
FACTORISATIONS = ("auto", "reuse", "superlu", "cholmod", "pardiso", "pardiso_single")
FACTORISATION = "auto"
# since IDA's preconditioner refactorises only when Kc moved (REFACTOR_TOL: 15-17
# factorisations for about 925 solves at 10,000 cells), the solves dominate: a
# 10,000-cell run (19,600 positions) takes 0.885x the CPU with CHOLMOD; at 198,448
# positions its factorisation is 1.7-1.9x slower and its solve 0.45-0.84x SuperLU's,
# undecided without a 100,000-cell run (docs/performance.md, "Scale", 21 Dec evening):
# "auto" takes CHOLMOD (without MKL), when cholespy is installed, up to this many
CHOLMOD_LIMIT = 50000
# SuperLU's diagonal pivot threshold for IDA's preconditioner (SciPy's default 1.0 swaps
# rows whenever an off-diagonal entry is larger than the diagonal one): where softened
# bars make Kc indefinite, 1.0 pivots off the diagonal and destroys the minimum-degree
# ordering (13x the fill and 35x the time of 0.01 on a softened 50 x 50 grid); on the
# positive definite matrices both give the same fill (studies/scale.py, part "pivot")
PIVOT_THRESHOLD = 0.01
SYMMETRY_TOL = 1e-12        # max |K - K^T| / max |K| below which K is symmetric
# IDA calls the preconditioner setup whenever cj moved by more than 25% (mostly its step
# doublings after the stretch), where the condensed stiffness Kc has barely changed
# (1e-8 to 1e-3 of its largest entry): a setup refactorises only when Kc moved by more
# than REFACTOR_TOL of its largest entry since the factorisation in use, and otherwise
# keeps that factor with the per-bar blocks at the new state and cj (measured in
# studies/scale.py, part "reuse"; 0 refactorises at every setup, the code before)
REFACTOR_TOL = 1e-2
# the solve's and product's per-bar loops compiled (condensation_loops) where a C
# compiler is available; False: numpy's whole-array operations
COMPILED_LOOPS = True

try:                        # optional: CHOLMOD from cholespy's wheels
    import cholespy
except ImportError:         # pragma: no cover - depends on the environment
    cholespy = None
# MKL's PARDISO (optional: the mkl wheel's libmkl_rt, loaded by ctypes when first
# asked for -- pypardiso's own search for the library costs 1.6-2.2 s per process):
# its analysis (METIS) is done once per pattern and every later factorisation is
# numeric only: 0.23x / 0.29x / 0.39x CHOLMOD's CPU time (cholespy analyses at every
# factorisation) at 19,600 / 4,800 / 1,680 positions, its solve 0.91x / 1.17x / 1.5x
# CHOLMOD's (studies/scale.py, part "factor"; ~17 factorisations for ~950 solves per
# run, so CHOLMOD wins below about 4,000); at 198,448 positions 0.27x / 0.59x
# SuperLU's ("reuse"), and the 100,000-cell run took 0.67x its CPU time: "auto" takes
# it, where it loads, from PARDISO_FROM positions on (small systems are the same with
# or without MKL)
PARDISO_FROM = 4000
PARDISO_METHODS = ("pardiso", "pardiso_single")
MKL_RT = "libmkl_rt.so*"
PARDISO_SPD = 2             # PARDISO's matrix type: real symmetric positive definite
PARDISO_NOT_SPD = -4        # its error for a zero or negative pivot
# one thread, as BLAS: on 2 cores PARDISO's second thread made the 10,000-cell run
# slower (CPU and wall) and its results not reproducible from run to run (24 Dec,
# docs/performance.md)
PARDISO_THREADS = 1
# PARDISO's factor of IDA's preconditioner in single precision (iparm[27] = 1): a
# preconditioner's factor need not be exact (GMRES corrects it; REFACTOR_TOL already
# keeps factors 1% off), and half the bytes make its triangular solves, which read the
# whole factor from memory at every call, 0.63x and its factorisations 0.72x as costly
# at 19,600 positions (relative residual 1e-5 against 4e-14), the 10,000-cell run
# 0.87x the CPU, its force 8.1e-7 from double precision's (studies/scale.py, parts
# "factor" and "levers"); "pardiso" (double precision) stays for exact solves.
# PARDISO_SINGLE: whether "auto" takes the single-precision factor
PARDISO_SINGLE, PARDISO_SINGLE_PARM = True, 27
# PARDISO's permutation (iparm[4]): 2 returns the analysis's (METIS) in perm, 1 takes
# the one given there (the consistent start's factors of one pattern: 38-52 ms
# against 56-69 ms analysing afresh at 19,600 positions, the same factor)
PARDISO_ORDER_PARM, PARDISO_ORDER_IN, PARDISO_ORDER_OUT = 4, 1, 2
MKL_DOMAIN_PARDISO = 4      # MKL's threading domain of PARDISO
# PARDISO's phases: analysis and numeric factorisation, numeric only, solve, release
ANALYSE_FACTORISE, FACTORISE, SOLVE, RELEASE = 12, 22, 33, -1
_MKL = []                   # [the library or None], once loaded


class Singular(SolverError):
    """The positions-only matrix cannot be factorised (the DAE is leaving index 1)."""


def per_bar(M, v):
    """M_b v_b for every bar b: M of shape (rows, columns, bars), v (columns, bars)."""
    return (M * v[None]).sum(axis=1)


def eliminate(K, Gz, Rx, Rz, r_z):
    """The per-bar elimination, possibly complex: blocks in bars first, the
    back-substitution's blocks returned bars last (for :func:`per_bar`).

    Parameters
    ----------
    K, Gz, Rx, Rz : arrays (nb, dim, dim), (nb, dim, nz), (nb, nz, dim), (nb, nz, nz)
    r_z : (nb, nz) array

    Returns
    -------
    Kc : (nb, dim, dim)   K - Gz Rz^-1 Rx
    Wx : (nz, dim, nb)    Rz^-1 Rx
    v : (nz, nb)          Rz^-1 r_z
    """
    nb, dim, nz = K.shape[0], K.shape[1], Rz.shape[1]
    if nz == 0:
        return K, np.zeros((0, dim, nb), K.dtype), np.zeros((0, nb), K.dtype)
    # bars last: every product below is over contiguous vectors of all bars (numpy's
    # batched solve and broadcasts over 2 x 3 blocks cost 4x more at 10^4 bars)
    B = np.concatenate([Rx.transpose(1, 2, 0), r_z.T[:, None, :]], axis=1)
    solved = small_solve(np.ascontiguousarray(Rz.transpose(1, 2, 0)), B)
    Wx, v = solved[:, :dim], solved[:, dim]
    Kc = np.array(K.transpose(1, 2, 0), dtype=solved.dtype)         # (dim, dim, nb)
    Gt = Gz.transpose(1, 2, 0)
    for j in range(nz):
        Kc -= Gt[:, j, None, :] * Wx[None, j]
    return Kc.transpose(2, 0, 1), Wx, v


def small_solve(A, B):
    """A_b^-1 B_b for every bar b, bars last: A (m, m, nb), B (m, k, nb), real or
    complex.

    For one or two states per bar the inverse is written out, vectorised over the bars
    (numpy's batched solve costs a LAPACK call per bar); a singular block raises
    numpy's LinAlgError, as its solve does."""
    m = A.shape[0]
    if m > 2:
        return np.linalg.solve(A.transpose(2, 0, 1), B.transpose(2, 0, 1)).transpose(1, 2, 0)
    det = A[0, 0] if m == 1 else A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        inverse = 1.0 / det
    if not np.all(np.isfinite(inverse)):
        raise np.linalg.LinAlgError("Singular matrix")
    if m == 1:
        return B * inverse
    return np.stack([(A[1, 1] * B[0] - A[0, 1] * B[1]) * inverse,
                     (A[0, 0] * B[1] - A[1, 0] * B[0]) * inverse])


class _Cholesky:
    """A CHOLMOD factor (cholespy) with SuperLU's ``solve`` signature."""

    def __init__(self, K):
        self.factor = cholespy.CholeskySolverD(
            K.shape[0], K.indptr.astype(np.int32), K.indices.astype(np.int32),
            np.ascontiguousarray(K.data), cholespy.MatrixType.CSC)

    def solve(self, b):
        x = np.empty(b.shape)           # C order, as cholespy requires (b: (n,) or (n, m))
        self.factor.solve(np.ascontiguousarray(b, dtype=float), x)
        return x


def mkl():
    """MKL's runtime library (ctypes) with PARDISO on PARDISO_THREADS threads, or None
    where no mkl wheel is installed (under sys.prefix or the user base)."""
    if not _MKL:
        found = [p for base in (sys.prefix, site.getuserbase())
                 for p in sorted(glob.glob(f"{base}/lib/{MKL_RT}"))]
        library = None
        for path in found:
            try:
                library = ctypes.CDLL(path)
                break
            except OSError:                     # pragma: no cover - a broken install
                continue
        if library is not None:
            library.MKL_Domain_Set_Num_Threads(PARDISO_THREADS, MKL_DOMAIN_PARDISO)
            int_p = ctypes.POINTER(ctypes.c_int32)
            library.pardiso.argtypes = [ctypes.c_void_p, int_p, int_p, int_p, int_p, int_p,
                                        ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p,
                                        ctypes.c_void_p, int_p, ctypes.c_void_p, int_p,
                                        ctypes.c_void_p, ctypes.c_void_p, int_p]
            library.pardiso.restype = None
        _MKL.append(library)
    return _MKL[0]


class _Pardiso:
    """PARDISO's Cholesky factor of a symmetric positive definite matrix on one CSC
    pattern (its lower triangle, which is the upper triangle in CSR that PARDISO
    reads): the analysis at the first factorisation, every later one numeric only, in
    the same handle (one factor at a time: the last one).  ``factorise`` raises
    ValueError where PARDISO refuses the matrix (not positive definite, or any other
    error: the caller falls back to SuperLU).

    ``order``: a fill-reducing permutation of this pattern to use (PARDISO's iparm[4]
    = 1: the analysis skips METIS); without one, METIS's is computed and kept in
    ``perm`` (iparm[4] = 2) for later factors of the same pattern."""

    def __init__(self, indices, indptr, single=False, order=None):
        self.analysed = False
        #: the precision of the matrix, the factor and the right-hand sides
        self.dtype = np.float32 if single else np.float64
        self._work = np.zeros(1, self.dtype)    # b and x of the phases without one
        n = len(indptr) - 1
        cols = np.repeat(np.arange(n), np.diff(indptr))
        lower = indices >= cols
        self.take = np.flatnonzero(lower)
        self.ia = np.zeros(n + 1, np.int32)
        self.ia[1:] = np.cumsum(np.bincount(cols[lower], minlength=n))
        self.ja = np.ascontiguousarray(indices[lower], np.int32)
        self.n, self.a = n, np.zeros(self.ja.size, self.dtype)
        self.handle = np.zeros(64, np.int64)        # PARDISO's internal pointers
        self.iparm = np.zeros(64, np.int32)
        # our settings, METIS ordering, no iterative refinement, zero-based indices
        self.iparm[[0, 1, 7, 34]] = (1, 2, 0, 1)
        self.iparm[PARDISO_SINGLE_PARM] = int(single)
        self.perm = np.zeros(n, np.int32)
        if order is None:
            self.iparm[PARDISO_ORDER_PARM] = PARDISO_ORDER_OUT
        else:
            self.iparm[PARDISO_ORDER_PARM] = PARDISO_ORDER_IN
            self.perm[:] = order
        self.library = mkl()

    def _call(self, phase, b, x):
        error = ctypes.c_int32(0)
        one = ctypes.c_int32(1)
        self.library.pardiso(self.handle.ctypes.data, ctypes.byref(one), ctypes.byref(one),
                             ctypes.byref(ctypes.c_int32(PARDISO_SPD)),
                             ctypes.byref(ctypes.c_int32(phase)),
                             ctypes.byref(ctypes.c_int32(self.n)), self.a.ctypes.data,
                             self.ia.ctypes.data, self.ja.ctypes.data, self.perm.ctypes.data,
                             ctypes.byref(one), self.iparm.ctypes.data,
                             ctypes.byref(ctypes.c_int32(0)), b.ctypes.data, x.ctypes.data,
                             ctypes.byref(error))
        return error.value

    def factorise(self, data):
        self.a[:] = data[self.take]
        error = self._call(FACTORISE if self.analysed else ANALYSE_FACTORISE, self._work,
                           self._work)
        if error:
            raise ValueError(f"PARDISO error {error}" + (" (not positive definite)"
                                                         if error == PARDISO_NOT_SPD else ""))
        self.analysed = True
        return self

    def solve(self, b):
        b = np.ascontiguousarray(b, dtype=self.dtype)
        x = np.empty_like(b)
        if b.ndim == 2:                 # PARDISO's columns: one solve each
            for k in range(b.shape[1]):
                x[:, k] = self.solve(b[:, k])
            return x.astype(float, copy=False)
        if self._call(SOLVE, b, x):
            raise Singular("PARDISO's solve with the condensed tangent stiffness failed")
        return x.astype(float, copy=False)

    def __del__(self):
        if self.analysed:               # release PARDISO's memory
            try:
                self._call(RELEASE, self._work, self._work)
            except ImportError:         # at interpreter exit ctypes can no longer call
                pass


class _Permuted:
    """A factor of P^T K P (SuperLU, natural order) that solves K x = b."""

    def __init__(self, lu, q):
        self.lu, self.q = lu, q

    def solve(self, b):
        x = np.empty_like(b)
        x[self.q] = self.lu.solve(b[self.q])
        return x


class PositionsFactor:
    """Factorisations of one sparsity pattern: the positions-only matrix of every
    preconditioner setup (IDA's), with the symbolic work done once per pattern.

    SuperLU's minimum-degree ordering (on A^T + A) depends on the pattern only: it is
    computed at the first factorisation, and every later one factorises the
    symmetrically permuted matrix P^T K P in natural order -- the same fill as
    ordering afresh (the ordering is a permutation of the same pattern), without
    the ordering's cost.  The permuted data is one gather through an index map.

    With ``method = "cholmod"`` and cholespy installed, a symmetric matrix is
    factorised by CHOLMOD's supernodal Cholesky (cholespy cannot reuse its analysis:
    its constructor orders and factorises); with ``method = "pardiso"`` and MKL
    installed, by PARDISO's (analysed once per pattern; ``"pardiso_single"``: its
    factor in single precision, for a preconditioner); a matrix that is not
    symmetric (force control's row) or not positive definite (compressed or softened
    bars, whose geometric or tangent stiffness is negative) falls back to SuperLU.

    Parameters
    ----------
    indices, indptr : arrays
        The CSC pattern (n x n).
    method : {"auto", "reuse", "superlu", "cholmod", "pardiso", "pardiso_single"}, optional
        Default FACTORISATION.
    pivot : float, optional
        SuperLU's diagonal pivot threshold, default PIVOT_THRESHOLD (a preconditioner's
        factor, which GMRES corrects); 1.0 for a factor whose solves must be exact.
    """

    def __init__(self, indices, indptr, method=None, pivot=None):
        self.pivot = PIVOT_THRESHOLD if pivot is None else pivot
        method = FACTORISATION if method is None else method
        if method not in FACTORISATIONS:
            raise ValueError(f"factorisation {method!r}: one of {', '.join(FACTORISATIONS)}")
        self.n = len(indptr) - 1
        if method == "auto":
            pardiso = "pardiso_single" if PARDISO_SINGLE else "pardiso"
            method = (pardiso if self.n >= PARDISO_FROM and mkl() is not None else
                      "cholmod" if self.n <= CHOLMOD_LIMIT else "reuse")
        if method in PARDISO_METHODS and mkl() is None:
            method = "cholmod"
        self.method = method if method != "cholmod" or cholespy is not None else "reuse"
        self._pardiso = (_Pardiso(indices, indptr, single=self.method == "pardiso_single")
                         if self.method in PARDISO_METHODS else None)
        self.indices, self.indptr = indices, indptr
        self.q = None                   # the ordering, from the first factorisation
        self.counts = dict(superlu=0, reuse=0, cholmod=0, pardiso=0, fallback=0)
        nnz = len(indices)
        index = sp.csc_matrix((np.arange(1, nnz + 1, dtype=float), indices, indptr),
                              shape=(self.n, self.n))
        # entry k of K^T is entry transpose[k] of K (pattern symmetric: same layout)
        T = index.T.tocsc()
        T.sort_indices()
        self.transpose = (T.data.astype(np.int64) - 1
                          if _same_pattern(T, index) else None)
        self._index = index

    def symmetric(self, data):
        """Whether K = K^T to SYMMETRY_TOL, relative to its largest entry."""
        if self.transpose is None:
            return False
        scale = np.abs(data).max() if data.size else 0.0
        return bool(np.abs(data - data[self.transpose]).max() <= SYMMETRY_TOL * scale)

    def __call__(self, data):
        """A factor of K (CSC data on the pattern) with ``solve(b)``; Singular if K is
        singular."""
        if self.method in ("cholmod",) + PARDISO_METHODS and self.symmetric(data):
            try:
                factor = (self._pardiso.factorise(data) if self._pardiso is not None
                          else _Cholesky(self.matrix(data)))
                self.counts["cholmod" if self._pardiso is None else "pardiso"] += 1
                return factor
            except ValueError:          # not positive definite: SuperLU pivots
                self.counts["fallback"] += 1
                # and keeps doing so: a refusal costs a whole factorisation, and a
                # tissue that has softened or buckled stays so for a while
                self.method = "reuse"
        if self.method == "superlu" or self.q is None:
            # "superlu" is the code before issue 18 as it was, SciPy's threshold included
            lu = Condensation.factorise(self.matrix(data),
                                        pivot=1.0 if self.method == "superlu" else self.pivot)
            if self.method != "superlu":
                self._order(lu.perm_c)
            self.counts["superlu"] += 1
            return lu
        P = sp.csc_matrix((data[self.gather], self.p_indices.copy(), self.p_indptr.copy()),
                          shape=(self.n, self.n))       # SuperLU sorts them in place
        try:
            lu = spla.splu(P, permc_spec="NATURAL", diag_pivot_thresh=self.pivot,
                           options=dict(SymmetricMode=True))
        except RuntimeError:
            raise Singular("the condensed tangent stiffness is singular (the DAE is "
                           "leaving index 1)") from None
        self.counts["reuse"] += 1
        return _Permuted(lu, self.q)

    def matrix(self, data):
        return sp.csc_matrix((data, self.indices.copy(), self.indptr.copy()),
                             shape=(self.n, self.n))

    def _order(self, perm_c):
        # SuperLU factorises Pr K Pc with column j of K Pc = column q[j] of K
        self.q = q = np.argsort(perm_c)
        P = self._index[q][:, q].tocsc()
        P.sort_indices()
        self.gather = P.data.astype(np.int64) - 1
        self.p_indices, self.p_indptr = P.indices, P.indptr
        self._index = None


def _contiguous(a):
    """``a`` as a C-contiguous float64 array (itself when it is one)."""
    return a if a.dtype == np.float64 and a.flags.c_contiguous else \
        np.ascontiguousarray(a, dtype=np.float64)


def _writable_contiguous(a):
    return a.dtype == np.float64 and a.flags.c_contiguous and a.flags.writeable


def _same_pattern(A, B):
    return (A.nnz == B.nnz and np.array_equal(A.indptr, B.indptr)
            and np.array_equal(A.indices, B.indices))


class Condensation:
    """The positions-only system of a :class:`~daetissue.dae.system.System`.

    Parameters
    ----------
    system : daetissue.dae.system.System
    stride : int
        Length of each bar's kernel output vector.
    offset : int
        Where the condensed block Kc (dim x dim, column-major) lies in it.
    """

    def __init__(self, system, stride, offset=0):
        self.system = s = system
        L = s.layout
        rows, cols, src, sign = L.block_triplets(stride, {"K": offset})
        self.rows, self.cols, self.indptr, self.assembler = csc_assembler(
            rows, cols, src, sign, L.n_x, L.nb * stride)
        self.n = L.n_x
        u = L.u_index
        self._in_row = (self.rows == u).astype(float) if s.force_control else None
        self._uu = ((self.rows == u) & (self.cols == u)).astype(float) \
            if s.force_control else None

    def graph(self, per_bar_out, drive):
        """MX: the CSC data of the positions-only matrix from the kernel outputs
        (stride x nb), with the driven boundary's row under force control."""
        data = ca.mtimes(dm(self.assembler), ca.vec(per_bar_out))
        return self.system.force_control_matrix(data, drive, self.rows, self.cols)

    def assemble(self, Kc, c_force=0.0):
        """The CSC data from per-bar blocks Kc (nb, dim, dim), real or complex, with the
        force-control row for the drive weight ``c_force``."""
        return self.with_force_row(self.assembler @ Kc.transpose(0, 2, 1).reshape(-1),
                                   c_force)                            # column-major

    def with_force_row(self, data, c_force):
        """CSC data with the driven boundary's row under force control at the drive
        weight ``c_force`` (System.force_control_matrix, in numpy); else ``data``."""
        if self._in_row is not None:
            data = (data * (1 + (c_force * self.system.sign - 1) * self._in_row)
                    + (1 - c_force) * self._uu)
        return data

    def matrix(self, data):
        """The positions-only matrix with the given CSC data."""
        return sp.csc_matrix((data, self.rows, self.indptr), shape=(self.n, self.n))

    @staticmethod
    def factorise(K, symmetric=True, pivot=1.0):
        """The sparse LU of the positions-only matrix (SuperLU; minimum degree on
        A^T + A with ``symmetric``, COLAMD otherwise; diagonal pivot threshold
        ``pivot``); Singular if it is singular."""
        try:
            return (spla.splu(K, diag_pivot_thresh=pivot, **SYMMETRIC_ORDERING) if symmetric
                    else spla.splu(K, diag_pivot_thresh=pivot))
        except RuntimeError:
            raise Singular("the condensed tangent stiffness is singular (the DAE is "
                           "leaving index 1)") from None

    def reduce(self, r_x, coupled, u_scale):
        """The positions-only right-hand side r_x - K_xz Rz^-1 r_z, with the per-bar
        products ``coupled`` = Gz_b v_b (flat, bar-major); under force control the
        driven boundary's row carries them with weight ``u_scale`` (c sign)."""
        s = self.system
        forces = s.A_force @ coupled
        rhs = r_x - forces
        if s.force_control and self.n:
            u = s.layout.u_index
            rhs[u] = r_x[u] - u_scale * forces[u]
        return rhs

    def states(self, dx, v, Wx):
        """dz = v - W (dx_j - dx_i) for every bar, bars last: v (nz, nb),
        Wx (nz, dim, nb); returns (nz, nb)."""
        return v - per_bar(Wx, self.system.layout.relative_motion(dx))


class CondensedSolver:
    """Factorise and solve J = dF/dy + cj dF/dydot through the positions only (IDA's
    preconditioner: exact at the setup point, so GMRES converges in one or two
    iterations per Newton iteration)."""

    def __init__(self, system):
        s = self.system = system
        nb, nz, dim = s.nb, s.nz, s.dim
        stride = dim * dim + dim * nz + nz * (dim + nz)
        out = mapped(s.bar.condensed, nb, s.broadcast)(*s.bar_args, s.sym["cj"])
        self.condensation = Condensation(s, stride)
        # the kernel's per-bar outputs only: Kc's CSC data is assembled in numpy, one
        # sparse product per setup (in the graph, converting the assembler to CasADi
        # took 0.43 s of every 10,000-cell system's construction)
        self.bound = BufferedFunction(s.function("condensed", [ca.vec(out)], with_cj=True))
        self.bound.set(p=s.params)
        self.stride = stride
        self._prepare()

    def _prepare(self):
        """The factor, the counts and the solve's gathers and buffers (shared by the
        graph's and the assembled System's solver)."""
        s, con = self.system, self.condensation
        nb, dim = s.nb, s.dim
        self.factor = PositionsFactor(con.rows, con.indptr)
        self.lu = None
        self.factored = None            # the CSC data of the factor in use
        self.setups = 0
        self.cj = np.inf                    # no setup yet
        self.factorisations = 0
        self.offered = None             # a factor offered for the first setup (setup)
        self.adopted = 0                # setups that took the offered factor
        self.solves = 0
        self.recognised = 0             # solves of a product of :meth:`product`
        self._memo = None
        # the solve's gathers and buffers, made once: at 10^4 bars the per-bar products
        # through (rows, columns, bars) temporaries and strided copies cost a third of
        # the triangular solves (studies/scale.py, part "solve")
        L = s.layout
        # the ends' unknowns, a prescribed coordinate at index n_x (the last of _ext,
        # zero): in range, so gathered without bounds checks into _gathered (51
        # against 88 us a gather into a given array at 29,403 bars)
        self._ends = tuple(np.ascontiguousarray(np.where(g < 0, s.n_x, g).T)
                           for g in (L.gj, L.gi))
        self._ext = np.zeros(s.n_x + 1)
        self._work = np.empty((2, nb))             # a product, a sum
        self._gathered = np.empty((2, nb))         # the ends' motions
        self._coupled = np.empty((nb, dim))
        self._A_force = s.A_force.tocsr()           # row-wise: a gather, not a scatter
        # the per-bar loops compiled (condensation_loops), or None: the numpy path
        self._loops = condensation_loops.loops() if COMPILED_LOOPS else None
        if self._loops is not None:
            self._A_csr = condensation_loops.csr(self._A_force)
            self._v = np.empty((s.nz, nb))
            self._rhs = np.empty(s.n_x)
            self._w = np.empty((s.nz, nb))

    def setup(self, y, yd, drive, cj):
        """Condense at (y, ydot, drive, cj); factorise unless the condensed stiffness is
        within REFACTOR_TOL (relative to its largest entry) of the one factorised.

        The per-bar blocks (the elimination and back-substitution) are always those of
        this setup; a kept factor makes the preconditioner inexact in Kc only, by less
        than REFACTOR_TOL, which GMRES absorbs (its products are always current).

        ``offered`` (set before the first setup, then consumed): a factor of another
        matrix on Kc's pattern with its CSC data (``lu``, ``indptr``, ``indices``,
        ``data``: daetissue.dae.consistent's kept factor of the positions' stiffness
        of a remodelling change's equilibrium, Kc's limit as cj grows), taken as the
        first factor where that matrix is within REFACTOR_TOL of Kc -- the same test
        as for a factor of Kc's own."""
        s = self.system
        Kc_data, per = self.condensed(y, yd, drive, cj)
        nb, nz, dim, nx = s.nb, s.nz, s.dim, s.n_x
        # column-major blocks: Gz (dim x nz), W (nz x (dim + nz)), kept bars last
        self.Gz = np.ascontiguousarray(per[:, :dim * nz].reshape(nb, nz, dim)
                                       .transpose(2, 1, 0))
        W = per[:, dim * nz:].reshape(nb, dim + nz, nz).transpose(2, 1, 0)
        self.Wx = np.ascontiguousarray(W[:, :dim, :])
        self.Wz = np.ascontiguousarray(W[:, dim:, :])
        self.u_scale = (drive[2] * s.sign) if s.force_control else 1.0
        self._Rz = None                     # Rz = Wz^-1, when a product asks for it
        self._memo = None
        if self._loops is not None:         # before the factor: its failure leaves
            self._bind_loops()              # no addresses of freed blocks bound
        offered, self.offered = self.offered, None
        con = self.condensation
        new = False
        if nx and self.factored is None and offered is not None \
                and np.array_equal(offered.indptr, con.indptr) \
                and np.array_equal(offered.indices, con.rows) \
                and self._close(Kc_data, offered.data):
            self.lu, self.factored, new = offered.lu, offered.data, True
            self.adopted += 1
        if nx and not self._close(Kc_data):
            self.factored = None            # until the factorisation succeeds
            self.lu = self.factor(Kc_data.copy())
            self.factored = Kc_data.copy()
            new = True
            self.factorisations += 1
        if new:
            self._Kf = con.matrix(self.factored).tocsr()
            if self._loops is not None:
                self._Kf_csr = condensation_loops.csr(self._Kf)
        self.cj = cj                        # the setup's, read by its users
        self.setups += 1

    def condensed(self, y, yd, drive, cj):
        """Kc's CSC data (with force control's row at the drive's weight) and every
        bar's blocks [Gz, W] (nb, stride - dim^2; column-major, a view of the kernel's
        buffer) at (y, ydot, drive, cj)."""
        s = self.system
        out = self.bound(y=y, yd=yd, drive=drive, mode=s.modes, cj=cj)[0]
        con = self.condensation
        data = con.with_force_row(con.assembler @ out, drive[2])
        return data, out.reshape(s.nb, self.stride)[:, s.dim * s.dim:]

    def product(self, d, out, scale=1.0, divided=False):
        """``scale`` P d for the preconditioner P whose inverse :meth:`solve` applies
        (into ``out``): the block matrix [[Kf + Kxz Wx, Kxz], [Rz Wx, Rz]] of this
        setup's per-bar blocks and the factorised Kf, with force control's row weight.

        With this product as IDA's Jacobian-vector product, GMRES's Krylov vector is
        P^-1 of the product: :meth:`solve` recognises the product it made and returns
        a multiple of its argument without a triangular solve, so that GMRES converges
        in one iteration and each Newton iteration costs one solve, no
        difference-quotient residual (studies/scale.py, part "jv").  IDA's "scaled"
        and "divided" products (ida.JV_PRODUCT) pass ``scale`` = (1 + cj / cj_setup)/2:
        ``divided``, solve returns P^-1 (scale P d) = scale d, and GMRES the
        preconditioner's solve divided by ``scale`` (IDA's own correction of a direct
        solver's solution for a changed cj); otherwise it returns d / scale, and GMRES
        the solve times ``scale`` -- not P^-1 of the product, a Newton correction of
        its own, the faster of the two on the oscillating grids (docs/performance.md,
        "24 Dec, morning")."""
        self.bind_product()
        if self._loops is not None:
            self._product_compiled(d, out, scale)
        else:
            self._product_numpy(d, out, scale)
        recognised = d.copy() if scale == 1.0 else d * scale if divided else d / scale
        self._memo = (out.copy(), recognised)
        return out

    def bind_product(self):
        """Rz = Wz^-1 per bar for :meth:`product`, once per setup, and the compiled
        product's arguments bound (daetissue.solvers.native calls the loop itself)."""
        if self._Rz is None:
            self._Rz = (np.ascontiguousarray(np.linalg.inv(self.Wz.transpose(2, 0, 1))
                                             .transpose(1, 2, 0)) if self.system.nz
                        else self.Wz)
        if self._loops is not None and "product" not in self._loop_args:
            self._bind_loops()

    def _product_numpy(self, d, out, scale):
        """:meth:`product` by numpy's whole-array operations (the reference)."""
        s = self.system
        nx, nb, nz, dim = s.n_x, s.nb, s.nz, s.dim
        prod, acc = self._work
        w = np.ascontiguousarray(d[nx:].reshape(nb, nz).T)     # vz, (nz, nb)
        if nx:
            ext = self._ext
            ext[:nx] = d[:nx]
            gj, gi = self._ends
            for a in range(dim):                # w = vz + Wx (dx_j - dx_i)
                moved = np.subtract(*self._motions(ext, gj[a], gi[a]), out=acc)
                for i in range(nz):
                    w[i] += np.multiply(self.Wx[i, a], moved, out=prod)
            coupled = self._coupled
            for a in range(dim):
                acc[:] = 0.0
                for j in range(nz):
                    acc += np.multiply(self.Gz[a, j], w[j], out=prod)
                coupled[:, a] = acc
            forces = self._A_force @ coupled.reshape(-1)
            if s.force_control:
                forces[s.layout.u_index] *= self.u_scale
            out[:nx] = self._Kf @ d[:nx] + forces
        d_z = out[nx:].reshape(nb, nz)
        for i in range(nz):
            acc[:] = 0.0
            for j in range(nz):
                acc += np.multiply(self._Rz[i, j], w[j], out=prod)
            d_z[:, i] = acc
        if scale != 1.0:
            out *= scale

    def _product_compiled(self, d, out, scale):
        """:meth:`product` by the compiled loop (the same operations, the same bits)."""
        head, tail = self._loop_args["product"]
        d = _contiguous(d)
        target = out if _writable_contiguous(out) else np.empty(out.shape)
        self._loops.condensed_product(*head, address(d), scale, *tail, address(target))
        if target is not out:
            out[:] = target

    def _motions(self, ext, j, i):
        """ext at the unknowns j and i of every bar's ends (views of _gathered)."""
        at_j, at_i = self._gathered
        np.take(ext, j, out=at_j, mode="clip")
        np.take(ext, i, out=at_i, mode="clip")
        return at_j, at_i

    def _close(self, data, old=None):
        """Whether the factor in use (or the matrix with CSC data ``old``) is that of a
        matrix within REFACTOR_TOL of ``data``."""
        old = self.factored if old is None else old
        if old is None or REFACTOR_TOL <= 0:
            return False
        scale = np.abs(data).max()
        return bool(np.abs(data - old).max() <= REFACTOR_TOL * scale)

    def solve(self, r, out=None):
        """The solution d of J d = r with the matrix of the last setup (into ``out``).

        The per-bar products run over the few states and coordinates of a bar, each one
        contiguous product over all bars: no (rows, columns, bars) temporaries, no
        strided copies."""
        s = self.system
        nx, nb, nz, dim = s.n_x, s.nb, s.nz, s.dim
        if out is None:
            out = np.empty(nx + nb * nz)
        memo = self._memo
        if memo is not None and np.array_equal(r, memo[0]):
            out[:] = memo[1]                # P^-1 (P d) = d: GMRES's Krylov vector
            self.recognised += 1
            return out
        self.solves += 1
        if self._loops is not None:
            return self._solve_compiled(r, out)
        Wz, Gz, Wx = self.Wz, self.Gz, self.Wx
        prod, acc = self._work
        rz = np.ascontiguousarray(r[nx:].reshape(nb, nz).T)    # (nz, nb)
        v = np.empty((nz, nb))
        for i in range(nz):                                     # v = Rz^-1 r_z
            np.multiply(Wz[i, 0], rz[0], out=v[i])
            for j in range(1, nz):
                v[i] += np.multiply(Wz[i, j], rz[j], out=prod)
        if nx:
            coupled = self._coupled                             # K_xz v, bar-major
            for a in range(dim):
                acc[:] = 0.0
                for j in range(nz):
                    acc += np.multiply(Gz[a, j], v[j], out=prod)
                coupled[:, a] = acc
            forces = self._A_force @ coupled.reshape(-1)
            rhs = r[:nx] - forces
            if s.force_control:
                u = s.layout.u_index
                rhs[u] = r[u] - self.u_scale * forces[u]
            dx = out[:nx]
            dx[:] = self.lu.solve(rhs)
            ext = self._ext
            ext[:nx] = dx
            gj, gi = self._ends
            for a in range(dim):                # dz = v - W (dx_j - dx_i)
                moved = np.subtract(*self._motions(ext, gj[a], gi[a]), out=acc)
                for i in range(nz):
                    v[i] -= np.multiply(Wx[i, a], moved, out=prod)
        d_z = out[nx:].reshape(nb, nz)
        for i in range(nz):             # state by state: 10x faster than d_z[:] = v.T
            d_z[:, i] = v[i]
        return out

    def _solve_compiled(self, r, out):
        """:meth:`solve` by the compiled loops (the same operations, the same bits)."""
        (reduce_head, reduce_tail), back_head = self._loop_args["solve"]
        self._loops.condensed_reduce(*reduce_head, address(_contiguous(r)), *reduce_tail)
        dx = _contiguous(self.lu.solve(self._rhs)) if self.system.n_x else self._rhs
        # the C loop writes n values from out's address: a strided or foreign view
        # (not IDA's own vector) takes a copy
        target = out if _writable_contiguous(out) else np.empty(out.shape)
        self._loops.condensed_back(*back_head, address(dx), address(self._v), address(target))
        if target is not out:
            out[:] = target
        return out

    def _bind_loops(self):
        """The compiled loops' fixed arguments at this setup (sizes and the addresses of
        its blocks and buffers): the calls then convert only their vectors."""
        s, at = self.system, address
        sizes = (s.nb, s.nz, s.dim, s.n_x)
        gj, gi = (at(g) for g in self._ends)
        ap, ac, av = (at(a) for a in self._A_csr)
        u = s.layout.u_index if s.force_control else -1
        u_scale = float(self.u_scale)
        reduce_ = ((*sizes, at(self.Wz), at(self.Gz)),
                   (at(self._v), at(self._coupled), ap, ac, av, u, u_scale, at(self._rhs)))
        back = (*sizes, at(self.Wx), gj, gi)
        args = {"solve": (reduce_, back)}
        if self._Rz is not None:
            kp, kc, kv = (at(a) for a in self._Kf_csr) if s.n_x else (0, 0, 0)
            args["product"] = ((*sizes, at(self._Rz), at(self.Gz), at(self.Wx), gj, gi,
                                kp, kc, kv, ap, ac, av, u, u_scale),
                               (at(self._w), at(self._coupled)))
        self._loop_args = args
