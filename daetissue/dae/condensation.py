"""Solving with IDA's iteration matrix by static condensation (the thesis's (4.20)-(4.22)).

The iteration matrix J = dF/dy + cj dF/dydot of the assembled DAE has the block form

    [ K_xx  K_xz ] [dx]   [r_x]
    [ K_zx  K_zz ] [dz] = [r_z]

where K_zz is block-diagonal: each bar's states couple only to that bar.  Eliminating
them bar by bar leaves the positions-only system

    (K_xx - K_xz K_zz^-1 K_zx) dx = r_x - K_xz K_zz^-1 r_z,

a stiffness matrix with the sparsity of the bar network (a fraction of J's size and
fill), and the states follow, dz_b = W_b [-(dx_j - dx_i); r_z,b] with
W_b = Rz_b^-1 [Rx_b, I].  The per-bar blocks Kc_b = K_b - Gz_b W_b[:, :dim], Gz_b and
W_b come from one CasADi kernel of the law (kernels.bar_functions(...).condensed);
the positions-only matrix is factorised once per IDA preconditioner setup (SciPy's
SuperLU with a minimum-degree ordering on A^T + A) and reused by every solve until the
next setup.  This solve is exact at the setup point, so IDA's GMRES, preconditioned
with it, converges in one or two iterations per Newton iteration.
"""

import casadi as ca
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from .system import _dm, csc_assembler
from ..errors import SolverError
from ..model.kernels import Bound, mapped


class CondensedSolver:
    """Factorise and solve J = dF/dy + cj dF/dydot through the positions only."""

    def __init__(self, system):
        s = self.system = system
        nb, nz, dim, nx = s.nb, s.nz, s.dim, s.n_x
        stride = dim * dim + dim * nz + nz * (dim + nz)
        y, yd = ca.MX.sym("y", s.n), ca.MX.sym("yd", s.n)
        drive = ca.MX.sym("drive", 3)
        mode = ca.MX.sym("mode", nb * s.nsw)
        p = ca.MX.sym("p", s.bar.n_params)
        cj = ca.MX.sym("cj")
        _, Xi, Xj, Z = s.gather(y, drive)
        Zd = ca.reshape(yd[nx:], nz, nb)
        out = mapped(s.bar.condensed, nb, [6])(Xi, Xj, _dm(s.L0[None, :]), Z, Zd,
                                               ca.reshape(mode, s.nsw, nb), p, cj)
        rows, cols, src, sign = s.block_triplets(stride, {"K": 0})
        self.rows, self.cols, self.indptr, A = csc_assembler(rows, cols, src, sign, nx,
                                                             nb * stride)
        Kc = s.force_control_matrix(ca.mtimes(_dm(A), ca.vec(out)), drive, self.rows,
                                    self.cols)
        blocks = ca.vec(out[dim * dim:, :])
        self.bound = Bound(ca.Function("condensed", [y, yd, drive, mode, p, cj],
                                       [Kc, blocks]))
        self.bound.inputs[4][:] = s.params
        self.stride = stride
        self.lu = None
        self.setups = 0
        self.solves = 0

    def setup(self, y, yd, drive, cj):
        """Condense and factorise at (y, ydot, drive, cj)."""
        s = self.system
        b = self.bound
        b.inputs[0][:], b.inputs[1][:], b.inputs[2][:] = y, yd, drive
        b.inputs[3][:] = s.modes
        b.inputs[5][0] = cj
        Kc_data, blocks = b()
        nb, nz, dim, nx = s.nb, s.nz, s.dim, s.n_x
        per_bar = blocks.reshape(nb, dim * nz + nz * (dim + nz))
        # column-major blocks: Gz (dim x nz), W (nz x (dim + nz)); kept as (row,
        # column, bar) arrays, bars last: the per-bar products below are then sums of
        # contiguous rows (3x faster than einsum over (bar, row, column) blocks)
        self.Gz = np.ascontiguousarray(per_bar[:, :dim * nz].reshape(nb, nz, dim)
                                       .transpose(2, 1, 0))
        W = per_bar[:, dim * nz:].reshape(nb, dim + nz, nz).transpose(2, 1, 0)
        self.Wx = np.ascontiguousarray(W[:, :dim, :])
        self.Wz = np.ascontiguousarray(W[:, dim:, :])
        self.u_scale = (drive[2] * s.sign) if s.force_control else 1.0
        if nx:
            K = sp.csc_matrix((Kc_data.copy(), self.rows, self.indptr), shape=(nx, nx))
            try:
                # minimum degree on A^T + A: the matrix is (nearly) symmetric; half the
                # fill and time of COLAMD on a 100 x 100 grid (78 ms against 160 ms)
                self.lu = spla.splu(K, permc_spec="MMD_AT_PLUS_A",
                                    options=dict(SymmetricMode=True))
            except RuntimeError:
                raise SolverError("the condensed tangent stiffness is singular (the DAE "
                                  "is leaving index 1)") from None
        self.setups += 1

    def solve(self, r):
        """The solution of J d = r with the matrix of the last setup."""
        s = self.system
        nx = s.n_x
        self.solves += 1
        r_x, r_z = r[:nx], r[nx:].reshape(s.nb, s.nz).T
        v = _per_bar(self.Wz, r_z)                              # Rz^-1 r_z
        coupled = _per_bar(self.Gz, v).T.ravel()                # K_xz Rz^-1 r_z
        forces = s.A_force @ coupled
        rhs = r_x - forces
        if s.force_control and nx:
            u = s.u_index
            rhs[u] = r_x[u] - self.u_scale * forces[u]
        dx = self.lu.solve(rhs) if nx else np.zeros(0)
        ext = np.append(dx, 0.0)
        rel = (ext[s.gj] - ext[s.gi]).T
        dz = v - _per_bar(self.Wx, rel)
        return np.concatenate([dx, dz.T.ravel()])


def _per_bar(M, v):
    """M_b v_b for every bar b: M of shape (rows, columns, bars), v (columns, bars)."""
    return (M * v[None]).sum(axis=1)
