"""Tissues from cell centres: the boundary filter, cell boundaries, nodal stresses, 3D."""

import numpy as np
import pytest
from matplotlib.path import Path as MPath

import daetissue
from daetissue.scene import geometry as geo
from daetissue.scene.points import (delaunay, filter_boundary, points_geometry, radius_ratio,
                              simplex_edges)
from daetissue.analysis.stress import active_length_tensor, length_along, nodal_stress
from daetissue.analysis.tessellation import (barycentric_cells, extended_triangles,
                                    network_triangles, polygon_area, signed_areas,
                                    voronoi_cells)
from daetissue.scene.synthetic import make_tissue

# a 4 x 2 lattice (x = 0..3, y = 0, 1) and one cell P = (1.5, 1.25) above its top row:
# Delaunay joins P to the top row by three triangles, checked by hand with (2.5)-(2.6),
# r/R = (b+c-a)(c+a-b)(a+b-c)/(2abc):
#   (0,1),(1,1),P and (2,1),(3,1),P: a = 1, b = 0.5590, c = 1.5207 -> 0.0477
#   (1,1),(2,1),P:                   a = 1, b = c = 0.5590          -> 0.1889
# the lattice triangles are right isosceles, r/R = sqrt(2) - 1 = 0.4142.
LATTICE_AND_CAP = np.array([[x, y] for y in (0.0, 1.0) for x in range(4)] + [[1.5, 1.25]])
P_ID = 8
SLIVERS = {(4, 5, 8), (6, 7, 8)}          # (0,1),(1,1),P and (2,1),(3,1),P
MIDDLE = (5, 6, 8)                        # (1,1),(2,1),P


def as_set(tri):
    return {tuple(sorted(t)) for t in tri}


def test_radius_ratio_of_known_simplices():
    h = np.sqrt(3) / 2
    for side in (1.0, 7.3):                # dimensionless: the same at any size
        equilateral = side * np.array([[0, 0], [1, 0], [0.5, h]])
        assert radius_ratio(equilateral, np.array([[0, 1, 2]]))[0] == pytest.approx(0.5,
                                                                                    abs=1e-15)
    right = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    assert radius_ratio(right, np.array([[0, 1, 2]]))[0] == pytest.approx(np.sqrt(2) - 1,
                                                                          abs=1e-15)
    tet = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], float)
    assert radius_ratio(tet, np.array([[0, 1, 2, 3]]))[0] == pytest.approx(1 / 3, abs=1e-15)
    r = radius_ratio(LATTICE_AND_CAP, np.array([[4, 5, 8], [5, 6, 8]]))
    assert r == pytest.approx([0.0477, 0.1889], abs=5e-5)


def test_filter_removes_the_slivers_and_keeps_every_lattice_triangle():
    tri = delaunay(LATTICE_AND_CAP)
    assert len(tri) == 6 + 3                     # 3 squares split in two, 3 with P
    with_p = as_set(t for t in tri if P_ID in t)
    assert with_p == SLIVERS | {MIDDLE}
    ratio = radius_ratio(LATTICE_AND_CAP, tri)
    lattice = np.array([P_ID not in t for t in tri])
    assert np.allclose(ratio[lattice], np.sqrt(2) - 1)

    # pass 1: only the two boundary slivers are candidates; the middle triangle has
    # r/R = 0.189 < 0.2 but all its edges are shared, so it stays
    one = filter_boundary(LATTICE_AND_CAP, tri, 0.2, passes=1)
    assert as_set(tri[~one]) == SLIVERS
    # pass 2: now exposed, it goes too; every lattice triangle is kept
    keep = filter_boundary(LATTICE_AND_CAP, tri, 0.2)
    assert as_set(tri[~keep]) == SLIVERS | {MIDDLE}
    assert keep[lattice].all()
    # below the middle one's ratio only the slivers go, and P keeps two bars
    keep = filter_boundary(LATTICE_AND_CAP, tri, 0.18)
    assert as_set(tri[~keep]) == SLIVERS
    bars = simplex_edges(tri[keep])
    assert as_set(b for b in bars if P_ID in b) == {(5, 8), (6, 8)}


