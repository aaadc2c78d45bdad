"""Issue 18: a cheap start-up, and the positions-only factorisation's two paths."""

import csv
import json
import os
from pathlib import Path
import subprocess
import sys

import numpy as np
import pytest
import scipy.sparse as sp

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("casadi", "sksundae", "matplotlib", "scipy.sparse")


def _modules_after(code):
    """The heavy modules present in sys.modules after running ``code`` in a fresh
    interpreter on this tree."""
    probe = code + f"\nimport json, sys\nprint(json.dumps([m for m in {HEAVY!r} if m in sys.modules]))"
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    done = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True,
                          env=env, cwd=ROOT, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_cli_import_loads_no_heavy_module():
    assert _modules_after("import daetissue.apps.cli") == []


def test_package_import_is_lazy_and_names_resolve_on_use():
    assert _modules_after("import daetissue") == []
    # reading a public name imports its module: simulate brings CasADi and IDA in
    loaded = _modules_after("import daetissue\nf = daetissue.simulate\n"
                            "assert f.__module__ == 'daetissue.api', f.__module__")
    assert "casadi" in loaded and "sksundae" in loaded


def test_lazy_names_and_unknown_attribute():
    import daetissue
    from daetissue.scene import Scene, load_scene
    assert daetissue.load_scene is load_scene and daetissue.Scene is Scene
    assert {"simulate", "Result", "scene"} <= set(dir(daetissue))
    with pytest.raises(AttributeError, match="has no attribute 'simulat'"):
        daetissue.simulat


# -- the positions-only factorisation (daetissue.dae.condensation.PositionsFactor) ----------

from daetissue.dae import condensation as C                             # noqa: E402
from daetissue.dae.system import System                                 # noqa: E402
from daetissue.scene import scene_from_dict                             # noqa: E402

from conftest import POROUS_TISSUE, grid_scene                          # noqa: E402

STRETCH = {"strain": [[0.0, 0.0], [2.0, 0.1], [4.0, 0.0]], "end": 8.0}
FORCE = {"force": [[0.0, 0.0], [1.0, 0.3]], "end": 2.0}
needs_cholespy = pytest.mark.skipif(C.cholespy is None, reason="cholespy not installed")
needs_mkl = pytest.mark.skipif(C.mkl() is None, reason="no mkl wheel (PARDISO) installed")


def _solver(protocol, method):
    system = System(scene_from_dict(grid_scene(POROUS_TISSUE, protocol, 7, 6)))
    solver = C.CondensedSolver(system)
    solver.factor = C.PositionsFactor(solver.condensation.rows,
                                      solver.condensation.indptr, method)
    return system, solver


def _exact_twice(system, solver, drive):
    """Two setups at different states (the second reuses the pattern's analysis): each
    solve satisfies J d = r with J the full iteration matrix, to rounding."""
    rng = np.random.default_rng(4)
    for cj in (5.0, 40.0):
        y = 0.01 * rng.standard_normal(system.n)
        yd = 0.01 * rng.standard_normal(system.n)
        solver.setup(y, yd, drive, cj)
        r = rng.standard_normal(system.n)
        d = solver.solve(r)
        J = system.jacobian(y, yd, drive, cj)
        assert np.abs(J @ d - r).max() < 1e-12 * np.abs(r).max()


def _counts(**nonzero):
    return dict(dict(superlu=0, reuse=0, cholmod=0, pardiso=0, fallback=0), **nonzero)


@pytest.mark.parametrize("method", ["reuse", "superlu",
                                    pytest.param("cholmod", marks=needs_cholespy),
                                    pytest.param("pardiso", marks=needs_mkl)])
def test_every_factorisation_is_exact_under_displacement_control(method):
    system, solver = _solver(STRETCH, method)
    _exact_twice(system, solver, np.array([0.2, 0.0, 0.0]))
    expected = {"reuse": _counts(superlu=1, reuse=1), "superlu": _counts(superlu=2),
                "cholmod": _counts(cholmod=2), "pardiso": _counts(pardiso=2)}[method]
    assert solver.factor.counts == expected


@pytest.mark.parametrize("method", [pytest.param("cholmod", marks=needs_cholespy),
                                    pytest.param("pardiso", marks=needs_mkl)])
def test_cholesky_only_where_the_force_control_matrix_is_symmetric(method):
    # the driven row is the stiffness's own row under full force control (weight 1),
    # a blend of it and the displacement constraint at weight 1/2: not symmetric
    system, solver = _solver(FORCE, method)
    assert system.force_control
    _exact_twice(system, solver, np.array([0.0, 0.1, 1.0]))
    assert solver.factor.counts == _counts(**{method: 2})
    system, solver = _solver(FORCE, method)
    _exact_twice(system, solver, np.array([0.1, 0.1, 0.5]))
    assert solver.factor.counts == _counts(superlu=1, reuse=1)


