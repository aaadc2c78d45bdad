"""Node positions and bar connectivity of a tissue (thesis Ch. 2).

A :class:`Geometry` is the reference configuration: node positions ``X`` (nodes x dim)
and bars ``bars`` (bars x 2, node ids).  Builders here make the scene types of the
interface page; boundary sets are selected from named sides of the bounding box.
"""

from dataclasses import dataclass

import numpy as np

from .errors import SceneError

AXES = {"x": 0, "y": 1, "z": 2}
SIDES = {"left": (0, "min"), "right": (0, "max"), "bottom": (1, "min"),
         "top": (1, "max"), "back": (2, "min"), "front": (2, "max")}


@dataclass
class Geometry:
    X: np.ndarray          # reference positions, (nodes, dim)
    bars: np.ndarray       # node ids, (bars, 2)

    @property
    def dim(self):
        return self.X.shape[1]

    @property
    def n_nodes(self):
        return self.X.shape[0]

    @property
    def n_bars(self):
        return self.bars.shape[0]

    @property
    def rest_lengths(self):
        """Initial (stress-free) lengths L0 = |X_j - X_i|."""
        return np.linalg.norm(self.X[self.bars[:, 1]] - self.X[self.bars[:, 0]], axis=1)

    def check(self, source):
        """Refuse bars of zero length and bars joining a node to itself."""
        L0 = self.rest_lengths
        scale = max(np.ptp(self.X, axis=0).max(), 1e-300)
        short = np.flatnonzero(L0 <= 1e-12 * scale)
        if short.size:
            b = short[0]
            i, j = self.bars[b]
            raise SceneError(source, "geometry",
                             f"bar {b} (nodes {i}-{j}) has zero length"
                             + (f" ({short.size} such bars)" if short.size > 1 else ""))


def bar(length=1.0):
    """One bar: node 0 at the origin, node 1 at (length, 0)."""
    return Geometry(np.array([[0.0, 0.0], [float(length), 0.0]]), np.array([[0, 1]]))


def grid(nx, ny, spacing=1.0, diagonals="one"):
    """Square lattice of nx x ny nodes, node id = ix + nx*iy.

    ``diagonals``: "one" adds the lower-left to upper-right diagonal of every square,
    "both" adds both diagonals, "none" adds none (a mechanism in 2D).
    """
    ix, iy = np.meshgrid(np.arange(nx), np.arange(ny), indexing="xy")
    X = np.column_stack([ix.ravel(), iy.ravel()]).astype(float) * spacing
    node = lambda i, j: i + nx * j
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="xy")
    i, j = i.ravel(), j.ravel()
    bars = []
    h = i < nx - 1
    bars.append(np.column_stack([node(i[h], j[h]), node(i[h] + 1, j[h])]))
    v = j < ny - 1
    bars.append(np.column_stack([node(i[v], j[v]), node(i[v], j[v] + 1)]))
    sq = (i < nx - 1) & (j < ny - 1)
    if diagonals in ("one", "both"):
        bars.append(np.column_stack([node(i[sq], j[sq]), node(i[sq] + 1, j[sq] + 1)]))
    if diagonals == "both":
        bars.append(np.column_stack([node(i[sq] + 1, j[sq]), node(i[sq], j[sq] + 1)]))
    return Geometry(X, np.vstack(bars).astype(np.int64))


def side_nodes(geometry, side, tol=None):
    """Ids of the nodes on a named side of the bounding box (within ``tol``)."""
    axis, end = SIDES[side]
    if axis >= geometry.dim:
        return np.array([], dtype=np.int64)
    coord = geometry.X[:, axis]
    if tol is None:
        tol = 1e-9 * max(np.ptp(geometry.X, axis=0).max(), 1.0)
    target = coord.min() if end == "min" else coord.max()
    return np.flatnonzero(np.abs(coord - target) <= tol)


def find_mechanism(geometry, dof_index, n_unknowns, weights=None):
    """Look for a zero-stiffness mode of the network on its unknown positions.

    ``dof_index`` (nodes x dim) maps each node coordinate to its unknown (or -1 when
    prescribed); several coordinates may share one unknown (a rigidly driven boundary
    under force control).  At rest every bar has positive axial stiffness, so the null
    space of the tangent stiffness is that of K = sum_b w_b e_b e_b^T, w_b = 1/L0 by
    default.  Returns the node that moves most in the mode, or None if K is regular.
    """
    import scipy.sparse as sp

    from .diagnose import null_mode

    if n_unknowns == 0:
        return None
    X, bars = geometry.X, geometry.bars
    dim = geometry.dim
    d = X[bars[:, 1]] - X[bars[:, 0]]
    L0 = np.linalg.norm(d, axis=1)
    e = d / L0[:, None]
    w = 1.0 / L0 if weights is None else weights
    block = w[:, None, None] * e[:, :, None] * e[:, None, :]          # (bars, dim, dim)
    gi, gj = dof_index[bars[:, 0]], dof_index[bars[:, 1]]             # (bars, dim)
    rows, cols, vals = [], [], []
    for ga, sa in ((gi, -1.0), (gj, 1.0)):
        for gb, sb in ((gi, -1.0), (gj, 1.0)):
            r = np.broadcast_to(ga[:, :, None], block.shape)
            c = np.broadcast_to(gb[:, None, :], block.shape)
            keep = (r >= 0) & (c >= 0)
            rows.append(r[keep]); cols.append(c[keep]); vals.append((sa * sb * block)[keep])
    K = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(n_unknowns, n_unknowns))
    v = null_mode(K)
    if v is None:
        return None
    unknown = int(np.argmax(np.abs(v)))
    nodes = np.flatnonzero((dof_index == unknown).any(axis=1))
    return int(nodes[0]) if nodes.size else None
