"""IDA through CasADi's IDAS plugin (daetissue.solvers.casadi_ida): the same answers as
the closed forms and as scikit-sundae's IDA, the same failures, and a refusal in one
line where it cannot run."""

import numpy as np
import pytest

import daetissue
from daetissue.errors import DaetissueError
from daetissue.solvers.casadi_ida import choose_engine
from daetissue.dae.system import System

from conftest import POROUS_BAR, bar_scene, grid_scene
from test_closed_forms import active_ramp_hold

FIG_4_7 = {"strain": [[0.0, 0.0], [2.0, 0.1], [4.0, 0.0]], "end": 12.0,
           "oscillation": {"amplitude": 0.001, "frequency": 0.75, "start": 4.0,
                           "end": 12.0}}


def test_active_ramp_and_hold_match_3_36_and_3_37_through_idas():
    k, gamma, c, t_ramp = 1.3, 0.7, 0.3, 1.0
    scene = daetissue.scene_from_dict(bar_scene(
        {"type": "active", "k": k, "gamma": gamma},
        {"strain": [[0.0, 0.0], [t_ramp, c * t_ramp]], "end": 6.0}, {"every": 0.05}))
    result = daetissue.simulate(scene, rtol=1e-9, atol=1e-12, engine="casadi")
    assert result.success, result.message
    assert result.stats["engine"] == "casadi"
    exact = active_ramp_hold(k, gamma, c, t_ramp, result.t)
    positive = result.t > 0
    rel = np.abs(result.force[positive] - exact[positive]) / np.abs(exact[positive])
    assert rel[result.t[positive] <= t_ramp].max() < 1e-8       # (3.36)
    assert rel[result.t[positive] > t_ramp].max() < 2e-7        # (3.37)


def test_maxwell_hold_relaxes_as_3_38_through_idas():
    # a step held: sigma = k eps0 exp(-k t / eta) after the 1 ms ramp (3.38)
    k, eta, eps0, ramp = 2.0, 3.0, 0.05, 1e-3
    scene = daetissue.scene_from_dict(bar_scene(
        {"type": "maxwell", "k": k, "eta": eta},
        {"strain": [[0.0, 0.0], [ramp, eps0]], "end": 5.0}, {"every": 0.1}))
    result = daetissue.simulate(scene, rtol=1e-10, atol=1e-13, engine="casadi")
    assert result.success, result.message
    hold = result.t >= 0.1
    # the state left by the ramp: ev(ramp) from the ramp's own closed form
    rate = eps0 / ramp
    tau = eta / k
    ev_ramp = rate * (ramp - tau * (1 - np.exp(-ramp / tau)))
    exact = k * (eps0 - ev_ramp) * np.exp(-(result.t[hold] - ramp) / tau)
    assert np.abs(result.force[hold] - exact).max() / exact.max() < 1e-7


def test_the_engines_agree_on_a_porous_tissue_with_free_positions():
    scene = daetissue.scene_from_dict(grid_scene(POROUS_BAR, FIG_4_7, nx=3, ny=3,
                                                 output={"every": 0.25}))
    a = daetissue.simulate(scene, rtol=1e-10, atol=1e-13, engine="casadi",
                           keep_state=True)
    b = daetissue.simulate(scene, rtol=1e-10, atol=1e-13, engine="scikit-sundae",
                           keep_state=True)
    assert a.success and b.success
    assert (a.stats["engine"], b.stats["engine"]) == ("casadi", "scikit-sundae")
    assert System(scene).n_x > 0
    scale = np.abs(b.force).max()
    assert np.abs(a.force - b.force).max() / scale < 1e-7
    for name in ("L", "P"):
        assert np.abs(a.states[name] - b.states[name]).max() < 1e-8
    # the rates handed on (positions' from the time derivative of the force balance)
    (ya, yda, _), (yb, ydb, _) = a.final_state, b.final_state
    assert np.abs(ya - yb).max() < 1e-8
    assert np.abs(yda - ydb).max() / np.abs(ydb).max() < 1e-6


def test_creep_under_force_control_matches_3_32_through_idas():
    # the driven end an algebraic unknown with the force-control row (model.md 3)
    k, gamma, sigma0 = 1.0, 0.5, 0.2
    scene = daetissue.scene_from_dict(bar_scene({"type": "active", "k": k, "gamma": gamma},
                                                {"force": [[0.0, sigma0]], "end": 3.0},
                                                {"every": 0.1}))
    result = daetissue.simulate(scene, rtol=1e-10, atol=1e-13, engine="casadi")
    assert result.success, result.message
    assert result.stats["engine_fallbacks"] == 0
    strain = (sigma0 / k + 1) * np.exp(sigma0 * gamma * result.t / k) - 1
    assert np.abs(result.strain - strain).max() < 1e-9
    assert np.abs(result.force - sigma0).max() < 1e-10


def test_a_force_ramp_from_rest_on_a_tissue_runs_through_idas():
    scene = daetissue.scene_from_dict(grid_scene(POROUS_BAR, {
        "force": [[0.0, 0.0], [1.0, 0.4], [6.0, 0.4]], "end": 6.0}, 4, 4, {"every": 0.2}))
    a = daetissue.simulate(scene, rtol=1e-9, atol=1e-12, engine="casadi")
    b = daetissue.simulate(scene, rtol=1e-9, atol=1e-12, engine="scikit-sundae")
    assert a.stats["engine_fallbacks"] == 0
    expected = np.interp(a.t, [0.0, 1.0, 6.0], [0.0, 0.4, 0.4])
    assert np.abs(a.force - expected).max() < 1e-9
    assert np.abs(a.strain - b.strain).max() < 1e-8 * np.abs(b.strain).max()


