"""SUNDIALS IDA driven from C: a protocol segment without Python at every step.

Through scikit-sundae, every Newton iteration of IDA calls our residual, and on the
condensed path our preconditioner's solve and product, through Python; on the 20 x 20
porous grid (2,886 unknowns) that wrapping, not SUNDIALS, was a third of a run.  Here
the same SUNDIALS IDA -- the libraries scikit-sundae ships and has loaded, its entry
points resolved by ctypes, nothing linked -- is made and stepped from C (SOURCE) with
the options scikit-sundae gives it (daetissue.solvers.ida: tolerances, the positions
marked algebraic, BDF order 5, 4 Newton iterations, 10 convergence failures, the stop
time at the segment's end, one ``IDASolve`` per output in normal mode), and with
callbacks in C that do the same float operations in the same order as the Python ones:

* the residual: the assembled System's one C call (daetissue.dae.compiled_residual) on
  the evaluator's arrays, after the segment's drive (daetissue.dae.drive.SegmentDrive:
  value0 + rate (t - t0) + amplitude sin(omega (t - phase_t0)) in its slot);
* "sparse": SuperLU_MT on the whole iteration matrix, its Jacobian filled by Python
  (once per IDA setup: a few per cent of the steps) and copied into SUNDIALS' matrix;
* "condensed": GMRES preconditioned by the condensed solve -- its setup in Python
  (daetissue.dae.condensation.CondensedSolver.setup, a few per cent of the steps), its
  solve by the compiled per-bar loops (daetissue.dae.condensation_loops) around the
  positions factor's solve (one Python call: the factor is CHOLMOD's, SuperLU's or
  PARDISO's object), with CondensedSolver's memo of its own product; the Jacobian-vector
  product by IDA's difference quotients, or the preconditioner's own (ida.JV_PRODUCT).

So with scikit-sundae's options a segment through this engine is scikit-sundae's to the
bit (tests/test_native.py).  Two defaults differ, where the measurements say so
(docs/performance.md, "24 Dec, morning"): linear_solver "auto" takes the condensed
path (LINEAR_AUTO), and on its oscillating segments the Jacobian-vector product is the
preconditioner's, scaled, with the positions out of IDA's error test (OSCILLATION:
IDASetSuppressAlg, which scikit-sundae does not offer).  SUPERLU_ORDERING and
SUPPRESS_ALGEBRAIC are measured levers, off.

The engine takes only segments without root functions (phases ending at times,
continuous switching, no remodelling, no sensitivities, no ``profile``), on systems
whose residual is one C call (from 1,000 bars; ASSEMBLED_FROM in daetissue.dae.system)
and whose linear solver is "sparse" or "condensed".  The domain is checked at every
output as scikit-sundae's path checks it; where IDA fails, a callback fails or the
residual is not finite, the rest of the segment is integrated again from the last
output by scikit-sundae's IDA, which records what it reaches and says when and why it
fails, exactly as without this engine (``summary.json``: ``engine_fallbacks``).
"""

import ctypes
import glob
import os
from pathlib import Path
import re

import numpy as np

from ..dae import condensation_loops
from ..dae.system import ASSEMBLED_FROM
from ..model.codegen import address, c_library
from . import _sundials
from .base import Advance
from . import ida
from .ida import IDA

# SuperLU_MT's column ordering (SUNLinSol_SuperLUMTSetOrdering): 3, COLAMD, is
# SUNDIALS' default and scikit-sundae's (the same factors, the same bits); 2, minimum
# degree on A' + A, takes 0.78x the CPU on the 20 x 20 grid's sparse path, but the
# condensed path is faster still, and SuperLU_MT then prints a line at every first
# factorisation (measured, not taken: docs/performance.md, studies/grid_levers.py)
SUPERLU_ORDERING = 3
# the positions out of IDA's error test (IDASetSuppressAlg) on the segments that do not
# oscillate (OSCILLATION has its own): index 1, their error follows the states'; off,
# as scikit-sundae's path, which cannot set it
SUPPRESS_ALGEBRAIC = False
# the condensed path's (Jacobian-vector product, positions out of the error test) on
# segments that oscillate, or None: as on the others (ida.JV_PRODUCT,
# SUPPRESS_ALGEBRAIC).  On the 20 x 20 grid's 0.1% oscillation the iteration matrix
# barely changes between setups, and IDA's modified Newton with the preconditioner's
# matrix and the positions out of the error test reach force error 1e-6 in 0.80x the
# time of the same product with them in it, 0.45x the difference quotients'; on the
# stretch-and-recovery runs the difference quotients win (docs/performance.md,
# studies/grid_levers.py)
OSCILLATION = ("scaled", True)
# what linear_solver "auto" takes under this engine: the condensed path, faster than
# SuperLU_MT on the whole matrix from the smallest assembled system on (the 20 x 20 grid,
# 2,886 unknowns: 0.41x its CPU on the stretch and recovery, 0.48x on the oscillation)
LINEAR_AUTO = "condensed"
LINEAR = {"sparse": 1, "condensed": 2}          # SOURCE's enum
PRODUCTS = {name: k for k, name in enumerate(ida.JV_PRODUCTS)}   # SOURCE's product
MAX_NONLIN_ITERS, MAX_CONV_FAILS = 4, 10        # scikit-sundae's defaults
IDA_NORMAL_SUCCESS = (0, 1)                     # IDA_SUCCESS, IDA_TSTOP_RETURN
LIBRARIES = "libsundials_{}-*.so*"              # auditwheel's names in scikit_sundae.libs

