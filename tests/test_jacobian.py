"""The iteration matrix IDA uses is the CasADi one, and it is the residual's derivative."""

import numpy as np
import pytest

import daetissue
from daetissue.dae.system import System
from daetissue.solvers import ida

from conftest import POROUS_TISSUE, grid_scene

PROTOCOL = {"strain": [[0.0, 0.0], [2.0, 0.1]], "end": 3.0}


@pytest.mark.parametrize("law", [POROUS_TISSUE, {"type": "active", "k": 2.0, "gamma": 0.3},
                                 {"type": "elastic", "k": 1.5}])
def test_casadi_iteration_matrix_matches_finite_differences(law):
    system = System(daetissue.scene_from_dict(grid_scene(law, PROTOCOL, 4, 3)))
    rng = np.random.default_rng(1)
    y = system.layout.initial_y()
    y[:system.n_x] += 0.05 * rng.standard_normal(system.n_x)
    y[system.n_x:] += 0.02 * rng.standard_normal(system.n - system.n_x)
    yd = 0.01 * rng.standard_normal(system.n)
    drive, cj = np.array([0.2, 0.0, 0.0]), 7.0
    J = system.jacobian(y, yd, drive, cj).toarray()
    h = 1e-6
    fd = np.empty_like(J)
    for k in range(system.n):
        e = np.zeros(system.n)
        e[k] = h
        fd[:, k] = (system.residual(y + e, yd + cj * e, drive)
                    - system.residual(y - e, yd - cj * e, drive)) / (2 * h)
    assert np.abs(J - fd).max() < 1e-7 * np.abs(J).max()
    # and the declared pattern holds every entry that is not zero
    assert np.all(np.abs(fd[J == 0]) < 1e-9)


def test_ida_uses_the_casadi_jacobian(monkeypatch):
    scene = daetissue.scene_from_dict(grid_scene(POROUS_TISSUE, PROTOCOL, 8, 8))
    calls = []
    original = System.__init__

    def counting_init(self, *args, **kwargs):
        original(self, *args, **kwargs)
        real = self.jacobian_eval.trigger

        def trigger():
            calls.append(1)
            real()
        self.jacobian_eval.trigger = trigger

    monkeypatch.setattr(System, "__init__", counting_init)
    calls.clear()
    result = daetissue.simulate(scene, rtol=1e-7, linear_solver="sparse")
    assert result.success
    assert result.stats["linear_solver"] == "sparse"        # SuperLU_MT with our jacfn
    # every Jacobian IDA counted came from our function (plus our own consistent
    # initialisation), and IDA did not fall back to difference quotients, which would
    # cost one residual per column group and evaluation
    assert result.jacobian_evals > 0
    assert len(calls) >= result.jacobian_evals
    assert result.residual_evals < 3 * result.steps


def test_compiled_kernels_give_the_virtual_machine_s_answers(monkeypatch):
    from daetissue.model import codegen

    scene = daetissue.scene_from_dict(grid_scene(POROUS_TISSUE, PROTOCOL, 10, 9))
    compiled = System(scene)
    assert compiled.nb >= codegen.CHUNK                # large enough to be compiled
    assert codegen._COMPILED, "no kernel was compiled (is gcc missing?)"
    monkeypatch.setenv("DAETISSUE_COMPILE", "0")
    machine = System(scene)
    rng = np.random.default_rng(2)
    y = 0.01 * rng.standard_normal(compiled.n)
    yd = 0.01 * rng.standard_normal(compiled.n)
    drive = np.array([0.3, 0.0, 0.0])
    assert np.array_equal(compiled.residual(y, yd, drive), machine.residual(y, yd, drive))
    a = compiled.jacobian(y, yd, drive, 3.0)
    b = machine.jacobian(y, yd, drive, 3.0)
    assert np.abs(a - b).max() <= 1e-15 * np.abs(b).max()
    assert np.array_equal(compiled.monitor(y, yd, drive), machine.monitor(y, yd, drive))


def test_step_counts_agree_with_and_without_root_functions():
    # "recorded" switching leaves IDA's steps as they are and counts them from the root
    # functions; "continuous" has none and counts them from the residual's calls
    from conftest import FIG_4_7, POROUS_BAR, bar_scene

    protocol = dict(FIG_4_7, end=40.0, oscillation=dict(FIG_4_7["oscillation"],
                                                         amplitude=0.01, end=40.0))
    for data in (bar_scene(POROUS_BAR, protocol, {"every": 0.1}),
                 grid_scene(POROUS_TISSUE, protocol, 4, 4, {"every": 0.5})):
        scene = daetissue.scene_from_dict(data)
        # both through scikit-sundae's IDA (the one with root functions)
        plain = daetissue.simulate(scene, rtol=1e-7, switching="continuous",
                                   engine="scikit-sundae")
        rooted = daetissue.simulate(scene, rtol=1e-7, switching="recorded")
        assert rooted.stats["switches"] > 10
        assert plain.residual_evals == rooted.residual_evals      # the same steps taken
        assert plain.steps == rooted.steps > 1000


