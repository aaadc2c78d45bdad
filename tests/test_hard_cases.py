"""Hard cases: each ends in stable, correct behaviour or a clear, specific diagnosis."""

import json
import math

import numpy as np
import pytest

import daetissue

from conftest import POROUS_BAR, POROUS_TISSUE, bar_scene, grid_scene


def hold(L1, k, gamma, t):
    """(3.37): an active branch held at L1 = 1 + strain from rest."""
    q = np.exp(-gamma * t)
    return k * (L1 - 1) * q / (L1 - (L1 - 1) * q)


def test_rates_spanning_four_decades_in_one_bar():
    gammas = (1e-3, 1e-1, 10.0)
    law = {"type": "generalized", "k_spring": 0.1,
           "branch": [{"type": "active", "k": 1.0, "gamma": g} for g in gammas]}
    scene = daetissue.scene_from_dict(bar_scene(law, {"strain": [[0.0, 0.2]], "end": 3000.0},
                                                {"times": list(np.geomspace(1e-3, 3000, 60))}))
    result = daetissue.simulate(scene, rtol=1e-9, atol=1e-12)
    assert result.success, result.message
    exact = 0.1 * 0.2 + sum(hold(1.2, 1.0, g, result.t) for g in gammas)
    assert np.abs(result.force - exact).max() < 1e-8
    # the adaptive steps follow the time scales: a few hundred steps for 3000 s,
    # where a fixed step resolving the fast branch (0.01 s) would need 3e5
    assert result.steps < 2000


def test_exponential_softening_in_a_network_is_diagnosed(tmp_path):
    law = {"type": "maxwell", "k": 1.0, "eta": 40.0, "alpha": 100.0}
    scene = daetissue.scene_from_dict(grid_scene(law, {"strain": [[0.0, 0.0], [1.0, 0.3]],
                                                       "end": 3.0}, 6, 6, {"every": 0.05}))
    result = daetissue.simulate(scene, rtol=1e-8, out=tmp_path)
    assert not result.success
    m = result.message
    assert m.startswith("IDA failed at t = 0.15") and "(status -4)" in m
    assert "the equilibrium Jacobian is nearly singular at t = 0.15" in m
    assert "the DAE is leaving index 1" in m
    assert "bar(s) have non-positive effective stiffness (softened past their stress " \
           "peak): " in m
    # the bars named did soften: their stiffness at the last output is negative
    named = [int(b) for b in m.rsplit(": ", 1)[1].split(", ")]
    stiffness = result.fields["effective_stiffness"][-1]
    assert np.all(stiffness[named] < 0.05)
    assert json.loads((tmp_path / "summary.json").read_text())["status"] == "failed"
    assert len(result.t) == 4                    # t = 0, 0.05, 0.1, 0.15 kept


def test_theta_scheme_reports_the_same_softening():
    law = {"type": "maxwell", "k": 1.0, "eta": 40.0, "alpha": 100.0}
    scene = daetissue.scene_from_dict(grid_scene(law, {"strain": [[0.0, 0.0], [1.0, 0.3]],
                                                       "end": 3.0}, 6, 6, {"every": 0.05}))
    result = daetissue.simulate(scene, method="theta", dt=0.01)
    assert not result.success
    assert "theta-scheme Newton failed in the step t = 0.1" in result.message


def test_large_stretch_and_compression_of_a_tissue():
    scene = daetissue.scene_from_dict(grid_scene(POROUS_TISSUE | {"c1": 0.0},
                                                 {"strain": [[0.0, 0.0], [2.0, 1.0],
                                                             [4.0, -0.5], [6.0, 0.0]],
                                                  "end": 8.0}, 5, 5, {"every": 0.1}))
    result = daetissue.simulate(scene, rtol=1e-8)
    assert result.success, result.message
    assert result.strain.max() == pytest.approx(1.0) and result.strain.min() == -0.5
    assert np.abs(result.force + result.force_fixed).max() < 1e-7 * np.abs(result.force).max()
    compressed = result.fields["tension"][np.argmin(result.strain)]
    assert compressed.min() < 0                  # bars in compression push
    assert result.fields["length"].min() > 0.3


def test_ten_thousand_oscillation_cycles():
    f = 10.0
    scene = daetissue.scene_from_dict(bar_scene(
        {"type": "active", "k": 1.0, "gamma": 2.0},
        {"strain": [[0.0, 0.0]], "end": 1000.0,
         "oscillation": {"amplitude": 1e-3, "frequency": f, "start": 0.0, "end": 1000.0}},
        {"every": 10.0}, {"max_steps": 5000}))
    result = daetissue.simulate(scene, rtol=1e-6)
    assert result.success, result.message
    assert result.steps > 10000 * 20             # every cycle resolved
    # the force follows the closed form (3.39) at the last output
    w = 2 * math.pi * f
    G1, G2 = w**2 / (w**2 + 4.0), 2.0 * w / (w**2 + 4.0)
    t = result.t[-1]
    expected = 1e-3 * (G1 * math.sin(w * t) + G2 * math.cos(w * t))
    assert result.force[-1] == pytest.approx(expected, abs=2e-6)


def test_tolerances_at_the_extremes():
    scene = daetissue.scene_from_dict(grid_scene(POROUS_TISSUE, {
        "strain": [[0.0, 0.0], [2.0, 0.1], [4.0, 0.0]], "end": 10.0}, 4, 4, {"every": 0.5}))
    runs = {rtol: daetissue.simulate(scene, rtol=rtol, atol=rtol * 1e-3)
            for rtol in (1e-2, 1e-8, 1e-10, 1e-12)}
    assert all(r.success for r in runs.values()), [r.message for r in runs.values()]
    scale = np.abs(runs[1e-12].force).max()
    gap = lambda a, b: np.abs(runs[a].force - runs[b].force).max() / scale
    # at the tight end the solution still converges: each hundredfold tightening
    # moves it less than the one before
    assert gap(1e-12, 1e-10) < gap(1e-10, 1e-8) < 1e-6
    # at the loose end it is coarse, not wrong
    assert gap(1e-2, 1e-12) < 3e-2


def test_convergence_failure_keeps_the_rows_and_gives_a_hint(tmp_path):
    law = {"type": "maxwell", "k": 1.0, "eta": 40.0, "alpha": 100.0}
    scene = daetissue.scene_from_dict(grid_scene(law, {"strain": [[0.0, 0.0], [1.0, 0.3]],
                                                       "end": 3.0}, 4, 4, {"every": 0.02}))
    result = daetissue.simulate(scene, out=tmp_path)
    assert not result.success and "Newton (corrector) failures" in result.message
    rows = np.loadtxt(tmp_path / "series.csv", delimiter=",", skiprows=1)
    assert rows.shape[0] == len(result.t) > 3
    assert rows[-1, 0] <= result.t_failed