def test_points_geometry_bars_are_the_edges_of_the_kept_triangles():
    P = make_tissue(150, "disc", "random", seed=4)
    g = points_geometry(P)
    tri = delaunay(P)
    keep = filter_boundary(P, tri, 0.2)
    assert 0 < (~keep).sum() < 40                 # the convex hull's slivers
    assert as_set(g.simplices) == as_set(tri[keep])
    assert {tuple(b) for b in g.bars} == {tuple(b) for b in simplex_edges(tri[keep])}
    assert np.all(np.bincount(g.bars.ravel(), minlength=len(P)) >= 2)
    # the triangles recovered from the bars alone (as the plot command does) are these
    assert as_set(network_triangles(g.X, g.bars)) == as_set(g.simplices)


def test_points_with_z_make_a_rigid_tetrahedral_network(write_scene, tmp_path):
    layer = make_tissue(40, "rect", "hex", seed=0, jitter=0.1)
    P = np.vstack([np.column_stack([layer, np.zeros(40)]),
                   np.column_stack([layer + 0.05, np.full(40, 0.8)])])
    g = points_geometry(P)
    assert g.dim == 3 and g.simplices.shape[1] == 4
    assert np.all(np.bincount(g.bars.ravel(), minlength=80) >= 3)
    np.savetxt(tmp_path / "cells3d.csv", P, delimiter=",")
    scene = daetissue.load_scene(write_scene({
        "geometry": {"type": "points", "file": "cells3d.csv"},
        "law": {"type": "elastic", "k": 1.0},
        "boundary": {"fixed": "left", "driven": "right", "direction": "x"},
        "protocol": {"strain": [[0.0, 0.0], [1.0, 0.01]]}}))
    assert scene.geometry.n_bars == g.n_bars     # held by the mechanism check too
    result = daetissue.simulate(scene, rtol=1e-8, atol=1e-11)
    assert result.success and result.x.shape == (101, 80, 3)
    assert abs(result.force[-1] + result.force_fixed[-1]) < 1e-7 * abs(result.force[-1])


def deformed(x, seed=0):
    """A smooth non-uniform deformation plus noise: stretch, shear and a wave."""
    rng = np.random.default_rng(seed)
    y = x @ np.array([[1.15, 0.25], [0.0, 0.9]]).T
    y[:, 1] += 0.4 * np.sin(x[:, 0] / 2.5)
    return y + 0.05 * rng.standard_normal(x.shape)


@pytest.mark.parametrize("make", [
    lambda: geo.grid(6, 5),
    lambda: points_geometry(make_tissue(120, "disc", "random", seed=2)),
    lambda: points_geometry(make_tissue(90, "rect", "hex", seed=1, jitter=0.2))])
def test_voronoi_cells_with_the_offset_layer_are_bounded_for_every_node(make):
    g = make()
    tri = network_triangles(g.X, g.bars)
    for x in (g.X, deformed(g.X)):
        cells = voronoi_cells(x, tri)
        assert len(cells) == g.n_nodes
        for i, c in enumerate(cells):
            assert len(c) >= 3 and np.all(np.isfinite(c))
            assert polygon_area(c) > 0
            assert MPath(c).contains_point(x[i])      # the cell of node i holds node i
        # bounded and not huge: no cell reaches far beyond the offset layer
        span = np.ptp(x, axis=0).max()
        assert max(np.abs(c - x[i]).max() for i, c in enumerate(cells)) < 0.5 * span


def segments_cross(P):
    """Whether two non-adjacent edges of the closed polygon P intersect."""
    a, b = P, np.roll(P, -1, axis=0)
    k = len(P)
    cross = lambda o, p, q: ((p - o)[..., 0] * (q - o)[..., 1]
                             - (p - o)[..., 1] * (q - o)[..., 0])
    A, B = a[:, None], b[:, None]
    C, D = a[None, :], b[None, :]
    d1, d2 = cross(C, D, A), cross(C, D, B)
    d3, d4 = cross(A, B, C), cross(A, B, D)
    hit = (d1 * d2 < 0) & (d3 * d4 < 0)
    i, j = np.meshgrid(np.arange(k), np.arange(k), indexing="ij")
    adjacent = (np.abs(i - j) <= 1) | (np.abs(i - j) == k - 1)
    return bool((hit & ~adjacent).any())


