"""Invariance of a tissue's response under rigid motions, relabelling and scaling.

One irregular porous tissue (24 cells, Delaunay connectivity) under the transient
stretch of Fig. 4.7, its bottom band fixed and its top band driven vertically.  The
same physical problem, posed again

- rotated by 90 degrees, (x, y) -> (-y, x): the bands become the right and left sides
  and the stretch direction -x (the driven side at the smaller x);
- rotated by an arbitrary angle, with the boundary given by node lists: the stretch
  (along x or y only, in a scene) is then compared between two orientations 90 degrees
  apart, and against the reference solver (tests/reference.py) on the unrotated tissue
  stretched along the rotated direction;
- translated; with its nodes relabelled by a permutation (bars renumbered);

gives the same force and the same states (sorted, where the bars are renumbered).

Scaling X -> lam X, the strain protocol unchanged.  Every length of the problem scales
by lam (l, L0, and L if L -> lam L: the laws' rates are homogeneous of degree one in
the lengths, Ldot = gamma0 P (l - L) (4.13) and Ldot = gamma L (ee - ec) (5.8)), every
strain is unchanged ((l - L)/L, (l - L0)/L0, ev, and s = P0 - P (L0/L)^c3 (4.14), so P
is unchanged), and so is every tension N = k (1 - D) ee (4.11), k ee or sigma_e(ee)
(3.19): N is a force, not a stress, so the reaction force is unchanged.  Hence: force,
P and ev unchanged; L, node positions x scaled by lam.
"""

import numpy as np
import pytest

import daetissue
from daetissue.scene.synthetic import make_tissue

import reference
from conftest import POROUS_TISSUE

KNOTS = [[0.0, 0.0], [2.0, 0.1], [4.0, 0.0]]
RUN = {"rtol": 1e-10, "atol": 1e-12}
TOL = 1e-8                      # relative; both sides at rtol 1e-10: at most 1.7e-9
CELLS = make_tissue(24, packing="random", seed=11, jitter=0.1)
MAXWELL = {"type": "maxwell", "k": 1.0, "eta": 2.0, "alpha": 1.0, "beta": 10.0}


def rotation(angle):
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s], [s, c]])


def run(tmp_path, P, boundary, law=POROUS_TISSUE, name="cells"):
    path = tmp_path / f"{name}.csv"
    np.savetxt(path, P, delimiter=",", header="x,y", comments="", fmt="%.17g")
    scene = daetissue.scene_from_dict({
        "geometry": {"type": "points", "file": str(path)}, "law": law,
        "boundary": boundary, "protocol": {"strain": KNOTS, "end": 6.0},
        "output": {"every": 0.25}})
    result = daetissue.simulate(scene, **RUN)
    assert result.success, result.message
    return scene, result


def assert_same(a, b, sort=False, scale=None):
    """Same force, and the same states (sorted over the bars when relabelled); with
    ``scale``, length states are those of ``a`` times it."""
    assert np.abs(a.force - b.force).max() < TOL * np.abs(a.force).max()
    assert set(a.states) == set(b.states)
    for name in a.states:
        sa, sb = a.states[name], b.states[name]
        if sort:
            sa, sb = np.sort(sa, axis=1), np.sort(sb, axis=1)
        factor = scale if (scale is not None and name == "L") else 1.0
        assert np.abs(factor * sa - sb).max() < TOL * np.abs(factor * sa).max(), name


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("base")
    return run(tmp, CELLS, {"fixed": "bottom", "driven": "top", "direction": "y"})


def node_lists(scene):
    return {"fixed": scene.boundary.fixed.tolist(), "driven": scene.boundary.driven.tolist()}


def test_90_degree_rotation_swaps_x_and_y_with_the_stretch_direction(base, tmp_path):
    scene, result = base
    _, turned = run(tmp_path, CELLS @ rotation(np.pi / 2).T,
                    {"fixed": "right", "driven": "left", "direction": "x"})
    assert_same(result, turned, sort=True)


def test_translation_changes_nothing(base, tmp_path):
    scene, result = base
    _, moved = run(tmp_path, CELLS + [37.5, -12.25],
                   {"fixed": "bottom", "driven": "top", "direction": "y"})
    assert_same(result, moved)
    assert np.abs(moved.x - result.x - [37.5, -12.25]).max() < 2e-10


def test_arbitrary_rotation_with_node_lists(base, tmp_path):
    scene, result = base
    angle = 0.7
    sets = node_lists(scene)
    A = CELLS @ rotation(angle).T
    scene_a, a = run(tmp_path, A, dict(sets, direction="x"), name="a")
    # the same problem turned by 90 degrees: stretched along y
    _, b = run(tmp_path, A @ rotation(np.pi / 2).T, dict(sets, direction="y"), name="b")
    assert np.array_equal(np.sort(scene_a.geometry.bars, axis=1),
                          np.sort(scene.geometry.bars, axis=1))   # same Delaunay bars
    assert_same(a, b, sort=True)
    # and the unrotated tissue stretched along the direction that x was rotated from:
    # the stretch is then oblique to the axes, which only the reference can pose
    d = rotation(-angle) @ [1.0, 0.0]
    H = (CELLS[sets["driven"]].mean(axis=0) - CELLS[sets["fixed"]].mean(axis=0)) @ d
    net = reference.Network(CELLS, scene.geometry.bars, sets["fixed"], sets["driven"],
                            np.sign(H) * d, abs(H), reference.law(POROUS_TISSUE),
                            reference.piecewise_linear(KNOTS)[0])
    upto = a.t <= KNOTS[-1][0]                   # the stretch and release (saves time)
    force, states = net.solve(a.t[upto], [k[0] for k in KNOTS])
    assert np.abs(a.force[upto] - force).max() < TOL * np.abs(force).max()
    dP = a.states["P"][upto].mean(axis=1) - 1.0  # mean porosity change, as in
    ref = states[:, :, 1].mean(axis=1) - 1.0     # test_reference_solver.py
    assert np.abs(dP - ref).max() < TOL * np.abs(ref).max()


def test_relabelled_nodes_give_the_same_result(base, tmp_path):
    scene, result = base
    perm = np.random.default_rng(5).permutation(len(CELLS))
    relabelled_scene, relabelled = run(tmp_path, CELLS[perm],
                                       {"fixed": "bottom", "driven": "top", "direction": "y"})
    # the same bars, with node ids renamed: node perm[k] of the base is node k here
    renamed = np.sort(perm[relabelled_scene.geometry.bars], axis=1)
    assert {tuple(b) for b in renamed} == {tuple(b) for b in np.sort(scene.geometry.bars, 1)}
    assert_same(result, relabelled, sort=True)
    assert np.abs(relabelled.x - result.x[:, perm]).max() < 2e-10


@pytest.mark.parametrize("law", [POROUS_TISSUE, MAXWELL], ids=["porous", "maxwell"])
def test_uniform_scaling_keeps_force_and_strains_and_scales_lengths(tmp_path, law):
    lam = 2.5
    boundary = {"fixed": "bottom", "driven": "top", "direction": "y"}
    _, small = run(tmp_path, CELLS, boundary, law, name="small")
    _, large = run(tmp_path, lam * CELLS, boundary, law, name="large")
    assert_same(small, large, scale=lam)
    assert np.abs(lam * small.x - large.x).max() < 1e-10 * lam * np.abs(small.x).max()