@pytest.mark.parametrize("method", [pytest.param("cholmod", marks=needs_cholespy),
                                    pytest.param("pardiso", marks=needs_mkl),
                                    pytest.param("pardiso_single", marks=needs_mkl)])
def test_cholesky_falls_back_to_superlu_on_indefinite_stiffness(capfd, method):
    # the top of the 7 x 6 grid pushed down by 0.3 (6% compression): the compressed
    # bars' negative geometric stiffness makes the condensed matrix indefinite
    system, solver = _solver(STRETCH, method)
    y, yd, drive = np.zeros(system.n), np.zeros(system.n), np.array([-0.3, 0.0, 0.0])
    data = solver.condensed(y, yd, drive, 5.0)[0]
    K = solver.condensation.matrix(data.copy()).toarray()
    assert np.linalg.eigvalsh(K)[0] < -0.05                  # indefinite, symmetric
    solver.setup(y, yd, drive, 5.0)
    r = np.random.default_rng(1).standard_normal(system.n)
    d = solver.solve(r)
    J = system.jacobian(y, yd, drive, 5.0)
    assert np.abs(J @ d - r).max() < 1e-12 * np.abs(r).max()
    assert solver.factor.counts == _counts(superlu=1, fallback=1)
    # the fallback sticks: the next setup goes to SuperLU without a Cholesky attempt
    solver.factored = None
    solver.setup(y, yd, drive, 6.0)
    d = solver.solve(r)
    J = system.jacobian(y, yd, drive, 6.0)
    assert np.abs(J @ d - r).max() < 1e-12 * np.abs(r).max()
    assert solver.factor.counts == _counts(superlu=1, reuse=1, fallback=1)
    capfd.readouterr()                                       # CHOLMOD's own warning


@needs_mkl
def test_single_precision_pardiso_is_backward_stable_in_single_precision():
    # the preconditioner's factor in single precision: each solve of the positions-only
    # system has a normwise backward error of a single-precision Cholesky (at most a
    # small multiple of n eps_single, Higham's bound), at two setups of one pattern,
    # and the whole condensed solve then satisfies J d = r to the same order
    system, solver = _solver(STRETCH, "pardiso_single")
    drive = np.array([0.2, 0.0, 0.0])
    rng = np.random.default_rng(4)
    n = system.n_x
    eps = np.finfo(np.float32).eps
    for cj in (5.0, 40.0):
        y = 0.01 * rng.standard_normal(system.n)
        yd = 0.01 * rng.standard_normal(system.n)
        solver.setup(y, yd, drive, cj)
        assert solver.lu.a.dtype == np.float32
        K = solver.condensation.matrix(solver.factored)
        b = rng.standard_normal(n)
        x = solver.lu.solve(b)
        assert x.dtype == np.float64
        eta = np.abs(K @ x - b).max() / (abs(K).sum(axis=1).max() * np.abs(x).max()
                                        + np.abs(b).max())
        assert eta < 10 * n * eps
        assert eta > 1e3 * np.finfo(float).eps         # not a double-precision factor
    assert solver.factor.counts == _counts(pardiso=2)


def test_reused_ordering_has_the_fill_of_a_fresh_one():
    # the ordering depends on the pattern only: natural order on P^T K P with the first
    # factorisation's P fills in exactly as minimum degree on K afresh
    n = 30
    lap = sp.diags([-1.0, 2.0, -1.0], [-1, 0, 1], shape=(n, n))
    K = (sp.kron(sp.eye(n), lap) + sp.kron(lap, sp.eye(n))).tocsc()
    K.sort_indices()
    factor = C.PositionsFactor(K.indices, K.indptr, "reuse")
    b = np.arange(n * n, dtype=float)
    first = factor(K.data.copy())
    again = factor(1.5 * K.data)
    fresh = C.Condensation.factorise(sp.csc_matrix(1.5 * K))
    assert again.lu.L.nnz + again.lu.U.nnz == fresh.L.nnz + fresh.U.nnz
    assert np.abs(1.5 * (K @ again.solve(b)) - b).max() < 1e-10 * b.max()
    assert np.abs(K @ first.solve(b) - b).max() < 1e-10 * b.max()