SOURCE = r"""/* SUNDIALS IDA driven from C (daetissue.solvers.native).

   The same IDA, with the same options, the same linear solvers and callbacks that do
   the same float operations in the same order as scikit-sundae's path through
   daetissue.solvers.ida -- without Python at every step and Newton iteration.  The
   SUNDIALS entry points are those of the libraries scikit-sundae loaded, resolved by
   Python (ctypes) into the struct below: nothing is linked here. */
#include <math.h>
#include <string.h>

typedef double R;
typedef int I;                              /* scikit-sundae's sunindextype (int32) */
typedef long long ll;
typedef void* NV;
typedef void* SM;
typedef void* LS;
typedef void* CTX;

typedef int (*res_t)(R, NV, NV, NV, void*);
typedef int (*jac_t)(R, R, NV, NV, NV, SM, void*, NV, NV, NV);
typedef int (*psetup_t)(R, NV, NV, NV, R, void*);
typedef int (*psolve_t)(R, NV, NV, NV, NV, NV, R, R, void*);
typedef int (*jtimes_t)(R, NV, NV, NV, NV, NV, R, void*, NV, NV);

/* the linear solvers (LINEAR in native.py) */
enum { SPARSE = 1, CONDENSED = 2 };

typedef struct {
  /* ---- SUNDIALS, resolved by Python ---- */
  int (*ctx_create)(int, CTX*);
  int (*ctx_free)(CTX*);
  int (*ctx_clear_err_handlers)(CTX);
  int (*ctx_get_logger)(CTX, void**);          /* optional: 0 where absent */
  int (*logger_set_warning_file)(void*, void*);
  NV (*nv_new)(I, CTX);
  void (*nv_destroy)(NV);
  R* (*nv_data)(NV);
  void* (*ida_create)(CTX);
  void (*ida_free)(void**);
  int (*ida_init)(void*, res_t, R, NV, NV);
  int (*ida_reinit)(void*, R, NV, NV);
  int (*ida_sv_tolerances)(void*, R, NV);
  int (*ida_set_user_data)(void*, void*);
  int (*ida_set_linear_solver)(void*, LS, SM);
  int (*ida_set_jac_fn)(void*, jac_t);
  int (*ida_set_preconditioner)(void*, psetup_t, psolve_t);
  int (*ida_set_jac_times)(void*, void*, jtimes_t);
  int (*ida_set_max_nonlin_iters)(void*, int);
  int (*ida_set_max_conv_fails)(void*, int);
  int (*ida_set_id)(void*, NV);
  int (*ida_set_suppress_alg)(void*, int);
  int (*ida_set_init_step)(void*, R);
  int (*ida_set_min_step)(void*, R);
  int (*ida_set_max_step)(void*, R);
  int (*ida_set_max_ord)(void*, int);
  int (*ida_set_max_num_steps)(void*, long);
  int (*ida_set_stop_time)(void*, R);
  int (*ida_clear_stop_time)(void*);
  int (*ida_solve)(void*, R, R*, NV, NV, int);
  int (*ida_get_num_steps)(void*, long*);
  int (*ida_get_num_res_evals)(void*, long*);
  int (*ida_get_num_jac_evals)(void*, long*);
  SM (*sparse_matrix)(I, I, I, int, CTX);
  R* (*sparse_data)(SM);
  I* (*sparse_index_values)(SM);
  I* (*sparse_index_pointers)(SM);
  LS (*superlumt)(NV, SM, int, CTX);
  int (*superlumt_ordering)(LS, int);
  LS (*spgmr)(NV, int, int, CTX);
  int (*ls_free)(LS);
  void (*mat_destroy)(SM);

  /* ---- the problem ---- */
  ll n, n_x, linear, product, ordering;      /* product: 0 IDA's difference quotient,
                                                1 the preconditioner's, 2 scaled,
                                                3 divided (ida.JV_PRODUCTS) */
  ll suppress_algebraic;                      /* the positions out of the error test */
  R rtol; const R* atol; const R* id; ll max_steps, max_order, max_nonlin_iters,
      max_conv_fails;
  R first_step;
  /* the residual: compiled_residual's call on its struct, reading y, yd, drive and
     writing out (the Evaluator's arrays) */
  ll (*residual)(const void*); const void* residual_data;
  R *r_y, *r_yd, *r_drive; const R* r_out;
  /* the running segment's drive (SegmentDrive.constants) */
  R v0, rate, t0, amplitude, omega, phase_t0; ll slot;
  /* the sparse solver's Jacobian: Python fills j_out (CSC data on the pattern) */
  int (*jacobian)(R, R, const R*, const R*); const R* j_out; ll nnz;
  const I* indptr; const I* indices;
  /* the condensed preconditioner: Python's setup binds the blocks below */
  int (*precondition)(R, const R*, const R*, R);
  int (*factor_solve)(void);                  /* dx = Kc^-1 rhs, by the factor */
  void (*reduce)(ll, ll, ll, ll, const R*, const R*, const R*, R*, R*, const ll*,
                 const ll*, const R*, ll, R, R*);
  void (*back)(ll, ll, ll, ll, const R*, const ll*, const ll*, const R*, R*, R*);
  void (*condensed_product)(ll, ll, ll, ll, const R*, const R*, const R*, const ll*,
                            const ll*, const ll*, const ll*, const R*, const ll*,
                            const ll*, const R*, ll, R, const R*, R, R*, R*, R*);
  ll nb, nz, dim;
  const R *Wz, *Gz, *Wx, *Rz; R *v, *coupled, *rhs, *w; const R* dx;
  const ll *gj, *gi, *ap, *ac, *kp, *kc; const R *av, *kv; ll u; R u_scale, cj_setup;
  R *memo_r, *memo_d; ll memo;               /* the last product and its preimage */

  /* ---- state and counts ---- */
  CTX ctx; void* mem; NV yy, yp, atolv, idv; SM A; LS S;
  ll bad_row; R bad_t; ll failed_callback;
  ll solves, recognised, setups, factorised;
} native_t;

static void fill_drive(native_t* s, R t) {
  R v = s->v0 + s->rate * (t - s->t0);
  if (s->amplitude != 0.0) v += s->amplitude * sin(s->omega * (t - s->phase_t0));
  s->r_drive[0] = s->r_drive[1] = 0.0;
  s->r_drive[s->slot] = v;
  s->r_drive[2] = (R) s->slot;
}

static int residual(R t, NV yy, NV yp, NV rr, void* data) {
  native_t* s = data;
  memcpy(s->r_y, s->nv_data(yy), s->n * sizeof(R));
  memcpy(s->r_yd, s->nv_data(yp), s->n * sizeof(R));
  fill_drive(s, t);
  ll bad = s->residual(s->residual_data);
  if (bad != -1) {                 /* non-finite (or a failed kernel): IDA stops; the
                                      segment is replayed by scikit-sundae's path */
    s->bad_row = bad;
    s->bad_t = t;
    return -1;
  }
  memcpy(s->nv_data(rr), s->r_out, s->n * sizeof(R));
  return 0;
}

static int jacobian(R t, R cj, NV yy, NV yp, NV rr, SM J, void* data, NV t1, NV t2,
                    NV t3) {
  native_t* s = data;
  if (s->jacobian(t, cj, s->nv_data(yy), s->nv_data(yp))) {
    s->failed_callback = 1;
    return -1;
  }
  memcpy(s->sparse_index_pointers(J), s->indptr, (s->n + 1) * sizeof(I));
  memcpy(s->sparse_index_values(J), s->indices, s->nnz * sizeof(I));
  memcpy(s->sparse_data(J), s->j_out, s->nnz * sizeof(R));
  return 0;
}

static int psetup(R t, NV yy, NV yp, NV rr, R cj, void* data) {
  native_t* s = data;
  s->memo = 0;
  if (s->precondition(t, s->nv_data(yy), s->nv_data(yp), cj)) {
    s->failed_callback = 1;
    return -1;
  }
  s->setups += 1;
  return 0;
}

/* CondensedSolver.solve: its memo of the last product, else the reduction to the
   positions, the factor's solve and the back-substitution */
static int psolve(R t, NV yy, NV yp, NV rr, NV rvec, NV zvec, R cj, R delta,
                  void* data) {
  native_t* s = data;
  const R* r = s->nv_data(rvec);
  R* out = s->nv_data(zvec);
  const ll n = s->n;
  if (s->memo) {
    ll k = 0;
    while (k < n && r[k] == s->memo_r[k]) ++k;   /* numpy's array_equal */
    if (k == n) {
      memcpy(out, s->memo_d, n * sizeof(R));
      s->recognised += 1;
      return 0;
    }
  }
  s->solves += 1;
  s->reduce(s->nb, s->nz, s->dim, s->n_x, s->Wz, s->Gz, r, s->v, s->coupled, s->ap,
            s->ac, s->av, s->u, s->u_scale, s->rhs);
  const R* dx = s->rhs;
  if (s->n_x) {
    if (s->factor_solve()) {
      s->failed_callback = 1;
      return -1;
    }
    dx = s->dx;
  }
  s->back(s->nb, s->nz, s->dim, s->n_x, s->Wx, s->gj, s->gi, dx, s->v, out);
  return 0;
}

/* CondensedSolver.product: scale P v, and what the memo returns for it: v / scale
   ("scaled"), P^-1 (scale P v) = v scale ("divided") */
static int jtimes(R t, NV yy, NV yp, NV rr, NV vv, NV Jv, R cj, void* data, NV t1,
                  NV t2) {
  native_t* s = data;
  const R* d = s->nv_data(vv);
  R* out = s->nv_data(Jv);
  const ll n = s->n;
  R scale = s->product >= 2 ? 0.5 * (1.0 + cj / s->cj_setup) : 1.0;
  s->condensed_product(s->nb, s->nz, s->dim, s->n_x, s->Rz, s->Gz, s->Wx, s->gj, s->gi,
                       s->kp, s->kc, s->kv, s->ap, s->ac, s->av, s->u, s->u_scale, d,
                       scale, s->w, s->coupled, out);
  memcpy(s->memo_r, out, n * sizeof(R));
  if (scale != 1.0 && s->product == 3)
    for (ll k = 0; k < n; ++k) s->memo_d[k] = d[k] * scale;
  else if (scale != 1.0)
    for (ll k = 0; k < n; ++k) s->memo_d[k] = d[k] / scale;
  else
    memcpy(s->memo_d, d, n * sizeof(R));
  s->memo = 1;
  return 0;
}

/* The options a segment may change: the condensed path's Jacobian-vector product
   (the preconditioner's, or IDA's difference quotient) and the positions in or out of
   the error test */
static int segment_options(native_t* s) {
  if (s->linear == CONDENSED &&
      s->ida_set_jac_times(s->mem, 0, s->product ? jtimes : 0) < 0) return 14;
  if (s->ida_set_suppress_alg(s->mem, (int) s->suppress_algebraic) < 0) return 24;
  return 0;
}

/* IDA made (first call) or re-initialised at (t, y, yd), as scikit-sundae's init_step:
   0, or the failing SUNDIALS call's number */
int native_init(native_t* s, R t, const R* y, const R* yd) {
  const ll n = s->n;
  if (s->mem) {
    memcpy(s->nv_data(s->yy), y, n * sizeof(R));
    memcpy(s->nv_data(s->yp), yd, n * sizeof(R));
    if (s->ida_reinit(s->mem, t, s->yy, s->yp) < 0) return 1;
    return segment_options(s);
  }
  if (s->ctx_create(0, &s->ctx) < 0) return 2;
  s->yy = s->nv_new((I) n, s->ctx);
  s->yp = s->nv_new((I) n, s->ctx);
  if (!s->yy || !s->yp) return 3;
  memcpy(s->nv_data(s->yy), y, n * sizeof(R));
  memcpy(s->nv_data(s->yp), yd, n * sizeof(R));
  if (s->linear == SPARSE) {
    s->A = s->sparse_matrix((I) n, (I) n, (I) s->nnz, 0 /* CSC_MAT */, s->ctx);
    s->S = s->A ? s->superlumt(s->yy, s->A, 1, s->ctx) : 0;
    if (s->S && s->superlumt_ordering(s->S, (int) s->ordering) < 0) return 4;
  } else {
    s->A = 0;
    s->S = s->spgmr(s->yy, 1 /* SUN_PREC_LEFT */, 5 /* krylov_dim */, s->ctx);
  }
  if (!s->S) return 5;
  s->mem = s->ida_create(s->ctx);
  if (!s->mem) return 6;
  if (s->ida_set_user_data(s->mem, s) < 0) return 7;
  if (s->ida_init(s->mem, residual, t, s->yy, s->yp) < 0) return 8;
  s->atolv = s->nv_new((I) n, s->ctx);
  if (!s->atolv) return 9;
  memcpy(s->nv_data(s->atolv), s->atol, n * sizeof(R));
  if (s->ida_sv_tolerances(s->mem, s->rtol, s->atolv) < 0) return 10;
  if (s->ida_set_linear_solver(s->mem, s->S, s->A) < 0) return 11;
  if (s->linear == SPARSE) {
    if (s->ida_set_jac_fn(s->mem, jacobian) < 0) return 12;
  } else {
    if (s->ida_set_preconditioner(s->mem, psetup, psolve) < 0) return 13;
  }
  if (s->ida_set_max_nonlin_iters(s->mem, (int) s->max_nonlin_iters) < 0) return 15;
  if (s->ida_set_max_conv_fails(s->mem, (int) s->max_conv_fails) < 0) return 16;
  /* SUNDIALS' messages: none (a failed segment is replayed by scikit-sundae's path,
     which reports it) */
  s->ctx_clear_err_handlers(s->ctx);
  /* nor its warnings, which SUNDIALS 7 writes to C's stdout (GMRES's "poor iterative
     algorithm performance" at a stretch's first femtoseconds at rtol 1e-11) */
  void* logger = 0;
  if (s->ctx_get_logger && s->logger_set_warning_file &&
      s->ctx_get_logger(s->ctx, &logger) >= 0 && logger)
    s->logger_set_warning_file(logger, 0);
  s->idv = s->nv_new((I) n, s->ctx);
  if (!s->idv) return 17;
  memcpy(s->nv_data(s->idv), s->id, n * sizeof(R));
  if (s->ida_set_id(s->mem, s->idv) < 0) return 18;
  if (s->ida_set_init_step(s->mem, s->first_step) < 0) return 19;
  if (s->ida_set_min_step(s->mem, 0.0) < 0) return 20;
  if (s->ida_set_max_step(s->mem, 0.0) < 0) return 21;
  if (s->ida_set_max_ord(s->mem, (int) s->max_order) < 0) return 22;
  if (s->ida_set_max_num_steps(s->mem, (long) s->max_steps) < 0) return 23;
  return segment_options(s);
}

/* One output: IDASolve to ``target`` (normal mode) with the stop time t1, as
   scikit-sundae's step(target, "normal", tstop=t1); the state into y, yd, the time
   into *t_out; IDA's flag */
int native_step(native_t* s, R target, R t1, R* t_out, R* y, R* yd) {
  const ll n = s->n;
  s->bad_row = -1;
  s->failed_callback = 0;
  if (s->ida_set_stop_time(s->mem, t1) < 0) return -22;
  int flag = s->ida_solve(s->mem, target, t_out, s->yy, s->yp, 1 /* IDA_NORMAL */);
  memcpy(y, s->nv_data(s->yy), n * sizeof(R));
  memcpy(yd, s->nv_data(s->yp), n * sizeof(R));
  s->ida_clear_stop_time(s->mem);
  return flag;
}

/* IDA's counts since its last (re-)initialisation: steps, residuals, Jacobians */
void native_counts(native_t* s, long* counts) {
  s->ida_get_num_steps(s->mem, counts);
  s->ida_get_num_res_evals(s->mem, counts + 1);
  if (s->linear == SPARSE) s->ida_get_num_jac_evals(s->mem, counts + 2);
  else counts[2] = 0;
}

/* The struct's size, against ctypes' (native.library refuses a mismatch) */
long long native_size(void) { return (long long) sizeof(native_t); }

/* Free everything; a SuperLU_MT solver that never factorised is kept (freeing it
   crashes: daetissue.solvers._sundials.keep_alive) */
void native_free(native_t* s, int factorised) {
  if (s->mem) s->ida_free(&s->mem);
  if (s->S && (s->linear != SPARSE || factorised)) s->ls_free(s->S);
  if (s->A && (s->linear != SPARSE || factorised)) s->mat_destroy(s->A);
  NV* vectors[4] = {&s->yy, &s->yp, &s->atolv, &s->idv};
  for (int k = 0; k < 4; ++k)
    if (*vectors[k]) { s->nv_destroy(*vectors[k]); *vectors[k] = 0; }
  if (s->ctx && (s->linear != SPARSE || factorised)) s->ctx_free(&s->ctx);
  s->mem = 0; s->S = 0; s->A = 0;
}
"""

