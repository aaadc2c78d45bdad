"""The remodelling rule (daetissue/dae/topology.py): predicates, determinism, and the
agreement of the root functions with the rule just past a change."""

from pathlib import Path

import numpy as np
import pytest

from daetissue.dae.topology import (HYSTERESIS, incircle_value, initial_topology,
                                    orientation, triangulate)
from daetissue.scene.geometry import Geometry
from daetissue.scene.points import points_geometry, read_points
from daetissue.scene.synthetic import make_tissue

MODELS = Path(__file__).resolve().parents[1] / "models"


def circumcircle(a, b, c):
    """Centre and radius of the circle through three points (closed form)."""
    d = 2 * (a[0] * (b[1] - c[1]) + b[0] * (c[1] - a[1]) + c[0] * (a[1] - b[1]))
    sa, sb, sc = a @ a, b @ b, c @ c
    ux = (sa * (b[1] - c[1]) + sb * (c[1] - a[1]) + sc * (a[1] - b[1])) / d
    uy = (sa * (c[0] - b[0]) + sb * (a[0] - c[0]) + sc * (b[0] - a[0])) / d
    centre = np.array([ux, uy])
    return centre, np.linalg.norm(a - centre)


def test_incircle_zero_is_cocircularity():
    a, b, c = np.array([0.0, 0.0]), np.array([1.0, 0.1]), np.array([0.35, 0.85])
    centre, R = circumcircle(a, b, c)
    xd = 0.6                                   # d = (xd, -h) on the circle: closed form
    h_star = -(centre[1] - np.sqrt(R ** 2 - (xd - centre[0]) ** 2))
    quad = np.array([[0, 1, 2, 3]])            # edge a-b, (a, b, c) counterclockwise
    value = lambda h: incircle_value(np.array([a, b, c, [xd, -h]]), quad)[0]
    assert abs(value(h_star)) < 1e-14
    assert value(h_star * (1 + 1e-9)) > 0 > value(h_star * (1 - 1e-9))   # outside: Delaunay
    # the flipped edge c-d sees exactly the opposite value (canonical evaluation)
    x = np.array([a, b, c, [xd, -0.9 * h_star]])
    assert incircle_value(x, np.array([[3, 2, 0, 1]]))[0] == -value(0.9 * h_star)
    # orientation: 1/4 for the right isosceles triangle, sign of the turn
    tri = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    assert orientation(tri, np.array([[0, 1, 2], [1, 0, 2]])) == pytest.approx([0.25, -0.25])


def test_rule_equals_points_geometry_on_monolayer():
    P, _ = read_points(MODELS / "monolayer_cells.csv")
    g = points_geometry(P)
    topo = triangulate(P, 0.2)
    np.testing.assert_array_equal(topo.bars, g.bars)
    assert topo.roots(P).min() > 0
    for boundary in (True, False):
        start = initial_topology(g, 0.2, boundary)
        np.testing.assert_array_equal(start.bars, g.bars)
        assert start.roots(P).min() > 0 and start.n_roots == len(start.roots(P))


def lattice(nx=7, ny=6):
    X, Y = np.meshgrid(np.arange(nx, dtype=float), np.arange(ny, dtype=float))
    return np.column_stack([X.ravel(), Y.ravel()])


def test_square_lattice_ties_do_not_depend_on_node_ids():
    L = lattice()
    topo = triangulate(L, 0.2)
    # every square cut by the diagonal closer to (cos 1, sin 1): the (1, 1) one
    d = L[topo.bars[:, 1]] - L[topo.bars[:, 0]]
    diagonal = np.abs(d).sum(1) == 2
    assert diagonal.sum() == 6 * 5 and np.all(d[diagonal, 0] == d[diagonal, 1])
    assert topo.roots(L).min() > 0
    rng = np.random.default_rng(3)
    for _ in range(3):
        perm = rng.permutation(len(L))                 # new id k is old node perm[k]
        other = triangulate(L[perm], 0.2)
        back = np.unique(np.sort(perm[other.bars], axis=1), axis=0)
        np.testing.assert_array_equal(back, topo.bars)
        assert other.roots(L[perm]).min() > 0
    # the scene's own diagonals (qhull's choice) win the ties at t = 0
    g = points_geometry(L)
    np.testing.assert_array_equal(initial_topology(g, 0.2, True).bars, g.bars)


