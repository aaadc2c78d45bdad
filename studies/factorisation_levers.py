"""Issue 18's linear-algebra levers, measured on the matrix IDA's preconditioner factorises.

The matrix: the positions-only condensed stiffness K = K_xx - K_xz K_zz^-1 K_zx of the
iteration matrix J = dF/dy + cj dF/dydot (the thesis's (4.20)-(4.22); what
``CondensedSolver.setup`` factorises), here formed from ``System.jacobian`` with the
bar-diagonal K_zz inverted block by block, for the porous grid of ``studies/scaling.py``
at n x n nodes (25, 50, 100, 316: 625 to 99,856 cells).  Its states:

- ``stretched``: the Fig. 4.7 stretch at its peak (10%), positions in equilibrium, the
  bars' states at rest, cj = 50 /s (a step of about 0.02 s, as IDA takes there);
- ``compressed_eq``: compressed by 5% instead, in equilibrium (bars in compression:
  their geometric stiffness T/l across the bar is negative);
- ``compressed``: the grid compressed affinely by ``COMPRESSION`` = 20%, beyond the
  buckling of the lattice (the equilibrium Newton finds no state there from rest);
- ``softened``: the grid with the exponential Maxwell bars of Fig. 3.5 / 3.8
  (``models/maxwell_patch_3d.toml``: k = 1, eta = 4, alpha = 100) stretched affinely by
  10%, past the peak of the tension at ee = 1/sqrt(2 alpha) = 7.07%: the vertical bars'
  tangent stiffness is negative.

For each matrix: its symmetry (max |K - K^T| / max |K|), whether CHOLMOD's Cholesky
exists (positive definite), the extreme eigenvalues at the smaller sizes, and side by
side, medians of ``--repeats`` (5): SciPy's SuperLU (``splu``, minimum degree on
A^T + A, SymmetricMode: today's path; and the same with a diagonal pivot threshold of
0.01 instead of SciPy's 1.0) factorisation and solve; cholespy (CHOLMOD,
supernodal Cholesky, from its wheels) factorisation and solve; pyamg smoothed
aggregation (2 x 2 blocks with the rigid-body modes as near null space; and scalar,
with the constant, up to 50 x 50) setup, and CG and GMRES preconditioned by one V-cycle to a relative residual of 1e-8
(iterations and time).  Every solution's residual ||K x - b|| / ||b|| is reported.
The indefinite states are built up to ``--indefinite-max`` (100) nodes per side: there
today's SuperLU pivots off the diagonal and its fill grows twelvefold at 50 x 50.

Solves per factorisation: how many preconditioner solves IDA's GMRES asks for per
setup, counted in a real run (the scaling study's stretch and 150 s of recovery, rtol
1e-6, the condensed path) at the sizes up to ``--run-max``; the table's ``est_run_s``
is setups x factorisation + solves x solve, each method's linear algebra for that run.

BLAS runs on one thread here (``OPENBLAS_NUM_THREADS=1`` unless set): the probe written
to ``blas_threads.csv`` times one vector norm with OpenBLAS's default threads and with
one, on this machine.

    python studies/factorisation_levers.py [--sizes 25,50,100,316] [--repeats 5]
        -> docs/figures/factorisation_levers.csv, docs/figures/blas_threads.csv
"""

import argparse
import csv
import math
import os
from pathlib import Path
import statistics
import subprocess
import sys
import time
import warnings

# BLAS on one thread (before NumPy loads it), unless the caller says otherwise: on the
# 2 shared cores, OpenBLAS's threads made one norm of a 19,600-vector take up to 37 ms
# instead of 4 us (blas_probe below), half of each AMG V-cycle.  Only as a script: an
# importer (the tests) keeps its own environment.
if __name__ == "__main__":
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import scipy.sparse as sp  # noqa: E402
import scipy.sparse.linalg as spla  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import daetissue  # noqa: E402
from daetissue.dae.condensation import CondensedSolver  # noqa: E402
from daetissue.dae.consistent import equilibrate, rates  # noqa: E402
from daetissue.dae.system import System  # noqa: E402
from daetissue.errors import SolverError  # noqa: E402