def test_singular_positions_matrix_is_reported():
    K = sp.csc_matrix(np.array([[2.0, 1.0], [1.0, 2.0]]))
    singular = np.ones(4)
    fresh = C.PositionsFactor(K.indices, K.indptr, "reuse")
    with pytest.raises(C.Singular, match="condensed tangent stiffness is singular"):
        fresh(singular)                                     # the ordering factorisation
    reused = C.PositionsFactor(K.indices, K.indptr, "reuse")
    assert np.allclose(reused(K.data.copy()).solve(np.array([3.0, 3.0])), [1.0, 1.0])
    with pytest.raises(C.Singular, match="condensed tangent stiffness is singular"):
        reused(singular)                                    # natural order, reused


def test_auto_factorisation_by_size(monkeypatch):
    pattern = (np.arange(4), np.arange(5))                  # a 4 x 4 diagonal
    monkeypatch.setattr(C, "CHOLMOD_LIMIT", 4)
    expected = "cholmod" if C.cholespy is not None else "reuse"
    monkeypatch.setattr(C, "PARDISO_FROM", 5)               # below: CHOLMOD, MKL or not
    assert C.PositionsFactor(*pattern, "auto").method == expected
    monkeypatch.setattr(C, "PARDISO_FROM", 4)
    if C.mkl() is not None:            # from there PARDISO (single precision), if it loads
        assert C.PositionsFactor(*pattern, "auto").method == "pardiso_single"
    monkeypatch.setattr(C, "_MKL", [None])                  # no mkl wheel: CHOLMOD
    expected = "cholmod" if C.cholespy is not None else "reuse"
    assert C.PositionsFactor(*pattern, "auto").method == expected
    assert C.PositionsFactor(*pattern, "pardiso").method == expected
    assert C.PositionsFactor(*pattern, "pardiso_single").method == expected
    monkeypatch.setattr(C, "CHOLMOD_LIMIT", 3)
    assert C.PositionsFactor(*pattern, "auto").method == "reuse"
    monkeypatch.setattr(C, "cholespy", None)                # not installed: SuperLU
    assert C.PositionsFactor(*pattern, "cholmod").method == "reuse"


def test_unknown_factorisation_is_refused():
    with pytest.raises(ValueError, match="factorisation 'lu': one of auto, reuse, superlu, "
                                         "cholmod, pardiso, pardiso_single"):
        C.PositionsFactor(np.array([0]), np.array([0, 1]), "lu")


def test_scale_study_quick(tmp_path):
    sys.path.insert(0, str(ROOT / "studies"))
    import scale
    scale.main(["--quick", "--out", str(tmp_path), "--parts", "factor,target"])
    factor = list(csv.DictReader(open(tmp_path / "scale_factor.csv")))
    assert {r["method"] for r in factor} >= {"superlu", "reuse_pivot_1", "reuse_pivot_0.01"}
    # each candidate solves K x = b (CG: to 1e-8; PARDISO's single-precision factor to
    # its precision, eps_single = 1.2e-7, times the small grids' conditioning, < 1e3)
    bound = {"amg_cg": 1e-8, "pardiso_single": 1e3 * np.finfo(np.float32).eps}
    for r in factor:
        assert float(r["residual"]) < bound.get(r["method"], 1e-12)
    target = list(csv.DictReader(open(tmp_path / "scale_target_quick.csv")))
    assert {r["factorisation"] for r in target} == {"superlu", "reuse"}
    for r in target:                      # the new path: the old path's force to 1e-6
        assert r["status"] == "ok" and float(r["force_diff"]) < 1e-6
        assert int(r["setups"]) > 10 and float(r["peak_mb"]) > 0


def test_scale_study_levers_and_maps_quick(tmp_path):
    # at 12 x 12 (264 positions, below LARGE_POSITIONS and PARDISO_FROM) a lever off and
    # on run the same code: the same force to the bit; the maps of a tree against
    # themselves give the same numbers
    sys.path.insert(0, str(ROOT / "studies"))
    import scale
    scale.main(["--quick", "--out", str(tmp_path), "--parts", "levers,maps", "--old",
                str(ROOT)])
    levers = list(csv.DictReader(open(tmp_path / "scale_levers_quick.csv")))
    assert {r["lever"] for r in levers} == set(scale.LEVERS)
    for r in levers:
        assert r["status"] == "ok" and float(r["diff_vs_off"]) == 0.0
    maps = list(csv.DictReader(open(tmp_path / "scale_maps_quick.csv")))
    assert len(maps) == 4 and all(r["identical"] == "True" for r in maps)


