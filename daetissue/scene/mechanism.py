"""Is the scene held?  Zero-stiffness modes of a bar network (index 1 at t = 0).

The algebraic rows of the DAE (force balance of the free nodes) determine the
positions only while the tangent stiffness dF_x/dx is regular.  At set-up, a free node
that no bar holds (a mechanism) makes it singular; the scene is refused then, with the
node's position (model.md 3).  The null-space helpers here also serve the diagnosis
of a run whose equilibrium becomes singular (daetissue.dae.diagnosis).
"""

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import SceneError
from ..model.kernels import rest_stiffness


def smallest_mode(K):
    """(v, ratio): the unit vector of K's smallest-magnitude eigenvalue, by inverse
    iteration, and |v.Kv| over the mean |diagonal| of K (0 for an exact null mode)."""
    n = K.shape[0]
    K = sp.csc_matrix(K)
    diag = K.diagonal()
    scale = np.abs(diag).mean() or 1.0
    small = np.flatnonzero(np.abs(diag) <= 1e-12 * scale)
    if small.size:
        v = np.zeros(n)
        v[small[0]] = 1.0
        return v, abs(v @ (K @ v)) / scale
    v = np.random.default_rng(0).standard_normal(n)
    try:
        lu = spla.splu((K + 1e-12 * scale * sp.identity(n, format="csc")).tocsc())
        for _ in range(4):
            v = lu.solve(v)
            v /= np.linalg.norm(v)
    except RuntimeError:             # exactly singular even after the shift
        dense = K.toarray()
        w, vecs = np.linalg.eigh(0.5 * (dense + dense.T))
        v = vecs[:, np.argmin(np.abs(w))]
    return v, abs(v @ (K @ v)) / scale


def null_mode(K, rel_tol=1e-10):
    """A unit vector v with v.Kv <= rel_tol * mean(diag K), or None if K is regular.

    Inverse iteration on K shifted by a tiny multiple of its mean diagonal: a null mode
    dominates after a couple of solves; the Rayleigh quotient never undershoots the
    smallest eigenvalue, so a small quotient proves a (near) null mode exists.
    """
    if K.shape[0] == 0:
        return None
    v, ratio = smallest_mode(K)
    return v if ratio <= rel_tol else None


def find_mechanism(geometry, dof_index, n_unknowns, weights=None):
    """Look for a zero-stiffness mode of the network on its unknown positions.

    ``dof_index`` (nodes x dim) maps each node coordinate to its unknown (or -1 when
    prescribed); several coordinates may share one unknown (a rigidly driven boundary
    under force control).  At rest every bar has positive axial stiffness, so the null
    space of the tangent stiffness is that of K = sum_b w_b e_b e_b^T, w_b = 1/L0 by
    default.  Returns the node that moves most in the mode, or None if K is regular.
    """
    if n_unknowns == 0:
        return None
    X, bars = geometry.X, geometry.bars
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


def check_held(scene):
    """Refuse a scene whose free nodes are not held (singular tangent at t = 0)."""
    g, b = scene.geometry, scene.boundary
    prescribed = np.zeros(g.n_nodes, bool)
    prescribed[b.fixed] = True
    prescribed[b.driven] = True
    dof_index = -np.ones((g.n_nodes, g.dim), dtype=np.int64)
    free = np.flatnonzero(~prescribed)
    dof_index[free] = np.arange(free.size * g.dim).reshape(free.size, g.dim)
    n_unknowns = free.size * g.dim
    if "force" in scene.protocol.controls:     # the driven boundary moves as one unknown
        dof_index[b.driven, b.axis] = n_unknowns
        n_unknowns += 1
    if n_unknowns == 0:
        return
    weights = rest_stiffness(scene.law, g.rest_lengths)
    node = find_mechanism(g, dof_index, n_unknowns, weights)
    if node is not None and node in b.driven:
        raise SceneError(scene.source, "boundary",
                         "the force-controlled driven boundary is not held along the "
                         "stretch direction (the tangent stiffness at t = 0 is singular)")
    if node is not None:
        where = ", ".join(f"{'xyz'[k]} = {g.X[node, k]:g}" for k in range(g.dim))
        soft = int(np.sum(weights <= 0))
        why = (f"; {soft} bars have no stiffness at rest under this law" if soft
               else "; fix more nodes or add bars")
        raise SceneError(scene.source, "boundary",
                         f"free node {node} (at {where}) is not held: the tangent stiffness "
                         f"at t = 0 is singular (a mechanism){why}")
