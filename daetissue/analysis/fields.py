"""Fields of a run directory that are derived, not stored: nodal stresses (3.29)-(3.30).

A :class:`~daetissue.results.rundir.Run` holds what ``fields.npz`` stores and the bar
ratios ``L/L0``, ``l/L0``; pictures and VTK files also show the recovered nodal stress
tensor (daetissue.analysis.stress) by component and its mean, computed here on first
use for each output and kept in the run's cache.

In a remodelling run (``run.alive``, issue 13) the network of each output is its alive
bars: the nodal stress of output k is fitted to the bars alive at k only (the tension
of a bar that does not exist is NaN and never enters), and the triangles of the cells
are those of that network (:func:`triangles`).
"""

import numpy as np

from ..errors import DaetissueError
from .stress import nodal_stress

COMPONENTS = {"xx": (0, 0), "yy": (1, 1), "zz": (2, 2), "xy": (0, 1), "xz": (0, 2),
              "yz": (1, 2)}
PREFIX = "stress_"


def nodal_fields(run):
    """The names of the nodal fields of a run (by its dimension)."""
    comps = ("xx", "yy", "xy") if run.dim == 2 else ("xx", "yy", "zz", "xy", "xz", "yz")
    return [f"{PREFIX}{c}" for c in comps] + [f"{PREFIX}mean"]


def is_nodal(name):
    """Whether a field name is a nodal (not a per-bar) field."""
    return name.startswith(PREFIX)


def stress(run, k):
    """Nodal stress at output k: (sigma (nodes, d, d), unresolved mask), from the bars
    alive at k (every bar of a run without remodelling)."""
    key = ("stress", k)
    if key not in run.cache:
        if "tension" not in run.arrays:
            raise DaetissueError(f"{run.path}: fields.npz has no 'tension'")
        tension = run.arrays["tension"][k]
        if run.alive is None:
            run.cache[key] = nodal_stress(run.x[k], run.bars, tension)
        else:
            alive = run.alive[k]
            run.cache[key] = nodal_stress(run.x[k], run.bars[alive], tension[alive])
    return run.cache[key]


def triangles(run, k=0):
    """(t, 3) ccw triangles of the network at output k, for the cells (2D).

    Without remodelling the network never changes: the triangles of the reference
    configuration (:func:`~daetissue.analysis.tessellation.network_triangles` of X and
    the bars), the same at every output.  With remodelling, those of the positions at
    k and the bars alive there (each output's filtered Delaunay triangulation)."""
    from .tessellation import network_triangles
    key = ("triangles", None if run.alive is None else k)
    if key not in run.cache:
        run.cache[key] = (network_triangles(run.X, run.bars) if run.alive is None else
                          network_triangles(run.x[k], run.bars_at(k)))
    return run.cache[key]


def changes(run, k, since):
    """Bars that appeared and disappeared between outputs ``since`` and ``k``:
    (new, removed), two bool masks over ``run.bars`` (both empty of True without
    remodelling)."""
    now, before = run.alive_at(k), run.alive_at(since)
    return now & ~before, before & ~now


def nodal_field(run, name, k):
    """(nodes,) values of a nodal field at output k, and the unresolved mask."""
    if name not in nodal_fields(run):
        raise DaetissueError(f"{run.path}: no node field {name!r} (node fields: "
                             f"{', '.join(nodal_fields(run))})")
    sigma, bad = stress(run, k)
    if name == f"{PREFIX}mean":
        return np.trace(sigma, axis1=1, axis2=2) / run.dim, bad
    p, q = COMPONENTS[name[len(PREFIX):]]
    return sigma[:, p, q], bad


def field_values(run, name, k):
    """(values, unresolved mask or None) of any field, nodal or per bar, at output k;
    an unknown name is refused with the lists of both kinds."""
    if is_nodal(name):
        return nodal_field(run, name, k)
    if name not in run.bar_fields():
        raise DaetissueError(f"{run.path}: no field {name!r} (bar fields: "
                             f"{', '.join(run.bar_fields())}; node fields: "
                             f"{', '.join(nodal_fields(run))})")
    return run.bar_field(name)[k], None
