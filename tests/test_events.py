"""Event-driven protocols: porosity switches as roots, force control, phases that end
on conditions."""

import json
import math

import numpy as np
import pytest

import daetissue
from daetissue import SceneError

from conftest import FIG_4_7, POROUS_BAR, POROUS_TISSUE, bar_scene, grid_scene

K, GAMMA = 1.3, 0.7
ACTIVE = {"type": "active", "k": K, "gamma": GAMMA}


def oscillating(end, amplitude=0.01):
    return dict(FIG_4_7, end=end, oscillation=dict(FIG_4_7["oscillation"],
                                                    amplitude=amplitude, end=end))


def test_hold_ends_when_the_force_has_fallen_to_half(tmp_path):
    strain = 0.3
    scene = daetissue.scene_from_dict(bar_scene(ACTIVE, {"phase": [
        {"value": strain, "until": {"force_below": 0.5, "relative": True}}],
        "end": 100.0}, {"every": 0.25}))
    result = daetissue.simulate(scene, rtol=1e-10, atol=1e-13, out=tmp_path)
    assert result.success, result.message
    # (3.37) with L1 = 1 + strain: sigma falls to half when exp(-gamma t) = L1/(L1 + 1)
    L1 = 1 + strain
    t_half = math.log((L1 + 1) / L1) / GAMMA
    t_end, kind, _, detail = result.events[0]
    assert kind == "phase" and "force_below 0.5 of its value at the phase start" in detail
    assert abs(t_end - t_half) / t_half < 1e-8
    assert result.t[-1] == t_end                       # the run ends where the phase does
    assert result.force[-1] == pytest.approx(0.5 * result.force[0], rel=1e-9)
    events = (tmp_path / "events.csv").read_text().splitlines()
    assert events[0] == "t,kind,bar,detail" and events[1].startswith(f"{t_end!r}"[:10])
    assert json.loads((tmp_path / "summary.json").read_text())["events"] == 1


def test_theta_scheme_locates_the_phase_end_to_its_order():
    scene = daetissue.scene_from_dict(bar_scene(ACTIVE, {"phase": [
        {"value": 0.3, "until": {"force_below": 0.5, "relative": True}}], "end": 100.0}))
    t_half = math.log(2.3 / 1.3) / GAMMA
    misses = []
    for dt in (0.02, 0.01):
        result = daetissue.simulate(scene, method="theta", dt=dt)
        assert result.force[-1] == pytest.approx(0.5 * result.force[0], rel=1e-10)
        misses.append(abs(result.events[0][0] - t_half))
    assert 3.5 < misses[0] / misses[1] < 4.5                  # second order in dt


def test_switch_times_match_a_brute_force_scan_of_s():
    scene = daetissue.scene_from_dict(bar_scene(POROUS_BAR, oscillating(20.0),
                                                {"every": 0.002}))
    scan = daetissue.simulate(scene, rtol=1e-11, atol=1e-14)
    s, t = scan.fields["s"][:, 0], scan.t
    side = s > 0
    crossings = []
    for i in np.flatnonzero(side[1:] != side[:-1]):
        if s[i] == 0:                                 # at rest, s = 0 exactly
            crossings.append(t[i])
            continue
        lo = max(i - 1, 0)
        window = slice(lo, lo + 4)                    # a cubic through four samples
        coef = np.polyfit(t[window] - t[i], s[window], 3)
        gap = t[i + 1] - t[i]
        roots = [r.real + t[i] for r in np.roots(coef)
                 if abs(r.imag) < 1e-12 and -1e-9 * gap <= r.real <= (1 + 1e-9) * gap]
        crossings.append(min(roots, key=lambda r: abs(r - t[i])))
    recorded = daetissue.simulate(scene.updated({"output.every": 0.5}), rtol=1e-10,
                                  atol=1e-13, switching="recorded")
    times = np.array([e[0] for e in recorded.events if e[1] == "switch"])
    # the first switch leaves the rest state (s = 0) at once: the scan sees it at t = 0
    assert times[0] < 1e-5 and recorded.events[0][3] == "c2_plus"
    assert len(times) == len(crossings) > 5
    assert np.abs(times[1:] - np.array(crossings[1:])).max() < 1e-7