_P = ctypes.c_void_p
_TYPES = {"R": ctypes.c_double, "ll": ctypes.c_longlong, "I": ctypes.c_int}
_SUNDIALS = []                   # [the resolved entry points, or a refusal], once


def _struct_fields(source):
    """ctypes fields of SOURCE's native_t, read from its declaration (one definition
    of the layout): function pointers, pointers and the typedef'd handles as void*,
    R as double, ll as long long."""
    block = source.split("typedef struct {", 1)[1].split("} native_t;", 1)[0]
    block = re.sub(r"/\*.*?\*/", "", block, flags=re.S)
    fields = []
    for statement in (s.strip() for s in block.split(";")):
        if not statement:
            continue
        if "(*" in statement:
            fields.append((statement.split("(*", 1)[1].split(")", 1)[0], _P))
            continue
        statement = statement.replace("const ", "")
        base, rest = statement.split(None, 1)
        pointer_base = base.endswith("*") or base in ("CTX", "NV", "SM", "LS")
        for name in (d.strip() for d in rest.split(",")):
            pointer = pointer_base or name.startswith("*")
            fields.append((name.lstrip("*"), _P if pointer else _TYPES[base]))
    return fields


class _Native(ctypes.Structure):
    _fields_ = _struct_fields(SOURCE)


