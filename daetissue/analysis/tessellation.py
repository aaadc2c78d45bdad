"""Cell boundaries for display (thesis 2.5), 2D only, at any configuration.

Both tessellations start from the triangles of the network (held fixed, as the thesis
holds the connectivity) and from a layer of *offset nodes* outside the tissue (2.8):
every boundary node x gets one offset node x + eps n, with n the normalised sum of the
outward unit normals of its boundary edges and eps the mean bar length of the current
configuration (the thesis's eps = 1 for cells of unit size).  Every original node is
then strictly inside the convex hull of the original and offset nodes, so its Voronoi
cell is bounded; the offset nodes' own cells are discarded.

* :func:`voronoi_cells` -- Voronoi cells of the original nodes among original + offset
  nodes (2.5.1).  In a deformed configuration they need not match the held
  connectivity: cells may cross bars (the thesis's Fig. 2.5).
* :func:`barycentric_cells` -- the tessellation built on the triangle barycentres (2.9,
  xi = (1/3, 1/3)).  The triangles are the network's plus a strip joining each
  boundary edge to its offset nodes; the cell of node i is bounded by the segments
  barycentre -> bar midpoint -> next barycentre around i (the median dual), so the
  junctions of three cells are the barycentres (2.9) and each cell boundary crosses
  its bars at their midpoints.  Each triangle is cut into three pieces of equal area,
  one per vertex: as long as no triangle inverts, the cells tile the tissue and never
  cross (the thesis's argument for this tessellation), and a cell's area is a third
  of the area of its triangles.

Cells are returned as a list of (k, 2) vertex arrays, counter-clockwise, one per node.

A remodelling run has a network per output time: its cells at output k are built on
the triangles of the bars alive then, in the positions then
(:func:`daetissue.analysis.fields.triangles`); a node that belongs to no triangle of
that network has an empty cell.
"""

import numpy as np
from scipy.spatial import Delaunay, QhullError

from ..errors import DaetissueError


def _ccw(x, tri):
    """Reorder triangles to counter-clockwise in configuration x."""
    tri = np.array(tri, dtype=np.int64, copy=True)
    if len(tri) == 0:
        return tri.reshape(0, 3)
    a, b, c = x[tri[:, 0]], x[tri[:, 1]], x[tri[:, 2]]
    cross = (b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0]
    tri[cross < 0, 1:] = tri[cross < 0, :0:-1]
    return tri


def signed_areas(x, tri):
    """Signed areas of the triangles in configuration x (> 0: counter-clockwise)."""
    a, b, c = x[tri[:, 0]], x[tri[:, 1]], x[tri[:, 2]]
    return 0.5 * ((b - a)[:, 0] * (c - a)[:, 1] - (b - a)[:, 1] * (c - a)[:, 0])


