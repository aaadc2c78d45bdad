"""The theta-scheme's sensitivities (its discrete steps differentiated, issue 14):
they converge to IDA's as dt shrinks, at the scheme's order, measured here from two
steps; and ``daetissue compare --sensitivity`` reports both."""

import json

import numpy as np
import pytest

import daetissue
from daetissue.apps.cli import main

from conftest import FIG_4_7, POROUS_BAR, POROUS_TISSUE, bar_scene, grid_scene

BAR_PROTOCOL = dict(FIG_4_7, end=6.0, oscillation=dict(FIG_4_7["oscillation"], end=6.0,
                                                        amplitude=0.01))
CREEP = {"phase": [{"control": "force", "value": 0.02, "duration": 1.0},
                   {"control": "strain", "duration": 1.0}]}


def observed_orders(scene, names, theta, steps, keys=("force",)):
    """log2 of the ratio of the errors (max over the run, relative to the reference's
    max) of theta-scheme sensitivities at dt and dt/2, against IDA's at rtol 1e-11."""
    ref = daetissue.simulate(scene, rtol=1e-11, atol=1e-14, sensitivities=names,
                             sensitivity_error_test=True)
    assert ref.success, ref.message
    errors = []
    for dt in steps:
        r = daetissue.simulate(scene, method="theta", theta=theta, dt=dt,
                               sensitivities=names)
        assert r.success, r.message
        errors.append([np.abs(r.sensitivities[n][k] - ref.sensitivities[n][k]).max()
                       / np.abs(ref.sensitivities[n][k]).max()
                       for n in names for k in keys])
    errors = np.array(errors)
    return np.log2(errors[0] / errors[1]), errors


@pytest.mark.parametrize("theta, order", [(1.0, 1.0), (0.5, 2.0)])
def test_porous_bar_theta_sensitivities_converge_at_the_schemes_order(theta, order):
    scene = daetissue.scene_from_dict(bar_scene(POROUS_BAR, BAR_PROTOCOL, {"every": 0.1}))
    orders, errors = observed_orders(scene, ["law.k", "law.gamma0", "law.c2_plus"],
                                     theta, (0.02, 0.01))
    assert np.all(np.abs(orders - order) < 0.1), orders
    assert errors.max() < (2e-2 if theta == 1.0 else 2e-4)    # and they are close


def test_force_controlled_grid_theta_sensitivities_converge_at_second_order():
    # positions, the force-control row, a phase continuing from the value left
    scene = daetissue.scene_from_dict(grid_scene(POROUS_TISSUE, CREEP, nx=3, ny=3))
    orders, _ = observed_orders(scene, ["law.k", "law.gamma0", "law.c1"], 0.5,
                                (0.02, 0.01), keys=("force", "mean_P"))
    assert np.all(np.abs(orders - 2.0) < 0.1), orders


def test_compare_shows_both_sensitivities(tmp_path, write_scene):
    path = write_scene(bar_scene(POROUS_BAR, {"strain": [[0, 0], [1, 0.05]], "end": 1.0},
                                 {"every": 0.1}))
    out = tmp_path / "cmp"
    code = main(["compare", str(path), "--out", str(out), "--dt", "0.02", "--quiet",
                 "--sensitivity", "law.k", "--sensitivity", "law.gamma0"])
    assert code == 0
    diff = json.loads((out / "compare.json").read_text())["sensitivities"]
    assert set(diff) == {"law.k", "law.gamma0"}
    for d in diff.values():     # trapezoidal at dt = 0.02: close, not identical
        assert 0 < d["max"] < 1e-3 * d["scale"]
