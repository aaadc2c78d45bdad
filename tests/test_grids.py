"""Tissues: global equilibrium, convergence in the tolerance, and what the system holds."""

import numpy as np

import daetissue
from daetissue.dae.system import System

from conftest import POROUS_TISSUE, bar_scene, grid_scene

STRETCH = {"strain": [[0.0, 0.0], [2.0, 0.1], [4.0, 0.0]], "end": 10.0,
           "oscillation": {"amplitude": 0.01, "frequency": 0.75, "start": 4.0, "end": 10.0}}


def test_reactions_on_fixed_and_driven_sides_balance_at_every_output():
    scene = daetissue.scene_from_dict(grid_scene(POROUS_TISSUE, STRETCH, 6, 6,
                                                 {"every": 0.1}))
    result = daetissue.simulate(scene, rtol=1e-8, atol=1e-11)
    assert result.success, result.message
    peak = np.abs(result.force).max()
    assert peak > 0.1
    # the free nodes are in equilibrium, so what the driven side feels the fixed side
    # feels with the opposite sign
    assert np.abs(result.force + result.force_fixed).max() < 1e-7 * peak


def test_grid_solution_converges_with_the_tolerance():
    scene = daetissue.scene_from_dict(grid_scene(POROUS_TISSUE, STRETCH, 6, 6,
                                                 {"every": 0.1}))
    loose = daetissue.simulate(scene, rtol=1e-6, atol=1e-9)
    tight = daetissue.simulate(scene, rtol=1e-10, atol=1e-13)
    assert loose.success and tight.success
    scale = np.abs(tight.force).max()
    assert np.abs(loose.force - tight.force).max() < 1e-5 * scale
    assert np.abs(loose.states["P"] - tight.states["P"]).max() < 1e-5


def test_system_holds_only_the_states_the_scene_needs():
    elastic = daetissue.scene_from_dict(grid_scene({"type": "elastic", "k": 1.0},
                                                   STRETCH, 5, 4))
    s = System(elastic)
    assert s.nz == 0 and s.n == (5 * 4 - 2 * 5) * 2          # only free positions

    bar = daetissue.scene_from_dict(bar_scene(POROUS_TISSUE, STRETCH))
    s = System(bar)
    assert s.n_x == 0 and s.n == 2                            # L and P of one bar

    porous = daetissue.scene_from_dict(grid_scene(POROUS_TISSUE, STRETCH, 5, 4))
    s = System(porous)
    # the horizontal bars of the fixed bottom row and the driven top row move rigidly
    rigid = 2 * (5 - 1)
    assert s.nb == porous.geometry.n_bars - rigid
    assert s.n == s.layout.n_free + 2 * s.nb
    result = daetissue.simulate(porous.updated({"protocol.end": 5.0,
                                                "protocol.oscillation": None}))
    bottom = [b for b, (i, j) in enumerate(porous.geometry.bars) if i < 5 and j < 5]
    assert np.all(result.states["P"][:, bottom] == 1.0)
    assert np.all(result.states["L"][:, bottom] == 1.0)


def test_scene_without_unknowns_is_the_protocol_itself():
    scene = daetissue.scene_from_dict(bar_scene({"type": "elastic", "k": 2.5}, STRETCH,
                                                {"every": 0.25}))
    assert System(scene).n == 0
    result = daetissue.simulate(scene)
    assert result.success and result.steps == 0
    assert np.allclose(result.force, 2.5 * result.strain, rtol=1e-13, atol=1e-15)


def test_output_times_do_not_repeat_the_end():
    # 50 * 0.20000000000000004 rounds to just past 10: it is the end, once
    scene = daetissue.scene_from_dict(bar_scene({"type": "elastic", "k": 1.0},
                                                {"strain": [[0.0, 0.0]], "end": 10.0},
                                                {"every": 0.20000000000000004}))
    times = scene.output_times
    assert len(times) == 51 and times[-1] == 10.0 and np.all(np.diff(times) > 0.1)