@pytest.mark.parametrize("protocol", [PROTOCOL, {"force": [[0.0, 0.0], [1.0, 0.3]],
                                                 "end": 2.0}])
def test_condensed_solve_is_exact(protocol):
    from daetissue.dae.condensation import CondensedSolver

    system = System(daetissue.scene_from_dict(grid_scene(POROUS_TISSUE, protocol, 7, 6)))
    solver = CondensedSolver(system)
    rng = np.random.default_rng(4)
    y = 0.01 * rng.standard_normal(system.n)
    yd = 0.01 * rng.standard_normal(system.n)
    drive = np.array([0.2, 0.1, 1.0 if system.force_control else 0.0])
    solver.setup(y, yd, drive, 5.0)
    r = rng.standard_normal(system.n)
    d = solver.solve(r)
    J = system.jacobian(y, yd, drive, 5.0)
    assert np.abs(J @ d - r).max() < 1e-12 * np.abs(r).max()


def test_condensed_gmres_path_matches_the_direct_one():
    scene = daetissue.scene_from_dict(grid_scene(POROUS_TISSUE, {
        "strain": [[0.0, 0.0], [2.0, 0.1], [4.0, 0.0]], "end": 8.0}, 9, 9, {"every": 0.25}))
    direct = daetissue.simulate(scene, rtol=1e-9, atol=1e-12, linear_solver="sparse")
    condensed = daetissue.simulate(scene, rtol=1e-9, atol=1e-12, linear_solver="condensed")
    assert direct.success and condensed.success
    assert condensed.stats["linear_solver"] == "condensed"
    assert direct.stats["linear_solver"] == "sparse"
    scale = np.abs(direct.force).max()
    assert np.abs(condensed.force - direct.force).max() < 1e-7 * scale


def test_auto_linear_solver_follows_the_measured_crossover():
    from types import SimpleNamespace

    from daetissue.solvers.ida import DENSE_LIMIT, SPARSE_LIMIT, choose_linear_solver

    def pick(n, switching="continuous"):
        return choose_linear_solver(SimpleNamespace(n=n), "auto", switching)

    assert pick(2) == pick(DENSE_LIMIT) == "dense"
    assert pick(DENSE_LIMIT + 1) == pick(SPARSE_LIMIT) == "sparse"
    assert pick(SPARSE_LIMIT + 1) == pick(78406) == "condensed"
    # SuperLU_MT leaks at every re-initialisation: exact switching avoids it
    assert pick(646, "exact") == "condensed" and pick(2, "exact") == "dense"
    assert choose_linear_solver(SimpleNamespace(n=2), "sparse") == "sparse"
    with pytest.raises(ValueError, match="linear_solver 'lu': one of auto, dense"):
        choose_linear_solver(SimpleNamespace(n=2), "lu")


def test_small_systems_evaluate_expanded_with_the_virtual_machine_s_answers():
    """Below CHUNK bars the evaluators run CasADi's scalar expansion of each function
    (dae.system.expanded): the same residual and sensitivity residual as the MX graph;
    a graph CasADi cannot expand is kept."""
    from daetissue.dae.sensitivity import SensitivityGraph
    from daetissue.dae.system import expanded
    from daetissue.model import codegen

    small = System(daetissue.scene_from_dict(grid_scene(POROUS_TISSUE, PROTOCOL, 4, 4)))
    assert small.nb < codegen.CHUNK
    graph = SensitivityGraph(small, ["law.k", "law.gamma0"])
    assert graph.residual_eval.fn.is_a("SXFunction")
    assert small.residual_eval.fn.is_a("SXFunction")
    rng = np.random.default_rng(5)
    y, yd = (0.01 * rng.standard_normal(small.n) for _ in range(2))
    S, Sd = (rng.standard_normal((small.n, 2)) for _ in range(2))
    dd = rng.standard_normal((3, 2))
    drive = np.array([0.3, 0.0, 0.0])
    inputs = dict(y=y, yd=yd, drive=drive, S=S.T.ravel(), Sd=Sd.T.ravel(), dd=dd.T.ravel())
    for function, bound in ((small.f_residual, small.residual_eval),
                            (graph.f_residual, graph.residual_eval)):
        machine = codegen.BufferedFunction(function)           # the MX graph itself
        machine.set(mode=small.modes, p=small.params)
        names = set(machine.names) - {"mode", "p"}
        want = machine(**{k: inputs[k] for k in names})[0].copy()
        got = bound(**{k: inputs[k] for k in names})[0]
        assert np.abs(got - want).max() <= 1e-14 * np.abs(want).max()
    # a graph CasADi cannot expand (a linear solver node) is kept as it is
    import casadi as ca
    A, b = ca.MX.sym("A", 3, 3), ca.MX.sym("b", 3)
    solve = ca.Function("solve", [A, b], [ca.solve(A, b, "lapacklu")])
    assert expanded(solve) is solve