def test_barycentric_cells_never_cross_even_deformed():
    g = points_geometry(make_tissue(150, "rect", "random", seed=5))
    tri = network_triangles(g.X, g.bars)
    rng = np.random.default_rng(1)
    for x in (g.X, deformed(g.X)):
        xe, te = extended_triangles(x, tri)
        area = signed_areas(xe, te)
        assert area.min() > 0                         # no triangle inverted
        cells = barycentric_cells(x, tri)
        share = np.zeros(len(xe))
        np.add.at(share, te.ravel(), np.repeat(area / 3, 3))
        for i, c in enumerate(cells):
            assert not segments_cross(c), f"cell {i} crosses itself"
            # a third of each triangle at the node: the cells tile the triangles
            assert polygon_area(c) == pytest.approx(share[i], rel=1e-12)
        # no point of the tissue lies in two cells
        paths = [MPath(c) for c in cells]
        lo, hi = x.min(axis=0), x.max(axis=0)
        probe = lo + (hi - lo) * rng.random((3000, 2))
        count = sum(p.contains_points(probe).astype(int) for p in paths)
        assert count.max() == 1
        inner = MPath(x[g.simplices[0]])              # a probe inside a kept triangle
        assert count[inner.contains_points(probe)].min() == 1


def uniform(g, F, k=1.0):
    """Positions and elastic tensions of a lattice deformed uniformly by F."""
    x = g.X @ np.asarray(F).T
    l = np.linalg.norm(x[g.bars[:, 1]] - x[g.bars[:, 0]], axis=1)
    L0 = g.rest_lengths
    return x, k * (l - L0) / L0


def test_stress_recovery_is_exact_for_uniformly_stretched_lattices():
    # hexagonal lattice of spacing 1 stretched by 1.1 in every direction: every bar
    # carries N, the stress is sqrt(3) N / a I with a = 1.1 the current spacing
    g = points_geometry(make_tissue(200, "rect", "hex", jitter=0.0))
    x, N = uniform(g, 1.1 * np.eye(2), k=0.97)
    sigma, bad = nodal_stress(x, g.bars, N)
    inner = np.bincount(g.bars.ravel()) == 6
    assert inner.sum() > 100 and not bad.any()
    exact = np.sqrt(3) * N[0] / 1.1 * np.eye(2)
    assert np.abs(sigma[inner] - exact).max() < 1e-12 * exact[0, 0]

    # square lattice without diagonals, stretched 10% along x and 5% along y:
    # sigma_xx = N_x / h_y, sigma_yy = N_y / h_x (force per unit length of a cut)
    g = geo.grid(6, 5, 1.0, "none")
    x, N = uniform(g, np.diag([1.1, 1.05]))
    sigma, bad = nodal_stress(x, g.bars, N)
    inner = np.bincount(g.bars.ravel()) == 4
    exact = np.diag([0.1 / 1.05, 0.05 / 1.1])
    assert np.abs(sigma[inner] - exact).max() < 1e-12

    # square lattice with both diagonals, stretched 10% in every direction: the
    # homogenised stress of its unit cell, (1/h^2) sum N l e e, with h = 1.1
    g = geo.grid(6, 5, 1.0, "both")
    x, N = uniform(g, 1.1 * np.eye(2))
    sigma, _ = nodal_stress(x, g.bars, N)
    inner = np.bincount(g.bars.ravel()) == 8
    cell = (0.1 * 1.1 * 2 * 0.5 + 0.1 * 1.1 * np.sqrt(2) * 2 * 0.5) / 1.1**2
    assert np.abs(sigma[inner] - cell * np.eye(2)).max() < 1e-12


def test_stress_is_unique_only_where_the_bars_span_the_plane():
    # a triangle with a tail: node 3 sits between nodes 2 and 4 on a straight line
    x = np.array([[0.0, 0.0], [1.0, 0.0], [0.5, 0.8], [0.5, 1.8], [0.5, 2.8]])
    bars = np.array([[0, 1], [1, 2], [2, 0], [2, 3], [3, 4]])
    tension = np.array([0.3, -0.2, 0.1, 0.5, 0.5])
    sigma, bad = nodal_stress(x, bars, tension, volume=np.ones(5))
    assert list(np.flatnonzero(bad)) == [3, 4]        # collinear pair; a single bar
    assert np.isnan(sigma[3]).all() and np.isnan(sigma[4]).all()
    assert np.isfinite(sigma[[0, 1, 2]]).all()
    # why: at node 3 any multiple of e_perp e_perp (here xx) can be added without
    # changing the fit to the tractions of its two bars
    n = np.array([[0.0, 1.0], [0.0, -1.0]])
    t = np.array([[0.0, 0.5], [0.0, -0.5]])
    error = lambda s: np.sum((n @ s - t) ** 2)
    s0 = np.array([[0.0, 0.0], [0.0, 0.5]])
    assert error(s0) == error(s0 + 7.0 * np.diag([1.0, 0.0])) < 1e-30


