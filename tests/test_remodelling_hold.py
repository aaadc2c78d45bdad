"""Where the remodelling rule cycles (docs/remodelling.md, "Where the rule cycles"): held
flips and held filter decisions (daetissue/dae/topology.py HOLD_MARGIN, RATIO_MARGIN),
the roots that watch them, and a sheared monolayer that cycled at tens of stops before
the decision and now has, at every output, the bars of the rule as stated.

Expected values are computed here: the in-circle value from the determinant written
out in tests/test_remodelling.py, r/R of an isosceles triangle in closed form, the
stated rule's bars from SciPy's Delaunay (``rule_bars_within``).
"""

import numpy as np
import pytest
from scipy.optimize import brentq

import daetissue
from daetissue.dae.topology import HOLD_MARGIN, HYSTERESIS, RATIO_MARGIN, triangulate
from daetissue.scene.synthetic import make_tissue

from test_remodelling import (FILTER, incircle_values, points_data, remodelling_scene,
                              rule_bars, rule_bars_within, shear_strain)

KITE_TOL = 0.05
EDGE, OTHER = (0, 1), (2, 3)      # the kite's diagonal a-b at first, and the flipped one


def kite(depth):
    """a = (0, 0), b = (2, 0), c = (1, 1) on the unit circle about (1, 0), and d =
    (1, -depth): cocircular at depth 1, d inside the circle (a-b not Delaunay) below."""
    return np.array([[0.0, 0.0], [2.0, 0.0], [1.0, 1.0], [1.0, -depth]])


def kite_at(value):
    """The kite whose edge a-b has normalised in-circle value ``value`` (brentq)."""
    quad = np.array([[0, 1, 2, 3]])     # triangles (a, b, c) and (b, a, d), ccw
    depth = brentq(lambda h: incircle_values(kite(h), quad)[0] - value, 0.05, 2.0,
                   xtol=1e-15)
    return kite(depth)


def bars(topology):
    return {tuple(b) for b in topology.bars.tolist()}


def test_a_held_flip_is_kept_within_the_margin_and_its_root_watches_it():
    start = triangulate(kite(1.2), KITE_TOL)
    assert EDGE in bars(start) and OTHER not in bars(start)
    inside = kite_at(-0.5 * HOLD_MARGIN)
    # not held: the rule flips past -HYSTERESIS
    assert OTHER in bars(triangulate(inside, KITE_TOL, previous=start))
    held = triangulate(inside, KITE_TOL, previous=start, hold=np.array([EDGE]))
    assert EDGE in bars(held) and held.held.tolist() == [EDGE[0] * 4 + EDGE[1]]
    # its root: HOLD_MARGIN - |the in-circle value|, > 0 inside the band
    k = [tuple(sorted(q[:2])) for q in held.quads.tolist()].index(EDGE)
    assert held.roots(inside)[k] == pytest.approx(0.5 * HOLD_MARGIN, rel=1e-9)
    # above the band the hold ends (the edge is Delaunay by more than the margin)
    above = kite_at(1.5 * HOLD_MARGIN)
    assert len(triangulate(above, KITE_TOL, previous=held).held) == 0
    # the hold is inherited, and qhull's (Delaunay) diagonal is flipped back to it
    again = triangulate(inside, KITE_TOL, previous=held)
    assert bars(again) == bars(held) and again.held.tolist() == held.held.tolist()
    # past the margin the held edge flips, and the hold ends with it
    past = kite_at(-1.5 * HOLD_MARGIN)
    flipped = triangulate(past, KITE_TOL, previous=held)
    assert OTHER in bars(flipped) and EDGE not in bars(flipped)
    assert len(flipped.held) == 0 and flipped.roots(past).min() > 0


def isosceles(height):
    """Base (0, 0)-(2, 0), apex (1, height): one triangle, on the boundary; its r/R in
    closed form."""
    x = np.array([[0.0, 0.0], [2.0, 0.0], [1.0, height]])
    side = np.hypot(1.0, height)
    # r = area / s, R = abc / (4 area)
    area, s = height, side + 1.0
    ratio = (area / s) / (2 * side * side / (4 * area))
    return x, ratio


