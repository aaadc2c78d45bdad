"""The consistent start's large-system path (dae/consistent.py, LARGE_POSITIONS): the
symmetric ordering, the factor kept across Newton iterations and refined in the rate
solve give the consistent state of the small systems' path (a fresh COLAMD LU per
solve) to rounding, on a small grid with the threshold lowered -- with SuperLU's
factors and, where MKL loads, PARDISO's (condensation.PARDISO_FROM lowered)."""

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from daetissue.dae import condensation
from daetissue.dae import consistent as C
from daetissue.dae.system import System
from daetissue.scene import scene_from_dict

from conftest import POROUS_TISSUE, grid_scene

STRETCH = {"strain": [[0.0, 0.0], [2.0, 0.1], [4.0, 0.0]], "end": 8.0}
FORCE = {"force": [[0.0, 0.0], [1.0, 0.3]], "end": 2.0}


def _start(system, t):
    """The first segment's drive and a state near rest with the states moved."""
    drive = system.drive_of(system.scene.protocol.segments()[0])
    rng = np.random.default_rng(7)
    y = system.layout.initial_y()
    y[system.n_x:] += 1e-3 * rng.standard_normal(system.n - system.n_x)
    return drive, y


needs_mkl = pytest.mark.skipif(condensation.mkl() is None,
                               reason="no mkl wheel (PARDISO) installed")
FACTORS = [False, pytest.param(True, marks=needs_mkl)]      # PARDISO's on the large path


def _consistent_both_ways(protocol, t, monkeypatch, pardiso):
    monkeypatch.setattr(condensation, "PARDISO_FROM", 1 if pardiso else 10 ** 9)
    system = System(scene_from_dict(grid_scene(POROUS_TISSUE, protocol, 7, 6)))
    drive, y0 = _start(system, t)
    vector, rate = drive.at(t), drive.rate(t)
    nx = system.n_x
    monkeypatch.setattr(C, "LARGE_POSITIONS", 10 ** 9)         # the small systems' path
    y_old, kept_old = C.equilibrium(system, y0, vector, t)
    yd_old = C.rates(system, y_old, vector, rate)
    monkeypatch.setattr(C, "LARGE_POSITIONS", 1)                # the large systems' path
    y_new, kept = C.equilibrium(system, y0, vector, t)
    assert kept_old is None and kept is not None
    # PARDISO's factor under displacement control (K symmetric positive definite)
    if not system.force_control:
        assert isinstance(kept.lu, condensation._Pardiso) == pardiso
    # both in equilibrium to EQUILIBRIUM_TOL, at the same positions to Newton's accuracy
    scale = np.abs(system.params).max()
    for y in (y_old, y_new):
        assert np.abs(system.residual(y, np.zeros(system.n), vector)[:nx]).max() <= \
            C.EQUILIBRIUM_TOL * scale
    assert np.abs(y_new - y_old).max() < 1e-10
    # the rates at the same state, with the kept factor (of an earlier Newton iterate)
    # refined: the small path's to rounding, and they satisfy the time derivative of
    # equilibrium K xdot = -(dF/dz zdot + dF/du udot) to rounding
    yd_new = C.rates(system, y_old, vector, rate, kept)
    assert np.abs(yd_new - yd_old).max() < 1e-13 * np.abs(yd_old).max()
    J0 = system.jacobian(y_old, yd_new, vector, 0.0).tocsc()
    rhs = J0[:nx, nx:] @ yd_new[nx:] + system.drive_jacobian(y_old, yd_new, vector)[:nx] @ rate
    K = J0[:nx, :nx]
    assert np.abs(K @ yd_new[:nx] + rhs).max() < 1e-14 * (abs(K) @ np.abs(yd_new[:nx])).max()


@pytest.mark.parametrize("pardiso", FACTORS)
def test_large_path_gives_the_same_consistent_state_under_displacement(monkeypatch, pardiso):
    _consistent_both_ways(STRETCH, 1.0, monkeypatch, pardiso)


@pytest.mark.parametrize("pardiso", FACTORS)
def test_large_path_gives_the_same_consistent_state_under_force(monkeypatch, pardiso):
    _consistent_both_ways(FORCE, 0.5, monkeypatch, pardiso)


def _stiffness(drive_u):
    """The positions' stiffness of the 7 x 6 grid at rest with the top moved by
    ``drive_u`` (CSC)."""
    system = System(scene_from_dict(grid_scene(POROUS_TISSUE, STRETCH, 7, 6)))
    nx = system.n_x
    J = system.jacobian(np.zeros(system.n), np.zeros(system.n),
                        np.array([drive_u, 0.0, 0.0]), 0.0)
    return J[:nx, :nx].tocsc()