@pytest.fixture(scope="module")
def fig_4_7_reference():
    """The Fig. 4.7 bar and its tight run, shared by the three treatments below: the
    reference does not depend on the treatment under test, and it is the most expensive
    of the runs (twice the steps of any).

    The stretch and 200 s of the oscillation, not the figure's 1000 s: on 1004 s each
    treatment's largest force error (1.35e-8) was at t = 4.9 s, and in no later 100 s
    window above 5.6e-9 (no drift), so 204 s gives the same maxima at a fifth of the
    cost, with about 300 switches."""
    scene = daetissue.scene_from_dict(bar_scene(POROUS_BAR, oscillating(204.0),
                                                {"every": 0.1}))
    return scene, daetissue.simulate(scene, rtol=1e-11, atol=1e-14)


@pytest.mark.parametrize("switching", ["continuous", "recorded", "exact"])
def test_fig_4_7_force_under_each_treatment(switching, fig_4_7_reference):
    scene, reference = fig_4_7_reference
    result = daetissue.simulate(scene, rtol=1e-9, atol=1e-12, switching=switching)
    assert result.success, result.message
    scale = np.abs(reference.force).max()
    assert np.abs(result.force - reference.force).max() < 1e-6 * scale
    switches = [e for e in result.events if e[1] == "switch"]
    assert (len(switches) > 100) == (switching != "continuous")


def test_exact_switching_uses_each_side_s_c2():
    scene = daetissue.scene_from_dict(bar_scene(POROUS_BAR, oscillating(30.0, 0.02),
                                                {"every": 0.05}))
    exact = daetissue.simulate(scene, rtol=1e-10, atol=1e-13, switching="exact")
    continuous = daetissue.simulate(scene, rtol=1e-10, atol=1e-13)
    # same physics: the modes held fixed between crossings reproduce the kinked law
    assert np.abs(exact.force - continuous.force).max() < 1e-7
    assert np.abs(exact.states["P"] - continuous.states["P"]).max() < 1e-9


def test_many_bars_switching_together_neither_stall_nor_miss():
    # every vertical bar of a uniform column switches at the same instant
    scene = daetissue.scene_from_dict(grid_scene(POROUS_TISSUE, oscillating(8.0, 0.02),
                                                 3, 8, {"every": 0.1}))
    result = daetissue.simulate(scene, rtol=1e-8, switching="recorded")
    assert result.success, result.message
    times = np.array([e[0] for e in result.events if e[1] == "switch"])
    bars = np.array([e[2] for e in result.events if e[1] == "switch"])
    assert len(times) > 50 and len(set(bars)) > 10
    theta = daetissue.simulate(scene, method="theta", dt=0.005)
    theta_switches = [e for e in theta.events if e[1] == "switch"]
    assert abs(len(theta_switches) - len(times)) <= 0.05 * len(times)


def test_creep_of_an_active_bar_matches_3_32():
    sigma0 = 0.2
    scene = daetissue.scene_from_dict(bar_scene(ACTIVE, {"force": [[0.0, sigma0]],
                                                         "end": 3.0}, {"every": 0.1}))
    for result in (daetissue.simulate(scene, rtol=1e-10, atol=1e-13),
                   daetissue.simulate(scene, method="theta", dt=0.001)):
        assert result.success, result.message
        strain = (sigma0 / K + 1) * np.exp(sigma0 * GAMMA * result.t / K) - 1
        tol = 1e-9 if result.method == "ida" else 1e-6
        assert np.abs(result.strain - strain).max() < tol
        assert np.abs(result.force - sigma0).max() < 1e-10
        L = np.exp(sigma0 * GAMMA * result.t / K)
        assert np.abs(result.states["L"][:, 0] - L).max() < tol