# the SUNDIALS entry points: (struct field, C name, library; "?": optional)
ENTRY_POINTS = [
    ("ctx_create", "SUNContext_Create", "core"), ("ctx_free", "SUNContext_Free", "core"),
    ("ctx_clear_err_handlers", "SUNContext_ClearErrHandlers", "core"),
    ("ctx_get_logger", "SUNContext_GetLogger", "core?"),
    ("logger_set_warning_file", "SUNLogger_SetWarningFile", "core?"),
    ("nv_new", "N_VNew_Serial", "nvecserial"), ("nv_destroy", "N_VDestroy", "core"),
    ("nv_data", "N_VGetArrayPointer", "core"),
    ("ida_create", "IDACreate", "ida"), ("ida_free", "IDAFree", "ida"),
    ("ida_init", "IDAInit", "ida"), ("ida_reinit", "IDAReInit", "ida"),
    ("ida_sv_tolerances", "IDASVtolerances", "ida"),
    ("ida_set_user_data", "IDASetUserData", "ida"),
    ("ida_set_linear_solver", "IDASetLinearSolver", "ida"),
    ("ida_set_jac_fn", "IDASetJacFn", "ida"),
    ("ida_set_preconditioner", "IDASetPreconditioner", "ida"),
    ("ida_set_jac_times", "IDASetJacTimes", "ida"),
    ("ida_set_max_nonlin_iters", "IDASetMaxNonlinIters", "ida"),
    ("ida_set_max_conv_fails", "IDASetMaxConvFails", "ida"),
    ("ida_set_id", "IDASetId", "ida"),
    ("ida_set_suppress_alg", "IDASetSuppressAlg", "ida"),
    ("ida_set_init_step", "IDASetInitStep", "ida"),
    ("ida_set_min_step", "IDASetMinStep", "ida"),
    ("ida_set_max_step", "IDASetMaxStep", "ida"),
    ("ida_set_max_ord", "IDASetMaxOrd", "ida"),
    ("ida_set_max_num_steps", "IDASetMaxNumSteps", "ida"),
    ("ida_set_stop_time", "IDASetStopTime", "ida"),
    ("ida_clear_stop_time", "IDAClearStopTime", "ida"),
    ("ida_solve", "IDASolve", "ida"),
    ("ida_get_num_steps", "IDAGetNumSteps", "ida"),
    ("ida_get_num_res_evals", "IDAGetNumResEvals", "ida"),
    ("ida_get_num_jac_evals", "IDAGetNumJacEvals", "ida"),
    ("sparse_matrix", "SUNSparseMatrix", "sunmatrixsparse"),
    ("sparse_data", "SUNSparseMatrix_Data", "sunmatrixsparse"),
    ("sparse_index_values", "SUNSparseMatrix_IndexValues", "sunmatrixsparse"),
    ("sparse_index_pointers", "SUNSparseMatrix_IndexPointers", "sunmatrixsparse"),
    ("superlumt", "SUNLinSol_SuperLUMT", "sunlinsolsuperlumt"),
    ("superlumt_ordering", "SUNLinSol_SuperLUMTSetOrdering", "sunlinsolsuperlumt"),
    ("spgmr", "SUNLinSol_SPGMR", "sunlinsolspgmr"),
    ("ls_free", "SUNLinSolFree", "core"), ("mat_destroy", "SUNMatDestroy", "core"),
]
FUNCTIONS = {"native_init": ([_P, ctypes.c_double, _P, _P], ctypes.c_int),
             "native_step": ([_P, ctypes.c_double, ctypes.c_double, _P, _P, _P],
                             ctypes.c_int),
             "native_counts": ([_P, _P], None),
             "native_free": ([_P, ctypes.c_int], None),
             "native_size": ([], ctypes.c_longlong)}
