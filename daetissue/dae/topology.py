"""The remodelling rule and its root functions (thesis 2.2, 2.4; issue 13).

At every moment the bars are the edges of the r/R-filtered Delaunay triangulation of the
current cell centres (the filter of :mod:`daetissue.scene.points`, (2.5)-(2.7)).  A
:class:`Topology` is that answer at some positions, together with the root functions
that say when it stops being the answer: each is a dimensionless number, strictly
positive while the topology holds, and one crossing zero signals a possible change.

Every geometric predicate is evaluated *canonically*: on the node ids sorted, with the
sign of the permutation applied afterwards.  The same four (or three) nodes therefore give
bit-identical magnitudes whichever triangle they are seen from, and the value of a
flipped edge is exactly the negative of the edge it replaces.  That is what makes the
root functions and :func:`triangulate` agree exactly: at a root reported just past zero
(``g < 0``, tiny), :func:`triangulate` returns the changed topology and its own root
function for the change is ``-g > 0``, strictly positive (SUNDIALS ignores a root that
is exactly zero at a restart).

The predicates, all dimensionless:

* in-circle value of an edge a-b between triangles (a, b, c) and (b, a, d):
  ``-incircle(a, b, c, d) / (|ab|^2 |cd|^2)``, positive while d is outside the circle
  through a, b, c (the edge is Delaunay), zero when the four are cocircular;
* orientation of three nodes: twice the signed area over the sum of the squared side
  lengths (1/(2 sqrt 3) for the equilateral triangle, 1/4 for the right isosceles one);
* r/R of a triangle (:func:`daetissue.scene.points.radius_ratio`).

Ties and the hysteresis: an edge is flipped when its in-circle value is below
``-HYSTERESIS``; within ``|value| <= HYSTERESIS`` (cocircular quadruples, as in a square
lattice, where Delaunay is not unique) the diagonal is chosen by the tie rule: the one of
``previous`` (the topology before), else the diagonal whose direction is the closer to
``TIE_DIRECTION`` = (cos 1, sin 1) -- a property of the positions, not of the node ids,
so that renumbering the cells does not change the bars.  The root function of an edge
is ``value + HYSTERESIS``.

Holds (the decision where the rule cycles): at a stop where a flip moves the
equilibrium so that the rule would flip it back, the driver (daetissue.solvers.driver,
``Remodeller.at_stop``) *holds* the edges it made there (and the filter decisions).  A held edge is flipped only
when its in-circle value is below ``-HOLD_MARGIN`` (not ``-HYSTERESIS``); the hold
lasts while the value is within the band ``|value| <= HOLD_MARGIN`` and the edge is
there, and its root function is ``HOLD_MARGIN - |value|`` (both ends of the band).  So
the triangulation is Delaunay up to held edges, whose quadrilaterals are within
HOLD_MARGIN of cocircular (``Topology.held``).  A filter decision (kept or removed) is
held in the same way within ``|r/R - tol| <= RATIO_MARGIN`` (``held_kept``,
``held_removed``; a kept triangle inside the kept set is not watched, its hold is
checked at the next stop).
"""

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import Delaunay, QhullError

from ..scene.points import radius_ratio

#: half-width of the tie band of the normalised in-circle value (and of the hull's
#: orientation): well above its roundoff (~1e-14 for cells of unit size at coordinates
#: ~100), small enough that a flip happens within ~HYSTERESIS / (rate of the value) of
#: exact cocircularity (1e-9 s at a strain rate of 0.1/s)
HYSTERESIS = 1e-10
#: how far past cocircular a held edge's quadrilateral may go before the edge is flipped
#: back (normalised in-circle value, = sin(gamma + delta) |ca| |cb| |da| |db| / (|ab|^2
#: |cd|^2) with gamma, delta the angles opposite the edge: 1/4 sin of the opposite angles'
#: sum for a square, so 0.1 is an angle sum about 0.41 rad, 24 degrees, past pi there).
#: Sized for the equilibrium's jumps after a flip on the 500-cell 100% shear
#: (studies/remodelling.py --cases shear: held values up to 0.097, and 11 of its 316
#: stops withdrawn, where a jump went past the margin)
HOLD_MARGIN = 0.1
#: the same for a held decision of the r/R boundary filter: a triangle held removed is
#: kept again only above tol + RATIO_MARGIN, one held kept removed only below
#: tol - RATIO_MARGIN (r/R is 1/2 for the equilateral triangle)
RATIO_MARGIN = 0.05
#: the direction the tie rule prefers diagonals along (not a lattice direction)
TIE_DIRECTION = np.array([np.cos(1.0), np.sin(1.0)])
MAX_ROUNDS = 10_000         # rounds of flips / peels before the rule gives up
_NEXT = np.array([[1, 2], [2, 0], [0, 1]])      # edge k of a triangle omits vertex k