def test_creep_of_a_maxwell_bar_matches_3_34():
    sigma0, k, eta = 0.1, 1.0, 4.0
    scene = daetissue.scene_from_dict(bar_scene({"type": "maxwell", "k": k, "eta": eta},
                                                {"force": [[0.0, sigma0]], "end": 5.0},
                                                {"every": 0.1}))
    result = daetissue.simulate(scene, rtol=1e-10, atol=1e-13)
    assert result.success, result.message
    assert np.abs(result.strain - sigma0 / k * (1 + k / eta * result.t)).max() < 1e-9


def test_force_controlled_grid_keeps_global_equilibrium():
    scene = daetissue.scene_from_dict(grid_scene(POROUS_TISSUE, {
        "force": [[0.0, 0.0], [1.0, 0.4], [6.0, 0.4]], "end": 6.0}, 5, 5, {"every": 0.2}))
    result = daetissue.simulate(scene, rtol=1e-9, atol=1e-12)
    assert result.success, result.message
    expected = np.interp(result.t, [0.0, 1.0, 6.0], [0.0, 0.4, 0.4])
    assert np.abs(result.force - expected).max() < 1e-9
    assert np.abs(result.force + result.force_fixed).max() < 1e-9
    assert np.all(np.diff(result.strain[result.t > 1.0]) > 0)       # the tissue creeps


def test_phases_mix_strain_and_force_control():
    # stretch to 20%, hold the force reached there, release the force to zero
    scene = daetissue.scene_from_dict(bar_scene(ACTIVE, {"phase": [
        {"control": "strain", "rate": 0.2, "duration": 1.0},
        {"control": "force", "duration": 2.0},
        {"control": "force", "value": 0.0, "duration": 1.0}]}, {"every": 0.05}))
    result = daetissue.simulate(scene, rtol=1e-10, atol=1e-13)
    assert result.success, result.message
    at = lambda t: int(np.argmin(np.abs(result.t - t)))
    assert result.strain[at(1.0)] == pytest.approx(0.2, abs=1e-12)
    hold = (result.t > 1.0) & (result.t <= 3.0)
    assert np.abs(result.force[hold] - result.force[at(1.0)]).max() < 1e-9
    assert np.all(np.diff(result.strain[hold]) > 0)            # creep under the held force
    assert np.abs(result.force[result.t > 3.0]).max() < 1e-9


def test_condition_already_met_at_the_phase_start_is_refused():
    scene = daetissue.scene_from_dict(bar_scene(ACTIVE, {"phase": [
        {"rate": 0.1, "duration": 1.0},
        {"until": {"force_above": 0.01}}], "end": 5.0}))
    result = daetissue.simulate(scene)
    assert not result.success
    assert result.message.startswith(
        "protocol.phase[1]: the end condition force_above 0.01 (absolute) is already met "
        "at the phase start (t = 1, force = ")
    assert result.t[-1] == 1.0


def test_bad_phases_are_refused(write_scene):
    def refused(phases, expected, end=10.0):
        path = write_scene(bar_scene(ACTIVE, {"phase": phases, "end": end}))
        with pytest.raises(SceneError) as info:
            daetissue.load_scene(path)
        assert expected in str(info.value), str(info.value)

    refused([{"rate": 0.1}], "protocol.phase[0]: a phase needs a duration or an end "
                             "condition")
    refused([{"control": "force", "value": 1.0, "rate": -0.1,
              "until": {"force_above": 2.0}}],
            "protocol.phase[0].until: force_above 2 (absolute) can never be met: the force "
            "is prescribed with rate -0.1, so it never rises; the target has the wrong "
            "sign for the control")
    refused([{"until": {"force_below": 0.5, "strain_above": 0.1}}],
            "protocol.phase[0].until: give exactly one of force_above, force_below")
    refused([{"until": {"force_under": 0.5}}], "protocol.phase[0].until.force_under: "
                                               "unknown key")
    refused([{"control": "stress", "duration": 1.0}], "protocol.phase[0].control: "
                                                      "= 'stress'")
    refused([{"rate": 0.1, "target": 0.2, "duration": 1.0}],
            "protocol.phase[0]: give either a rate or a target, not both")
    path = write_scene(bar_scene(ACTIVE, {"phase": [{"until": {"force_below": 0.5}}]}))
    with pytest.raises(SceneError, match="protocol.end: missing: a phase that ends only "
                                         "on a condition"):
        daetissue.load_scene(path)
    path = write_scene(bar_scene(ACTIVE, {"strain": [[0.0, 0.0]], "force": [[0.0, 1.0]]}))
    with pytest.raises(SceneError, match="give exactly one of 'strain'"):
        daetissue.load_scene(path)