def test_scale_study_threads_and_candidates_quick(tmp_path):
    # at 12 x 12 PARDISO is not used (below PARDISO_FROM): its thread count changes
    # nothing; the thread map of the compiled chunk gives the serial map's numbers; the
    # candidates run, and IDA's order 5 passed explicitly is SUNDIALS' default
    sys.path.insert(0, str(ROOT / "studies"))
    import scale
    scale.main(["--quick", "--out", str(tmp_path), "--parts", "threads,candidates"])
    threads = list(csv.DictReader(open(tmp_path / "scale_threads_quick.csv")))
    maps = [r for r in threads if r["what"] == "casadi_map"]
    assert {r["side"] for r in maps} == {"serial", "thread"}
    assert all(r["identical"] == "True" for r in maps)
    runs = [r for r in threads if r["what"] == "pardiso_threads"]
    assert {r["side"] for r in runs} == {"1", "2"}
    assert all(r["status"] == "ok" and float(r["force_vs_1"]) == 0.0 for r in runs)
    rows = list(csv.DictReader(open(tmp_path / "scale_candidates_quick.csv")))
    assert {r["candidate"] for r in rows} == {"today"} | set(scale.CANDIDATES)
    assert all(r["status"] == "ok" for r in rows)
    assert {int(r["steps"]) for r in rows if r["candidate"] == "order3"} != \
        {int(r["steps"]) for r in rows if r["candidate"] == "today"}


# -- fewer factorisations: the factor kept while Kc stays within REFACTOR_TOL ---------------

def _at_rest(system):
    return system.layout.initial_y(), np.zeros(system.n), np.array([0.2, 0.0, 0.0])


def test_setup_keeps_the_factor_while_the_condensed_stiffness_stays_close():
    system, solver = _solver(STRETCH, "reuse")
    y, yd, drive = _at_rest(system)
    r = np.random.default_rng(2).standard_normal(system.n)

    def change(cj):                 # max |Kc(cj) - Kc(factorised)| / max |Kc(cj)|
        data = solver.condensed(y, yd, drive, cj)[0]
        return np.abs(data - solver.factored).max() / np.abs(data).max()

    def residual(cj):
        J = system.jacobian(y, yd, drive, cj)
        return np.abs(J @ solver.solve(r) - r).max() / np.abs(r).max()

    solver.setup(y, yd, drive, 5.0)
    assert change(1e3) > C.REFACTOR_TOL                      # a new factor: exact
    solver.setup(y, yd, drive, 1e3)
    assert solver.factorisations == 2 and residual(1e3) < 1e-12
    assert change(2e3) < C.REFACTOR_TOL                      # kept: exact but for Kc,
    solver.setup(y, yd, drive, 2e3)                          # which moved by < 1e-2
    assert solver.factorisations == 2 and solver.setups == 3
    assert 1e-12 < residual(2e3) < C.REFACTOR_TOL


def test_refactor_tol_zero_factorises_at_every_setup(monkeypatch):
    monkeypatch.setattr(C, "REFACTOR_TOL", 0.0)
    system, solver = _solver(STRETCH, "reuse")
    y, yd, drive = _at_rest(system)
    for cj in (1e3, 2e3, 2e3):
        solver.setup(y, yd, drive, cj)
    assert solver.factorisations == solver.setups == 3


def test_kept_factors_keep_the_force_accuracy(monkeypatch):
    # a condensed run whose setups mostly keep the factor: its force error against a
    # tight reference stays that of refactorising at every setup (both ~rtol)
    import daetissue
    scene = scene_from_dict(grid_scene(POROUS_TISSUE, dict(STRETCH, end=40.0), 6, 6,
                                       output={"every": 2.0}))
    ref = daetissue.simulate(scene, rtol=1e-10, atol=1e-13, linear_solver="condensed")
    errors, counts = {}, {}
    for tol in (0.0, C.REFACTOR_TOL):
        monkeypatch.setattr(C, "REFACTOR_TOL", tol)
        r = daetissue.simulate(scene, rtol=1e-6, atol=1e-9, linear_solver="condensed")
        errors[tol] = np.abs(r.force - ref.force).max() / np.abs(ref.force).max()
        counts[tol] = (r.stats["preconditioner_factorisations"],
                       r.stats["preconditioner_setups"])
    assert counts[0.0][0] == counts[0.0][1]
    assert counts[C.REFACTOR_TOL][0] < counts[C.REFACTOR_TOL][1] / 2
    assert errors[C.REFACTOR_TOL] < 1e-5 and errors[0.0] < 1e-5


# -- the linear probe's complex factorisation ----------------------------------------------