@dataclass
class Topology:
    """The rule's answer at some positions, and the root functions that watch it.

    Attributes
    ----------
    triangles : (nt, 3) int64
        The kept triangles, positively oriented, smallest node id first.
    bars : (nb, 2) int64
        Their edges, i < j, sorted lexicographically.
    boundary : bool
        Whether the r/R filter is re-applied (``[remodelling] boundary``).
    tol : float
        The r/R threshold.
    mesh : (nm, 3) int64
        The whole triangulation the rule started from (boundary=True: the Delaunay
        triangulation of the convex hull; boundary=False: the kept triangles).
    quads : (m, 4) int64
        Watched edges a-b with their triangles (a, b, c), (b, a, d): rows (a, b, c, d).
    kept_edge, removed : (k, 3) int64
        Kept triangles on the boundary of the kept set, and removed triangles (their
        r/R is watched against ``tol``).
    peelable : (h, 3) int64
        Triangles with one hull edge whose third node is inside (flattening: the node
        crosses the hull).
    corners : (v, 3) int64
        Consecutive hull nodes (a, b, c) (b turning inwards: b leaves the hull).
    held : (h,) int64
        Held edges of ``mesh`` (module doc), as sorted keys i * nodes + j (i < j): each
        is flipped only below -HOLD_MARGIN, and its root is ``HOLD_MARGIN - |value|``.
    held_kept, held_removed : (k,) int64
        Triangles of ``mesh`` whose filter decision is held (:func:`triangle_keys`):
        kept down to r/R = tol - RATIO_MARGIN, removed up to tol + RATIO_MARGIN.
    """

    triangles: np.ndarray
    bars: np.ndarray
    boundary: bool
    tol: float
    mesh: np.ndarray = field(repr=False, default=None)
    quads: np.ndarray = field(repr=False, default=None)
    kept_edge: np.ndarray = field(repr=False, default=None)
    removed: np.ndarray = field(repr=False, default=None)
    peelable: np.ndarray = field(repr=False, default=None)
    corners: np.ndarray = field(repr=False, default=None)
    held: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0, np.int64))
    held_kept: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0, np.int64))
    held_removed: np.ndarray = field(repr=False,
                                     default_factory=lambda: np.zeros(0, np.int64))
    _plans: tuple | None = field(repr=False, default=None, compare=False)
    _mesh_edges: np.ndarray | None = field(repr=False, default=None, compare=False)

    @property
    def n_roots(self) -> int:
        """Number of root functions (fixed for this object)."""
        return (len(self.quads) + len(self.kept_edge) + len(self.removed)
                + len(self.peelable) + len(self.corners))

    def roots(self, x: np.ndarray) -> np.ndarray:
        """Root-function values at positions ``x`` (nodes, 2), dimensionless, in the
        order: in-circle values of the watched edges + HYSTERESIS (HOLD_MARGIN -
        |value| for the held ones); r/R - tol of the kept boundary triangles; tol - r/R
        of the removed ones (RATIO_MARGIN - |r/R - tol| for the held ones); orientation
        - HYSTERESIS of the peelable hull triangles; orientation + HYSTERESIS of the
        hull corners.
        Every one is strictly positive while this topology is the rule's answer."""
        x = np.asarray(x, float)
        if self._plans is None:
            self._plans = tuple(_plan(a) for a in (self.quads, self.peelable,
                                                   self.corners))
            n = len(x)
            self._plans += (margins(self.quads, self.held, n) == HOLD_MARGIN,
                            self.holds(self.kept_edge, n), self.holds(self.removed, n))
        quads, peelable, corners, held, held_kept, held_removed = self._plans
        value = incircle_value(x, self.quads, quads)
        kept, removed = ratio(x, self.kept_edge), ratio(x, self.removed)
        # a held value is watched on both sides of its band: at -HOLD_MARGIN the edge
        # flips, at +HOLD_MARGIN the hold ends (the same for r/R about tol)
        return np.concatenate([
            np.where(held, HOLD_MARGIN - np.abs(value), value + HYSTERESIS),
            np.where(held_kept, RATIO_MARGIN - np.abs(kept - self.tol), kept - self.tol),
            np.where(held_removed, RATIO_MARGIN - np.abs(removed - self.tol),
                     self.tol - removed),
            orientation(x, self.peelable, peelable) - HYSTERESIS,
            orientation(x, self.corners, corners) + HYSTERESIS])

    def mesh_edges(self, n: int) -> np.ndarray:
        """:func:`edge_set` of ``mesh`` (n nodes), computed once: a stop asks for it
        at every rebuild of its cascade (:func:`undone`, :func:`triangulate`)."""
        if self._mesh_edges is None:
            self._mesh_edges = edge_set(self.mesh, n)
        return self._mesh_edges

    def holds(self, triangles: np.ndarray, n: int) -> np.ndarray:
        """Whether the filter decision of each of ``triangles`` (of ``mesh``) is held."""
        key = triangle_keys(triangles, n)
        return np.isin(key, self.held_kept) | np.isin(key, self.held_removed)

    def describe_root(self, k: int) -> str:
        """What root function ``k`` watches, in words (for events and messages)."""
        sizes = np.cumsum([len(self.quads), len(self.kept_edge), len(self.removed),
                           len(self.peelable), len(self.corners)])
        part = int(np.searchsorted(sizes, k, side="right"))
        row = k - (sizes[part - 1] if part else 0)
        ids = lambda a: "-".join(map(str, a))
        return [lambda: f"in-circle of edge {ids(self.quads[row, :2])}",
                lambda: f"r/R of kept triangle {ids(self.kept_edge[row])}",
                lambda: f"r/R of removed triangle {ids(self.removed[row])}",
                lambda: f"orientation of hull triangle {ids(self.peelable[row])}",
                lambda: f"hull corner at node {self.corners[row, 1]}"][part]()