def first_change(topo, path, s0, step=0.01, s_max=2.0):
    """The smallest s > s0 (to one ulp) at which a root of ``topo`` along positions
    path(s) is negative: (s_before, s_after)."""
    lo, hi = s0, s0 + step
    while topo.roots(path(hi)).min() > 0:
        lo, hi = hi, hi + step
        if hi > s_max:
            return None
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        lo, hi = (mid, hi) if topo.roots(path(mid)).min() > 0 else (lo, mid)
    return lo, hi


def shear_and_bulge(P):
    """Positions along simple shear plus a bulge of the centres P, a function of the
    amount s: flips, filter changes and hull changes."""
    centre = P.mean(0)
    return lambda s: P + s * np.column_stack([P[:, 1] - centre[1], 0.3 * np.sin(P[:, 0])])


@pytest.mark.parametrize("boundary", [True, False])
def test_just_past_each_change_the_rule_changes_and_roots_are_positive(boundary):
    P = make_tissue(80, seed=4)
    path = shear_and_bulge(P)
    g = points_geometry(P)
    topo = initial_topology(g, 0.2, boundary)
    s, kinds, changed = 0.0, set(), 0
    for _ in range(25):
        found = first_change(topo, path, s)
        if found is None:
            break
        before, s = found
        g_before, g_after = topo.roots(path(before)), topo.roots(path(s))
        assert g_before.min() > 0 > g_after.min()
        k = int(np.argmin(g_after))
        kinds.add(topo.describe_root(k).split(" of ")[0].split(" at ")[0])
        new = triangulate(path(s), 0.2, boundary, previous=topo)
        assert new.roots(path(s)).min() > 0           # strictly: SUNDIALS restarts on it
        assert not np.array_equal(new.mesh, topo.mesh) or \
            not np.array_equal(new.triangles, topo.triangles)
        if boundary:             # without ties the rule does not depend on the history
            np.testing.assert_array_equal(new.bars, triangulate(path(s), 0.2).bars)
        else:                    # boundary edges are those of t = 0
            np.testing.assert_array_equal(boundary_edges(new.triangles),
                                          boundary_edges(g.simplices))
        changed += not np.array_equal(new.bars, topo.bars)
        topo = new
    assert changed >= 5
    assert "in-circle" in kinds
    if boundary:
        assert kinds & {"r/R", "orientation", "hull corner"}


def boundary_edges(tri):
    e = np.sort(np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]]), axis=1)
    u, c = np.unique(e, axis=0, return_counts=True)
    return u[c == 1]


def test_boundary_false_flips_only_interior_edges():
    P = make_tissue(120, seed=2)
    g = points_geometry(P)
    start = initial_topology(g, 0.2, False)
    x = P + 0.8 * np.column_stack([P[:, 1] - P[:, 1].mean(), np.zeros(len(P))])
    topo = triangulate(x, 0.2, False, previous=start)
    np.testing.assert_array_equal(boundary_edges(topo.triangles), boundary_edges(g.simplices))
    assert len(np.setdiff1d(topo.bars[:, 0] * len(P) + topo.bars[:, 1],
                            g.bars[:, 0] * len(P) + g.bars[:, 1])) > 10
    assert topo.roots(x).min() > 0 and topo.n_roots == len(topo.roots(x))
    assert incircle_value(x, topo.quads).min() >= -HYSTERESIS
    with pytest.raises(ValueError, match="needs the previous topology"):
        triangulate(x, 0.2, False)


def test_initial_topology_checks_the_scene_bars():
    P, _ = read_points(MODELS / "monolayer_cells.csv")
    g = points_geometry(P)
    fewer = Geometry(g.X, g.bars[1:], simplices=g.simplices)
    with pytest.raises(ValueError, match=r"the scene's 845 bars are not the rule's at "
                                         r"t = 0: 0 bars not in the filtered Delaunay "
                                         r"triangulation, 1 missing"):
        initial_topology(fewer, 0.2, True)


def follow(topo, path, until, s=0.0):
    """Follow the changes along path(s) until one whose root is described as ``until``:
    (its s, the topology after); every topology has positive roots where it starts."""
    for _ in range(20):
        s = first_change(topo, path, s)[1]
        what = topo.describe_root(int(np.argmin(topo.roots(path(s)))))
        topo = triangulate(path(s), 0.05, previous=topo)
        assert topo.roots(path(s)).min() > 0
        if what == until:
            return s, topo
    raise AssertionError(f"no change {until!r}")