def test_a_held_filter_decision_is_kept_within_the_margin():
    tol = 0.3
    h_tol = brentq(lambda h: isosceles(h)[1] - tol, 0.1, 1.0, xtol=1e-14)
    x0, _ = isosceles(1.2 * h_tol)
    start = triangulate(x0, tol)
    top = {(0, 1), (0, 2), (1, 2)}
    assert bars(start) == top
    h_in = brentq(lambda h: isosceles(h)[1] - (tol - 0.5 * RATIO_MARGIN), 0.05, 1.0)
    x_in, _ = isosceles(h_in)
    assert bars(triangulate(x_in, tol, previous=start)) == set()
    held = triangulate(x_in, tol, previous=start, hold_filter=start.triangles)
    assert bars(held) == top and len(held.held_kept) == 1
    # its root: RATIO_MARGIN - |r/R - tol|, the kept boundary triangle's
    k = len(held.quads)
    assert held.roots(x_in)[k] == pytest.approx(0.5 * RATIO_MARGIN, rel=1e-9)
    h_above = brentq(lambda h: isosceles(h)[1] - (tol + 1.5 * RATIO_MARGIN), 0.05, 2.0)
    assert len(triangulate(isosceles(h_above)[0], tol, previous=held).held_kept) == 0
    h_out = brentq(lambda h: isosceles(h)[1] - (tol - 1.5 * RATIO_MARGIN), 0.02, 1.0)
    out = triangulate(isosceles(h_out)[0], tol, previous=held)
    assert bars(out) == set() and len(out.held_kept) == 0 and len(out.held_removed) == 0


@pytest.fixture(scope="module")
def shear_scene(tmp_path_factory):
    """60 cells, 100% simple shear in 10 s, Maxwell bars relaxing in 1 s (the study's
    shear, smaller)."""
    tmp = tmp_path_factory.mktemp("held")
    P = make_tissue(60, "rect", "random", seed=5, jitter=0.1)
    data = points_data(tmp, P, law={"type": "maxwell", "k": 1.0, "eta": 1.0},
                       boundary={"fixed": "bottom", "driven": "top", "direction": "x"},
                       protocol={"strain": [[0.0, 0.0], [10.0, 1.0]], "end": 10.0},
                       output={"every": 1.0})
    data["protocol"]["strain"][1][1] = shear_strain(data, 1.0)
    return remodelling_scene(data)


@pytest.fixture(scope="module")
def sheared(shear_scene):
    """The shear by IDA: before the holds 22 of its 46 stops were unsettled (measured
    on the parent commit)."""
    return daetissue.simulate(shear_scene, "ida")


def test_a_cycling_shear_settles_on_the_stated_rule(sheared):
    result = sheared
    assert result.success, result.message
    assert result.stats["topology_unsettled"] == 0
    assert result.stats["topology_holding"] >= 1
    # and at least one stop of this shear cycles even with its change held: withdrawn
    assert result.stats["topology_withdrawn"] >= 1
    assert result.stats["topology_changes"] >= 10
    held_somewhere = False
    for k in range(len(result.fields_t)):
        alive = {tuple(b) for b in result.bars[result.alive[k]].tolist()}
        stated, worst, flips, decisions = rule_bars_within(result.x[k], FILTER, alive)
        assert alive == stated, k
        assert worst <= HOLD_MARGIN
        held_somewhere |= alive != rule_bars(result.x[k], FILTER)
    # the decision is what makes the difference: some output has a held near-tie
    assert held_somewhere
    assert HYSTERESIS < HOLD_MARGIN


def test_the_staggered_theta_scheme_settles_on_the_stated_rule_too(shear_scene):
    """The theta-scheme's staggered update (re-triangulate after each step) makes the
    same decisions: no unsettled step, held changes, the stated rule at every output."""
    result = daetissue.simulate(shear_scene, "theta", dt=0.05)
    assert result.success, result.message
    assert result.stats["topology_unsettled"] == 0
    assert result.stats["topology_holding"] >= 1
    assert result.stats["topology_changes"] >= 10
    for k in range(len(result.fields_t)):
        alive = {tuple(b) for b in result.bars[result.alive[k]].tolist()}
        assert alive == rule_bars_within(result.x[k], FILTER, alive)[0], k
