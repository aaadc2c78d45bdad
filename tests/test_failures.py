"""Runs that cannot go on stop with a message naming the bar and the time, and keep
everything computed so far."""

import json

import numpy as np
import pytest

import daetissue
from daetissue.dae.system import System

from conftest import POROUS_BAR, bar_scene


def test_porosity_leaving_its_range_stops_at_the_crossing(tmp_path):
    # a 50% stretch held: P heads for P0 (L/L0)^c3 ~ 7, far above P0 (1 + c1)/c1
    law = dict(POROUS_BAR, c2_plus=0.5)
    scene = daetissue.scene_from_dict(bar_scene(law, {"strain": [[0.0, 0.0], [1.0, 0.5]],
                                                      "end": 40.0}, {"every": 0.5}))
    result = daetissue.simulate(scene, rtol=1e-9, atol=1e-12, out=tmp_path)
    assert not result.success and result.status == "failed"
    assert "bar 0 (nodes 0-1) left the admissible domain at t = " in result.message
    assert "porosity P <= P0 (1 + c1)/c1" in result.message
    p_max = 1.0 * (1 + 2.02) / 2.02
    p_at_stop = float(result.message.split("P = ")[1].rstrip(")"))
    assert p_at_stop == pytest.approx(p_max, abs=1e-6)
    # the rows before the crossing are kept, in memory and on disk
    assert result.t_failed > result.t[-1] > 1.0
    assert np.all(result.states["P"][:, 0] < p_max)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["status"] == "failed" and summary["t_failed"] == result.t_failed
    rows = (tmp_path / "series.csv").read_text().strip().splitlines()
    assert len(rows) == 1 + len(result.t)


def test_bar_driven_towards_zero_length_is_stopped():
    scene = daetissue.scene_from_dict(bar_scene(
        {"type": "elastic", "k": 1.0}, {"strain": [[0.0, 0.0], [1.0, -0.99999]]}))
    # an elastic bar has no states: the system is empty; give it one with an active law
    scene = scene.updated({"law": {"type": "active", "k": 1.0, "gamma": 0.1}})
    result = daetissue.simulate(scene, rtol=1e-8)
    assert not result.success
    assert "bar length l/L0 > 0.001 no longer holds" in result.message
    t_stop = float(result.message.split("at t = ")[1].split(":")[0])
    # l/L0 = 1 - 0.99999 t reaches 0.001 at t = 0.999/0.99999
    assert t_stop == pytest.approx(0.999 / 0.99999, rel=1e-7)


def test_non_finite_residual_names_the_bar_and_time(monkeypatch):
    scene = daetissue.scene_from_dict(bar_scene(POROUS_BAR, {"strain": [[0.0, 0.0],
                                                                       [2.0, 0.1]]}))
    original = System.__init__

    def poisoned(self, *args, **kwargs):
        original(self, *args, **kwargs)
        bound = self.residual_eval
        real = bound.trigger

        def trigger():
            real()
            if bound.input("drive")[0] > 0.05:          # strain above 5%: t > 1 s
                bound.outputs[0][1] = np.nan       # row 1: the porosity of bar 0
        bound.trigger = trigger

    monkeypatch.setattr(System, "__init__", poisoned)
    # the check is scikit-sundae's residual callback's (CasADi's IDAS does not call it)
    result = daetissue.simulate(scene, engine="scikit-sundae")
    assert not result.success
    assert result.message.startswith("non-finite residual at t = 1")
    assert "in bar 0 (nodes 0-1), state P" in result.message


def test_too_many_steps_is_a_message_with_a_hint():
    scene = daetissue.scene_from_dict(bar_scene(POROUS_BAR, {
        "strain": [[0.0, 0.0]], "end": 100.0,
        "oscillation": {"amplitude": 0.05, "frequency": 2.0, "start": 0.0, "end": 100.0}},
        {"every": 50.0}))
    result = daetissue.simulate(scene, max_steps=200)
    assert not result.success
    assert "IDA failed at t = " in result.message
    assert "more than max_steps = 200 steps between two output times" in result.message
    assert result.t[0] == 0.0


def test_chunked_outputs_agree_with_one_step_per_output(monkeypatch):
    # without root functions the outputs come from solve() over chunks of output times,
    # each chunk re-initialising IDA; a failure in a chunk is replayed step by step
    import daetissue.solvers.ida as ida

    law = dict(POROUS_BAR, c2_plus=0.5)
    scene = daetissue.scene_from_dict(bar_scene(law, {"strain": [[0.0, 0.0], [1.0, 0.5]],
                                                      "end": 40.0}, {"every": 0.1}))
    runs = {}
    for chunk in (1, 7):                   # 1: every output by step()
        monkeypatch.setattr(ida, "SOLVE_CHUNK", chunk)
        runs[chunk] = daetissue.simulate(scene, rtol=1e-9, atol=1e-12,
                                         engine="scikit-sundae")
    one, seven = runs[1], runs[7]
    assert not one.success and not seven.success
    assert seven.t_failed == pytest.approx(one.t_failed, rel=1e-8)
    np.testing.assert_array_equal(seven.t, one.t)           # the same rows kept
    scale = np.abs(one.force).max()
    assert np.abs(seven.force - one.force).max() < 1e-7 * scale
