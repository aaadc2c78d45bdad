"""Networks against an independent reference solver (tests/reference.py).

The reference shares nothing with daetissue but the geometry: its laws are written
again from model.md section 2, the positions come from its own Newton iteration and
the states from SciPy's Radau with every porosity switch located and restarted at.
Both sides run at tight tolerances, so the differences measure the two integrators'
errors: at most 1.3e-9 relative here (``python studies/tolerances.py
tests/test_reference_solver.py``), asserted 1e-8.
"""

import numpy as np
import pytest

import daetissue
from daetissue.scene.synthetic import make_tissue

import reference
from conftest import POROUS_TISSUE, grid_scene
from test_closed_forms import active_ramp_hold

FIG_4_7_SHORT = [[0.0, 0.0], [2.0, 0.1], [4.0, 0.0]]      # the transient stretch of 4.7
RAMP_HOLD = [[0.0, 0.0], [1.0, 0.3]]                        # Ch. 5 relaxation, shortened
MAXWELL_EXP = {"type": "maxwell", "k": 1.0, "eta": 4.0, "alpha": 1.0, "beta": 10.0}
GENERALIZED = {"type": "generalized", "k_spring": 0.27,
               "branch": [{"type": "active", "k": 0.97, "gamma": 0.98},
                          {"type": "maxwell", "k": 0.78, "eta": 0.76},
                          {"type": "porous", **{k: v for k, v in POROUS_TISSUE.items()
                                                if k != "type"}}]}


def compare(data, law, knots, end, tol=1e-8, solved=None):
    """Run daetissue and the reference on one scene; check force and mean states.

    Force: max over the output times of |F - F_ref| / max |F_ref|.  States: the change
    of each state's mean over the bars from its value at rest, against the same change
    in the reference, relative to the largest such change (a porosity that moves by
    1e-3 is checked on that 1e-3, not on P ~ 1).  ``solved``: a dict that keeps the
    reference's (t, force, states) between calls on the same geometry, law and protocol
    (the reference never sees daetissue's solver options, so it is the same run)."""
    data = dict(data, protocol={"strain": knots, "end": end}, output={"every": 0.25})
    scene = daetissue.scene_from_dict(data)
    result = daetissue.simulate(scene, rtol=1e-10, atol=1e-12)
    assert result.success, result.message
    if solved:
        assert np.array_equal(solved["t"], result.t)
        force, states = solved["force"], solved["states"]
    else:
        net, breaks = reference.from_scene(scene, law, knots)
        force, states = net.solve(result.t, breaks)
        if solved is not None:
            solved.update(t=result.t, force=force, states=states)
    assert np.abs(result.force - force).max() < tol * np.abs(force).max()
    names = list(result.states)
    assert len(names) == states.shape[2]           # an elastic network has no states
    for k, name in enumerate(names):
        mine = result.states[name].mean(axis=1)
        ref = states[:, :, k].mean(axis=1)
        change = np.abs(ref - ref[0]).max()
        assert change > 0, name
        assert np.abs((mine - mine[0]) - (ref - ref[0])).max() < tol * change, name
    return result, force


def test_reference_solver_reproduces_the_active_ramp_3_36_and_hold_3_37():
    # the reference itself, on a closed form: one active bar, ramp then hold
    k, gamma, c = 1.3, 0.7, 0.3
    net = reference.Network([[0.0, 0.0], [1.0, 0.0]], [[0, 1]], [0], [1], [1.0, 0.0], 1.0,
                            reference.Active(k, gamma),
                            reference.piecewise_linear([[0, 0], [1.0, c]])[0])
    t = np.linspace(0, 4, 17)
    force, _ = net.solve(t, [1.0])
    exact = active_ramp_hold(k, gamma, c, 1.0, t)
    assert np.abs(force - exact).max() < 4e-11 * np.abs(exact).max()   # measured 4.4e-12


def test_porous_3x3_grid_matches_the_reference():
    data = grid_scene(POROUS_TISSUE, {}, nx=3, ny=3)
    data["solver"] = {"switching": "exact"}
    result, force = compare(data, POROUS_TISSUE, FIG_4_7_SHORT, 8.0)
    # the porosity rises under the stretch and some bars cross s = 0 back
    assert (result.states["P"][-1] > 1).any()


@pytest.fixture(scope="module")
def tissue_20(tmp_path_factory):
    """The 20-cell tissue's file and a store for its reference run, which the two
    switch treatments below share (half of each test's time was that run)."""
    cells = tmp_path_factory.mktemp("tissue_20") / "cells.csv"
    np.savetxt(cells, make_tissue(20, packing="random", seed=3, jitter=0.1),
               delimiter=",", header="x,y", comments="")
    return cells, {}


@pytest.mark.parametrize("switching", ["continuous", "exact"])
def test_porous_irregular_20_cell_tissue_matches_the_reference(tissue_20, switching):
    cells, solved = tissue_20
    data = {"geometry": {"type": "points", "file": str(cells)}, "law": POROUS_TISSUE,
            "boundary": {"fixed": "bottom", "driven": "top", "direction": "y"},
            "solver": {"switching": switching}}
    compare(data, POROUS_TISSUE, FIG_4_7_SHORT, 8.0, solved=solved)


def test_elastic_grid_with_both_diagonals_matches_the_reference():
    # bars of two rest lengths (1 and sqrt 2), stretched by 20% and released
    law = {"type": "elastic", "k": 1.7}
    compare(grid_scene(law, {}, nx=3, ny=4, diagonals="both"), law,
            [[0.0, 0.0], [1.0, 0.2], [2.0, 0.0]], 2.0)


def test_exponential_maxwell_3x3_grid_matches_the_reference():
    compare(grid_scene(MAXWELL_EXP, {}, nx=3, ny=3), MAXWELL_EXP, RAMP_HOLD, 4.0)


def test_exponential_maxwell_3d_patch_matches_the_reference():
    # two node layers (the Maxwell patch of models/, shrunk): the 3D tangent stiffness
    law = {"type": "maxwell", "k": 1.0, "eta": 4.0, "alpha": 100.0}
    data = {"geometry": {"type": "grid", "nx": 3, "ny": 3, "nz": 2, "spacing": 0.25},
            "law": law, "boundary": {"fixed": "left", "driven": "right", "direction": "x"}}
    compare(data, law, [[0.0, 0.0], [1.0, 0.02], [2.0, 0.0]], 3.0)


def test_three_branch_generalized_grid_matches_the_reference():
    compare(grid_scene(GENERALIZED, {}, nx=3, ny=3), GENERALIZED, RAMP_HOLD, 4.0)