# the Python callbacks' C types (SOURCE's jacobian, precondition, factor_solve)
JACOBIAN = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_double, ctypes.c_double, _P, _P)
PRECONDITION = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_double, _P, _P, ctypes.c_double)
FACTOR_SOLVE = ctypes.CFUNCTYPE(ctypes.c_int)


def segment_options(drive, linear):
    """(the condensed path's Jacobian-vector product, whether the positions are out of
    IDA's error test) for a segment with SegmentDrive ``drive`` and the linear solver
    ``linear``: OSCILLATION's on the condensed path where the segment oscillates, else
    (ida.JV_PRODUCT, SUPPRESS_ALGEBRAIC)."""
    if OSCILLATION is not None and linear == "condensed" and drive.segment.amplitude:
        return OSCILLATION
    return ida.JV_PRODUCT, bool(SUPPRESS_ALGEBRAIC)


def sundials():
    """{field: address} of SUNDIALS' entry points in scikit-sundae's libraries, or a
    phrase saying why they cannot be used (once per process)."""
    if not _SUNDIALS:
        _SUNDIALS.append(_resolve())
    return _SUNDIALS[0]


def _resolve():
    from sksundae._cy_common import INT_TYPE, config
    if not str(config.get("SUNDIALS_VERSION", "")).startswith("7."):
        return f"scikit-sundae's SUNDIALS is {config.get('SUNDIALS_VERSION')}, not 7"
    if np.dtype(INT_TYPE) != np.int32 or config.get("SUNDIALS_FLOAT_TYPE") != "double":
        return "scikit-sundae's SUNDIALS has other index or float types than int, double"
    import sksundae
    where = Path(sksundae.__file__).resolve().parent.parent / "scikit_sundae.libs"
    libraries = {}
    for _, _, name in ENTRY_POINTS:
        name = name.rstrip("?")
        if name not in libraries:
            found = sorted(glob.glob(str(where / LIBRARIES.format(name))))
            if not found:
                return f"scikit-sundae's SUNDIALS library {name} is not in {where}"
            try:
                libraries[name] = ctypes.CDLL(found[0])
            except OSError as exc:
                return f"scikit-sundae's SUNDIALS library {name} does not load ({exc})"
    points = {}
    for field, symbol, name in ENTRY_POINTS:
        try:
            points[field] = ctypes.cast(getattr(libraries[name.rstrip("?")], symbol),
                                        _P).value
        except AttributeError:
            if not name.endswith("?"):
                return f"SUNDIALS has no {symbol}"
            points[field] = 0           # optional ("?"): the C checks for it
    return points


