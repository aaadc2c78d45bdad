"""Issue 18, 21 Dec evening: the condensed solve's products, the preconditioner's own
matrix, and the linear probe's reused factor, force gradient and drive column -- each
against an independent computation (the full iteration matrix, CasADi's Jacobian of
the whole tissue, a fresh factorisation)."""

import casadi as ca
import numpy as np
import pytest

from daetissue.analysis import linear_probe as LP
from daetissue.dae import condensation as C
from daetissue.dae.system import System
from daetissue.model.codegen import mapped
from daetissue.scene import scene_from_dict

from conftest import POROUS_TISSUE, grid_scene

STRETCH = {"strain": [[0.0, 0.0], [2.0, 0.1], [4.0, 0.0]], "end": 8.0}
FORCE = {"force": [[0.0, 0.0], [1.0, 0.3]], "end": 2.0}


def _system(protocol, nx=7, ny=6):
    return System(scene_from_dict(grid_scene(POROUS_TISSUE, protocol, nx, ny)))


def _state(system, seed=3):
    """A state off rest: positions, resting lengths and porosities all moved."""
    rng = np.random.default_rng(seed)
    y = 0.01 * rng.standard_normal(system.n)
    return y, 0.01 * rng.standard_normal(system.n)


@pytest.mark.parametrize("protocol, drive", [(STRETCH, [0.2, 0.0, 0.0]),
                                             (FORCE, [0.0, 0.1, 1.0])])
def test_product_is_the_iteration_matrix_and_solve_recognises_it(protocol, drive):
    system = _system(protocol)
    solver = C.CondensedSolver(system)
    y, yd = _state(system)
    drive = np.array(drive)
    solver.setup(y, yd, drive, 20.0)          # first setup: the factor is of this Kc
    J = system.jacobian(y, yd, drive, 20.0)
    d = np.random.default_rng(5).standard_normal(system.n)
    Pd = solver.product(d, np.empty(system.n))
    assert np.abs(Pd - J @ d).max() < 1e-12 * np.abs(J @ d).max()
    solves = solver.solves
    assert np.array_equal(solver.solve(Pd.copy()), d)       # P^-1 (P d): d, no solve
    assert (solver.solves, solver.recognised) == (solves, 1)
    r = np.random.default_rng(6).standard_normal(system.n)
    x = solver.solve(r, np.empty(system.n))                 # anything else: solved
    assert solver.solves == solves + 1
    assert np.abs(J @ x - r).max() < 1e-12 * np.abs(r).max()


def _casadi_force_gradient(system, y, yd, drive):
    s = system
    G, _ = mapped(s.bar.residual, s.nb, s.broadcast, compiled=False)(*s.bar_args)
    force = s.reaction(G)
    f = s.function("force_gradient", [ca.densify(ca.jacobian(force, s.sym["y"])),
                                      ca.densify(ca.jacobian(force, s.sym["drive"]))])
    dy, dd = f(y, yd, drive, s.modes, s.params)
    return np.array(dy).ravel(), float(np.array(dd).ravel()[0])


@pytest.mark.parametrize("protocol, drive", [(STRETCH, [0.2, 0.0, 0.0]),
                                             (FORCE, [0.05, 0.1, 0.0])])
def test_force_gradient_and_drive_column_from_the_blocks(protocol, drive):
    system = _system(protocol)
    probe = LP.LinearProbe(system)
    y, yd = _state(system)
    drive = np.array(drive)
    K, Gz, Rx, _ = system.blocks(y, yd, drive, 0.0)
    dy, du = probe.force_gradient(K, Gz)
    dy_ref, du_ref = _casadi_force_gradient(system, y, yd, drive)
    scale = np.abs(dy_ref).max()
    assert scale > 0 and np.abs(dy - dy_ref).max() < 1e-12 * scale
    assert abs(du - du_ref) < 1e-12 * scale
    column = probe.drive_column(K, Rx, drive[2])
    reference = system.drive_jacobian(y, yd, drive)[:, 0]
    assert np.abs(column - reference).max() < 1e-12 * np.abs(reference).max()


def test_probe_reuses_its_factor_and_refines_to_the_fresh_solve():
    system = _system(STRETCH, 8, 7)
    y, yd = _state(system)
    drive = np.array([0.2, 0.0, 0.0])
    probe = LP.LinearProbe(system)
    G1 = probe.modulus(y, yd, drive, 0.75)[0]
    # a nearby state (as the next probe time's): the kept factor, refined
    y2 = y + 1e-4 * np.random.default_rng(8).standard_normal(system.n)
    G2 = probe.modulus(y2, yd, drive, 0.75)[0]
    assert (probe.factorisations, probe.refinements) == (1, 1)
    fresh = LP.LinearProbe(system).modulus(y2, yd, drive, 0.75)[0]
    assert abs(G2 - fresh) < 1e-11 * abs(fresh) and abs(G2 - G1) > 1e-8 * abs(G1)
    # another frequency moves the matrix by more than PROBE_REUSE_TOL: factorised
    probe.modulus(y2, yd, drive, 3.0)
    assert (probe.factorisations, probe.refinements) == (2, 1)


def test_probe_factorises_when_refinement_does_not_converge(monkeypatch):
    system = _system(STRETCH)
    y, yd = _state(system)
    drive = np.array([0.2, 0.0, 0.0])
    monkeypatch.setattr(LP, "PROBE_REUSE_TOL", 10.0)        # any matrix "close"
    monkeypatch.setattr(LP, "PROBE_REFINEMENTS", 1)
    probe = LP.LinearProbe(system)
    probe.modulus(y, yd, drive, 0.75)
    G = probe.modulus(y, yd, drive, 30.0)[0]                # far: refinement fails
    assert (probe.factorisations, probe.refinements) == (2, 0)
    fresh = LP.LinearProbe(system).modulus(y, yd, drive, 30.0)[0]
    assert abs(G - fresh) < 1e-12 * abs(fresh)


def test_scale_study_solve_part_quick(tmp_path):
    # the study's "solve" part: today's products against the code before, which must
    # give the same solve (to rounding) on the quick grid
    import csv
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "studies"))
    import scale
    scale.main(["--quick", "--out", str(tmp_path), "--parts", "solve"])
    rows = list(csv.DictReader(open(tmp_path / "scale_solve_quick.csv")))
    assert {r["code"] for r in rows} == {"before", "today"}
    assert all(float(r["difference"]) < 1e-14 and float(r["cpu_ms"]) > 0 for r in rows)
