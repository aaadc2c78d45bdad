"""Node positions and bar connectivity of a tissue (thesis Ch. 2).

A :class:`Geometry` is the reference configuration: node positions ``X`` (nodes x dim)
and bars ``bars`` (bars x 2, node ids).  Builders here make the scene types of the
interface page (``bar``, ``grid`` with ``nz`` layers; ``points`` lives in
:mod:`daetissue.points`); boundary sets are selected from named sides of the bounding
box (within a tolerance) or by coordinate predicates such as ``{ y_below = 0.5 }``.
"""

from dataclasses import dataclass

import numpy as np

from ..errors import SceneError

AXES = {"x": 0, "y": 1, "z": 2}
SIDES = {"left": (0, "min"), "right": (0, "max"), "bottom": (1, "min"),
         "top": (1, "max"), "back": (2, "min"), "front": (2, "max")}


@dataclass
class Geometry:
    X: np.ndarray          # reference positions, (nodes, dim)
    bars: np.ndarray       # node ids, (bars, 2)
    simplices: np.ndarray | None = None   # kept Delaunay triangles/tetrahedra (points)
    labels: np.ndarray | None = None      # label of each node (segmentations, label column)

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


def grid(nx, ny, spacing=1.0, diagonals="one", nz=1, spacing_z=None):
    """Square lattice of nx x ny (x nz) nodes, node id = ix + nx*iy (+ nx*ny*iz).

    ``diagonals``: "one" adds the lower-left to upper-right diagonal of every square,
    "both" adds both diagonals, "none" adds none (a mechanism in 2D).

    With ``nz >= 2`` the layers, ``spacing_z`` apart (default ``spacing``), are joined
    by vertical bars (ix, iy, iz)-(ix, iy, iz+1) and by one diagonal on every vertical
    face, (ix, iy, iz)-(ix+1, iy, iz+1) and (ix, iy, iz)-(ix, iy+1, iz+1) ("both": the
    crossing ones too; "none": none).  With "one" every face of every cube is then a
    triangulated square, and a convex polyhedron with triangulated faces is rigid
    (Cauchy-Dehn): so is the lattice, glued face to face, once one side is held.
    """
    if nz < 1:
        raise ValueError("nz must be >= 1")
    ix, iy, iz = (a.ravel() for a in np.meshgrid(np.arange(nx), np.arange(ny),
                                                 np.arange(nz), indexing="ij"))
    node = lambda i, j, k: i + nx * j + nx * ny * k
    order = np.argsort(node(ix, iy, iz))
    ix, iy, iz = ix[order], iy[order], iz[order]
    dz = spacing if spacing_z is None else spacing_z
    X = np.column_stack([ix * spacing, iy * spacing] + ([iz * dz] if nz > 1 else []))
    X = X.astype(float)
    bars = []

    def link(mask, di, dj, dk, si=0, sj=0):
        """Bars from node (i+si, j+sj, k) to (i+di, j+dj, k+dk) where ``mask`` holds."""
        i, j, k = ix[mask], iy[mask], iz[mask]
        bars.append(np.column_stack([node(i + si, j + sj, k), node(i + di, j + dj, k + dk)]))

    inx, iny, inz = ix < nx - 1, iy < ny - 1, iz < nz - 1
    link(inx, 1, 0, 0)
    link(iny, 0, 1, 0)
    if diagonals in ("one", "both"):
        link(inx & iny, 1, 1, 0)
    if diagonals == "both":
        link(inx & iny, 0, 1, 0, si=1)                # (i+1, j) - (i, j+1)
    if nz > 1:
        link(inz, 0, 0, 1)
        if diagonals in ("one", "both"):
            link(inx & inz, 1, 0, 1)
            link(iny & inz, 0, 1, 1)
        if diagonals == "both":
            link(inx & inz, 0, 0, 1, si=1)            # (i+1, j, k) - (i, j, k+1)
            link(iny & inz, 0, 0, 1, sj=1)            # (i, j+1, k) - (i, j, k+1)
    return Geometry(X, np.vstack(bars).astype(np.int64))


def mean_bar_length(geometry):
    """Mean reference bar length (1 without bars), in length units."""
    return float(geometry.rest_lengths.mean()) if geometry.n_bars else 1.0


def side_nodes(geometry, side, tol=None):
    """Ids of the nodes within ``tol`` of a named side of the bounding box.

    Default ``tol``: 1e-9 of the tissue size (the exact row of a lattice)."""
    axis, end = SIDES[side]
    if axis >= geometry.dim:
        return np.array([], dtype=np.int64)
    coord = geometry.X[:, axis]
    if tol is None:
        tol = 1e-9 * max(np.ptp(geometry.X, axis=0).max(), 1.0)
    target = coord.min() if end == "min" else coord.max()
    return np.flatnonzero(np.abs(coord - target) <= tol)


PREDICATES = {f"{a}_{w}": (k, w) for a, k in AXES.items() for w in ("below", "above")}


def predicate_nodes(geometry, predicate):
    """Ids of the nodes satisfying every condition of ``predicate``, a dict such as
    ``{"y_below": 0.5, "x_above": 2.0}`` (``below``: coordinate <= value, ``above``:
    coordinate >= value)."""
    keep = np.ones(geometry.n_nodes, bool)
    for key, value in predicate.items():
        axis, which = PREDICATES[key]
        c = geometry.X[:, axis]
        keep &= (c <= value) if which == "below" else (c >= value)
    return np.flatnonzero(keep)