from _figures import write_rows  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
STRETCH = 0.10            # the peak of Fig. 4.7's transient stretch
COMPRESSION = 0.20
COMPRESSION_EQ = 0.05     # 10% buckles the 100 x 100 grid: no equilibrium from rest
CJ = 50.0                 # IDA's cj = alpha_0 / h at h ~ 0.02 s
TOL = 1e-8                # the iterative solves' relative residual
BUDGET = 120.0            # s: no more repeats of one measurement once spent
SCALAR_AMG_MAX = 50       # scalar aggregation needs 137 CG iterations at 100 x 100
PIVOT = 0.01              # SuperLU's diagonal pivot threshold for the variant
MAXITER = 300            # iterations (CG; GMRES: inner ones, restart 30)
SOFT_LAW = {"type": "maxwell", "k": 1.0, "eta": 4.0, "alpha": 100.0}
# the scaling study's scene: stretch 0 -> 10% at 2 s -> 0 at 4 s, then 150 s of recovery
RECOVERY = {"protocol.oscillation": None, "protocol.end": 154.0, "output.every": 7.7}


def grid_scene(n, law=None):
    """The porous grid of studies/scaling.py at n x n nodes (or with another law)."""
    scene = daetissue.load_scene(ROOT / "models" / "fluidisation_grid.toml")
    changes = dict(RECOVERY, **{"geometry.nx": n, "geometry.ny": n})
    if law is not None:
        changes["law"] = law
    return scene.updated(changes)


def affine(system, strain):
    """(y, drive): every node moved affinely, x_a = X_a (1 + strain) along the drive's
    axis (measured from the fixed side), the bars' states at rest."""
    L = system.layout
    X = L.X_flat.reshape(L.n_nodes, L.dim)
    a = L.axis
    y = L.initial_y()
    dof = L.dof[:, a]
    free = dof >= 0
    y[dof[free]] = strain * (X[free, a] - X[:, a].min())
    return y, np.array([system.sign * strain * system.H, 0.0, 0.0])