# -- canonical predicates ------------------------------------------------------------

def _plan(ids):
    """The sorted node ids of each row and the sign of the sorting permutation."""
    m = ids.shape[1]
    inversions = sum((ids[:, i] > ids[:, j]).astype(np.int8)
                     for i in range(m) for j in range(i + 1, m))
    return np.sort(ids, axis=1), (1 - 2 * (inversions % 2)).astype(float)


def incircle_value(x: np.ndarray, quads: np.ndarray, plan=None) -> np.ndarray:
    """Normalised in-circle value of edges a-b, rows (a, b, c, d) of ``quads`` with
    (a, b, c) and (b, a, d) positively oriented: ``-incircle(a, b, c, d) / (|ab|^2
    |cd|^2)``, dimensionless, > 0 while the edge is Delaunay (d outside the circle through
    a, b, c), 0 when the four nodes are cocircular.  Computed on the sorted node ids
    (bit-identical for the flipped edge c-d, with the opposite sign); ``plan`` is
    ``_plan(quads)`` if already known."""
    if len(quads) == 0:
        return np.zeros(0)
    s, sign = _plan(quads) if plan is None else plan
    x0, y0 = x[:, 0], x[:, 1]
    X = x0[s]
    Y = y0[s]
    x1, x2, x3 = (X[:, k] - X[:, 0] for k in (1, 2, 3))
    y1, y2, y3 = (Y[:, k] - Y[:, 0] for k in (1, 2, 3))
    w1, w2, w3 = x1 * x1 + y1 * y1, x2 * x2 + y2 * y2, x3 * x3 + y3 * y3
    det = x1 * (y2 * w3 - w2 * y3) - y1 * (x2 * w3 - w2 * x3) + w1 * (x2 * y3 - y2 * x3)
    # det of rows (p_k - p0, |p_k - p0|^2) is < 0 when p0..p2 are counterclockwise and p3
    # inside their circle: the in-circle value of a Delaunay edge is then > 0
    sq = lambda i, j: ((x0[quads[:, j]] - x0[quads[:, i]]) ** 2
                       + (y0[quads[:, j]] - y0[quads[:, i]]) ** 2)
    norm = sq(0, 1) * sq(2, 3)
    return sign * det / np.maximum(norm, 1e-300)


