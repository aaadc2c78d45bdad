"""Diagnosis of singular equilibrium: when the DAE stops being index 1.

The algebraic rows (force balance of the free nodes) can be solved for the positions
only while the tangent stiffness dF_x/dx is regular.  It fails for a mechanism (bars
that do not hold a node), and during a run when bars soften past their stress peak
(exponential elasticity) or lose their stiffness (porosity at P0 (1 + c1)/c1).
"""

import numpy as np

from ..scene.mechanism import smallest_mode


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