def test_theta_order_is_kept_across_switches_and_newton_does_not_chatter():
    scene = daetissue.scene_from_dict(bar_scene(POROUS_BAR, oscillating(64.0),
                                                {"every": 0.1}))
    reference = daetissue.simulate(scene, rtol=1e-12, atol=1e-15, switching="exact")
    assert len([e for e in reference.events if e[1] == "switch"]) > 50
    errors = []
    for dt in (0.02, 0.01, 0.005):
        result = daetissue.simulate(scene, method="theta", dt=dt)
        errors.append(np.abs(result.force - reference.force).max())
        # one Newton update and its check, or two: never a jump back and forth
        assert result.stats["max_newton_evals"] <= 3
        switches = [e for e in reference.events if e[1] == "switch"]
        assert result.stats["switches"] == pytest.approx(len(switches), abs=2)
    assert 3.6 < errors[0] / errors[1] < 4.4 and 3.6 < errors[1] / errors[2] < 4.4


def test_chattering_bar_is_frozen_to_its_side():
    from daetissue.solvers.theta import _freeze_chattering

    class Fake:
        modes = None
        def set_modes(self, modes):
            self.modes = modes.copy()
    fake, sides = Fake(), []
    for s in ([0.1, -0.2], [-0.1, -0.2], [0.1, -0.3]):    # bar 0 flips back, bar 1 stays
        fake.switch = np.array(s)
        frozen = _freeze_chattering(fake, sides, None if len(sides) == 0 else frozen)
    assert list(fake.modes) == [1.0, 0.0]


def test_exact_switching_with_superlu_mt_is_refused():
    scene = daetissue.load_scene("models/fluidisation_grid.toml")
    with pytest.raises(daetissue.DaetissueError,
                       match="linear_solver 'sparse' cannot be combined with switching "
                             "'exact': SuperLU_MT leaks memory at every restart"):
        daetissue.simulate(scene, switching="exact", linear_solver="sparse")


@pytest.mark.parametrize("sigma0", [0.01, 0.1])
def test_active_and_maxwell_creep_agree_for_small_loads_3_5_3(sigma0):
    # with gamma = k/eta the two models creep alike near t = 0 and for small sigma0/k:
    # (3.32) - (3.34) = (s + 1) exp(s gamma t) - 1 - s (1 + gamma t),  s = sigma0/k
    k, eta = 1.0, 4.0
    gamma = k / eta
    protocol = {"force": [[0.0, sigma0]], "end": 8.0}
    active = daetissue.simulate(daetissue.scene_from_dict(bar_scene(
        {"type": "active", "k": k, "gamma": gamma}, protocol, {"every": 0.2})),
        rtol=1e-10, atol=1e-13)
    maxwell = daetissue.simulate(daetissue.scene_from_dict(bar_scene(
        {"type": "maxwell", "k": k, "eta": eta}, protocol, {"every": 0.2})),
        rtol=1e-10, atol=1e-13)
    s, t = sigma0 / k, active.t
    difference = (s + 1) * np.exp(s * gamma * t) - 1 - s * (1 + gamma * t)
    assert np.abs((active.strain - maxwell.strain) - difference).max() < 1e-9
    # relative to the creep itself the difference is first order in the load:
    # s gamma t / (1 + gamma t) (1 + O(s gamma t)), below s to first order
    relative = np.abs(active.strain - maxwell.strain).max() / np.abs(maxwell.strain).max()
    assert relative < 2 * s