def library():
    """SOURCE compiled and loaded (ctypes), or None."""
    if os.environ.get("DAETISSUE_COMPILE", "1") == "0":
        return None
    lib = c_library(SOURCE, "native_ida", FUNCTIONS)
    if lib is None or lib.native_size() != ctypes.sizeof(_Native):
        return None                 # pragma: no cover - a layout ctypes does not share
    return lib


def refusal(system, opts, profile=False, sensitivities=None):
    """Why the run cannot take this engine, in a phrase, or None if it can.

    Parameters
    ----------
    system : daetissue.dae.system.System
    opts : dict
        The resolved [solver] options (daetissue.api.solver_options).
    profile : bool
        Whether the run times our callbacks.
    sensitivities : sequence of str or None
    """
    s = system
    if sensitivities is not None:
        return "sensitivities are integrated by scikit-sundae's IDA"
    reason = ida.needs_callbacks(s, opts, profile)
    if reason is not None:
        return reason
    if getattr(s.residual_eval, "checked", None) is None or \
            not hasattr(s.residual_eval.checked, "__self__"):
        return (f"{s.nb} bar{'' if s.nb == 1 else 's'}: the residual is one C call only "
                f"for an assembled system (from {ASSEMBLED_FROM:,} bars, with a C "
                "compiler)")
    linear = LINEAR_AUTO if opts["linear_solver"] == "auto" else opts["linear_solver"]
    if linear not in LINEAR:
        return f"linear_solver {linear!r} is scikit-sundae's only"
    points = sundials()
    if isinstance(points, str):
        return points
    if library() is None:
        return "its C source cannot be compiled here (no C compiler?)"
    return None


