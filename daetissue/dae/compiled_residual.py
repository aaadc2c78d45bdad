"""The assembled System's residual in one C call (issue 18).

The numpy path of :class:`~daetissue.dae.assembled.Assembly` evaluates the residual in
three parts around the compiled per-bar kernels (``Assembly.ends_into`` and the slots'
fills, the kernels' chunk loop, ``Assembly.equilibrium``'s CSR product); on the 20 x 20
porous grid the glue around the kernel cost 48 us of a 98 us evaluation (numpy's and
scipy's dispatch on ~2,900 values; 142 of 209 us with the caches swept).  Here the same
float operations, in the same order, run in C, ctypes' one call (the glue 11 us, 24 us
swept; IDA's callback 107 -> 67 us; ``python studies/residual_glue.py``,
docs/performance.md):

1. the ends' coordinates into the kernel's slots, ``x = moved[unknown] + start`` then
   ``x[driven] += D drive[0]`` (``ends_into``), the bars' rest lengths, states
   ``z = z_rest + y[n_x:]`` and rates, modes and parameters;
2. the chunk loop of daetissue.model.codegen (``run_chunks``, the ChunkLoop's own call);
3. the equilibrium rows ``A_force G`` (scipy's ``csr_matvec``: a sum from 0 over each
   row's entries in their stored order), the force-control row
   ``c (sign r_u - F) + (1 - c)(u - u_applied)`` (model.md 3), the states' rates;
4. the finite check of the whole residual, returning its first non-finite row (FINITE:
   none; FAILED: a kernel failed).

At 29,403 bars the glue is memory-bound either way (616 -> 460 us warm, 498 -> 462 us
swept, beside a 1.3-1.5 ms kernel).

Compiled with ``-ffp-contract=off`` so that no product and sum fuse (numpy and scipy do
not): the residual equals the numpy path's to the bit (tests/test_compiled_residual.py).
Where the kernels do not run in the C loop (no compiler, DAETISSUE_COMPILE=0, fewer than
CHUNK slots) or COMPILED_RESIDUAL is off, there is none, and the numpy path stays.
"""

import ctypes
import os

import numpy as np

from ..model.codegen import KERNEL_FAILED, ChunkLoop, address, c_library, chunk_loop

COMPILED_RESIDUAL = True    # off: the numpy path (the switch of the old/new comparison)
FINITE = -1                 # the C call's return when every row is finite
FAILED = -2                 # ... when a compiled kernel failed
FLAGS = ["-ffp-contract=off"]

