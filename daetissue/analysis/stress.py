"""Nodal tensors fitted to the bars at each node: stress (3.29)-(3.30) and active length
(3.26)-(3.28).

Both are the same least-squares problem.  At node i with bars j of current directions
n_j (unit, pointing away from i) and given per-bar vectors v_j, the symmetric tensor T
minimising sum_j |T n_j - v_j|^2 solves

    A T = b,   A = sum_j N_j^T N_j,   b = sum_j N_j^T v_j,

with T written as its d(d+1)/2 independent components and N_j such that N_j T = T n_j
(3.29-3.30 in 2D; (3.28) for the active length, v_j = L_ij n_j).  The thesis's b carries
a factor 2 (from differentiating the square), which the left-hand side then needs too;
without it the fit is exact when it can be, as written here.

**Spanning check (Appendices A-B).**  A is positive definite -- the tensor is unique --
if and only if the directions n_j span the space.  That is tested on
M = sum_j n_j n_j^T: a node whose smallest eigenvalue of M is below ``span_tol`` times
its largest (all bars collinear, a single bar, no bar) gets NaN, and is listed in the
returned mask; no tensor is invented for it.

**Stress normalisation.**  (3.29) needs the traction of bar j on node i, a force per
unit facet measure (length in 2D, area in 3D).  We take

    t_j = N_j n_j / a_j,   a_j = 2 d V_i / (m_i l_j),

i.e. N_j l_j n_j m_i / (2 d V_i), with V_i the node's tributary measure (its Voronoi
cell area in 2D, see :func:`tributary_volume`), l_j the current length, m_i the number
of bars at the node and d the dimension: a_j is the base of a pyramid of height l_j/2
such that m_i such pyramids fill V_i.  In a regular lattice a_j is the Voronoi facet
(hexagonal lattice of spacing a: a/sqrt(3); square lattice: the spacing).  With it, at
every node whose bar directions are isotropic, sum_j n_j n_j^T = (m_i/d) I (a hexagonal
lattice stretched equally in all directions, a square lattice with both diagonals
likewise, the four-bar cross of a square lattice under any stretch along its bars),
the fit equals the virial stress (1 / 2 V_i) sum_j N_j l_j n_j n_j^T -- the exact
homogenised stress of the uniformly stretched lattice (sqrt(3) N / a times the identity
for a hexagonal lattice of bar tension N; N_x / h_y, N_y / h_x for the square one).
Elsewhere it is the thesis's least-squares estimate, not the virial stress.  Stresses are
Cauchy (current configuration), force per length in 2D and per area in 3D.
"""

import numpy as np

SPAN_TOL = 1e-8


def _components(dim):
    """Index pairs of the independent components of a symmetric tensor, in the
    thesis's order: 2D (xx, yy, xy), 3D (xx, yy, zz, xy, xz, yz)."""
    return [(0, 0), (1, 1), (0, 1)] if dim == 2 else [(0, 0), (1, 1), (2, 2), (0, 1),
                                                      (0, 2), (1, 2)]


def _N(n):
    """N_j (bars, d, m) with N_j @ T_vector = T n_j for symmetric T."""
    nb, dim = n.shape
    comps = _components(dim)
    N = np.zeros((nb, dim, len(comps)))
    for c, (p, q) in enumerate(comps):
        N[:, p, c] += n[:, q]
        if p != q:
            N[:, q, c] += n[:, p]
    return N


def directions(x, bars):
    """Unit directions (bars, d) from node i to node j and current lengths l."""
    d = x[bars[:, 1]] - x[bars[:, 0]]
    l = np.linalg.norm(d, axis=1)
    return d / l[:, None], l


def spanning(x, bars, n_nodes=None, span_tol=SPAN_TOL):
    """True for the nodes whose bar directions span the space (Appendices A-B)."""
    n_nodes = len(x) if n_nodes is None else n_nodes
    e, _ = directions(x, bars)
    M = np.zeros((n_nodes, x.shape[1], x.shape[1]))
    outer = e[:, :, None] * e[:, None, :]
    np.add.at(M, bars[:, 0], outer)
    np.add.at(M, bars[:, 1], outer)
    w = np.linalg.eigvalsh(M)
    return w[:, 0] > span_tol * np.maximum(w[:, -1], 1e-300)


