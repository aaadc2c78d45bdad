"""A throwaway stand-in of daetissue.dae.topology / daetissue.dae.transfer (the
"topology" branch writes the real ones), with the same API, so that the remodelling
driver can be tested before that branch is merged.  ``install()`` registers it only
when the real modules cannot be imported; once they exist it does nothing.

The rule: the bars are the edges of the r/R-filtered Delaunay triangulation of the
current positions (scene.points.delaunay + filter_boundary, the filter of t = 0).
"""

import importlib
import sys
import types

import numpy as np

from daetissue.scene.points import delaunay, filter_boundary, radius_ratio, simplex_edges


class Topology:
    """Bars, triangles, and the root functions that stay positive while they hold."""

    def __init__(self, x, triangles, keep, tol, bars=None):
        self.all_triangles = triangles
        self.keep = keep
        self.tol = tol
        self.triangles = triangles[keep]
        self.bars = simplex_edges(self.triangles) if bars is None else bars
        # interior edges of the unfiltered triangulation: (a, b, c, d), abc and bad
        tri = triangles
        e = np.concatenate([tri[:, [1, 2, 0]], tri[:, [2, 0, 1]], tri[:, [0, 1, 2]]])
        owner = np.tile(np.arange(len(tri)), 3)
        key = np.sort(e[:, :2], axis=1)
        order = np.lexsort(key.T[::-1])
        k = key[order]
        same = np.flatnonzero(np.all(k[1:] == k[:-1], axis=1))
        a, b = order[same], order[same + 1]
        self.quads = np.column_stack([e[a, 0], e[a, 1], e[a, 2], e[b, 2]])
        # triangles whose filter decision may change: kept ones with a free facet, and
        # dropped ones next to a kept one
        self.sign = np.zeros(len(tri))
        if len(tri):
            from daetissue.scene.points import on_boundary
            boundary = np.zeros(len(tri), bool)
            boundary[np.flatnonzero(keep)] = on_boundary(tri[keep])
            n = len(x)
            code = lambda T: np.sort(np.stack([T[:, [0, 1]], T[:, [1, 2]], T[:, [2, 0]]],
                                              axis=1), axis=2) @ np.array([n, 1])
            kept_codes = code(tri[keep]).ravel()
            near = ~keep & np.isin(code(tri), kept_codes).any(axis=1)
            self.sign[boundary] = 1.0
            self.sign[near] = -1.0
        self.watched = np.flatnonzero(self.sign != 0)
        self.n_roots = len(self.quads) + len(self.watched)
        scale = np.mean(np.linalg.norm(x[self.bars[:, 1]] - x[self.bars[:, 0]], axis=1)) \
            if len(self.bars) else 1.0
        self.scale = scale ** 4

    def roots(self, x):
        a, b, c, d = (x[self.quads[:, k]] for k in range(4))
        ad, bd, cd = a - d, b - d, c - d
        det = ((ad ** 2).sum(1) * (bd[:, 0] * cd[:, 1] - bd[:, 1] * cd[:, 0])
               - (bd ** 2).sum(1) * (ad[:, 0] * cd[:, 1] - ad[:, 1] * cd[:, 0])
               + (cd ** 2).sum(1) * (ad[:, 0] * bd[:, 1] - ad[:, 1] * bd[:, 0]))
        ratio = radius_ratio(x, self.all_triangles[self.watched])
        return np.concatenate([-det / self.scale,
                               self.sign[self.watched] * (ratio - self.tol)])


def triangulate(x, tol, boundary=True, previous=None):
    x = np.asarray(x, float)
    tri = delaunay(x)
    return Topology(x, tri, filter_boundary(x, tri, tol), tol)


def initial_topology(geometry, tol, boundary=True):
    top = triangulate(geometry.X, tol, boundary)
    return top


def transfer(x, bars_old, values_old, bars_new):
    """Kept bars keep their values; a new bar gets the mean of n.M n over its ends'
    least-squares tensors M (the mean of the node's bars with fewer than 3)."""
    x = np.asarray(x, float)
    values_old = np.asarray(values_old, float).reshape(len(bars_old), -1)
    k = values_old.shape[1]
    old = {tuple(b): i for i, b in enumerate(np.asarray(bars_old).tolist())}
    out = np.empty((len(bars_new), k))

    def dyad(bars):
        n = x[bars[:, 1]] - x[bars[:, 0]]
        n /= np.linalg.norm(n, axis=1)[:, None]
        return np.column_stack([n[:, 0] ** 2, 2 * n[:, 0] * n[:, 1], n[:, 1] ** 2])

    A = dyad(np.asarray(bars_old))
    nn = len(x)
    tensors, fallback = {}, {}

    def node(i):
        if i not in tensors:
            at = np.flatnonzero((np.asarray(bars_old) == i).any(axis=1))
            if len(at) >= 3:
                tensors[i] = np.linalg.lstsq(A[at], values_old[at], rcond=None)[0]
            else:
                tensors[i] = None
                fallback[i] = values_old[at].mean(axis=0) if len(at) else values_old.mean(0)
        return tensors[i]

    for r, b in enumerate(np.asarray(bars_new).tolist()):
        if tuple(b) in old:
            out[r] = values_old[old[tuple(b)]]
            continue
        d = dyad(np.array([b]))[0]
        parts = []
        for i in b:
            M = node(i)
            parts.append(d @ M if M is not None else fallback[i])
        out[r] = 0.5 * (parts[0] + parts[1])
    return out


def install():
    """Register the stand-in as daetissue.dae.topology / .transfer if they are missing."""
    try:
        importlib.import_module("daetissue.dae.topology")
        importlib.import_module("daetissue.dae.transfer")
        return False
    except ImportError:
        pass
    topo = types.ModuleType("daetissue.dae.topology")
    topo.Topology, topo.triangulate, topo.initial_topology = Topology, triangulate, \
        initial_topology
    tr = types.ModuleType("daetissue.dae.transfer")
    tr.transfer = transfer
    sys.modules["daetissue.dae.topology"] = topo
    sys.modules["daetissue.dae.transfer"] = tr
    import daetissue.dae as dae
    dae.topology, dae.transfer = topo, tr
    return True
