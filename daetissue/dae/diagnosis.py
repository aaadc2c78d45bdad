"""What went wrong, in words: singular equilibrium and exits from the admissible domain.

The algebraic rows (force balance of the free nodes) can be solved for the positions
only while the tangent stiffness dF_x/dx is regular.  It fails for a mechanism (bars
that do not hold a node), and during a run when bars soften past their stress peak
(exponential elasticity) or lose their stiffness (porosity at P0 (1 + c1)/c1).  Each
law also states an admissible domain (model.md 2): a bar leaving it stops the run with
a message naming the bar, its nodes, the bound and the time -- written once here for
every integrator.
"""

import numpy as np

from ..scene.mechanism import smallest_mode

NEAR_SINGULAR = 1e-3     # smallest eigenvalue / mean diagonal of the tangent stiffness


def singular_equilibrium(system, y, drive, t):
    """A sentence on the equilibrium Jacobian at (t, y) if it is (nearly) singular or
    if bars have lost their stiffness; empty otherwise.

    Parameters
    ----------
    system : daetissue.dae.system.System
    y : (n,) array
    drive : (3,) array
        The drive vector at t.
    t : float
        Time (s), for the sentence.
    """
    nx = system.n_x
    yd = np.zeros(system.n)
    if not np.all(np.isfinite(y)):
        return ""
    K = system.jacobian(y, yd, drive, 0.0)[:nx, :nx]
    v, ratio = smallest_mode(K)
    parts = []
    if ratio <= NEAR_SINGULAR:
        unknown = int(np.argmax(np.abs(v)))
        nodes = np.flatnonzero((system.layout.dof == unknown).any(axis=1))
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
            ids = system.layout.bar_ids[soft]
            parts.append(f"{soft.size} bar(s) have non-positive effective stiffness "
                         f"(softened past their stress peak): "
                         f"{', '.join(map(str, ids[:8]))}{' ...' if soft.size > 8 else ''}")
    return "; ".join(parts)


def domain_exit(system, y, yd, drive, t, t_from=None):
    """The message of a bar that left the admissible domain: the bar with the smallest
    margin at (t, y) (the caller has found that a margin is, or crossed, zero).

    Parameters
    ----------
    system : daetissue.dae.system.System
    y, yd : (n,) arrays
    drive : (3,) array
        The drive vector at t.
    t : float
        The time of the exit (s).
    t_from : float, optional
        For a fixed-step integrator: the start of the step in which it happened.
    """
    margins = system.margins(y, yd, drive)
    k, c = np.unravel_index(np.argmin(margins), margins.shape)
    L = system.layout
    bar = L.bar_ids[k]
    i, j = L.bars_all[bar]
    states = ", ".join(f"{name} = {v:.6g}"
                       for name, v in zip(system.law.states, L.states_of(y)[k]))
    when = (f"at t = {t:.10g}" if t_from is None else
            f"in the step t = {t_from:.10g} -> {t:.10g}")
    return (f"bar {bar} (nodes {i}-{j}) left the admissible domain {when}: "
            f"{system.bar.bound_names[c]} no longer holds"
            + (f" ({states})" if states else ""))