def test_a_failure_of_idas_is_said_by_the_fallback_alone(capfd):
    scene = daetissue.scene_from_dict(bar_scene(POROUS_BAR, {
        "strain": [[0.0, 0.0], [2.0, 0.1]], "end": 4.0}, {"every": 1.0}))
    a = daetissue.simulate(scene, max_steps=3, engine="casadi")
    b = daetissue.simulate(scene, max_steps=3, engine="scikit-sundae")
    assert not a.success and a.stats["engine_fallbacks"] == 1
    assert a.message == b.message and a.t_failed == b.t_failed
    assert "more than max_steps = 3 steps between two output times" in a.message
    # what SUNDIALS' C code printed where IDAS failed is not left on either stream
    said = capfd.readouterr()
    assert "mxstep" not in said.out + said.err


def test_leaving_the_domain_is_located_and_said_as_without_the_engine():
    law = dict(POROUS_BAR, c2_plus=0.5)
    scene = daetissue.scene_from_dict(bar_scene(law, {"strain": [[0.0, 0.0], [1.0, 0.5]],
                                                      "end": 40.0}, {"every": 0.5}))
    a = daetissue.simulate(scene, rtol=1e-9, atol=1e-12, engine="casadi")
    b = daetissue.simulate(scene, rtol=1e-9, atol=1e-12, engine="scikit-sundae")
    assert not a.success and not b.success
    assert "porosity P <= P0 (1 + c1)/c1" in a.message
    # the segment is integrated again by scikit-sundae's IDA from its start, which
    # locates the exit: the same time, the same rows kept
    assert a.t_failed == pytest.approx(b.t_failed, rel=1e-6)
    assert np.array_equal(a.t, b.t)
    assert a.stats["engine_fallbacks"] == 1


@pytest.mark.parametrize("options, reason", [
    ({"switching": "recorded"},
     "engine 'casadi': switching 'recorded' needs root functions (scikit-sundae's IDA); "
     "use engine 'auto' or 'scikit-sundae'"),
    ({"profile": True},
     "engine 'casadi': profile times the Python callbacks, which this engine does not "
     "call; use engine 'auto' or 'scikit-sundae'"),
    ({"sensitivities": ["law.k"], "sensitivity_method": "staggered"},
     "engine 'casadi': staggered sensitivities follow scikit-sundae's IDA step by step; "
     "use engine 'auto' or 'scikit-sundae'"),
    ({"linear_solver": "dense"},
     "engine 'casadi': linear_solver 'dense' is scikit-sundae's; this engine factorises "
     "with CasADi's own; use engine 'auto' or 'scikit-sundae'"),
])
def test_what_the_engine_cannot_run_is_refused_in_one_line(options, reason):
    scene = daetissue.scene_from_dict(bar_scene(POROUS_BAR, FIG_4_7))
    with pytest.raises(DaetissueError) as caught:
        daetissue.simulate(scene, engine="casadi", **options)
    assert str(caught.value) == reason


def test_auto_takes_the_engine_for_small_runs_only():
    bar = daetissue.scene_from_dict(bar_scene(POROUS_BAR, FIG_4_7))
    grid = daetissue.scene_from_dict(grid_scene(POROUS_BAR, FIG_4_7, nx=10, ny=10))
    auto = {"engine": "auto", "switching": "continuous", "linear_solver": "auto"}
    assert choose_engine(System(bar), auto) == "casadi"
    assert choose_engine(System(bar), auto, profile=True) == "scikit-sundae"
    assert choose_engine(System(bar), dict(auto, switching="exact")) == "scikit-sundae"
    assert choose_engine(System(grid), auto) == "scikit-sundae"       # 646 unknowns
    small = daetissue.scene_from_dict(grid_scene(POROUS_BAR, FIG_4_7, nx=3, ny=3))
    assert choose_engine(System(small), auto) == "scikit-sundae"      # 30 unknowns
    elastic = daetissue.scene_from_dict(grid_scene({"type": "elastic", "k": 1.0},
                                                   FIG_4_7, nx=3, ny=3))
    assert choose_engine(System(elastic), auto) == "scikit-sundae"    # no states
    with pytest.raises(DaetissueError, match="243 bars: from 128 bars on"):
        choose_engine(System(grid), dict(auto, engine="casadi"))


def test_a_scene_names_a_wrong_engine(write_scene):
    path = write_scene(bar_scene(POROUS_BAR, FIG_4_7, solver={"engine": "fast"}))
    with pytest.raises(daetissue.errors.SceneError) as caught:
        daetissue.load_scene(path)
    assert "solver.engine" in str(caught.value) and "'fast'" in str(caught.value)


def test_the_command_line_takes_the_engine_and_refuses_it_in_one_line(write_scene,
                                                                      tmp_path, capsys):
    from daetissue.apps.cli import main
    import json

    scene = write_scene(bar_scene(POROUS_BAR, FIG_4_7))
    out = tmp_path / "run"
    assert main(["run", str(scene), "--out", str(out), "--quiet", "--engine",
                 "scikit-sundae"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert (summary["engine"], summary["options"]["engine"]) == ("scikit-sundae",
                                                                 "scikit-sundae")
    capsys.readouterr()
    never = tmp_path / "never"
    assert main(["run", str(scene), "--out", str(never), "--engine", "casadi",
                 "--switching", "exact"]) == 2
    err = capsys.readouterr().err
    assert err == ("daetissue: error: engine 'casadi': switching 'exact' needs root "
                   "functions (scikit-sundae's IDA); use engine 'auto' or "
                   "'scikit-sundae'\n")
    assert not never.exists()
