"""Synthetic monolayers: cell centres for a user without a microscope image.

Two packings of ``n`` cells of mean spacing ``spacing`` (the distance between
neighbouring centres, the thesis's unit cell size by default):

* ``hex``    -- the triangular lattice (hexagonal cells), cut to the shape;
* ``random`` -- a disordered packing: uniform random centres relaxed by 60 sweeps of a
  soft-disc repulsion of range ``spacing`` at the density of the hexagonal packing.
  Measured on 2000 cells: nearest neighbour >= 0.68 ``spacing`` (mean 0.87), 63% of the
  cells with 6 neighbours, 17% with 5, 14% with 7, no voids (the largest empty circle
  of a triangle has radius 1.5 ``spacing``, 99% of them below 0.92).  A shorter range
  (0.9) leaves voids that the Delaunay fills with rosettes of long bars; a longer one
  (1.1) crystallises into hexagonal domains.

Both then get a random displacement of up to ``jitter * spacing`` (uniform in a disc).
Shapes: ``rect`` (width/height = ``aspect``) and ``disc``, with the area of ``n``
hexagonal cells, n sqrt(3)/2 spacing^2.  Everything is drawn from one
``numpy.random.default_rng(seed)``: the same arguments give the same centres.
"""

import numpy as np

from ..errors import SceneError
from ..options import PACKINGS, SHAPES, choice, number

CELL_AREA = np.sqrt(3) / 2          # area per cell of the triangular lattice, spacing 1


def _extent(n, shape, aspect):
    """Half-width and half-height (rect) or radius (disc, twice) for n unit cells."""
    area = n * CELL_AREA
    if shape == "rect":
        h = np.sqrt(area / aspect)
        return np.array([aspect * h, h]) / 2
    r = np.sqrt(area / np.pi)
    return np.array([r, r])


def _shape_metric(P, shape, half):
    """0 at the centre, 1 on the boundary of the shape."""
    q = P / half
    return np.abs(q).max(axis=1) if shape == "rect" else np.linalg.norm(q, axis=1)


def _project(P, shape, half):
    """Move points outside the shape back onto its boundary."""
    if shape == "rect":
        return np.clip(P, -half, half)
    r = np.linalg.norm(P, axis=1)
    scale = np.minimum(1.0, half[0] / np.maximum(r, 1e-300))
    return P * scale[:, None]


def close_pairs(P, r):
    """All pairs (i < j) of points closer than r, by binning into cells of size r.

    Vectorised: each point is compared with the points of its own cell and of four
    neighbouring cells (the other four are covered by symmetry)."""
    c = np.floor((P - P.min(axis=0)) / r).astype(np.int64)
    ncx = c[:, 0].max() + 3
    key = (c[:, 0] + 1) + ncx * (c[:, 1] + 1)
    order = np.argsort(key, kind="stable")
    sk = key[order]
    out = []
    for dx, dy in ((0, 0), (1, 0), (-1, 1), (0, 1), (1, 1)):
        nk = key + dx + ncx * dy
        lo, hi = np.searchsorted(sk, nk, "left"), np.searchsorted(sk, nk, "right")
        count = hi - lo
        i = np.repeat(np.arange(len(P)), count)
        within = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
        j = order[np.repeat(lo, count) + within]
        keep = (i < j) if (dx, dy) == (0, 0) else np.ones(i.size, bool)
        i, j = i[keep], j[keep]
        near = np.einsum("ij,ij->i", P[i] - P[j], P[i] - P[j]) < r * r
        out.append(np.column_stack([i[near], j[near]]))
    pairs = np.vstack(out)
    return np.sort(pairs, axis=1)


def _hex(n, shape, half):
    """The n lattice points of a triangular lattice closest to the centre (in the
    shape's metric): exactly n points filling the shape."""
    rows = int(np.ceil(2.6 * half[1] / (np.sqrt(3) / 2))) + 4
    cols = int(np.ceil(2.6 * half[0])) + 4
    j, i = np.meshgrid(np.arange(-rows, rows + 1), np.arange(-cols, cols + 1), indexing="ij")
    P = np.column_stack([(i + 0.5 * (j % 2)).ravel(), (j * np.sqrt(3) / 2).ravel()])
    P -= P.mean(axis=0)
    m = _shape_metric(P, shape, half)
    idx = np.lexsort((P[:, 0], P[:, 1], np.round(m, 12)))[:n]
    P = P[idx]
    return P - (P.max(axis=0) + P.min(axis=0)) / 2