class NativeIDA(IDA):
    """IDA whose smooth segments are stepped from C (the module docstring); the
    parameters are IDA's."""

    def __init__(self, system, recorder, **options):
        self.deferred = True        # scikit-sundae's IDA is made where a segment falls back
        super().__init__(system, recorder, **options)
        self.deferred = False
        if self.linear_choice == "auto":
            self.linear_solver = LINEAR_AUTO
        self.native = None          # the C state, made at the first segment
        self.native_setups = [0]    # its preconditioner setups (IDA's count's term)
        self.solvers.append((None, self.native_setups))
        self.stats.update(engine="native", engine_fallbacks=0)

    def _make_solver(self, rtol, atol, roots, first_step=0.0):
        """scikit-sundae's IDA (IDA's), not at the start: only a segment that falls
        back needs it."""
        if self.deferred:
            return None
        return super()._make_solver(rtol, atol, roots, first_step)

    def whole_segment(self, t, y, yd, targets, recorded):
        """A segment without root functions, stepped from C output by output; the rest
        of it by scikit-sundae's IDA from the last output where IDA or a callback
        fails."""
        if self.native is None:
            self.native = _Segment(self)
        native = self.native
        native.set_segment(self.drive)
        if native.init(t, y, yd):
            return self.fall_back(t, y, yd, targets, recorded)
        base = (self.counter.steps, self.stats["residual_evals"],
                self.stats["jacobian_evals"])
        last = (t, y, yd)
        for k, target in enumerate(targets):
            flag, t_now, y_now, yd_now = native.step(target, self.run.t1)
            self._count(native, base)
            error = native.callback_error
            if error is not None and not isinstance(error, Exception):
                raise error     # an interrupt inside a callback: the run's, not IDA's
            if flag not in IDA_NORMAL_SUCCESS or error is not None:
                return self.fall_back(*last, targets[k:], recorded)
            y, yd = y_now.copy(), yd_now.copy()
            # the domain at the outputs, as scikit-sundae's path checks it
            if self.smallest_margin(t_now, y, yd) < 0:
                self.locate_exit(last, t_now)
            last = (t_now, y, yd)
            if target in recorded:
                self.record(t_now, y, yd)
        return Advance(t_now, y, yd)

    def _count(self, native, base):
        """The run's counts after a return of IDA (its own restart at every init)."""
        steps, residuals, jacobians = native.counts()
        self.counter.steps = base[0] + steps
        self.stats["residual_evals"] = base[1] + residuals
        if self.linear_solver == "condensed":
            self.native_setups[0] = native.struct.setups
            self.stats["jacobian_evals"] = sum(c[0] for _, c in self.solvers)
        else:
            self.stats["jacobian_evals"] = base[2] + jacobians
        self.stats["steps"] = self.recorder.steps = self.counter.steps

    def fall_back(self, t, y, yd, targets, recorded):
        """The rest of a segment from (t, y, yd) by scikit-sundae's IDA, one ``step``
        per output: it records every output before a failure and locates it."""
        self.stats["engine_fallbacks"] += 1
        return self.step_loop(t, y, yd, targets, recorded)

    def finish(self):
        native = self.native
        if native is not None and native.condensed is not None:
            ours = native.condensed
            ours.solves += native.struct.solves
            ours.recognised += native.struct.recognised
            if self.condensed is not ours:  # a fallback made scikit-sundae's path its own
                for name in ("setups", "factorisations", "solves", "recognised"):
                    setattr(self.condensed, name,
                            getattr(self.condensed, name) + getattr(ours, name))
        try:
            super().finish()
        finally:
            if native is not None:
                native.free()


