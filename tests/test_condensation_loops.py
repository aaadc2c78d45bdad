"""The condensed solve's and product's compiled per-bar loops (dae/condensation_loops)
against the numpy path they replace -- the same operations in the same order, so the
same bits -- and IDA's "scaled" Jacobian-vector product (ida.JV_PRODUCT) against the
whole-matrix direct solver and a tight reference."""

import numpy as np
import pytest

import daetissue
from daetissue.dae import condensation as C
from daetissue.dae import condensation_loops
from daetissue.dae.system import System
from daetissue.scene import scene_from_dict
from daetissue.solvers import ida

from conftest import POROUS_TISSUE, grid_scene

STRETCH = {"strain": [[0.0, 0.0], [2.0, 0.1], [4.0, 0.0]], "end": 8.0}
FORCE = {"force": [[0.0, 0.0], [1.0, 0.3]], "end": 2.0}

needs_compiler = pytest.mark.skipif(condensation_loops.loops() is None,
                                    reason="no C compiler: the numpy path only")


def _solvers(protocol, drive, monkeypatch):
    """The same setup through the numpy path and the compiled loops."""
    system = System(scene_from_dict(grid_scene(POROUS_TISSUE, protocol, 7, 6)))
    rng = np.random.default_rng(3)
    y, yd = 0.01 * rng.standard_normal(system.n), 0.01 * rng.standard_normal(system.n)
    made = []
    for compiled in (False, True):
        monkeypatch.setattr(C, "COMPILED_LOOPS", compiled)
        solver = C.CondensedSolver(system)
        solver.setup(y, yd, np.array(drive), 20.0)
        made.append(solver)
    return system, made


@needs_compiler
@pytest.mark.parametrize("protocol, drive", [(STRETCH, [0.2, 0.0, 0.0]),
                                             (FORCE, [0.0, 0.1, 1.0])])
def test_compiled_loops_give_the_numpy_paths_bits(protocol, drive, monkeypatch):
    system, (numpy_path, compiled) = _solvers(protocol, drive, monkeypatch)
    assert numpy_path._loops is None and compiled._loops is not None
    rng = np.random.default_rng(7)
    for _ in range(3):
        r = rng.standard_normal(system.n)
        a, b = numpy_path.solve(r), compiled.solve(r)
        assert np.array_equal(a, b)
        for scale in (1.0, 0.8):
            a = numpy_path.product(r, np.empty(system.n), scale)
            b = compiled.product(r, np.empty(system.n), scale)
            assert np.array_equal(a, b)


@pytest.mark.parametrize("protocol, drive", [(STRETCH, [0.2, 0.0, 0.0]),
                                             (FORCE, [0.0, 0.1, 1.0])])
def test_scaled_product_is_the_scaled_matrix_and_solve_recognises_it(protocol, drive):
    system = System(scene_from_dict(grid_scene(POROUS_TISSUE, protocol, 7, 6)))
    solver = C.CondensedSolver(system)
    rng = np.random.default_rng(3)
    y, yd = 0.01 * rng.standard_normal(system.n), 0.01 * rng.standard_normal(system.n)
    solver.setup(y, yd, np.array(drive), 20.0)
    J = system.jacobian(y, yd, np.array(drive), 20.0)
    d = rng.standard_normal(system.n)
    scale = 0.5 * (1.0 + 26.0 / 20.0)            # IDA's cj moved from 20 to 26
    Pd = solver.product(d, np.empty(system.n), scale)
    assert np.abs(Pd - scale * (J @ d)).max() < 1e-12 * np.abs(J @ d).max()
    solves = solver.solves
    # (scale P)^-1 applied as P^-1: the Krylov vector d / scale, without a solve
    assert np.array_equal(solver.solve(Pd.copy()), d / scale)
    assert solver.solves == solves


def test_scaled_newton_runs_to_the_reference(monkeypatch):
    # a 7 x 6 porous grid through a stretch and release: the condensed path with the
    # scaled product (modified Newton, one solve per iteration) and the whole-matrix
    # direct solver both within their tolerance's reach of a tight reference
    scene = scene_from_dict(grid_scene(POROUS_TISSUE, STRETCH, 7, 6))
    reference = daetissue.simulate(scene, rtol=1e-10, atol=1e-13, linear_solver="sparse")
    scale = np.abs(reference.force).max()
    errors = {}
    for name, solver, jv in (("sparse", "sparse", "difference"),
                             ("scaled", "condensed", "scaled"),
                             ("divided", "condensed", "divided")):
        monkeypatch.setattr(ida, "JV_PRODUCT", jv)
        r = daetissue.simulate(scene, rtol=1e-6, linear_solver=solver)
        assert r.success
        errors[name] = np.abs(r.force - reference.force).max() / scale
        if solver == "condensed":
            # one preconditioner solve per Newton iteration, no difference quotients
            assert r.stats["preconditioner_solves"] <= r.residual_evals
    assert max(errors.values()) < 1e-5, errors


def test_the_memo_of_a_scaled_product_returns_what_each_product_says(monkeypatch):
    # "divided": P^-1 of the product, as a triangular solve gives it (so GMRES returns
    # the preconditioner's solve divided by the scale); "scaled": the argument over the
    # scale (GMRES returns the solve times the scale), not P^-1 of the product
    system, (_, compiled) = _solvers(STRETCH, [0.2, 0.0, 0.0], monkeypatch)
    d = np.random.default_rng(4).standard_normal(system.n)
    out = np.empty(system.n)
    compiled.product(d, out, 1.3, divided=True)
    recognised = compiled.solve(out.copy())
    compiled._memo = None                      # the same vector by the triangular solves
    solved = compiled.solve(out.copy())
    assert np.abs(recognised - solved).max() < 1e-9 * np.abs(solved).max()
    assert np.allclose(recognised, 1.3 * d, rtol=1e-12, atol=0)
    compiled.product(d, out, 1.3)
    assert np.array_equal(compiled.solve(out.copy()), d / 1.3)


def test_without_compilation_the_numpy_path(monkeypatch):
    monkeypatch.setenv("DAETISSUE_COMPILE", "0")
    assert condensation_loops.loops() is None
    system = System(scene_from_dict(grid_scene(POROUS_TISSUE, STRETCH, 4, 4)))
    assert C.CondensedSolver(system)._loops is None


@needs_compiler
def test_compiled_loops_write_strided_outputs_through_a_copy(monkeypatch):
    system, (numpy_path, compiled) = _solvers(STRETCH, [0.2, 0.0, 0.0], monkeypatch)
    r = np.random.default_rng(9).standard_normal(system.n)
    wide = np.zeros((system.n, 2))
    compiled.solve(r, wide[:, 1])                 # a strided view: written through
    assert np.array_equal(wide[:, 1], numpy_path.solve(r)) and not wide[:, 0].any()
    compiled.product(r[::-1], wide[:, 0], 1.3)    # a strided argument and output
    assert np.array_equal(wide[:, 0], numpy_path.product(r[::-1].copy(),
                                                         np.empty(system.n), 1.3))