def _random(n, shape, half, rng, sweeps=60):
    """Uniform random centres relaxed by a soft-disc repulsion of range 1."""
    if shape == "rect":
        P = (rng.random((n, 2)) * 2 - 1) * half
    else:
        r = half[0] * np.sqrt(rng.random(n))
        a = 2 * np.pi * rng.random(n)
        P = np.column_stack([r * np.cos(a), r * np.sin(a)])
    reach = 1.0
    for _ in range(sweeps):
        pairs = close_pairs(P, reach)
        if len(pairs) == 0:
            break
        i, j = pairs.T
        d = P[j] - P[i]
        dist = np.maximum(np.linalg.norm(d, axis=1), 1e-9)
        push = (0.5 * 0.5 * (reach - dist) / dist)[:, None] * d       # half the overlap,
        step = np.zeros_like(P)                                       # under-relaxed
        np.add.at(step, i, -push)
        np.add.at(step, j, push)
        P = _project(P + step, shape, half)
    return P


def make_tissue(n, shape="rect", packing="random", seed=0, jitter=0.1, spacing=1.0,
                aspect=1.0):
    """Cell centres (n, 2) of a synthetic monolayer, bounding box from the origin.

    n        number of cells (>= 3)
    shape    "rect" (width/height = ``aspect``) or "disc"
    packing  "hex" (jittered triangular lattice) or "random" (relaxed random packing)
    jitter   random displacement of each centre, up to jitter * spacing (>= 0, < 0.5)
    spacing  mean distance between neighbouring centres (length unit of the scene)
    aspect   width / height of the rectangle

    The lower-left corner of the centres' bounding box is at the origin, and the centres
    are sorted by y, then x (node ids go row by row from the bottom).
    """
    if shape not in SHAPES:
        raise ValueError(f"shape {shape!r}: must be one of {', '.join(SHAPES)}")
    if packing not in PACKINGS:
        raise ValueError(f"packing {packing!r}: must be one of {', '.join(PACKINGS)}")
    if int(n) != n or n < 3:
        raise ValueError(f"n = {n}: a tissue needs at least 3 cells")
    if not 0 <= jitter < 0.5:
        raise ValueError(f"jitter = {jitter}: must lie in [0, 0.5)")
    if not aspect > 0 or not spacing > 0:
        raise ValueError("aspect and spacing must be > 0")
    n = int(n)
    rng = np.random.default_rng(seed)
    half = _extent(n, shape, aspect)
    P = _hex(n, shape, half) if packing == "hex" else _random(n, shape, half, rng)
    if jitter > 0:
        r = jitter * np.sqrt(rng.random(n))
        a = 2 * np.pi * rng.random(n)
        P = P + np.column_stack([r * np.cos(a), r * np.sin(a)])
    P = (P - P.min(axis=0)) * spacing
    return P[np.lexsort((P[:, 0], np.round(P[:, 1], 9)))]  # ids row by row from the bottom


SYNTHETIC_DEFAULTS = {"shape": "rect", "packing": "random", "seed": 0, "jitter": 0.1,
                      "spacing": 1.0, "aspect": 1.0}


def synthetic_geometry(table, source="<scene>"):
    """The geometry of a scene's ``type = "synthetic"`` table: :func:`make_tissue`'s
    centres, then the points geometry's boundary filter (thesis 2.4, (2.5)-(2.7)).

    Parameters
    ----------
    table : dict
        ``cells`` (required, >= 3), ``shape``, ``packing``, ``seed`` (integer >= 0),
        ``jitter`` (in spacings, [0, 0.5)), ``spacing`` (length unit of the scene),
        ``aspect`` and ``filter`` (r/R tolerance, default 0.2); the other defaults are
        those of ``daetissue make-tissue``.
    source : str
        The scene file, for the messages.

    Returns
    -------
    Geometry
        The same tissue as ``make-tissue`` with the same settings followed by a points
        scene of its CSV (up to the CSV's six decimals).
    """
    from .points import points_geometry

    t = {**SYNTHETIC_DEFAULTS, **table}
    key = lambda k: f"geometry.{k}"
    if "cells" not in table:
        raise SceneError(source, key("cells"), "missing (the number of cells, >= 3)")
    n = number(t["cells"], source, key("cells"), "positive", integer=True)
    if n < 3:
        raise SceneError(source, key("cells"), f"= {n}: a tissue needs at least 3 cells")
    shape = choice(t["shape"], SHAPES, source, key("shape"))
    packing = choice(t["packing"], PACKINGS, source, key("packing"))
    seed = number(t["seed"], source, key("seed"), "nonnegative", integer=True)
    jitter = number(t["jitter"], source, key("jitter"), "nonnegative")
    if jitter >= 0.5:
        raise SceneError(source, key("jitter"), f"= {jitter:g}: must lie in [0, 0.5)")
    spacing = number(t["spacing"], source, key("spacing"), "positive")
    aspect = number(t["aspect"], source, key("aspect"), "positive")
    tol = number(t["filter"], source, key("filter"), "unit") if "filter" in t else None
    P = make_tissue(n, shape, packing, seed, jitter, spacing, aspect)
    return points_geometry(P, tol, source, "geometry", filter_key=key("filter"))
