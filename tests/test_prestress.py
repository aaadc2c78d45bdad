"""A scene may start from the last state of an earlier run (prestress, Fig. 4.10)."""

import numpy as np
import pytest

import daetissue
from daetissue import SceneError

from conftest import POROUS_TISSUE, grid_scene


def test_a_run_continued_from_its_fields_is_the_long_run(write_scene, tmp_path):
    stretch = {"strain": [[0.0, 0.0], [1.0, 0.1]], "end": 3.0}
    first = tmp_path / "first"
    daetissue.simulate(daetissue.scene_from_dict(grid_scene(POROUS_TISSUE, stretch, 5, 4,
                                                            {"every": 0.1})),
                       rtol=1e-10, atol=1e-13, out=first)
    # the second run holds the stretch the first one ended at: its driven nodes start
    # where the first left them and its strain is counted from there
    data = grid_scene(POROUS_TISSUE, {"strain": [[0.0, 0.0]], "end": 2.0}, 5, 4,
                      {"every": 0.1})
    data["initial"] = "first/fields.npz"
    second = daetissue.simulate(daetissue.load_scene(write_scene(data)), rtol=1e-10,
                                atol=1e-13)
    long = daetissue.simulate(daetissue.scene_from_dict(grid_scene(
        POROUS_TISSUE, dict(stretch, end=5.0), 5, 4, {"every": 0.1})), rtol=1e-10,
        atol=1e-13)
    assert second.success, second.message
    later = long.t >= 3.0 - 1e-12
    assert np.abs(second.force - long.force[later]).max() < 1e-8
    assert np.abs(second.states["P"] - long.states["P"][later]).max() < 1e-9
    assert np.abs(second.x - long.x[later]).max() < 1e-9
    assert second.states["P"][0].max() > 1.0                  # it did start prestressed


def test_initial_state_must_fit_the_scene(write_scene, tmp_path):
    run = tmp_path / "small"
    daetissue.simulate(daetissue.scene_from_dict(grid_scene(
        POROUS_TISSUE, {"strain": [[0.0, 0.0], [1.0, 0.1]]}, 4, 4)), out=run)
    data = grid_scene(POROUS_TISSUE, {"strain": [[0.0, 0.0]], "end": 1.0}, 5, 4)
    data["initial"] = "small/fields.npz"
    with pytest.raises(SceneError, match=r"initial: 'small/fields.npz' holds 16 nodes in "
                                         r"2D; the geometry has 20 nodes in 2D"):
        daetissue.load_scene(write_scene(data))
    data = grid_scene({"type": "maxwell", "k": 1.0, "eta": 2.0},
                      {"strain": [[0.0, 0.0]], "end": 1.0}, 4, 4)
    data["initial"] = "small/fields.npz"
    with pytest.raises(SceneError, match=r"has no state 'ev' \(the maxwell law needs ev\)"):
        daetissue.load_scene(write_scene(data))
    data["initial"] = "nowhere/fields.npz"
    with pytest.raises(SceneError, match=r"initial: = 'nowhere/fields.npz': no such file"):
        daetissue.load_scene(write_scene(data))