def test_a_node_crossing_the_hull_and_back():
    """A node pushed out through a hull edge (its hull triangle flattens) and pulled back
    in (its hull corner turns inwards): both changes found, positive roots after each."""
    base = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0], [1.0, 0.3],
                     [0.7, 1.4]])
    path = lambda s: np.vstack([base[:4], [[1.0, 0.3 - s]], base[5:]])
    s_out, out = follow(triangulate(path(0.0), 0.05), path,
                        "orientation of hull triangle 0-1-4")
    assert s_out == pytest.approx(0.3, abs=1e-9)    # the hull edge y = 0, within HYSTERESIS
    assert not any({0, 1} <= set(t) for t in out.mesh.tolist())   # node 4 on the hull
    back = lambda s: path(s_out + 0.05 - s)
    s_in, again = follow(out, back, "hull corner at node 4")
    assert s_out + 0.05 - s_in == pytest.approx(0.3, abs=1e-9)
    assert [0, 1, 4] in again.mesh.tolist()       # back inside, flat: removed by r/R
    assert [0, 1, 4] in again.removed.tolist() and [0, 1] not in again.bars.tolist()


# -- the [remodelling] table ---------------------------------------------------------

def monolayer(**remodelling):
    """The monolayer scene's tables on a 40-cell synthetic tissue, with [remodelling]."""
    import tomllib

    data = tomllib.loads((MODELS / "fluidisation_monolayer.toml").read_text())
    data["geometry"] = {"type": "synthetic", "cells": 40, "seed": 3}
    data["protocol"]["end"] = 4.0
    data["protocol"].pop("oscillation")
    if remodelling is not None:
        data["remodelling"] = remodelling
    return data


def test_remodelling_table_read_and_written_back(tmp_path):
    from daetissue.scene.reading import Remodelling, load_scene, scene_from_dict
    from daetissue.scene.writing import resolved, toml_text

    scene = scene_from_dict(monolayer(), "s.toml")
    assert scene.remodelling == Remodelling(True, "tensor", 0.2)
    data = monolayer(boundary=False)
    data["geometry"]["filter"] = 0.15
    scene = scene_from_dict(data, "s.toml")
    assert scene.remodelling == Remodelling(False, "tensor", 0.15)
    (tmp_path / "scene.toml").write_text(toml_text(resolved(scene)))
    assert load_scene(tmp_path / "scene.toml").remodelling == scene.remodelling
    plain = monolayer()
    plain.pop("remodelling")
    assert scene_from_dict(plain, "s.toml").remodelling is None


def test_remodelling_refusals(tmp_path):
    from daetissue.errors import SceneError
    from daetissue.scene.reading import scene_from_dict

    def refused(data):
        with pytest.raises(SceneError) as info:
            scene_from_dict(data, "s.toml")
        return str(info.value)

    assert refused(monolayer(boundary="yes")) == \
        "s.toml: remodelling.boundary: = 'yes': must be true or false"
    assert refused(monolayer(transfer="mean")) == \
        ("s.toml: remodelling.transfer: = 'mean': must be 'tensor' (new bars' states "
         "from nodal tensors (3.26)-(3.28), the only transfer now)")
    assert refused(monolayer(every=1)) == \
        "s.toml: remodelling.every: unknown key (allowed: boundary, transfer)"
    bad = monolayer()
    bad["remodelling"] = True
    assert refused(bad) == "s.toml: remodelling: must be a table"
    need = ("s.toml: remodelling: needs a 2D geometry of cell centres (type = 'points', "
            "'synthetic', or 'labels' with connectivity = 'delaunay'); this scene's "
            "geometry has ")
    grid = monolayer()
    grid["geometry"] = {"type": "grid", "nx": 4, "ny": 4}
    assert refused(grid) == need + "type = 'grid'"
    bar = monolayer()
    bar["geometry"] = {"type": "bar"}
    bar.pop("boundary")
    assert refused(bar) == need + "type = 'bar'"
    image = np.repeat(np.repeat(np.arange(9).reshape(3, 3) + 1, 4, 0), 4, 1)
    np.save(tmp_path / "labels.npy", image)
    labels = monolayer()
    labels["geometry"] = {"type": "labels", "file": str(tmp_path / "labels.npy"),
                          "connectivity": "contacts"}
    assert refused(labels) == need + "connectivity = 'contacts'"
    rng = np.random.default_rng(0)
    np.savetxt(tmp_path / "cells3d.csv", rng.uniform(0, 3, (40, 3)), delimiter=",")
    cube = monolayer()
    cube["geometry"] = {"type": "points", "file": str(tmp_path / "cells3d.csv"),
                        "isolated": "drop"}
    assert refused(cube) == "s.toml: remodelling: is 2D only; this scene's cell centres are 3D"