def test_probe_modulus_is_the_dense_complex_solve_and_reuses_its_ordering():
    from daetissue.analysis.linear_probe import LinearProbe
    system = System(scene_from_dict(grid_scene(POROUS_TISSUE, STRETCH, 6, 5)))
    y, yd, drive = _at_rest(system)
    probe = LinearProbe(system)
    J0 = system.jacobian(y, yd, drive, 0.0).toarray()
    J1 = system.jacobian(y, yd, drive, 1.0).toarray() - J0
    F_u = system.drive_jacobian(y, yd, drive)[:, 0]
    for f in (0.75, 3.0):
        dy = np.linalg.solve(J0 + 2j * np.pi * f * J1, -F_u)   # the whole system, dense
        G = probe.modulus(y, yd, drive, f)[0]
        # dforce = dforce/dy dy + dforce/du du, by a central difference of the force
        h = 1e-6
        force = lambda yy, u: system.observe(yy, yd, np.array([u, 0.0, 0.0]))[0]
        df_dy = np.array([(force(y + h * e, 0.2) - force(y - h * e, 0.2)) / (2 * h)
                          for e in np.eye(system.n)])
        df_du = (force(y, 0.2 + h) - force(y, 0.2 - h)) / (2 * h)
        expected = (df_dy @ dy + df_du) * system.sign * system.H
        assert abs(G - expected) < 1e-7 * abs(expected)
    assert probe.factor.counts["superlu"] == 1 and probe.factor.counts["reuse"] == 1


def test_pivot_threshold_keeps_the_ordering_on_softened_bars():
    # Maxwell bars stretched past their tension peak: Kc is indefinite; with SciPy's
    # threshold 1 SuperLU pivots off the diagonal and fills in far beyond the ordering's
    # symbolic fill (which a diagonally dominant matrix of the same pattern attains);
    # with PIVOT_THRESHOLD a few pivots leave the diagonal (27,499 against 26,248 here; 83,373 at 1)
    sys.path.insert(0, str(ROOT / "studies"))
    import factorisation_levers as FL
    system = System(FL.grid_scene(20, FL.SOFT_LAW))
    y, drive = FL.affine(system, FL.STRETCH)
    K = FL.condensed_stiffness(system, y, drive)[0]
    assert np.linalg.eigvalsh(K.toarray())[0] < 0
    dominant = abs(K) + sp.diags(abs(K).sum(axis=1).A1)
    dominant = sp.csc_matrix((dominant.tocsc()[K.nonzero()].A1, K.nonzero()), K.shape)
    dominant.sort_indices()
    assert np.array_equal(dominant.indices, K.indices)

    def fill(matrix, pivot):
        factor = C.PositionsFactor(matrix.indices, matrix.indptr, "reuse", pivot=pivot)
        factor(matrix.data.copy())
        again = factor(matrix.data.copy())
        return again, again.lu.L.nnz + again.lu.U.nnz

    symbolic = fill(dominant, 1.0)[1]
    kept, kept_fill = fill(K, C.PIVOT_THRESHOLD)
    assert kept_fill < 1.1 * symbolic and fill(K, 1.0)[1] > 1.5 * symbolic
    b = np.ones(K.shape[0])
    assert np.abs(K @ kept.solve(b) - b).max() < 1e-10


# -- the assembled System by default from ASSEMBLED_FROM bars --------------------------------

def test_assembled_system_by_size_gives_the_graphs_residual(monkeypatch):
    from daetissue.dae import system as S
    scene = scene_from_dict(grid_scene(POROUS_TISSUE, STRETCH, 7, 6))
    graph = S.System(scene, assembled=False)
    monkeypatch.setattr(S, "ASSEMBLED_FROM", graph.nb + 1)
    assert not S.System(scene).assembled                    # below: the graph
    monkeypatch.setattr(S, "ASSEMBLED_FROM", graph.nb)
    assembled = S.System(scene)
    assert assembled.assembled
    rng = np.random.default_rng(2)
    y = 0.01 * rng.standard_normal(graph.n)
    yd = 0.01 * rng.standard_normal(graph.n)
    drive = np.array([0.2, 0.0, 0.0])
    # the same kernels (below CHUNK bars the graph's are expanded): equal to rounding
    r_a, r_g = assembled.residual(y, yd, drive), graph.residual(y, yd, drive)
    assert np.abs(r_a - r_g).max() <= 1e-14 * np.abs(r_g).max()
    J_a, J_g = assembled.jacobian(y, yd, drive, 7.0), graph.jacobian(y, yd, drive, 7.0)
    assert abs(J_a - J_g).max() <= 1e-14 * abs(J_g).max()