SOURCE = r"""
#include <math.h>
#include <string.h>
typedef int (*kernel_t)(const double**, double**, long long*, double*, int);
typedef int (*loop_t)(kernel_t, const double**, double**, long long*, double*,
                      long long, long long, const long long*, const long long*,
                      int, int, int, int, long long, int);
typedef struct {
  /* the chunk loop's call (codegen.ChunkLoop) */
  loop_t loop; kernel_t f; const double** arg; double** res; long long* iw; double* w;
  long long sz_iw, sz_w; const long long *in_step, *out_step;
  long long n_in, n_out, sz_arg, sz_res, n_chunks, threads;
  /* sizes */
  long long nb, dim, nz, nsw, n_x, n_params;
  /* the evaluator's inputs and output */
  const double *y, *yd, *drive, *mode, *p; double* out;
  /* the ends (Assembly._ends): unknown, start per end coordinate; driven, D */
  const long long *unknown[2]; const double *start[2];
  long long n_driven[2]; const long long *driven[2]; const double *D[2];
  const double *L0, *z_rest; double* moved;
  /* the kernel's slots and outputs */
  double *x_slot[2], *L0_slot, *z_slot, *zd_slot, *mode_slot, *p_slot;
  const double *G, *R;
  /* A_force (CSR) and the force-control row */
  const long long *indptr, *indices; const double* data;
  long long force_control, u; double sign;
} residual_t;

long long assembled_residual(const residual_t* s) {
  /* the struct's fields in locals: the stores below could alias them otherwise */
  const double* restrict y = s->y;
  const double* restrict drive = s->drive;
  const long long nb = s->nb, n_x = s->n_x, n_ends = nb * s->dim, n_z = nb * s->nz;
  const long long n = n_x + n_z;
  /* the unknowns and, at index n_x, the 0.0 of a prescribed coordinate
     (Assembly._moved): a gather without a branch per coordinate */
  double* restrict moved = s->moved;
  memcpy(moved, y, n_x * sizeof(double));
  moved[n_x] = 0.0;
  for (int e = 0; e < 2; ++e) {
    double* restrict x = s->x_slot[e];
    const long long* restrict unknown = s->unknown[e];
    const double* restrict start = s->start[e];
    const long long* restrict driven = s->driven[e];
    const double* restrict D = s->D[e];
    for (long long k = 0; k < n_ends; ++k) x[k] = moved[unknown[k]] + start[k];
    for (long long k = 0; k < s->n_driven[e]; ++k)
      x[driven[k]] += D[k] * drive[0];
  }
  memcpy(s->L0_slot, s->L0, nb * sizeof(double));
  {
    double* restrict z = s->z_slot;
    const double* restrict z_rest = s->z_rest;
    for (long long k = 0; k < n_z; ++k) z[k] = z_rest[k] + y[n_x + k];
  }
  memcpy(s->zd_slot, s->yd + n_x, n_z * sizeof(double));
  memcpy(s->mode_slot, s->mode, nb * s->nsw * sizeof(double));
  memcpy(s->p_slot, s->p, s->n_params * sizeof(double));
  if (s->loop(s->f, s->arg, s->res, s->iw, s->w, s->sz_iw, s->sz_w, s->in_step,
              s->out_step, (int) s->n_in, (int) s->n_out, (int) s->sz_arg,
              (int) s->sz_res, s->n_chunks, (int) s->threads))
    return -2;
  double* restrict out = s->out;
  const long long* restrict indptr = s->indptr;
  const long long* restrict indices = s->indices;
  const double* restrict data = s->data;
  const double* restrict G = s->G;
  for (long long i = 0; i < n_x; ++i) {
    double sum = 0.0;
    for (long long jj = indptr[i]; jj < indptr[i + 1]; ++jj)
      sum += data[jj] * G[indices[jj]];
    out[i] = sum;
  }
  if (s->force_control) {
    long long u = s->u;
    double c = drive[2];
    out[u] = c * (s->sign * out[u] - drive[1]) + (1 - c) * (y[u] - drive[0]);
  }
  memcpy(out + n_x, s->R, n_z * sizeof(double));
  for (long long i = 0; i < n; ++i)
    if (!isfinite(out[i])) return i;
  return -1;
}"""

_P = ctypes.c_void_p
_L = ctypes.c_longlong


class _Residual(ctypes.Structure):
    # the fields of SOURCE's residual_t, in its order
    _fields_ = ([(k, _P) for k in ("loop", "f", "arg", "res", "iw", "w")]
                + [(k, _L) for k in ("sz_iw", "sz_w")]
                + [(k, _P) for k in ("in_step", "out_step")]
                + [(k, _L) for k in ("n_in", "n_out", "sz_arg", "sz_res", "n_chunks",
                                     "threads", "nb", "dim", "nz", "nsw", "n_x",
                                     "n_params")]
                + [(k, _P) for k in ("y", "yd", "drive", "mode", "p", "out")]
                + [("unknown", _P * 2), ("start", _P * 2), ("n_driven", _L * 2),
                   ("driven", _P * 2), ("D", _P * 2)]
                + [(k, _P) for k in ("L0", "z_rest", "moved")]
                + [("x_slot", _P * 2)]
                + [(k, _P) for k in ("L0_slot", "z_slot", "zd_slot", "mode_slot",
                                     "p_slot", "G", "R", "indptr", "indices", "data")]
                + [("force_control", _L), ("u", _L), ("sign", ctypes.c_double)])


def residual_function():
    """SOURCE's ``assembled_residual`` (ctypes), or None where it cannot be built."""
    library = c_library(SOURCE, "assembled_residual", {"assembled_residual": ([_P], _L)},
                        FLAGS)
    return None if library is None else library.assembled_residual