def orientation(x: np.ndarray, triples: np.ndarray, plan=None) -> np.ndarray:
    """Twice the signed area of triangles (a, b, c) over the sum of their squared side
    lengths, dimensionless (> 0 counterclockwise); computed on the sorted node ids."""
    if len(triples) == 0:
        return np.zeros(0)
    s, sign = _plan(triples) if plan is None else plan
    X, Y = x[:, 0][s], x[:, 1][s]
    ux, uy, vx, vy = X[:, 1] - X[:, 0], Y[:, 1] - Y[:, 0], X[:, 2] - X[:, 0], Y[:, 2] - Y[:, 0]
    wx, wy = X[:, 2] - X[:, 1], Y[:, 2] - Y[:, 1]
    cross = ux * vy - uy * vx
    size = (ux * ux + uy * uy) + (vx * vx + vy * vy) + (wx * wx + wy * wy)
    return sign * cross / np.maximum(size, 1e-300)


def ratio(x: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """r/R of triangles stored smallest node id first (canonical, see module doc)."""
    return radius_ratio(x, triangles) if len(triangles) else np.zeros(0)


def canonical(triangles: np.ndarray) -> np.ndarray:
    """Triangles rotated so that the smallest node id comes first (orientation kept)."""
    t = np.asarray(triangles, np.int64).reshape(-1, 3)
    k = np.argmin(t, axis=1)
    return t[np.arange(len(t))[:, None], (k[:, None] + np.arange(3)) % 3]


def edge_keys(pairs: np.ndarray, n: int) -> np.ndarray:
    """Undirected keys min * n + max of node pairs (rows), int64."""
    p = np.asarray(pairs, np.int64).reshape(-1, 2)
    return np.minimum(p[:, 0], p[:, 1]) * n + np.maximum(p[:, 0], p[:, 1])


def triangle_keys(triangles: np.ndarray, n: int) -> np.ndarray:
    """Keys of triangles whatever their vertex order: (a n + b) n + c, a < b < c."""
    s = np.sort(np.asarray(triangles, np.int64).reshape(-1, 3), axis=1)
    return (s[:, 0] * n + s[:, 1]) * n + s[:, 2]


def filter_limits(triangles, tol, held_kept, held_removed, n):
    """The r/R below which the boundary filter removes each triangle: ``tol``, moved by
    RATIO_MARGIN for the held ones (keys ``held_kept`` down, ``held_removed`` up)."""
    limit = np.full(len(triangles), float(tol))
    if len(held_kept) or len(held_removed):
        key = triangle_keys(triangles, n)
        limit[np.isin(key, held_kept)] -= RATIO_MARGIN
        limit[np.isin(key, held_removed)] += RATIO_MARGIN
    return limit


def margins(quads: np.ndarray, held: np.ndarray, n: int) -> np.ndarray:
    """How far below zero each edge a-b of ``quads`` may go before it is flipped:
    HOLD_MARGIN for the held edges (keys ``held``), HYSTERESIS for the others."""
    if len(held) == 0:
        return np.full(len(quads), HYSTERESIS)
    return np.where(np.isin(edge_keys(quads[:, :2], n), held), HOLD_MARGIN, HYSTERESIS)


# -- the triangulation's structure ------------------------------------------------------

def _edges(tri, n):
    """Directed edges (u, v) of every triangle (u -> v counterclockwise), their opposite
    vertex, and an undirected key i * n + j (i < j)."""
    u, v = tri[:, _NEXT[:, 0]].ravel(), tri[:, _NEXT[:, 1]].ravel()
    opp = tri.ravel()
    key = np.minimum(u, v) * n + np.maximum(u, v)
    return u, v, opp, key


def _interior(tri, n):
    """Interior edges as quads (a, b, c, d) and which triangles they join; boundary
    edges as directed (u, v) pairs."""
    u, v, opp, key = _edges(tri, n)
    order = np.argsort(key, kind="stable")
    k = key[order]
    pair = np.flatnonzero(k[1:] == k[:-1])            # the two sides of an interior edge
    first, second = order[pair], order[pair + 1]
    quads = np.column_stack([u[first], v[first], opp[first], opp[second]])
    sides = np.column_stack([first // 3, second // 3])
    single = np.ones(len(k), bool)
    single[pair] = single[pair + 1] = False
    lone = order[single]
    return quads, sides, np.column_stack([u[lone], v[lone]]), lone


def _closer_to_tie_direction(x, quads):
    """Whether the other diagonal c-d is preferred to a-b by direction (tie rule)."""
    cos = lambda i, j: np.abs((x[quads[:, j]] - x[quads[:, i]]) @ TIE_DIRECTION) / \
        np.maximum(np.linalg.norm(x[quads[:, j]] - x[quads[:, i]], axis=1), 1e-300)
    return cos(2, 3) > cos(0, 1)


def _lawson(x, tri, prefer=None, held=()):
    """Lawson flips until no interior edge is below -HYSTERESIS (a held edge, keys
    ``held``: below -HOLD_MARGIN) and every tie has the preferred diagonal (``prefer``:
    set of undirected keys of the previous topology's edges, which win ties; else the
    tie direction; a held edge is kept).  Each round flips a set of edges with no
    triangle in common, most negative first."""
    n = len(x)
    for _ in range(MAX_ROUNDS):
        quads, sides, _, _ = _interior(tri, n)
        value = incircle_value(x, quads)
        margin = margins(quads, held, n)
        # a held diagonal c-d missing (qhull's triangulation has a-b) is put back while
        # its value -value(a-b) (bit for bit, canonical) is not below -HOLD_MARGIN
        back = margins(quads[:, [2, 3, 1, 0]], held, n) == HOLD_MARGIN
        flip = (value < -margin) | (back & (value <= HOLD_MARGIN))
        tie = (np.abs(value) <= HYSTERESIS) & (margin == HYSTERESIS) & ~back
        if tie.any():
            q = quads[tie]
            other = _closer_to_tie_direction(x, q)
            if prefer is not None:
                has_ab, has_cd = (np.isin(edge_keys(q[:, [0, 1]], n), prefer),
                                  np.isin(edge_keys(q[:, [2, 3]], n), prefer))
                other = np.where(has_ab != has_cd, has_cd, other)
            flip[tie] = other
        if not flip.any():
            return tri
        used = np.zeros(len(tri), bool)
        tri = tri.copy()
        for e in np.flatnonzero(flip)[np.argsort(value[flip], kind="stable")]:
            t1, t2 = sides[e]
            if used[t1] or used[t2]:
                continue
            used[t1] = used[t2] = True
            a, b, c, d = quads[e]
            tri[t1], tri[t2] = (a, d, c), (b, c, d)
    raise RuntimeError(f"the Lawson flips did not settle in {MAX_ROUNDS} rounds")


def _hull(tri, n, interior=None):
    """Peelable hull triangles (one hull edge, third node inside) and the hull corners
    (a, b, c): b between its hull neighbours, counterclockwise (``interior``: the
    triangulation's :func:`_interior`, if already known)."""
    _, _, lone_uv, lone = _interior(tri, n) if interior is None else interior
    on_hull = np.zeros(n, bool)
    on_hull[lone_uv.ravel()] = True
    t_of = lone // 3
    count = np.bincount(t_of, minlength=len(tri))
    opposite = tri.ravel()[lone]
    peel = (count[t_of] == 1) & ~on_hull[opposite]
    peelable = tri[t_of[peel]]
    prev, nxt = -np.ones(n, np.int64), -np.ones(n, np.int64)
    nxt[lone_uv[:, 0]], prev[lone_uv[:, 1]] = lone_uv[:, 1], lone_uv[:, 0]
    b = lone_uv[:, 0]
    corners = np.column_stack([prev[b], b, nxt[b]])
    return peelable, corners


def _peel(x, tri):
    """Remove, one at a time, the hull triangles flat to within HYSTERESIS (orientation
    <= HYSTERESIS) whose third node is inside: a node on the hull to roundoff (a straight
    side of a lattice) is a hull node, whatever qhull made of it."""
    n = len(x)
    for _ in range(MAX_ROUNDS):
        peelable, _ = _hull(tri, n)
        flat = np.flatnonzero(orientation(x, peelable) <= HYSTERESIS)
        if flat.size == 0:
            return tri
        drop = canonical(peelable[flat[:1]])[0]
        tri = tri[~np.all(canonical(tri) == drop, axis=1)]
    raise RuntimeError(f"the hull peeling did not settle in {MAX_ROUNDS} rounds")


def _filter(x, tri, tol):
    """The repeated boundary filter of :func:`daetissue.scene.points.filter_boundary`
    (every boundary triangle with r/R < tol removed at once, until none is; ``tol`` one
    number or one per triangle), on integer edge keys: the kept mask, and which kept
    triangles are on the kept set's boundary."""
    n = len(x)
    r = ratio(x, tri)
    key = _edges(tri, n)[3].reshape(-1, 3)
    _, edge = np.unique(key, return_inverse=True)
    edge = edge.reshape(-1, 3)
    keep = np.ones(len(tri), bool)
    for _ in range(MAX_ROUNDS):
        count = np.bincount(edge[keep].ravel(), minlength=edge.max() + 1 if edge.size else 0)
        exposed = keep & (count[edge] == 1).any(axis=1)
        drop = exposed & (r < tol)
        if not drop.any():
            return keep, exposed
        keep &= ~drop
    raise RuntimeError(f"the boundary filter did not settle in {MAX_ROUNDS} passes")


def edge_set(tri: np.ndarray, n: int) -> np.ndarray:
    """The sorted unique keys i * n + j (i < j) of the edges of triangles."""
    return np.unique(_edges(tri, n)[3])


def bars_of(tri: np.ndarray, n: int) -> np.ndarray:
    """The unique edges (i < j) of triangles, sorted lexicographically (as
    :func:`daetissue.scene.points.simplex_edges`)."""
    key = edge_set(tri, n)
    return np.column_stack([key // n, key % n]).astype(np.int64)


def _delaunay(x):
    """qhull's Delaunay triangles of x, positively oriented (every node a vertex)."""
    try:
        d = Delaunay(x)
    except (QhullError, ValueError) as exc:
        raise ValueError(f"no Delaunay triangulation of the positions ({exc})") from None
    if len(d.coplanar):
        raise ValueError(f"nodes {d.coplanar[:, 0].tolist()} coincide with others: no "
                         f"triangulation has them as vertices")
    tri = d.simplices.astype(np.int64)
    P = x[tri]
    turn = ((P[:, 1, 0] - P[:, 0, 0]) * (P[:, 2, 1] - P[:, 0, 1])
            - (P[:, 1, 1] - P[:, 0, 1]) * (P[:, 2, 0] - P[:, 0, 0]))
    tri[turn < 0, :2] = tri[turn < 0, 1::-1]
    return tri


def _reusable(x, previous):
    """Where to start the flips at x: the previous topology's whole triangulation if it
    is still one of x (every triangle counterclockwise, every hull corner convex, both
    by more than HYSTERESIS, every node a vertex), else qhull's Delaunay triangulation.
    Lawson's flips reach the Delaunay triangulation from any triangulation of the same
    nodes, so the start changes the cost, not the answer (the tie rule decides ties)."""
    if previous is None or not previous.boundary or previous.mesh is None:
        return _delaunay(x)
    mesh = previous.mesh
    n = len(x)
    if np.bincount(mesh.ravel(), minlength=n).min() == 0:
        return _delaunay(x)
    _, corners = _hull(mesh, n)
    if orientation(x, mesh).min() > HYSTERESIS and (
            len(corners) == 0 or orientation(x, corners).min() > HYSTERESIS):
        return mesh
    return _delaunay(x)


def _settle(x, tri, prefer, hull, held=()):
    """Peel (if ``hull``) and flip (``held`` edges only below -HOLD_MARGIN) until neither
    changes anything."""
    flipped = None              # what the flips last returned: its last round flipped none
    for _ in range(MAX_ROUNDS):
        before = tri
        if hull:
            tri = _peel(x, tri)
        if tri is flipped:      # nothing peeled since: the flips would find none again
            return canonical(tri)
        tri = flipped = _lawson(x, tri, prefer, held)
        if len(tri) == len(before) and np.array_equal(tri, before):
            return canonical(tri)
    raise RuntimeError(f"peeling and flipping did not settle in {MAX_ROUNDS} rounds")


# -- the rule ---------------------------------------------------------------------------

def triangulate(x: np.ndarray, tol: float, boundary: bool = True,
                previous: Topology | None = None, prefer: np.ndarray | None = None,
                hold: np.ndarray | None = None, hold_filter: np.ndarray | None = None
                ) -> Topology:
    """The rule at positions ``x`` (nodes, 2): the r/R-filtered Delaunay triangulation.

    Parameters
    ----------
    x : (nodes, 2) array
        Current cell centres, length units.
    tol : float
        The r/R threshold of the boundary filter (scene ``geometry.filter``, 0.2).
    boundary : bool
        True: qhull's Delaunay triangulation, hull triangles flat to within HYSTERESIS
        peeled, Lawson flips with the tie rule (module doc), then the repeated boundary
        filter of :func:`daetissue.scene.points.filter_boundary`.  False: ``previous``
        is required and only its interior edges flip (edges shared by two kept
        triangles); the boundary edges stay those of ``previous``.
    previous : Topology, optional
        The topology before; its edges win ties.
    prefer : (k, 2) int array, optional
        Edges that win ties when ``previous`` is not given (the scene's bars at t = 0).
    hold : (h, 2) int array, optional
        Edges to hold from now on, besides ``previous.held`` (module doc): each is
        flipped only below -HOLD_MARGIN.  The result holds those still interior edges
        of its triangulation.
    hold_filter : (k, 3) int array, optional
        Triangles whose filter decision in ``previous`` (kept or removed) is held from
        now on, besides ``previous.held_kept`` / ``held_removed``; the result holds
        those whose decision it keeps.

    The flips start from ``previous.mesh`` where that is still a triangulation of x
    (:func:`_reusable`), else from qhull's: the bars are the same, qhull's cost is saved.

    Returns
    -------
    Topology
        Its :meth:`Topology.roots` are >= 0 at ``x`` (strictly > 0 except on an exact
        tie of r/R with ``tol``).
    """
    x = np.asarray(x, float)
    n = len(x)
    if x.ndim != 2 or x.shape[1] != 2:
        raise ValueError(f"positions must be (nodes, 2), got {x.shape}")
    keys = None
    if previous is not None and previous.mesh is not None:
        keys = previous.mesh_edges(n)
    elif prefer is not None:
        keys = np.unique(edge_keys(prefer, n))
    held = np.zeros(0, np.int64) if previous is None else previous.held
    if hold is not None:
        held = np.union1d(held, edge_keys(hold, n))
    if not boundary:
        if previous is None:
            raise ValueError("boundary = False needs the previous topology")
        mesh = _settle(x, previous.triangles, keys, hull=False, held=held)
        quads, _, _, _ = _interior(mesh, n)
        empty = np.zeros((0, 3), np.int64)
        return Topology(mesh, bars_of(mesh, n), False, float(tol), mesh, quads,
                        empty, empty, empty, empty, still_held(x, quads, held, n))
    held_kept, held_removed = ((np.zeros(0, np.int64),) * 2 if previous is None else
                               (previous.held_kept, previous.held_removed))
    if hold_filter is not None:
        key = triangle_keys(hold_filter, n)
        was_kept = np.isin(key, triangle_keys(previous.triangles, n))
        held_kept = np.union1d(held_kept, key[was_kept])
        held_removed = np.union1d(held_removed, key[~was_kept])
    mesh = _settle(x, _reusable(x, previous), keys, hull=True, held=held)
    keep, exposed = _filter(x, mesh, filter_limits(mesh, tol, held_kept, held_removed, n))
    kept = mesh[keep]
    interior = _interior(mesh, n)
    quads = interior[0]
    peelable, corners = _hull(mesh, n, interior)
    # a filter decision stays held while it stands and r/R is within its band
    band = np.abs(ratio(x, mesh) - tol) <= RATIO_MARGIN
    return Topology(kept, bars_of(kept, n), True, float(tol), mesh, quads,
                    mesh[exposed], mesh[~keep], canonical(peelable), corners,
                    still_held(x, quads, held, n),
                    np.intersect1d(held_kept, triangle_keys(mesh[keep & band], n)),
                    np.intersect1d(held_removed, triangle_keys(mesh[~keep & band], n)))


def stands(topology: Topology, x: np.ndarray) -> bool:
    """Whether ``triangulate(x, topology.tol, topology.boundary, previous=topology)``
    would return ``topology`` itself, decided without triangulating: every root
    function > 0 at x (no flip, no peel, no filter decision changes, no held value
    left its band), the mesh still a triangulation of x that the rule starts from
    (every triangle and hull corner counterclockwise by more than HYSTERESIS, every
    node a vertex, as :func:`_reusable` asks), and every held filter decision within
    its band (kept triangles inside the kept set are not watched by the roots).  Costs
    one roots evaluation (0.5 ms at 2000 cells, against 20 ms for the rule)."""
    x = np.asarray(x, float)
    n = len(x)
    if topology.n_roots and topology.roots(x).min() <= 0:
        return False
    corners = topology.corners
    if orientation(x, topology.mesh).min(initial=np.inf) <= HYSTERESIS or (
            len(corners) and orientation(x, corners).min() <= HYSTERESIS):
        return False
    if topology.boundary and np.bincount(topology.mesh.ravel(), minlength=n).min() == 0:
        return False                    # a node off the mesh: the rule starts from qhull
    held = np.union1d(topology.held_kept, topology.held_removed)
    if len(held):
        triangles = topology.mesh[np.isin(triangle_keys(topology.mesh, n), held)]
        if (np.abs(ratio(x, triangles) - topology.tol) > RATIO_MARGIN).any():
            return False
    return True


def still_held(x: np.ndarray, quads: np.ndarray, held: np.ndarray, n: int) -> np.ndarray:
    """The keys of ``held`` that are interior edges a-b of ``quads`` with in-circle
    values within the band |value| <= HOLD_MARGIN at x (a hold ends when its edge is
    flipped, leaves the triangulation or leaves the band)."""
    if len(held) == 0:
        return np.zeros(0, np.int64)
    mine = np.isin(edge_keys(quads[:, :2], n), held)
    inside = np.abs(incircle_value(x, quads[mine])) <= HOLD_MARGIN
    return np.unique(edge_keys(quads[mine][inside][:, :2], n))


def undone(start: Topology, now: Topology, rule: Topology, n: int):
    """What a stop changed (from ``start`` to ``now``) that ``rule`` would undo: the
    edges of ``now``'s triangulation made at the stop and missing from ``rule``'s, as
    (k, 2) pairs, and the triangles of ``now``'s whose filter decision (kept or
    removed) the stop changed and ``rule`` changes back, (h, 3): what the driver holds
    (daetissue.solvers.driver, ``Remodeller.at_stop``)."""
    # edge and triangle keys are unique within one triangulation
    made = np.setdiff1d(now.mesh_edges(n), start.mesh_edges(n), assume_unique=True)
    edges = np.setdiff1d(made, rule.mesh_edges(n), assume_unique=True)
    key = triangle_keys(now.mesh, n)
    kept = lambda t: np.isin(key, triangle_keys(t.triangles, n), assume_unique=True)
    within = lambda t: np.isin(key, triangle_keys(t.mesh, n), assume_unique=True)
    changed = within(start) & (kept(start) != kept(now))
    back = changed & within(rule) & (kept(rule) != kept(now))
    return np.column_stack([edges // n, edges % n]), now.mesh[back]


def initial_topology(geometry, tol: float, boundary: bool) -> Topology:
    """The topology at t = 0 whose bars are exactly ``geometry.bars``.

    The rule is applied at the reference positions ``geometry.X`` (boundary=True: from
    scratch, the scene's own diagonals winning ties; boundary=False: from the scene's
    kept triangles ``geometry.simplices``) and its bars are checked against the
    scene's connectivity: a ValueError says how many differ otherwise (e.g. cells dropped
    by ``isolated = "drop"`` changed the Delaunay triangulation of those left).
    """
    X = np.asarray(geometry.X, float)
    if X.shape[1] != 2:
        raise ValueError(f"remodelling is 2D only, the geometry is {X.shape[1]}D")
    if boundary:
        topo = triangulate(X, tol, True, prefer=geometry.bars)
    else:
        if geometry.simplices is None:
            raise ValueError("boundary = False needs the scene's triangles "
                             "(a points geometry)")
        start = Topology(canonical(geometry.simplices), geometry.bars, False, float(tol),
                         canonical(geometry.simplices))
        topo = triangulate(X, tol, False, previous=start)
    bars = np.unique(np.sort(np.asarray(geometry.bars, np.int64), axis=1), axis=0)
    if not np.array_equal(topo.bars, bars):
        n = len(X)
        a, b = (set((v[:, 0] * n + v[:, 1]).tolist()) for v in (topo.bars, bars))
        raise ValueError(f"the scene's {len(bars)} bars are not the rule's at t = 0: "
                         f"{len(b - a)} bars not in the filtered Delaunay triangulation, "
                         f"{len(a - b)} missing")
    return topo