class _Segment:
    """The C state of one NativeIDA: IDA's memory, its vectors and linear solver, and
    the Python callbacks it calls (kept alive here)."""

    def __init__(self, integrator):
        it, s = integrator, integrator.system
        self.system, self.integrator = s, it
        self.lib = library()
        self.struct = st = _Native()
        for field, value in sundials().items():
            setattr(st, field, value)
        n = s.n
        st.n, st.n_x = n, s.n_x
        st.linear = LINEAR[it.linear_solver]
        st.ordering = SUPERLU_ORDERING
        rtol, atol = it.tolerances
        atol = np.full(n, float(atol)) if np.ndim(atol) == 0 else \
            np.array(atol, float)
        if ida.POSITIONS_ATOL != 1.0 and s.n_x:
            atol[:s.n_x] *= ida.POSITIONS_ATOL
        identity = np.ones(n)
        identity[:s.n_x] = 0.0          # the positions algebraic (IDASetId)
        self.y, self.yd = np.zeros(n), np.zeros(n)
        self.t_out = ctypes.c_double()
        self._counts = np.zeros(3, np.dtype(f"i{ctypes.sizeof(ctypes.c_long)}"))
        self.keep = [atol, identity]
        st.rtol, st.atol, st.id = float(rtol), address(atol), address(identity)
        st.max_steps, st.max_order = int(it.max_steps), _sundials.MAX_ORDER
        st.max_nonlin_iters, st.max_conv_fails = MAX_NONLIN_ITERS, MAX_CONV_FAILS
        st.first_step = 0.0
        R = s.residual_eval
        compiled = R.checked.__self__
        self.keep.append(compiled)
        st.residual = ctypes.cast(compiled._call, _P).value
        st.residual_data = ctypes.addressof(compiled._struct)
        st.r_y, st.r_yd = address(R.input("y")), address(R.input("yd"))
        st.r_drive, st.r_out = address(R.input("drive")), address(R.outputs[0])
        self.callback_error = None
        self.condensed = None
        self.factorised = False         # SuperLU_MT factorised once (free: see SOURCE)
        if st.linear == LINEAR["sparse"]:
            self._bind_jacobian()
        else:
            self._bind_condensed()
        self.ref = ctypes.byref(st)
        self.made = False

    # -- the callbacks ---------------------------------------------------------------------
    def _guarded(self, fn):
        """``fn`` returning 0, or 1 with its exception kept (ctypes would print and drop
        it): IDA then fails, and the segment falls back -- or, for an interrupt
        (KeyboardInterrupt: not an Exception), the run is interrupted there."""
        def call(*args):
            try:
                fn(*args)
            except BaseException as exc:        # noqa: BLE001 - the fallback reports it
                self.callback_error = exc
                return 1
            return 0
        return call

    def _view(self, pointer):
        """IDA's vector at ``pointer`` as a numpy array (no copy)."""
        return np.ctypeslib.as_array(
            ctypes.cast(pointer, ctypes.POINTER(ctypes.c_double)), (self.system.n,))

    def _bind_jacobian(self):
        """SuperLU_MT's Jacobian: the System's on its pattern, filled as ida's jacfn."""
        s, st, it = self.system, self.struct, self.integrator
        J = s.jacobian_eval
        j_y, j_yd, j_drive, j_cj = (J.input(k) for k in ("y", "yd", "drive", "cj"))
        trigger, view = J.trigger, self._view

        def jacobian(t, cj, y, yd):
            j_y[:] = view(y)
            j_yd[:] = view(yd)
            it.fill(j_drive, t)
            j_cj[0] = cj
            trigger()

        self.jacobian = JACOBIAN(self._guarded(jacobian))
        pattern = s.sparsity()
        indptr = np.ascontiguousarray(pattern.indptr, np.int32)
        indices = np.ascontiguousarray(pattern.indices, np.int32)
        self.keep += [indptr, indices]
        st.jacobian = ctypes.cast(self.jacobian, _P).value
        st.j_out, st.nnz = address(J.outputs[0]), pattern.nnz
        st.indptr, st.indices = address(indptr), address(indices)

    def _bind_condensed(self):
        """The condensed preconditioner: its setup here, its solve and product in C."""
        s, st, it = self.system, self.struct, self.integrator
        solver = it.condensed = self.condensed = s.condensed_solver()
        loops = condensation_loops.loops()
        st.reduce = ctypes.cast(loops.condensed_reduce, _P).value
        st.back = ctypes.cast(loops.condensed_back, _P).value
        st.condensed_product = ctypes.cast(loops.condensed_product, _P).value
        st.nb, st.nz, st.dim = s.nb, s.nz, s.dim
        self.memo = np.zeros((2, s.n))
        st.memo_r, st.memo_d = address(self.memo[0]), address(self.memo[1])
        self.dx = dx = np.zeros(max(s.n_x, 1))
        st.dx = address(dx)
        drive, view = np.zeros(3), self._view

        def precondition(t, y, yd, cj):
            it.fill(drive, t)
            solver.setup(view(y), view(yd), drive, cj)
            if st.product != PRODUCTS["difference"]:
                solver.bind_product()
            self._bind_blocks()

        def factor_solve():
            dx[:] = solver.lu.solve(solver._rhs)

        self.precondition = PRECONDITION(self._guarded(precondition))
        self.factor_solve = FACTOR_SOLVE(self._guarded(factor_solve))
        st.precondition = ctypes.cast(self.precondition, _P).value
        st.factor_solve = ctypes.cast(self.factor_solve, _P).value

    def _bind_blocks(self):
        """This setup's blocks and buffers into the C state: the addresses the condensed
        solver's own compiled calls take (CondensedSolver._loop_args)."""
        st, solver = self.struct, self.condensed
        (reduce_head, reduce_tail), back_head = solver._loop_args["solve"]
        st.Wz, st.Gz = reduce_head[4:6]
        st.v, st.coupled, st.ap, st.ac, st.av, st.u, st.u_scale, st.rhs = reduce_tail
        st.Wx, st.gj, st.gi = back_head[4:7]
        if "product" in solver._loop_args:
            head, tail = solver._loop_args["product"]
            st.Rz, st.kp, st.kc, st.kv = head[4], *head[9:12]
            st.w = tail[0]
        st.cj_setup = solver.cj

    # -- IDA -------------------------------------------------------------------------------
    def set_segment(self, drive):
        """The running segment's drive (SegmentDrive.constants) and options (the
        Jacobian-vector product, the positions in or out of the error test:
        :func:`segment_options`) into the C state."""
        st = self.struct
        (st.v0, st.rate, st.t0, st.amplitude, st.omega, st.phase_t0,
         slot) = drive.constants
        st.slot = int(slot)
        product, suppress = segment_options(drive, self.integrator.linear_solver)
        st.product, st.suppress_algebraic = PRODUCTS[product], int(suppress)

    def init(self, t, y, yd):
        """IDA made or re-initialised at (t, y, yd): 0, or the failing call's number."""
        self.callback_error = None
        y, yd = np.ascontiguousarray(y, float), np.ascontiguousarray(yd, float)
        flag = self.lib.native_init(self.ref, float(t), address(y), address(yd))
        self.made = self.made or bool(self.struct.ctx)
        return flag

    def step(self, target, t1):
        """(IDA's flag, t, y, yd) after ``IDASolve`` to ``target`` with the stop time
        t1; y and yd are this object's buffers (copy them to keep them)."""
        flag = self.lib.native_step(self.ref, float(target), float(t1),
                                    ctypes.byref(self.t_out), address(self.y),
                                    address(self.yd))
        return flag, self.t_out.value, self.y, self.yd

    def counts(self):
        """IDA's (steps, residuals, Jacobians) since its last (re-)initialisation."""
        self.lib.native_counts(self.ref, address(self._counts))
        steps, residuals, jacobians = (int(c) for c in self._counts)
        self.factorised = self.factorised or jacobians > 0
        return steps, residuals, jacobians

    def free(self):
        """Free the C state (a SuperLU_MT solver that never factorised is kept)."""
        if self.made:
            factorised = self.struct.linear != LINEAR["sparse"] or self.factorised
            self.lib.native_free(self.ref, int(factorised))
            self.made = False
