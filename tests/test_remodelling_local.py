"""Work at a topology change kept to what the change touches, with the same answers.

* The rule's answer decided from the root functions (daetissue.dae.topology.stands):
  where every root of a topology is > 0 (and its mesh is still a triangulation of the
  positions), the rule there returns that very topology -- the driver then skips the
  triangulation after a rebuild (solvers/driver.py, Remodeller.at_stop) and after a
  theta step (Remodeller.changed).
* The transfer fits the nodal tensors of the new bars' end nodes only
  (daetissue.dae.transfer): bit for bit the values of every node's fit.
"""

import numpy as np
import pytest

from daetissue.dae.topology import (HYSTERESIS, initial_topology, orientation, stands,
                                    triangulate)
from daetissue.dae.transfer import nodal_tensors, transfer
from daetissue.scene.points import points_geometry
from daetissue.scene.synthetic import make_tissue

from test_topology import first_change, shear_and_bulge

FIELDS = ("triangles", "bars", "mesh", "quads", "kept_edge", "removed", "peelable",
          "corners", "held", "held_kept", "held_removed")


def assert_same_topology(a, b):
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


@pytest.mark.parametrize("boundary", [True, False])
def test_where_the_roots_are_positive_the_rule_returns_the_topology(boundary):
    P = make_tissue(80, seed=4)
    path = shear_and_bulge(P)           # flips, filter and hull changes
    topo = initial_topology(points_geometry(P), 0.2, boundary)
    s, checked, held = 0.0, 0, 0
    for _ in range(12):
        found = first_change(topo, path, s)
        if found is None:
            break
        before, after = found
        # between the last change and this one, and one ulp before it: the rule's
        # answer is the topology itself, every array of it
        for u in (0.5 * (s + before), before):
            assert stands(topo, path(u))
            assert_same_topology(triangulate(path(u), 0.2, boundary, previous=topo), topo)
            checked += 1
        assert not stands(topo, path(after))            # a root is <= 0 there
        new = triangulate(path(after), 0.2, boundary, previous=topo)
        # the new edges held (as a stop that would undo them holds them): in the band
        # the held topology stands, and the rule keeps it
        made = np.setdiff1d(new.bars[:, 0] * 80 + new.bars[:, 1],
                            topo.bars[:, 0] * 80 + topo.bars[:, 1])
        if len(made):
            hold = np.column_stack([made // 80, made % 80])
            kept = triangulate(path(after), 0.2, boundary, previous=topo, hold=hold)
            if len(kept.held) and stands(kept, path(after)):
                assert_same_topology(
                    triangulate(path(after), 0.2, boundary, previous=kept), kept)
                held += 1
        topo, s = new, after
    assert checked >= 10
    assert held >= 1


def test_a_mesh_triangle_turned_inside_out_does_not_stand():
    P = make_tissue(60, seed=2)
    topo = initial_topology(points_geometry(P), 0.2, True)
    x = P.copy()
    # one interior node moved across the opposite edge of one of its triangles: the
    # mesh is no longer a triangulation of x, whatever the roots say
    t = topo.mesh[np.argmax(orientation(P, topo.mesh))]
    a, b, c = x[t]
    x[t[0]] = b + c - a
    assert orientation(x, topo.mesh).min() <= HYSTERESIS
    assert not stands(topo, x)


def test_the_transfer_fits_only_the_new_bars_nodes_with_the_same_numbers():
    P = make_tissue(150, seed=1)
    old = triangulate(P, 0.2).bars
    x = P + 0.3 * np.column_stack([P[:, 1], np.zeros(len(P))])       # a shear
    new = triangulate(x, 0.2).bars
    rng = np.random.default_rng(2)
    values = rng.uniform(0.5, 1.5, (len(old), 2))
    tensors, mean, fitted = nodal_tensors(x, old, values)              # every node
    nodes = np.array([7, 3, 40, 41, 149])
    local = nodal_tensors(x, old, values, nodes)
    for whole, part in zip((tensors, mean, fitted), local):
        np.testing.assert_array_equal(part, whole[nodes])
    # a new bar: the mean of its two ends' values along it, from every node's fit
    out = transfer(x, old, values, new)
    born = ~np.isin(new[:, 0] * 150 + new[:, 1], old[:, 0] * 150 + old[:, 1])
    assert born.sum() > 10
    d = x[new[born, 1]] - x[new[born, 0]]
    n = d / np.linalg.norm(d, axis=1)[:, None]
    rows = np.column_stack([n[:, 0] ** 2, 2 * n[:, 0] * n[:, 1], n[:, 1] ** 2])
    ends = [np.where(fitted[e][:, None], np.einsum("bm,bmk->bk", rows,
                                                  np.nan_to_num(tensors[e])), mean[e])
            for e in new[born].T]
    np.testing.assert_array_equal(out[born], 0.5 * (ends[0] + ends[1]))