class CompiledResidual:
    """The residual of an :class:`~daetissue.dae.assembled.Assembly` as one C call,
    reading the evaluator's inputs (y, yd, drive, mode, p: its arrays, filled in
    place) and writing its output; ``checked()`` evaluates and returns the first
    non-finite row, or FINITE."""

    def __init__(self, assembly, kernel, function, inputs, out):
        s, L = assembly.system, assembly.system.layout
        nb, dim, nz = assembly.nb, assembly.dim, assembly.nz
        kin = kernel.inputs
        G, R = kernel.outputs
        A = assembly.A_force
        # every array the C call reads or writes, kept alive with it (int64 copies of
        # the index arrays: the same entries in the same order)
        self._arrays = arrays = {
            "L0": np.ascontiguousarray(L.L0, float),
            "z_rest": np.ascontiguousarray(assembly.z_rest, float),
            "indptr": A.indptr.astype(np.int64), "indices": A.indices.astype(np.int64),
            "data": np.ascontiguousarray(A.data, float), "moved": np.zeros(L.n_x + 1)}
        ends = [(np.ascontiguousarray(unknown, np.int64), np.ascontiguousarray(start),
                 np.ascontiguousarray(driven, np.int64), np.ascontiguousarray(D, float))
                for unknown, start, driven, D in assembly._ends]
        self._keep = (kernel, inputs, out, ends)
        loop, args = kernel.c_call
        value = [a.value if hasattr(a, "value") else ctypes.addressof(a)
                 for a in args]
        st = self._struct = _Residual()
        st.loop = ctypes.cast(loop, _P).value
        (st.f, st.arg, st.res, st.iw, st.w, st.sz_iw, st.sz_w, st.in_step, st.out_step,
         st.n_in, st.n_out, st.sz_arg, st.sz_res, st.n_chunks, st.threads) = value
        st.nb, st.dim, st.nz, st.nsw, st.n_x = nb, dim, nz, assembly.nsw, L.n_x
        st.n_params = inputs["p"].size
        for name in ("y", "yd", "drive", "mode", "p"):
            setattr(st, name, address(inputs[name]))
        st.out = address(out)
        for e, (unknown, start, driven, D) in enumerate(ends):
            st.unknown[e], st.start[e] = address(unknown), address(start)
            st.n_driven[e], st.driven[e], st.D[e] = driven.size, address(driven), \
                address(D)
        for name, array in arrays.items():
            setattr(st, name, address(array))
        st.x_slot[0], st.x_slot[1] = address(kin["xi"]), address(kin["xj"])
        for name in ("L0", "z", "zd", "mode", "p"):
            setattr(st, f"{name}_slot", address(kin[name]))
        st.G, st.R = address(G), address(R)
        st.force_control = int(s.force_control)
        st.u = int(L.u_index) if s.force_control else 0
        st.sign = float(s.sign)
        self._call, self._ref = function, ctypes.byref(st)

    def checked(self):
        """Evaluate into the output; its first non-finite row, or FINITE."""
        bad = self._call(self._ref)
        if bad == FAILED:
            raise RuntimeError(KERNEL_FAILED)
        return bad

    def compute(self, inputs, outputs):
        """The Evaluator's compute (its own inputs and output, bound at construction)."""
        self.checked()


def compiled_residual(assembly, evaluator):
    """Make ``evaluator`` (the assembly's residual Evaluator) evaluate in one C call
    and give it ``checked()``; unchanged (the numpy path) where the kernels do not run
    in the C loop, the C cannot be built, DAETISSUE_COMPILE=0 or COMPILED_RESIDUAL is
    off.  Returns the CompiledResidual or None."""
    if not COMPILED_RESIDUAL or os.environ.get("DAETISSUE_COMPILE", "1") == "0":
        return None
    kernel = assembly.kernels.get("residual")
    if not isinstance(kernel, ChunkLoop) or chunk_loop() is None:
        return None
    function = residual_function()
    if function is None:
        return None
    compiled = CompiledResidual(assembly, kernel, function, evaluator.inputs,
                                evaluator.outputs[0])
    evaluator._compute = compiled.compute
    evaluator.checked = compiled.checked
    return compiled