def test_active_length_tensor_recovers_the_resting_lengths():
    g = points_geometry(make_tissue(100, "disc", "hex", jitter=0.15, seed=3))
    T, bad = active_length_tensor(g.X, g.bars, np.full(g.n_bars, 0.8))
    assert not bad.any()
    assert np.abs(T - 0.8 * np.eye(2)).max() < 1e-13          # isotropic: L I
    # a square lattice's cross: L_x along x bars and L_y along y bars -> diag(L_x, L_y)
    g = geo.grid(5, 5, 1.0, "none")
    e = g.X[g.bars[:, 1]] - g.X[g.bars[:, 0]]
    L = np.where(np.abs(e[:, 0]) > 0.5, 0.9, 1.2)
    T, bad = active_length_tensor(g.X, g.bars, L)
    assert np.abs(T[~bad] - np.diag([0.9, 1.2])).max() < 1e-13
    assert np.allclose(length_along(T, g.X, g.bars), L)          # (3.26)
    # where no tensor fits every bar, (3.28) gives the least-squares one: compare with
    # a direct least-squares solve of N_j [Lxx, Lyy, Lxy] = L_ij n_j at one node
    g = points_geometry(make_tissue(60, "rect", "random", seed=8))
    L = np.random.default_rng(0).uniform(0.7, 1.3, g.n_bars)
    T, _ = active_length_tensor(g.X, g.bars, L)
    node = int(np.argmax(np.bincount(g.bars.ravel())))
    at = np.flatnonzero((g.bars == node).any(axis=1))
    n = g.X[g.bars[at, 1]] - g.X[g.bars[at, 0]]
    n /= np.linalg.norm(n, axis=1)[:, None]
    rows = np.vstack([np.column_stack([n[:, 0], np.zeros(len(n)), n[:, 1]]),
                      np.column_stack([np.zeros(len(n)), n[:, 1], n[:, 0]])])
    rhs = np.concatenate([L[at] * n[:, 0], L[at] * n[:, 1]])
    lxx, lyy, lxy = np.linalg.lstsq(rows, rhs, rcond=None)[0]
    assert np.abs(T[node] - [[lxx, lxy], [lxy, lyy]]).max() < 1e-13
    fitted = np.einsum("bi,ij,bj->b", n, T[node], n)              # (3.26) at the node
    assert np.abs(fitted - L[at]).max() > 0.01                      # a fit, not exact


def test_3d_patch_keeps_equilibrium_and_its_x_bars_soften_most():
    scene = daetissue.load_scene("models/maxwell_patch_3d.toml")
    assert scene.geometry.X.shape == (578, 3) and scene.geometry.n_bars == 2433
    assert np.ptp(scene.geometry.X, axis=0) == pytest.approx([1.0, 1.0, 0.0625])
    small = scene.updated({"geometry.nx": 6, "geometry.ny": 6, "geometry.spacing": 0.2,
                           "protocol.end": 3.0, "output.every": 0.1})
    result = daetissue.simulate(small)
    assert result.success, result.message
    assert result.x.shape == (31, 72, 3)
    peak = np.abs(result.force).max()
    assert peak > 0.2
    assert np.abs(result.force + result.force_fixed).max() < 1e-7 * peak
    k = result.fields["effective_stiffness"]
    g = small.geometry
    d = np.abs(g.X[g.bars[:, 1]] - g.X[g.bars[:, 0]]) / g.rest_lengths[:, None]
    at_peak = np.argmin(np.abs(result.t - 1.0))
    mean = [k[at_peak, d[:, a] > 0.999].mean() for a in range(3)]
    assert mean[0] < min(mean[1], mean[2])          # the bars along the stretch soften most
    # every bar's stiffness is (3.19)'s k0 exp(-alpha ee^2)(1 - 2 alpha ee^2) of its own
    # strain (the 3D dynamics are checked against the reference solver in
    # test_reference_solver.py); and it relaxes after the pulse
    ee, alpha = result.fields["elastic_strain"], small.law.params["alpha"]
    assert np.abs(k - np.exp(-alpha * ee**2) * (1 - 2 * alpha * ee**2)).max() < 3e-15
    assert np.abs(ee[-1]).max() < np.abs(ee[at_peak]).max()