def polygon_area(P):
    """Shoelace area of a polygon (k, 2); positive when counter-clockwise."""
    x, y = P[:, 0], P[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def polygon_areas(V, counts):
    """Shoelace areas of polygons given as all their vertices V (m, 2), polygon after
    polygon, and the vertex count of each (0 for an empty one)."""
    counts = np.asarray(counts)
    if len(V) == 0:
        return np.zeros(len(counts))
    start = np.cumsum(counts) - counts
    nxt = np.arange(len(V)) + 1
    full = counts > 0
    nxt[(start + counts - 1)[full]] = start[full]
    cross = V[:, 0] * V[nxt, 1] - V[:, 1] * V[nxt, 0]
    owner = np.repeat(np.arange(len(counts)), counts)
    return 0.5 * np.bincount(owner, cross, minlength=len(counts))


def _pair_keys(pairs, n):
    p = np.sort(np.asarray(pairs, np.int64).reshape(-1, 2), axis=1)
    return p[:, 0] * n + p[:, 1]


def network_triangles(X, bars):
    """The triangles of a 2D network in its reference configuration X.

    The Delaunay triangles of X whose three edges are bars: for a ``points`` geometry
    exactly the triangles kept by the boundary filter (a triangle the filter removed
    has an edge that no kept triangle shares, so not a bar).  Ties of the Delaunay
    triangulation (four cocircular nodes, as in a square lattice) are broken towards
    the bars by flipping a shared non-bar edge whose other diagonal is a bar.  A network
    without such triangles (a lattice with no diagonals) gets the Delaunay triangles.
    """
    X = np.asarray(X, float)
    n = len(X)
    if X.shape[1] != 2:
        raise DaetissueError("cell boundaries are drawn for 2D tissues only")
    try:
        tri = _ccw(X, Delaunay(X).simplices)
    except (QhullError, ValueError):
        return np.zeros((0, 3), np.int64)
    bar_keys = np.unique(_pair_keys(bars, n))
    is_bar = lambda a, b: np.isin(_pair_keys(np.column_stack([a, b]), n), bar_keys)
    for _ in range(10):                       # ties are isolated: one or two passes
        a, b = tri[:, [1, 2, 0]], tri[:, [2, 0, 1]]     # edge k opposite vertex k
        key = _pair_keys(np.stack([a, b], -1), n).reshape(-1, 3)
        flat = key.ravel()
        order = np.argsort(flat, kind="stable")
        same = np.flatnonzero(flat[order[1:]] == flat[order[:-1]])
        h1, h2 = order[same], order[same + 1]           # the two sides of inner edges
        t1, k1, t2, k2 = h1 // 3, h1 % 3, h2 // 3, h2 % 3
        ea, eb = tri[t1, (k1 + 1) % 3], tri[t1, (k1 + 2) % 3]
        c, d = tri[t1, k1], tri[t2, k2]
        flip = ~is_bar(ea, eb) & is_bar(c, d)
        # one flip per triangle per pass
        t_all = np.concatenate([t1[flip], t2[flip]])
        once = np.bincount(t_all, minlength=len(tri))
        flip &= (once[t1] == 1) & (once[t2] == 1)
        if not flip.any():
            break
        new1 = np.column_stack([ea[flip], d[flip], c[flip]])
        new2 = np.column_stack([d[flip], eb[flip], c[flip]])
        keep = np.ones(len(tri), bool)
        keep[t1[flip]] = keep[t2[flip]] = False
        tri = _ccw(X, np.vstack([tri[keep], new1, new2]))
    edges = np.stack([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]], 1)
    all_bars = np.isin(_pair_keys(edges, n), bar_keys).reshape(-1, 3).all(axis=1)
    return tri[all_bars] if all_bars.any() else tri


def boundary_edges(tri):
    """Directed boundary edges (a -> b, the tissue on the left) of ccw triangles."""
    e = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
    n = int(tri.max()) + 1
    fwd, rev = e[:, 0] * n + e[:, 1], e[:, 1] * n + e[:, 0]
    return e[~np.isin(fwd, rev)]


def offset_layer(x, tri, eps=None):
    """The offset nodes (2.8): boundary node ids, their offset positions, and eps.

    ``eps`` defaults to the mean edge length of the triangles in configuration x."""
    x = np.asarray(x, float)
    if eps is None:
        edges = np.concatenate([tri[:, [0, 1]], tri[:, [1, 2]], tri[:, [2, 0]]])
        eps = float(np.linalg.norm(x[edges[:, 1]] - x[edges[:, 0]], axis=1).mean())
    be = boundary_edges(tri)
    d = x[be[:, 1]] - x[be[:, 0]]
    normal = np.column_stack([d[:, 1], -d[:, 0]]) / np.linalg.norm(d, axis=1)[:, None]
    nodes = np.unique(be)
    where = np.searchsorted(nodes, be)
    sum_n = np.zeros((nodes.size, 2))
    np.add.at(sum_n, where[:, 0], normal)
    np.add.at(sum_n, where[:, 1], normal)
    length = np.linalg.norm(sum_n, axis=1)
    # a node where the boundary folds back on itself: take one of its edges' normals
    first = np.zeros((nodes.size, 2))
    first[where[::-1, 0]] = normal[::-1]
    sum_n = np.where(length[:, None] > 1e-9, sum_n, first)
    sum_n /= np.linalg.norm(sum_n, axis=1)[:, None]
    return nodes, x[nodes] + eps * sum_n, eps, be


def _cells_around(x, centres, simplices, n):
    """Polygons of nodes 0..n-1 from per-triangle points, sorted by angle around the
    node (the points of the corners of ``simplices`` at node i form the cell of i):
    all vertices (m, 2), cell after cell, and the vertex count of each cell."""
    corner = simplices.ravel()
    c = np.repeat(centres, 3, axis=0)
    own = corner < n
    corner, c = corner[own], c[own]
    angle = np.arctan2(c[:, 1] - x[corner, 1], c[:, 0] - x[corner, 0])
    order = np.lexsort((angle, corner))
    return c[order], np.bincount(corner, minlength=n)


def split_cells(V, counts):
    """The list of polygons from all vertices and the vertex count of each."""
    return np.split(V, np.cumsum(counts)[:-1])