def fit_nodal_tensor(x, bars, vectors, span_tol=SPAN_TOL):
    """Symmetric T_i minimising sum_j |T_i n_j - v_j|^2 at every node (module doc).

    ``vectors`` (bars, d) is v_j seen from node bars[j, 0]; node bars[j, 1] sees the
    bar from the other side, n -> -n, and gets -v_j (N^T N and N^T v are unchanged).
    Returns (T (nodes, d, d) with NaN where unresolved, unresolved mask (nodes,))."""
    x = np.asarray(x, float)
    n_nodes, dim = x.shape
    e, _ = directions(x, bars)
    N = _N(e)
    m = N.shape[2]
    AtA = np.einsum("bdi,bdj->bij", N, N)
    Atv = np.einsum("bdi,bd->bi", N, vectors)
    A = np.zeros((n_nodes, m, m))
    b = np.zeros((n_nodes, m))
    for end in (0, 1):
        np.add.at(A, bars[:, end], AtA)
        np.add.at(b, bars[:, end], Atv)
    ok = spanning(x, bars, n_nodes, span_tol)
    vec = np.full((n_nodes, m), np.nan)
    if ok.any():
        vec[ok] = np.linalg.solve(A[ok], b[ok][:, :, None])[:, :, 0]
    T = np.empty((n_nodes, dim, dim))
    for c, (p, q) in enumerate(_components(dim)):
        T[:, p, q] = T[:, q, p] = vec[:, c]
    return T, ~ok


def tributary_volume(x, bars, simplices=None):
    """V_i, the measure of each node's cell in configuration x.

    2D: the area of its Voronoi cell with the offset layer (2.8) (a partition of the
    plane, insensitive to ties of the triangulation such as a square lattice's
    diagonals), on the network's triangles unless ``simplices`` are given.
    3D: a quarter of the volume of the Delaunay tetrahedra of x at the node (boundary
    nodes get the part of their cell inside the hull; on degenerate lattices the share
    depends on how the ties are broken)."""
    x = np.asarray(x, float)
    n, dim = x.shape
    if dim == 2:
        from .tessellation import network_triangles, polygon_areas, voronoi_cells
        tri = network_triangles(x, bars) if simplices is None else simplices
        return polygon_areas(*voronoi_cells(x, tri, flat=True))
    from scipy.spatial import Delaunay
    S = Delaunay(x).simplices if simplices is None else simplices
    V = x[S]
    measure = np.abs(np.linalg.det(V[:, 1:] - V[:, :1])) / 6.0
    out = np.zeros(n)
    np.add.at(out, S.ravel(), np.repeat(measure / (dim + 1), dim + 1))
    return out


def nodal_stress(x, bars, tension, volume=None, span_tol=SPAN_TOL):
    """Nodal Cauchy stress (3.29)-(3.30) with the normalisation of the module doc.

    x (nodes, d) current positions; bars (bars, 2); tension (bars,) the bar tensions N
    (> 0 in traction); volume (nodes,) the tributary measures V_i (default
    :func:`tributary_volume`).  Returns (sigma (nodes, d, d), unresolved mask): NaN
    where the node's bars do not span the space, or where it has no cell (V_i = 0: in
    2D, a node that belongs to no triangle)."""
    x = np.asarray(x, float)
    n_nodes, dim = x.shape
    e, l = directions(x, bars)
    V = tributary_volume(x, bars) if volume is None else np.asarray(volume, float)
    m = np.bincount(bars.ravel(), minlength=n_nodes)
    scale = m / (2.0 * dim * np.where(V > 0, V, np.nan))
    # N_j l_j n_j is the same seen from either end up to the sign of n: fit with the
    # per-node factor left out (it is constant at each node), then scale.
    S, bad = fit_nodal_tensor(x, bars, (np.asarray(tension) * l)[:, None] * e, span_tol)
    bad |= ~(V > 0)                     # a node without a cell has no traction either
    return S * scale[:, None, None], bad


def active_length_tensor(x, bars, L, span_tol=SPAN_TOL):
    """Nodal active-length tensor L^i (3.26)-(3.28): symmetric, minimising
    1/2 sum_j |L^i n_j - L_ij n_j|^2 over the bars j at node i (L in length units).
    Returns (L^i (nodes, d, d), unresolved mask)."""
    x = np.asarray(x, float)
    e, _ = directions(x, bars)
    return fit_nodal_tensor(x, bars, np.asarray(L, float)[:, None] * e, span_tol)


def length_along(tensor, x, bars):
    """(3.26): L_ij = n_j . L^i n_j for every bar, from the tensor at its first node."""
    e, _ = directions(np.asarray(x, float), bars)
    return np.einsum("bi,bij,bj->b", e, tensor[bars[:, 0]], e)
