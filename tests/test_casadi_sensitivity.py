"""Sensitivities through CasADi's IDAS (solvers/casadi_sensitivity.py): against closed
forms, against scikit-sundae's augmented DAE (another assembly of the same equations:
our compiled tangent kernels under IDA) and finite differences, the fallback, the rule."""

import numpy as np
import pytest

import daetissue
from daetissue.dae.system import System
from daetissue.errors import DaetissueError
from daetissue.solvers.casadi_ida import AUTO_LIMIT, choose_engine

from conftest import FIG_4_7, POROUS_BAR, POROUS_TISSUE, bar_scene, grid_scene
from test_sensitivity import check_against_differences, relative_error

ENGINES = ("casadi", "scikit-sundae")
SIX = ["law.k", "law.gamma0", "law.c1", "law.c2_plus", "law.c2_minus", "law.c3"]
SHORT = dict(FIG_4_7, end=8.0, oscillation=dict(FIG_4_7["oscillation"], end=8.0,
                                                amplitude=0.01))
TIGHT = {"rtol": 1e-10, "atol": 1e-13}


@pytest.mark.parametrize("engine", ENGINES)
def test_creep_of_a_maxwell_bar_under_force_control(engine):
    # a Maxwell bar under a constant force F: ev = F t / eta whatever k, and
    # d(ev)/d(eta) = -F t / eta^2 -- the drive in its force slot (F_target)
    F, eta = 0.2, 2.1
    scene = daetissue.scene_from_dict(bar_scene(
        {"type": "maxwell", "k": 1.3, "eta": eta},
        {"phase": [{"control": "force", "value": F, "duration": 4.0}], "end": 4.0},
        {"every": 0.05}))
    r = daetissue.simulate(scene, sensitivities=["law.k", "law.eta"], engine=engine,
                           **TIGHT)
    assert r.success, r.message
    s = r.sensitivities
    assert np.abs(s["law.eta"]["mean_ev"] + F * r.t / eta**2).max() < 1e-8 * F
    assert np.abs(s["law.k"]["mean_ev"]).max() < 1e-10
    assert (r.stats.get("engine") == "casadi") == (engine == "casadi")


@pytest.mark.parametrize("engine", ENGINES)
def test_the_amplitude_of_a_linear_law_has_the_force_as_its_sensitivity(engine):
    # linear in the strain: d(force)/d(amplitude) = force, through d(drive)/dp
    scene = daetissue.scene_from_dict(bar_scene(
        {"type": "maxwell", "k": 1.3, "eta": 2.1},
        {"strain": [[0.0, 0.0], [1.0, 0.1], [3.0, -0.05]], "end": 5.0}, {"every": 0.05}))
    r = daetissue.simulate(scene, sensitivities=["protocol.amplitude", "law.k"],
                           engine=engine, **TIGHT)
    assert r.success, r.message
    assert relative_error(r.sensitivities["protocol.amplitude"]["force"], r.force) < 1e-8


def test_both_engines_give_the_porous_bars_six_sensitivities():
    # at rtol 1e-9, against the converged sensitivities (CasADi's engine in the error
    # test at rtol 1e-12): in the error test each within ~2e-8 (bound 1e-7); out of it
    # the sensitivities' error is not controlled (2e-5 on c2_plus here, by either
    # engine: docs/sensitivities.md), and the two engines, on the same steps, agree
    scene = daetissue.scene_from_dict(bar_scene(POROUS_BAR, SHORT, {"every": 0.05}))
    ref = daetissue.simulate(scene, sensitivities=SIX, engine="casadi", rtol=1e-12,
                             atol=1e-15, sensitivity_error_test=True).sensitivities
    out = []
    for error_test in (True, False):
        runs = [daetissue.simulate(scene, sensitivities=SIX, engine=engine, rtol=1e-9,
                                   atol=1e-12, sensitivity_error_test=error_test)
                for engine in ENGINES]
        assert all(r.success for r in runs)
        out.append([r.sensitivities for r in runs])
    for got in out[0]:
        for name in SIX:
            assert relative_error(got[name]["force"], ref[name]["force"]) < 1e-7, name
        for state in ("mean_L", "mean_P"):      # (the porosity's sensitivity to k is 0)
            scale = max(np.abs(ref[name][state]).max() for name in SIX)
            for name in SIX:
                assert np.abs(got[name][state] - ref[name][state]).max() < 1e-7 * scale
    a, b = out[1]
    for name in SIX:
        assert relative_error(a[name]["force"], b[name]["force"]) < 1e-6, name


def test_a_small_porous_tissue_against_finite_differences():
    # a 2 x 2 grid (6 unknowns), two sensitivities out of the error test (the default);
    # the differences' runs by scikit-sundae's dense path
    scene_of = lambda law: daetissue.scene_from_dict(grid_scene(law, SHORT, nx=2, ny=2,
                                                                output={"every": 0.1}))
    names = ["law.k", "law.c1"]
    r = daetissue.simulate(scene_of(POROUS_TISSUE), sensitivities=names, rtol=1e-9,
                           atol=1e-12)
    assert r.success and r.stats["engine"] == "casadi"
    check_against_differences(scene_of, POROUS_TISSUE, names, r)


def test_leaving_the_domain_falls_back_and_is_said_as_without_the_engine():
    law = dict(POROUS_BAR, c2_plus=0.5)
    scene = daetissue.scene_from_dict(bar_scene(law, {"strain": [[0.0, 0.0], [1.0, 0.5]],
                                                      "end": 40.0}, {"every": 0.5}))
    a, b = (daetissue.simulate(scene, sensitivities=["law.k"], engine=engine, rtol=1e-9,
                               atol=1e-12) for engine in ENGINES)
    assert not a.success and a.stats["engine_fallbacks"] == 1
    assert a.message == b.message and a.t_failed == pytest.approx(b.t_failed, rel=1e-6)
    assert np.array_equal(a.t, b.t)
    kept = np.isfinite(b.sensitivities["law.k"]["force"])
    assert relative_error(a.sensitivities["law.k"]["force"][kept],
                    b.sensitivities["law.k"]["force"][kept]) < 1e-6


def test_auto_takes_the_engine_for_sensitivities_where_it_takes_it_for_plain_runs():
    auto = {"engine": "auto", "switching": "continuous", "linear_solver": "auto"}
    bar = System(daetissue.scene_from_dict(bar_scene(POROUS_BAR, FIG_4_7)))
    small = System(daetissue.scene_from_dict(grid_scene(POROUS_TISSUE, FIG_4_7, nx=2, ny=2)))
    grid = System(daetissue.scene_from_dict(grid_scene(POROUS_TISSUE, FIG_4_7, nx=3, ny=3)))
    assert small.n <= AUTO_LIMIT < grid.n
    assert choose_engine(bar, auto, sensitivities=SIX) == "casadi"
    assert choose_engine(small, auto, sensitivities=SIX[:2]) == "casadi"
    assert choose_engine(grid, auto, sensitivities=SIX[:1]) == "scikit-sundae"
    assert choose_engine(bar, auto, sensitivities=SIX,
                         sensitivity_method="staggered") == "scikit-sundae"
    # asked for, it runs a grid's sensitivities (fewer than 128 bars) ...
    assert choose_engine(grid, dict(auto, engine="casadi"), sensitivities=SIX) == "casadi"
    # ... but not staggered ones
    with pytest.raises(DaetissueError, match="staggered sensitivities follow"):
        choose_engine(bar, dict(auto, engine="casadi"), sensitivities=SIX,
                      sensitivity_method="staggered")
