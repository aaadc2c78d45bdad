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
back-substitution.  Its users differ only in where the per-bar blocks come from:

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

import casadi as ca
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import SolverError
from ..model.codegen import BufferedFunction, mapped
from .assembly import csc_assembler, dm

# minimum degree on A^T + A: the matrix is (nearly) symmetric; half the fill and time
# of COLAMD on a 100 x 100 grid (78 ms against 160 ms)
SYMMETRIC_ORDERING = dict(permc_spec="MMD_AT_PLUS_A", options=dict(SymmetricMode=True))


class Singular(SolverError):
    """The positions-only matrix cannot be factorised (the DAE is leaving index 1)."""


def per_bar(M, v):
    """M_b v_b for every bar b: M of shape (rows, columns, bars), v (columns, bars)."""
    return (M * v[None]).sum(axis=1)


def eliminate(K, Gz, Rx, Rz, r_z):
    """The per-bar elimination, bars first and possibly complex.

    Parameters
    ----------
    K, Gz, Rx, Rz : arrays (nb, dim, dim), (nb, dim, nz), (nb, nz, dim), (nb, nz, nz)
    r_z : (nb, nz) array

    Returns
    -------
    Kc : (nb, dim, dim)   K - Gz Rz^-1 Rx
    Wx : (nb, nz, dim)    Rz^-1 Rx
    v : (nb, nz)          Rz^-1 r_z
    """
    nb, dim = K.shape[0], K.shape[1]
    if Rz.shape[1] == 0:
        return K, np.zeros((nb, 0, dim), K.dtype), np.zeros((nb, 0), K.dtype)
    solved = np.linalg.solve(Rz, np.concatenate([Rx, r_z[:, :, None]], axis=2))
    Wx, v = solved[:, :, :dim], solved[:, :, dim]
    return K - np.einsum("bij,bjk->bik", Gz, Wx), Wx, v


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
        data = self.assembler @ Kc.transpose(0, 2, 1).reshape(-1)       # column-major
        if self._in_row is not None:
            data = (data * (1 + (c_force * self.system.sign - 1) * self._in_row)
                    + (1 - c_force) * self._uu)
        return data

    def matrix(self, data):
        """The positions-only matrix with the given CSC data."""
        return sp.csc_matrix((data, self.rows, self.indptr), shape=(self.n, self.n))

    @staticmethod
    def factorise(K, symmetric=True):
        """The sparse LU of the positions-only matrix (SuperLU; minimum degree on
        A^T + A with ``symmetric``, COLAMD otherwise); Singular if it is singular."""
        try:
            return spla.splu(K, **SYMMETRIC_ORDERING) if symmetric else spla.splu(K)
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
        Kc = self.condensation.graph(out, s.sym["drive"])
        blocks = ca.vec(out[dim * dim:, :])
        self.bound = BufferedFunction(s.function("condensed", [Kc, blocks], with_cj=True))
        self.bound.set(p=s.params)
        self.stride = stride
        self.lu = None
        self.setups = 0
        self.solves = 0

    def setup(self, y, yd, drive, cj):
        """Condense and factorise at (y, ydot, drive, cj)."""
        s = self.system
        Kc_data, blocks = self.bound(y=y, yd=yd, drive=drive, mode=s.modes, cj=cj)
        nb, nz, dim, nx = s.nb, s.nz, s.dim, s.n_x
        per = blocks.reshape(nb, dim * nz + nz * (dim + nz))
        # column-major blocks: Gz (dim x nz), W (nz x (dim + nz)), kept bars last
        self.Gz = np.ascontiguousarray(per[:, :dim * nz].reshape(nb, nz, dim)
                                       .transpose(2, 1, 0))
        W = per[:, dim * nz:].reshape(nb, dim + nz, nz).transpose(2, 1, 0)
        self.Wx = np.ascontiguousarray(W[:, :dim, :])
        self.Wz = np.ascontiguousarray(W[:, dim:, :])
        self.u_scale = (drive[2] * s.sign) if s.force_control else 1.0
        if nx:
            self.lu = self.condensation.factorise(
                self.condensation.matrix(Kc_data.copy()))
        self.setups += 1

    def solve(self, r):
        """The solution of J d = r with the matrix of the last setup."""
        s = self.system
        nx = s.n_x
        self.solves += 1
        r_x, r_z = r[:nx], r[nx:].reshape(s.nb, s.nz).T
        v = per_bar(self.Wz, r_z)                               # Rz^-1 r_z
        coupled = per_bar(self.Gz, v).T.ravel()                 # K_xz Rz^-1 r_z
        rhs = self.condensation.reduce(r_x, coupled, self.u_scale)
        dx = self.lu.solve(rhs) if nx else np.zeros(0)
        dz = self.condensation.states(dx, v, self.Wx)
        return np.concatenate([dx, dz.T.ravel()])