def condensed_stiffness(system, y, drive, cj=CJ):
    """The positions-only matrix K = K_xx - K_xz K_zz^-1 K_zx (CSC) of the iteration
    matrix at (y, consistent ydot, drive, cj), and the reduction r -> r_x - K_xz K_zz^-1 r_z
    of a right-hand side, for the cross-check against the whole matrix."""
    yd = rates(system, y, drive, np.zeros(3))
    J = system.jacobian(y, yd, drive, cj).tocsr()
    nx, nb, nz = system.n_x, system.nb, system.nz
    A, B, C = J[:nx, :nx], J[:nx, nx:], J[nx:, :nx]
    D = J[nx:, nx:].tocoo()
    if np.any(D.row // nz != D.col // nz):
        raise AssertionError("K_zz is not bar-block-diagonal")
    blocks = np.zeros((nb, nz, nz))
    np.add.at(blocks, (D.row // nz, D.row % nz, D.col % nz), D.data)
    Dinv = sp.bsr_matrix((np.linalg.inv(blocks), np.arange(nb), np.arange(nb + 1)),
                         shape=(nb * nz, nb * nz)).tocsr()
    BD = B @ Dinv
    K = (A - BD @ C).tocsc()
    K.sort_indices()
    return K, J, (lambda r: r[:nx] - BD @ r[nx:])


def median_time(fn, repeats, failed=lambda out: False, budget=BUDGET):
    """(median wall time of fn() over repeats, the last return value).  A call whose
    output ``failed`` says is a failure is not repeated, nor any once ``budget`` seconds
    are spent (the fill-in explosions of the indefinite states)."""
    times, out = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
        if failed(out) or sum(times) > budget:
            break
    return statistics.median(times), out


def residual(K, x, b):
    return float(np.linalg.norm(K @ x - b) / np.linalg.norm(b))


def rigid_modes(system):
    """The 2D rigid-body motions (two translations, one rotation) on the free dofs,
    as pyamg's near-null-space candidates B (n_x x 3), interleaved (x, y) per node."""
    X = system.layout.X_flat.reshape(system.layout.n_nodes, system.dim)
    free = system.layout.dof[:, 0] >= 0
    order = np.argsort(system.layout.dof[free, 0])
    P = X[free][order]
    B = np.zeros((system.n_x, 3))
    B[0::2, 0] = 1.0
    B[1::2, 1] = 1.0
    B[0::2, 2], B[1::2, 2] = -P[:, 1], P[:, 0]
    return B


def superlu(K, b, repeats, pivot=1.0):
    """SuperLU, minimum degree on A^T + A, SymmetricMode; ``pivot`` is SuperLU's diagonal
    pivot threshold: 1.0 (SciPy's default, today's path) is partial pivoting; a small one
    keeps the diagonal pivots that the symmetric ordering assumed."""
    def factor():
        return spla.splu(K, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=pivot,
                         options=dict(SymmetricMode=True))
    try:
        t_factor, lu = median_time(factor, repeats)
    except RuntimeError as exc:
        return {"note": f"splu: {exc}"}
    t_solve, x = median_time(lambda: lu.solve(b), repeats)
    return {"factor_s": t_factor, "solve_s": t_solve, "fill_nnz": lu.L.nnz + lu.U.nnz,
            "residual": residual(K, x, b), "note": ""}


def cholmod(K, b, repeats):
    """cholespy: CHOLMOD's analysis and numeric factorisation, both in the constructor
    (its API has no refactorisation with a kept analysis), from the lower triangle."""
    import cholespy

    L = sp.tril(K).tocsc()
    L.sort_indices()
    args = (K.shape[0], L.indptr.astype(np.int32), L.indices.astype(np.int32),
            L.data.copy(), cholespy.MatrixType.CSC)
    start = time.perf_counter()
    try:
        t_factor, solver = median_time(lambda: cholespy.CholeskySolverD(*args), repeats)
    except ValueError as exc:       # CHOLMOD: "Matrix is not positive definite!"
        # the time to the refusal: what a fallback pays before it falls back
        return {"factor_s": time.perf_counter() - start, "note": f"cholespy refuses: {exc}"}
    x = np.zeros_like(b)
    t_solve, _ = median_time(lambda: solver.solve(b, x), repeats)
    return {"factor_s": t_factor, "solve_s": t_solve, "fill_nnz": math.nan,
            "residual": residual(K, x, b), "note": ""}


def amg(K, b, repeats, B=None):
    """pyamg smoothed aggregation: one setup, then CG and GMRES (restart 30), each
    preconditioned by one V-cycle, to ||K x - b|| <= 1e-8 ||b||; one result per method."""
    import pyamg

    A = K.tobsr(blocksize=(2, 2)) if B is not None else K.tocsr()
    t_setup, ml = median_time(
        lambda: pyamg.smoothed_aggregation_solver(A, B=B, symmetry="symmetric"), repeats)
    M = ml.aspreconditioner(cycle="V")
    out = {}
    for accel in ("cg", "gmres"):
        count = [0]

        def tick(_):
            count[0] += 1

        def solve():
            count[0] = 0
            if accel == "cg":
                return spla.cg(K, b, rtol=TOL, atol=0.0, M=M, maxiter=MAXITER,
                               callback=tick)
            return spla.gmres(K, b, rtol=TOL, atol=0.0, M=M, restart=30,
                              maxiter=MAXITER // 30, callback=tick, callback_type="pr_norm")
        t_solve, (x, info) = median_time(solve, repeats, lambda out: out[1] != 0)
        note = "" if info == 0 else (f"stopped unconverged after {count[0]} iterations "
                                     f"(info {info})")
        out[accel] = {"factor_s": t_setup, "solve_s": t_solve, "iterations": count[0],
                      "fill_nnz": math.nan, "residual": residual(K, x, b), "note": note}
    return out


def extreme_eigenvalues(K):
    """(smallest, largest) eigenvalue of the symmetric part of K (ARPACK)."""
    S = (0.5 * (K + K.T)).tocsc()
    lo = spla.eigsh(S, k=1, which="SA", tol=1e-8, maxiter=200000,
                    return_eigenvectors=False)[0]
    hi = spla.eigsh(S, k=1, which="LA", tol=1e-8, return_eigenvectors=False)[0]
    return float(lo), float(hi)


def ida_solves_per_setup(n):
    """(setups, solves) of the condensed preconditioner in the scaling study's run."""
    made = []
    init = CondensedSolver.__init__

    def counting(self, *args, **kwargs):   # a study's probe: Result does not carry these
        init(self, *args, **kwargs)
        made.append(self)
    CondensedSolver.__init__ = counting
    try:
        scene = grid_scene(n)
        r = daetissue.simulate(scene, rtol=1e-6, atol=1e-9, linear_solver="condensed")
    finally:
        CondensedSolver.__init__ = init
    if r.status != "ok":
        raise SystemExit(f"factorisation_levers: the {n} x {n} run failed: {r.message}")
    return sum(s.setups for s in made), sum(s.solves for s in made)


PROBE = r"""
import time, numpy as np
x, out = np.random.default_rng(0).random(19600), []
for _ in range(400):
    start = time.perf_counter(); np.linalg.norm(x); out.append(time.perf_counter() - start)
print(np.median(out), np.percentile(out, 90))
"""


def blas_probe():
    """[(threads, median, 90th percentile of one 2-norm of a 19,600-vector, s)] with
    OpenBLAS's default threads and with one, each in a fresh process."""
    out = []
    for threads in ("default", "1"):
        env = {k: v for k, v in os.environ.items() if k != "OPENBLAS_NUM_THREADS"}
        if threads != "default":
            env["OPENBLAS_NUM_THREADS"] = threads
        done = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True,
                              text=True, check=True)
        median, p90 = map(float, done.stdout.split())
        out.append((threads, median, p90))
        print(f"BLAS threads {threads:7s}: norm of 19,600 numbers median {median * 1e6:.1f} "
              f"us, 90th percentile {p90 * 1e6:.1f} us", flush=True)
    return out


def cases(n, indefinite=True):
    """(name, system, y, drive) of the four states at n x n nodes (the stretched and
    compressed equilibria only, without ``indefinite``)."""
    porous = System(grid_scene(n))
    u = np.array([porous.sign * STRETCH * porous.H, 0.0, 0.0])
    yield "stretched", porous, equilibrate(porous, porous.layout.initial_y(), u), u
    u = np.array([-porous.sign * COMPRESSION_EQ * porous.H, 0.0, 0.0])
    try:
        yield "compressed_eq", porous, equilibrate(porous, porous.layout.initial_y(), u), u
    except SolverError as exc:
        print(f"{n:4d} compressed_eq: skipped, {exc}", flush=True)
    if not indefinite:
        return
    yield ("compressed", porous, *affine(porous, -COMPRESSION))
    soft = System(grid_scene(n, SOFT_LAW))
    yield ("softened", soft, *affine(soft, STRETCH))


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=None, help="directory for the table "
                                                    "(default: docs/figures)")
    parser.add_argument("--sizes", default="25,50,100,316", help="nodes per side")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--run-max", type=int, default=100, help="largest size at which "
                        "a whole IDA run counts the solves per factorisation")
    parser.add_argument("--indefinite-max", type=int, default=100, help="largest size "
                        "of the indefinite states (today's SuperLU fill explodes there)")
    parser.add_argument("--eig-max", type=int, default=50, help="largest size at which "
                        "the extreme eigenvalues are computed")
    args = parser.parse_args(argv)
    figures = Path(args.out) if args.out else ROOT / "docs" / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    with open(figures / "blas_threads.csv", "w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(["openblas_threads", "norm_median_s", "norm_p90_s"])
        writer.writerows(blas_probe())
    rows = []
    rng = np.random.default_rng(18)
    for n in (int(s) for s in args.sizes.split(",")):
        setups, solves = ida_solves_per_setup(n) if n <= args.run_max else (None, None)
        if setups:
            print(f"{n} x {n}: IDA's condensed run: {setups} setups, {solves} solves "
                  f"({solves / setups:.1f} per setup)", flush=True)
        for case, system, y, drive in cases(n, n <= args.indefinite_max):
            K, J, reduce = condensed_stiffness(system, y, drive)
            r = rng.standard_normal(system.n)
            b = reduce(r)
            # K is the whole J's Schur complement: the x part of J's solution solves it
            exact = spla.spsolve(J.tocsc(), r)[:system.n_x] if n <= 50 else None
            asym = float(abs(K - K.T).max() / abs(K).max())
            lo, hi = extreme_eigenvalues(K) if n <= args.eig_max else (math.nan, math.nan)
            base = {"n": n, "cells": system.layout.n_nodes, "bars": system.nb, "state": case,
                    "n_x": system.n_x, "nnz": K.nnz, "asymmetry": asym, "lambda_min": lo,
                    "lambda_max": hi, "ida_setups": setups, "ida_solves": solves}
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                methods = {"superlu_mmd_sym": superlu(K, b, args.repeats),
                           "superlu_diag_pivot": superlu(K, b, args.repeats, PIVOT),
                           "cholespy": cholmod(K, b, args.repeats)}
                kinds = {"rigid": rigid_modes(system)}
                if n <= SCALAR_AMG_MAX:
                    kinds["scalar"] = None
                for kind, B in kinds.items():
                    for accel, m in amg(K, b, args.repeats, B).items():
                        methods[f"amg_{kind}_{accel}"] = m
            base["positive_definite"] = methods["cholespy"]["note"] == ""
            ref = methods["superlu_mmd_sym"]
            for method, m in methods.items():
                row = dict(base, method=method, factor_s=m.get("factor_s", math.nan),
                           solve_s=m.get("solve_s", math.nan),
                           iterations=m.get("iterations", ""),
                           fill_nnz=m.get("fill_nnz", math.nan),
                           residual=m.get("residual", math.nan), note=m["note"])
                row["est_run_s"] = (setups * row["factor_s"] + solves * row["solve_s"]
                                    if setups and not row["note"] else math.nan)
                row["factor_vs_superlu"] = row["factor_s"] / ref.get("factor_s", math.nan)
                row["solve_vs_superlu"] = row["solve_s"] / ref.get("solve_s", math.nan)
                rows.append(row)
                print(f"{n:4d} {case:13s} {method:16s} factor/setup {row['factor_s']:9.4f} s "
                      f"solve {row['solve_s']:9.5f} s it {row['iterations']!s:>4s} residual "
                      f"{row['residual']:8.1e}  {row['note']}", flush=True)
            if exact is not None:
                err = np.abs(spla.spsolve(K, b) - exact).max() / np.abs(exact).max()
                print(f"{n:4d} {case:13s} K against the whole J: solutions agree to "
                      f"{err:.1e}", flush=True)
            print(f"{n:4d} {case:13s} n_x {system.n_x} nnz {K.nnz} asymmetry {asym:.1e} "
                  f"positive definite {base['positive_definite']} eigenvalues "
                  f"[{lo:.3g}, {hi:.3g}]", flush=True)
    out = figures / "factorisation_levers.csv"
    write_rows(out, rows)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