def circumcentres(P, tri):
    """Circumcentres of triangles (t, 3) of points P (n, 2)."""
    a, b, c = P[tri[:, 0]], P[tri[:, 1]], P[tri[:, 2]]
    b, c = b - a, c - a
    d = 2 * (b[:, 0] * c[:, 1] - b[:, 1] * c[:, 0])
    bb, cc = (b * b).sum(axis=1), (c * c).sum(axis=1)
    return a + np.column_stack([c[:, 1] * bb - b[:, 1] * cc, b[:, 0] * cc - c[:, 0] * bb]) / d[:, None]


def voronoi_cells(x, tri, eps=None, flat=False):
    """Bounded Voronoi cells of every node of configuration x (n, 2), with the offset
    layer (2.8) built on the boundary of the triangles ``tri``.

    The Voronoi vertices are the circumcentres of the Delaunay triangles of the
    original and offset nodes, and the cell of node i is the polygon of the
    circumcentres of its triangles in angular order (a Voronoi cell is convex and holds
    its node); a node on the hull of that set would have an unbounded cell, which the
    offset layer excludes.  Four cocircular nodes (a square lattice) repeat a vertex.
    Cells of nodes that belong to no triangle of ``tri`` are left empty (0, 2).
    ``flat``: return (all vertices, vertex count per cell) instead of a list."""
    x = np.asarray(x, float)
    tri = _ccw(x, tri)
    n = len(x)
    _, off, _, _ = offset_layer(x, tri, eps)
    pts = np.vstack([x, off])
    dt = Delaunay(pts)
    used = np.zeros(n, bool)
    used[np.unique(tri)] = True
    on_hull = np.zeros(len(pts), bool)
    on_hull[dt.convex_hull.ravel()] = True
    bad = np.flatnonzero(used & on_hull[:n])
    if bad.size:
        raise DaetissueError(f"the Voronoi cell of node {bad[0]} is unbounded "
                             f"({bad.size} such nodes): the offset layer does not "
                             f"enclose it")
    S = dt.simplices
    S = np.where(used[np.minimum(S, n - 1)] | (S >= n), S, n + len(off))  # drop unused
    V, counts = _cells_around(x, circumcentres(pts, dt.simplices), S, n)
    return (V, counts) if flat else split_cells(V, counts)


def extended_triangles(x, tri, eps=None):
    """Positions of the original + offset nodes and the triangles joining them: the
    network's triangles plus (a, a', b'), (a, b', b) for each boundary edge a -> b."""
    x = np.asarray(x, float)
    tri = _ccw(x, tri)
    n = len(x)
    nodes, off, _, be = offset_layer(x, tri, eps)
    oid = np.full(n, -1)
    oid[nodes] = n + np.arange(nodes.size)
    a, b = be[:, 0], be[:, 1]
    strip = np.vstack([np.column_stack([a, oid[a], oid[b]]),
                       np.column_stack([a, oid[b], b])])
    return np.vstack([x, off]), np.vstack([tri, strip])


def barycentric_cells(x, tri, eps=None, flat=False):
    """Barycentric cells (2.9) of every node of configuration x (n, 2) (see module doc).
    Cells of nodes that belong to no triangle are left empty (0, 2).
    ``flat``: return (all vertices, vertex count per cell) instead of a list."""
    x = np.asarray(x, float)
    n = len(x)
    xe, te = extended_triangles(x, tri, eps)
    centroid = xe[te].mean(axis=1)
    corner = te.ravel()                                   # node of each corner
    after = np.roll(te, -1, axis=1).ravel()               # next vertex, ccw
    c = np.repeat(centroid, 3, axis=0)
    own = corner < n
    corner, after, c = corner[own], after[own], c[own]
    angle = np.arctan2(c[:, 1] - xe[corner, 1], c[:, 0] - xe[corner, 0])
    order = np.lexsort((angle, corner))
    corner, after, c = corner[order], after[order], c[order]
    mid = 0.5 * (xe[corner] + xe[after])
    V = np.stack([mid, c], axis=1).reshape(-1, 2)
    counts = 2 * np.bincount(corner, minlength=n)
    return (V, counts) if flat else split_cells(V, counts)


def cells(x, tri, kind="barycentric", eps=None):
    """``kind`` = "voronoi" or "barycentric" cells of configuration x."""
    if kind == "voronoi":
        return voronoi_cells(x, tri, eps)
    if kind == "barycentric":
        return barycentric_cells(x, tri, eps)
    raise DaetissueError(f"cells {kind!r}: must be 'voronoi', 'barycentric' or 'none'")
