"""The per-bar loops of the condensed solve and product, compiled (C through ctypes).

IDA's condensed linear solver (:class:`daetissue.dae.condensation.CondensedSolver`)
applies, per Newton iteration, the elimination of every bar's states, the scatter of
their coupling forces onto the positions, the positions-only solve and the
back-substitution, and (as IDA's Jacobian-vector product) the product with the same
matrix.  In numpy each of these is some thirty whole-array operations of a few
microseconds; on a 20 x 20 grid (1121 bars) the solve cost 220 us and the product
150 us a call, more than SuperLU_MT's whole-matrix solve they replace.  Here each is
one C loop over the bars, with the same floating-point operations in the same order
as the numpy path (no fused multiply-adds: ``-ffp-contract=off``), so the same bits:
``tests/test_condensation_loops.py`` compares them.

Array layouts are those of CondensedSolver: per-bar blocks "bars last" (row, column,
bar), contiguous; the ends' unknowns (dim, nb) with index n_x for a prescribed
coordinate (motion 0); sparse matrices in CSR with int64 indices.  Without a C
compiler (or with DAETISSUE_COMPILE=0) :func:`loops` returns None and the numpy path
is used.
"""

import ctypes
import os

import numpy as np

from ..model.codegen import c_library

SOURCE = r"""
typedef long long ll;

/* motion of bar b's end difference along coordinate a: x[j] - x[i], x[n_x] = 0 */
static double motion(const double* x, ll nx, const ll* gj, const ll* gi, ll k) {
  ll j = gj[k], i = gi[k];
  return (j < nx ? x[j] : 0.0) - (i < nx ? x[i] : 0.0);
}

/* CSR row-times-vector, summed in index order from 0 (as SciPy's csr_matvec) */
static double row_dot(const ll* p, const ll* c, const double* v, const double* x, ll r) {
  double s = 0.0;
  for (ll k = p[r]; k < p[r + 1]; ++k) s += v[k] * x[c[k]];
  return s;
}

/* coupled = Gz v per bar (Gz: dim x nz x nb, v: nz x nb), bar-major (nb x dim) */
static void couple(ll nb, ll nz, ll dim, const double* Gz, const double* v,
                   double* coupled) {
  for (ll a = 0; a < dim; ++a)
    for (ll b = 0; b < nb; ++b) {
      double s = 0.0;
      for (ll j = 0; j < nz; ++j) s += Gz[(a * nz + j) * nb + b] * v[j * nb + b];
      coupled[b * dim + a] = s;
    }
}

/* v = Rz^-1 r_z per bar (Wz holds Rz^-1), coupled = Gz v (bar-major), and the reduced
   right-hand side rhs = r_x - A coupled (row u weighted by u_scale, u < 0: none) */
void condensed_reduce(ll nb, ll nz, ll dim, ll nx, const double* Wz, const double* Gz,
                      const double* r, double* v, double* coupled,
                      const ll* ap, const ll* ac, const double* av, ll u,
                      double u_scale, double* rhs) {
  const double* rz = r + nx;
  for (ll i = 0; i < nz; ++i)
    for (ll b = 0; b < nb; ++b) {
      double s = Wz[(i * nz) * nb + b] * rz[b * nz];
      for (ll j = 1; j < nz; ++j) s += Wz[(i * nz + j) * nb + b] * rz[b * nz + j];
      v[i * nb + b] = s;
    }
  if (!nx) return;
  couple(nb, nz, dim, Gz, v, coupled);
  for (ll row = 0; row < nx; ++row) {
    double f = row_dot(ap, ac, av, coupled, row);
    rhs[row] = r[row] - (row == u ? u_scale * f : f);
  }
}

/* dz = v - Wx (dx_j - dx_i) per bar; out = [dx, dz] (dz bar-major) */
void condensed_back(ll nb, ll nz, ll dim, ll nx, const double* Wx, const ll* gj,
                    const ll* gi, const double* dx, double* v, double* out) {
  for (ll k = 0; k < nx; ++k) out[k] = dx[k];
  for (ll a = 0; a < dim; ++a)
    for (ll b = 0; b < nb; ++b) {
      double m = nx ? motion(dx, nx, gj + a * nb, gi + a * nb, b) : 0.0;
      for (ll i = 0; i < nz; ++i) v[i * nb + b] -= Wx[(i * dim + a) * nb + b] * m;
    }
  for (ll b = 0; b < nb; ++b)
    for (ll i = 0; i < nz; ++i) out[nx + b * nz + i] = v[i * nb + b];
}

/* out = scale P d, P = [[Kf + Kxz Wx, Kxz], [Rz Wx, Rz]] of the setup's blocks:
   w = vz + Wx (dx_j - dx_i), out_x = Kf dx + A (Gz w), out_z = Rz w */
void condensed_product(ll nb, ll nz, ll dim, ll nx, const double* Rz, const double* Gz,
                       const double* Wx, const ll* gj, const ll* gi,
                       const ll* kp, const ll* kc, const double* kv,
                       const ll* ap, const ll* ac, const double* av, ll u,
                       double u_scale, const double* d, double scale, double* w,
                       double* coupled, double* out) {
  const double* dz = d + nx;
  for (ll i = 0; i < nz; ++i)
    for (ll b = 0; b < nb; ++b) w[i * nb + b] = dz[b * nz + i];
  if (nx) {
    for (ll a = 0; a < dim; ++a)
      for (ll b = 0; b < nb; ++b) {
        double m = motion(d, nx, gj + a * nb, gi + a * nb, b);
        for (ll i = 0; i < nz; ++i) w[i * nb + b] += Wx[(i * dim + a) * nb + b] * m;
      }
    couple(nb, nz, dim, Gz, w, coupled);
    for (ll row = 0; row < nx; ++row) {
      double f = row_dot(ap, ac, av, coupled, row);
      if (row == u) f *= u_scale;
      out[row] = (row_dot(kp, kc, kv, d, row) + f) * scale;
    }
  }
  for (ll b = 0; b < nb; ++b)
    for (ll i = 0; i < nz; ++i) {
      double s = 0.0;
      for (ll j = 0; j < nz; ++j) s += Rz[(i * nz + j) * nb + b] * w[j * nb + b];
      out[nx + b * nz + i] = s * scale;
    }
}
"""

# arguments as Python ints (sizes, addresses) and floats: ctypes converts those
# without the per-call objects of ``ndarray.ctypes``
_L, _V, _D = ctypes.c_longlong, ctypes.c_void_p, ctypes.c_double
FUNCTIONS = {"condensed_reduce": ([_L] * 4 + [_V] * 8 + [_L, _D, _V], None),
             "condensed_back": ([_L] * 4 + [_V] * 6, None),
             "condensed_product": ([_L] * 4 + [_V] * 11 + [_L, _D, _V, _D] + [_V] * 3, None)}


def loops():
    """The compiled library (ctypes) with ``condensed_reduce``, ``condensed_back`` and
    ``condensed_product``, or None where it cannot be built (no C compiler,
    DAETISSUE_COMPILE=0)."""
    if os.environ.get("DAETISSUE_COMPILE", "1") == "0":
        return None
    # no fused multiply-adds (the default where FMA is in the base instruction set, as
    # on aarch64): numpy does not fuse, and the bits must be its own
    return c_library(SOURCE, "condensation_loops", FUNCTIONS, ["-ffp-contract=off"])


def csr(A):
    """(indptr, indices, data) of a CSR matrix as contiguous int64 / float64 arrays."""
    return (np.ascontiguousarray(A.indptr, np.int64),
            np.ascontiguousarray(A.indices, np.int64), np.ascontiguousarray(A.data, float))
