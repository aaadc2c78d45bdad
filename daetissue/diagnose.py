"""Diagnosis of singular equilibrium: when the DAE stops being index 1.

The algebraic rows (force balance of the free nodes) can be solved for the positions
only while the tangent stiffness dF_x/dx is regular.  It fails for a mechanism (bars
that do not hold a node), and during a run when bars soften past their stress peak
(exponential elasticity) or lose their stiffness (porosity at P0 (1 + c1)/c1).
"""

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla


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


NEAR_SINGULAR = 1e-3     # smallest eigenvalue / mean diagonal of the tangent stiffness


def singular_equilibrium(system, y, segment, t):
    """A sentence on the equilibrium Jacobian at (t, y) if it is (nearly) singular or
    if bars have lost their stiffness; empty otherwise."""
    nx = system.n_x
    drive = system.drive(segment, t)
    yd = np.zeros(system.n)
    if not np.all(np.isfinite(y)):
        return ""
    K = system.jacobian(y, yd, drive, 0.0)[:nx, :nx]
    v, ratio = smallest_mode(K)
    parts = []
    if ratio <= NEAR_SINGULAR:
        unknown = int(np.argmax(np.abs(v)))
        nodes = np.flatnonzero((system.dof == unknown).any(axis=1))
        where = f"node {nodes[0]}" if nodes.size else "the driven boundary"
        parts.append(f"the equilibrium Jacobian is {'singular' if ratio < 1e-10 else 'nearly singular'} "
                     f"at t = {t:.10g} (smallest eigenvalue {ratio:.1e} of the mean "
                     f"stiffness: the DAE is leaving index 1), its softest mode largest at "
                     f"{where}")
    names = system.bar.observe_names
    if "effective_stiffness" in names:
        _, _, _, per_bar = system.observe(y, yd, drive)
        k = per_bar[:, names.index("effective_stiffness")]
        soft = np.flatnonzero(k <= 0)
        if soft.size:
            ids = system.bar_ids[soft]
            parts.append(f"{soft.size} bar(s) have non-positive effective stiffness "
                         f"(softened past their stress peak): "
                         f"{', '.join(map(str, ids[:8]))}{' ...' if soft.size > 8 else ''}")
    return "; ".join(parts)