@needs_mkl
def test_pardiso_factor_keeps_its_order_and_solves_as_superlu(monkeypatch):
    monkeypatch.setattr(C, "LARGE_POSITIONS", 1)
    monkeypatch.setattr(condensation, "PARDISO_FROM", 1)
    monkeypatch.setattr(C, "_ORDERS", {})
    K = _stiffness(0.2)                                  # stretched: positive definite
    b = np.random.default_rng(5).standard_normal(K.shape[0])
    exact = spla.splu(K).solve(b)
    first = C._factorise(K)
    assert isinstance(first, condensation._Pardiso) and first.dtype == np.float64
    assert first.iparm[condensation.PARDISO_ORDER_PARM] == condensation.PARDISO_ORDER_OUT
    order = first.perm.copy()
    assert np.array_equal(np.sort(order), np.arange(K.shape[0]))   # METIS's permutation
    second = C._factorise(K * 1.5)                       # the same pattern: the kept order
    assert second.iparm[condensation.PARDISO_ORDER_PARM] == condensation.PARDISO_ORDER_IN
    assert np.array_equal(second.perm, order)
    for factor, scale in ((first, 1.0), (second, 1.5)):
        x = factor.solve(b)
        assert np.abs(scale * x - exact).max() < 1e-13 * np.abs(exact).max()
    # both factors alive at once: each its own handle
    assert np.abs(first.solve(b) - exact).max() < 1e-13 * np.abs(exact).max()


@needs_mkl
def test_pardiso_refusal_falls_back_to_superlu(monkeypatch):
    # the top pushed down by 0.3 (6% compression): the compressed bars' negative
    # geometric stiffness makes K symmetric but indefinite, which PARDISO's Cholesky
    # refuses; SuperLU pivots
    monkeypatch.setattr(C, "LARGE_POSITIONS", 1)
    monkeypatch.setattr(condensation, "PARDISO_FROM", 1)
    K = _stiffness(-0.3)
    assert np.linalg.eigvalsh(K.toarray())[0] < -0.05 and C._symmetric(K)
    factor = C._factorise(K)
    assert not isinstance(factor, condensation._Pardiso)
    b = np.ones(K.shape[0])
    assert np.abs(K @ factor.solve(b) - b).max() < 1e-12


def test_kept_factor_refines_to_a_fresh_solve_and_refactorises_when_far(monkeypatch):
    monkeypatch.setattr(C, "LARGE_POSITIONS", 1)
    rng = np.random.default_rng(3)
    n = 60
    A = sp.random(n, n, density=0.1, random_state=4) + 10 * sp.eye(n)
    A = (A + A.T).tocsc()
    b = rng.standard_normal(n)
    exact = spla.splu(A).solve(b)
    near = (A + 1e-4 * sp.eye(n)).tocsc()           # the factor of a close matrix
    kept = C._Kept(near)
    factor = kept.lu
    x = kept.solve(A, b)
    assert kept.lu is factor                         # refined, not refactorised
    assert np.abs(x - exact).max() < 1e-13 * np.abs(exact).max()
    far = (A + 50 * sp.eye(n)).tocsc()             # refinement cannot contract
    kept = C._Kept(far)
    factor = kept.lu
    x = kept.solve(A, b)
    assert kept.lu is not factor                     # factorised afresh
    assert np.abs(x - exact).max() < 1e-13 * np.abs(exact).max()


def test_segment_start_in_equilibrium_solves_the_rates_with_the_given_factor(monkeypatch):
    # a remodelling change re-equilibrates, then asks for the consistent state at the
    # same y: no Newton iteration there, so the rates use the equilibrium's factor
    # (refined) instead of factorising K again -- and equal the fresh solve's
    system = System(scene_from_dict(grid_scene(POROUS_TISSUE, STRETCH, 7, 6)))
    drive, y0 = _start(system, 1.0)
    vector = drive.at(1.0)
    monkeypatch.setattr(C, "LARGE_POSITIONS", 1)
    y_eq, kept = C.equilibrium(system, y0, vector, 1.0)
    fresh = C.rates(system, y_eq, vector, drive.rate(1.0))
    factorisations = []
    factorise = C._factorise
    monkeypatch.setattr(C, "_factorise", lambda K: factorisations.append(1) or factorise(K))
    y, yd = C.at_segment_start(system, y_eq, drive, 1.0, kept)
    assert factorisations == []
    assert np.array_equal(y, y_eq)
    assert np.abs(yd - fresh).max() < 1e-13 * np.abs(fresh).max()
    y, yd = C.at_segment_start(system, y_eq, drive, 1.0)         # without: factorised
    assert factorisations == [1]
