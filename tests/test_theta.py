"""The theta-scheme: its order, its condensation, and its agreement with IDA."""

import json

import numpy as np
import pytest

import daetissue
from daetissue.dae.consistent import equilibrate
from daetissue.dae.system import System
from daetissue.apps.cli import main
from daetissue.solvers.theta import ThetaSystem

from conftest import POROUS_TISSUE, bar_scene, grid_scene
from test_closed_forms import active_ramp_hold

K, GAMMA, RATE, T_RAMP = 1.3, 0.7, 0.3, 1.0
RAMP_HOLD = bar_scene({"type": "active", "k": K, "gamma": GAMMA},
                      {"strain": [[0.0, 0.0], [T_RAMP, RATE * T_RAMP]], "end": 3.0},
                      {"every": 0.1})


@pytest.mark.parametrize("theta, order", [(1.0, 1.0), (0.5, 2.0)])
def test_order_of_convergence_on_the_active_ramp_and_hold(theta, order):
    scene = daetissue.scene_from_dict(RAMP_HOLD)
    steps = np.array([0.1, 0.05, 0.025, 0.0125, 0.00625])
    errors = []
    for dt in steps:
        result = daetissue.simulate(scene, method="theta", dt=dt, theta=theta)
        assert result.success, result.message
        exact = active_ramp_hold(K, GAMMA, RATE, T_RAMP, result.t)
        errors.append(np.abs(result.force - exact).max())
    slope = np.polyfit(np.log(steps), np.log(errors), 1)[0]
    assert abs(slope - order) < 0.05, (slope, errors)


def test_steps_land_on_breakpoints_and_output_times():
    # dt = 0.3 divides neither the output interval nor the time of the ramp's end
    scene = daetissue.scene_from_dict(bar_scene(
        {"type": "active", "k": K, "gamma": GAMMA},
        {"strain": [[0.0, 0.0], [T_RAMP, RATE * T_RAMP]], "end": 2.0}, {"every": 1.0}))
    result = daetissue.simulate(scene, method="theta", dt=0.3, theta=0.5)
    assert np.array_equal(result.t, [0.0, 1.0, 2.0])
    # 0.3, 0.6, 0.9, 1.0 (shortened onto the kink), then 1.3, 1.6, 1.9, 2.0
    assert result.steps == 8
    assert result.strain[1] == RATE * T_RAMP


def test_condensed_and_full_newton_give_the_same_iterates():
    scene = daetissue.scene_from_dict(grid_scene(POROUS_TISSUE, {
        "strain": [[0.0, 0.0], [2.0, 0.1]], "end": 2.0}, 5, 4))
    system = System(scene)
    ts = ThetaSystem(system)
    seg = scene.protocol.segments()[0]
    drive = system.drive_of(seg)
    y0 = equilibrate(system, system.layout.initial_y(), drive.at(1.0), t=1.0)
    # a state off the rest state, so that the porosity and length blocks are coupled
    y0[system.n_x:] += 0.01 * np.random.default_rng(3).standard_normal(system.n - system.n_x)
    drive0, drive1 = drive.at(1.0), drive.at(1.2)
    y_cond, y_full = y0.copy(), y0.copy()
    for _ in range(5):
        d_cond, *_ = ts.condensed_update(y_cond, y0, drive1, drive0, 0.2, 0.5)
        d_full, *_ = ts.full_update(y_full, y0, drive1, drive0, 0.2, 0.5)
        y_cond += d_cond
        y_full += d_full
        assert np.abs(y_cond - y_full).max() < 1e-12
    F_x, F_z, _ = ts.full(y_cond, y0, drive1, drive0, 0.2, 0.5)
    assert max(np.abs(F_x).max(), np.abs(F_z).max()) < 1e-13    # converged, quadratically


def test_theta_and_ida_answer_for_each_other_on_the_porous_grid():
    # the stretch (0-4 s) and 3 oscillation cycles: the force's and L's largest errors
    # are in the stretch (t = 2.9, 3.0 s), P's in the cycles that follow; to 24 s the
    # ratios asserted below were the same to 1e-3, at 2.5 times the cost
    scene = daetissue.load_scene("models/fluidisation_grid.toml").updated(
        {"protocol.end": 8.0, "protocol.oscillation.end": 8.0, "output.every": 0.1})
    ida = daetissue.simulate(scene, rtol=1e-10, atol=1e-13)
    coarse = daetissue.simulate(scene, method="theta", dt=0.01, theta=0.5)
    fine = daetissue.simulate(scene, method="theta", dt=0.005, theta=0.5)
    assert ida.success and coarse.success and fine.success
    for field in ("force", "L", "P"):
        get = (lambda r: r.force) if field == "force" else (lambda r, f=field: r.states[f])
        coarse_error = np.abs(get(coarse) - get(ida)).max()
        fine_error = np.abs(get(fine) - get(ida)).max()
        # Richardson: the order-2 scheme's own estimate of its error at dt
        estimate = 4 / 3 * np.abs(get(coarse) - get(fine)).max()
        assert coarse_error <= 1.05 * estimate, field
        assert 3.6 < coarse_error / fine_error < 4.4, field


STIFF = {"type": "porous", "k": 1.0, "gamma0": 50.0, "c1": 0.05, "c2_plus": 20.0,
         "c2_minus": 1.0, "c3": 10.0, "P0": 1.0}


def test_newton_failure_is_reported_and_earlier_rows_are_kept(tmp_path):
    scene = daetissue.scene_from_dict(grid_scene(
        STIFF, {"strain": [[0.0, 0.0], [0.5, 0.5]], "end": 1.0}, 4, 4, {"every": 0.25}))
    assert daetissue.simulate(scene, method="theta", dt=0.1).success
    result = daetissue.simulate(scene, method="theta", dt=0.25, out=tmp_path)
    assert not result.success
    assert result.message.startswith("theta-scheme Newton failed in the step "
                                     "t = 0.25 -> 0.5 (dt = 0.25, theta = 0.5): no "
                                     "convergence in 25 iterations (residuals ")
    assert "a smaller dt may converge" in result.message
    assert list(result.t) == [0.0, 0.25]
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "failed" and summary["t_failed"] == 0.25
    assert len((tmp_path / "series.csv").read_text().splitlines()) == 3


def test_compare_command_prints_differences_and_draws_them(write_scene, tmp_path, capsys):
    scene = write_scene(RAMP_HOLD)
    assert main(["compare", str(scene), "--dt", "0.01", "--rtol", "1e-9", "--out",
                 str(tmp_path), "--quiet"]) == 0
    text = capsys.readouterr().out
    assert "max |theta - IDA|" in text and "force" in text and "\nL " in text
    diff = json.loads((tmp_path / "compare.json").read_text())
    assert diff["force"]["max"] < 1e-6 and diff["force"]["rms"] <= diff["force"]["max"]
    assert (tmp_path / "compare.png").stat().st_size > 10_000
    assert (tmp_path / "ida" / "series.csv").exists()
