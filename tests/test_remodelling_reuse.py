"""The rule started from the previous triangulation (daetissue/dae/topology.py
``_reusable``): Lawson's flips from any triangulation of the same nodes reach the
Delaunay one, so starting from the last topology instead of qhull changes the cost,
not the bars -- checked against SciPy's Delaunay and the r/R filter written out in
tests/test_remodelling.py (``rule_bars``)."""

import numpy as np

from daetissue.dae import topology
from daetissue.scene.synthetic import make_tissue

from test_remodelling import FILTER, rule_bars


def test_the_previous_triangulation_is_reused_and_gives_the_rule():
    P = make_tissue(300, "rect", "random", seed=7, jitter=0.1)
    top = topology.triangulate(P, FILTER)
    reused, flipped, before = 0, 0, rule_bars(P, FILTER)
    for k in range(1, 13):
        # simple shear in steps of 3% (an affine map keeps the hull convex): a few
        # flips at each step
        x = P + np.column_stack([0.03 * k * P[:, 1], np.zeros(len(P))])
        reused += topology._reusable(x, top) is top.mesh
        top = topology.triangulate(x, FILTER, previous=top)
        rule = rule_bars(x, FILTER)
        assert {tuple(b) for b in top.bars.tolist()} == rule
        flipped += rule != before
        before = rule
        assert top.roots(x).min() > 0
    assert reused == 12 and flipped == 12          # a change at every step
    # a triangle turned inside out: not a triangulation any more, qhull's is the start
    bent = x.copy()
    a, b, c = top.mesh[0]
    bent[a] = bent[b] + bent[c] - bent[a]        # a reflected across the midpoint of b-c
    assert topology._reusable(bent, top) is not top.mesh
