"""Tissues from cell centres: Delaunay connectivity filtered at the boundary (thesis 2.4).

The Delaunay triangulation of cell centres covers their convex hull, so cells far apart
along a concave boundary get joined by flat triangles (Fig. 2.2c).  Those are removed
by their in-radius / circumradius ratio r/R (2.5)-(2.7): a triangle on the boundary with
r/R below the tolerance is dropped, which may expose new boundary triangles, so the
test is repeated until no boundary triangle is below the tolerance.  Only boundary
triangles are candidates: a flat triangle surrounded by kept ones stays (its cells are
neighbours).  The bars are the edges of the kept triangles.

In 3D the simplices are tetrahedra and r/R is their in-radius / circumradius ratio
(1/3 for the regular tetrahedron against 1/2 for the equilateral triangle); a tetrahedron
is on the boundary when one of its faces belongs to no other kept tetrahedron.
"""

import csv
import logging
import math
from pathlib import Path

import numpy as np
from scipy.spatial import Delaunay, QhullError

from ..errors import SceneError
from .geometry import Geometry

LOG = logging.getLogger("daetissue.scene")
ISOLATED = ("drop", "error")                   # what to do with a centre left without a bar
COLUMN_KEYS = ("x", "y", "z", "label")
DEFAULT_FILTER = 0.2
REGULAR_RATIO = {2: 0.5, 3: 1.0 / 3.0}         # r/R of the equilateral simplex


def default_filter(dim):
    """The thesis's tol_R = 0.2 in 2D; in 3D the same fraction (40%) of the regular
    simplex's ratio, 0.2 * (1/3)/(1/2) = 0.1333."""
    return DEFAULT_FILTER * REGULAR_RATIO[dim] / REGULAR_RATIO[2]


def radius_ratio(P, simplices):
    """In-radius over circumradius r/R of every simplex (dimensionless).

    Triangles: r/R = (b+c-a)(c+a-b)(a+b-c) / (2abc), the ratio of (2.5) and (2.6).  The
    thesis's (2.7) prints an extra factor 1/sqrt(a+b+c), which is not dimensionless
    (an equilateral triangle of side a would give 1/(2 sqrt(3a)) instead of 1/2); the
    ratio of its own (2.5) and (2.6) is used here.
    Tetrahedra: r = 3V/S (S the total face area) and R from the products of opposite
    edges, R = sqrt((aA+bB+cC)(aA+bB-cC)(aA-bB+cC)(-aA+bB+cC)) / (24 V).
    Degenerate simplices get 0.
    """
    V = P[simplices]                                  # (n, d+1, d)
    if simplices.shape[1] == 3:
        a = np.linalg.norm(V[:, 1] - V[:, 2], axis=1)
        b = np.linalg.norm(V[:, 2] - V[:, 0], axis=1)
        c = np.linalg.norm(V[:, 0] - V[:, 1], axis=1)
        num = (b + c - a) * (c + a - b) * (a + b - c)
        return np.clip(num / np.maximum(2 * a * b * c, 1e-300), 0.0, None)
    e = lambda i, j: np.linalg.norm(V[:, i] - V[:, j], axis=1)
    vol = np.abs(np.einsum("ij,ij->i", V[:, 1] - V[:, 0],
                           np.cross(V[:, 2] - V[:, 0], V[:, 3] - V[:, 0]))) / 6.0
    faces = ((1, 2, 3), (0, 2, 3), (0, 1, 3), (0, 1, 2))
    area = sum(0.5 * np.linalg.norm(np.cross(V[:, j] - V[:, i], V[:, k] - V[:, i]), axis=1)
               for i, j, k in faces)
    aA, bB, cC = e(0, 1) * e(2, 3), e(0, 2) * e(1, 3), e(0, 3) * e(1, 2)
    prod = (aA + bB + cC) * (aA + bB - cC) * (aA - bB + cC) * (-aA + bB + cC)
    r = 3 * vol / np.maximum(area, 1e-300)
    R = np.sqrt(np.clip(prod, 0.0, None)) / np.maximum(24 * vol, 1e-300)
    return np.where(vol > 0, r / np.maximum(R, 1e-300), 0.0)


def facets(simplices):
    """Every facet (edge of a triangle, face of a tetrahedron) of every simplex, sorted
    node ids, shape (n_simplices, d+1, d): facet k omits vertex k."""
    m = simplices.shape[1]
    idx = np.array([[j for j in range(m) if j != k] for k in range(m)])
    return np.sort(simplices[:, idx], axis=2)


def on_boundary(simplices):
    """Whether each simplex has a facet that no other simplex of the set shares."""
    if len(simplices) == 0:
        return np.zeros(0, bool)
    f = facets(simplices)
    flat = f.reshape(-1, f.shape[2])
    _, inverse, counts = np.unique(flat, axis=0, return_inverse=True, return_counts=True)
    return (counts[inverse.ravel()] == 1).reshape(f.shape[:2]).any(axis=1)


def filter_boundary(P, simplices, tol, passes=None):
    """Mask of the simplices kept by the repeated boundary filter (see module doc).

    Each pass removes every boundary simplex with r/R < tol at once; removal only
    exposes more candidates, so the result does not depend on the order.  ``passes``
    caps the number of passes (default: until none is removed)."""
    ratio = radius_ratio(P, simplices)
    keep = np.ones(len(simplices), bool)
    done = 0
    while passes is None or done < passes:
        kept = np.flatnonzero(keep)
        drop = on_boundary(simplices[kept]) & (ratio[kept] < tol)
        if not drop.any():
            break
        keep[kept[drop]] = False
        done += 1
    return keep


def simplex_edges(simplices):
    """The unique edges (i < j) of a set of simplices, sorted lexicographically."""
    m = simplices.shape[1]
    pairs = np.array([(a, b) for a in range(m) for b in range(a + 1, m)])
    e = np.sort(simplices[:, pairs].reshape(-1, 2), axis=1)
    return np.unique(e, axis=0) if len(e) else np.zeros((0, 2), np.int64)


def delaunay(P):
    """Delaunay simplices of the points P (n, d), oriented positively."""
    simplices = Delaunay(P).simplices.astype(np.int64)
    V = P[simplices]
    D = V[:, 1:] - V[:, :1]
    flip = np.linalg.det(D) < 0
    simplices[flip, :2] = simplices[flip, 1::-1]
    return simplices


def points_geometry(P, filter=None, source="<points>", key="geometry.file", lines=None,
                    filter_key="geometry.filter", isolated="error", labels=None,
                    dropped=None):
    """A Geometry from cell centres P (n, 2 or 3): filtered Delaunay connectivity.

    Parameters
    ----------
    P : (n, 2 or 3) array
        Cell centres, in length units.
    filter : float, optional
        The r/R tolerance of the boundary filter (default :func:`default_filter`).
    source, key, filter_key : str
        File and keys named by the refusals.
    lines : array of int, optional
        The file line of each centre, for the messages.
    isolated : {"error", "drop"}
        A centre left without a bar by the filter is refused ("error"), or dropped with
        one warning line naming it ("drop"; the other nodes are renumbered in order).
    labels : array of int, optional
        The label of each centre (a segmentation's); kept on the Geometry for the nodes
        that remain, and used to name dropped cells.
    dropped : (int, list), optional
        Cells dropped before (the count they were among, and (count, which and why)
        pairs): said in the same warning line.

    Returns
    -------
    Geometry
        Node ids are the rows of the input, minus the dropped ones.  Refused (SceneError
        naming ``source`` and ``key``): coincident centres, point sets with no simplex,
        a filter that removes everything, and (with "error") a node left without a bar.
    """
    P = np.asarray(P, float)
    n, dim = P.shape
    where = lambda i: (f"line {lines[i]}" if lines is not None else f"node {i}")
    if dim not in (2, 3):
        raise SceneError(source, key, f"cell centres must have 2 or 3 coordinates, got {dim}")
    if n < dim + 1:
        raise SceneError(source, key, f"needs at least {dim + 1} cell centres in {dim}D, "
                                      f"got {n}")
    order = np.lexsort(P.T[::-1])
    same = np.flatnonzero(np.all(P[order[1:]] == P[order[:-1]], axis=1))
    if same.size:
        i, j = sorted((order[same[0]], order[same[0] + 1]))
        raise SceneError(source, key, f"cell centres on {where(i)} and {where(j)} coincide "
                                      f"({', '.join(f'{v:g}' for v in P[i])})")
    try:
        simplices = delaunay(P)
    except (QhullError, ValueError):
        raise SceneError(source, key, "the cell centres are "
                                      f"{'collinear' if dim == 2 else 'coplanar'}: "
                                      "no Delaunay simplex") from None
    tol = default_filter(dim) if filter is None else float(filter)
    keep = filter_boundary(P, simplices, tol)
    if not keep.any():
        raise SceneError(source, filter_key,
                         f"= {tol:g} removes every simplex (the equilateral one has r/R = "
                         f"{REGULAR_RATIO[dim]:.4g})")
    kept = simplices[keep]
    bars = simplex_edges(kept)
    lonely = np.setdiff1d(np.arange(n), bars.ravel())
    labels = None if labels is None else np.asarray(labels)
    total, parts = dropped if dropped is not None else (n, [])
    if lonely.size and isolated == "drop":
        names = (f"labels {listed(labels[lonely])}" if labels is not None
                 else f"lines {listed(lines[lonely])}" if lines is not None
                 else f"nodes {listed(lonely)}")
        warn_dropped(source, key, total, parts + [(
            lonely.size, f"{names} left without a bar by the boundary filter r/R < {tol:g}")])
        keep_node = np.ones(n, bool)
        keep_node[lonely] = False
        new_id = np.cumsum(keep_node) - 1
        return Geometry(P[keep_node], new_id[bars], simplices=new_id[kept],
                        labels=None if labels is None else labels[keep_node])
    if lonely.size:
        i = lonely[0]
        at = ", ".join(f"{'xyz'[k]} = {P[i, k]:g}" for k in range(dim))
        raise SceneError(source, key, f"the cell centre on {where(i)} ({at}) is left "
                                      f"without a bar by the boundary filter r/R < {tol:g}"
                                      + (f" ({lonely.size} such cells)" if lonely.size > 1
                                         else "")
                                      + "; remove it or lower geometry.filter")
    warn_dropped(source, key, total, parts)
    return Geometry(P, bars, simplices=kept, labels=labels)


def listed(ids, most: int = 20) -> str:
    """``1, 2, 3`` -- the first ``most`` of them, then how many more."""
    ids = [str(i) for i in ids]
    more = f" and {len(ids) - most} more" if len(ids) > most else ""
    return ", ".join(ids[:most]) + more


def warn_dropped(source: str, key: str, total: int, parts: list) -> None:
    """The one warning line of the cells dropped from a tissue of ``total``: how many,
    which and why, from ``parts``, a list of (count, "which and why"); none: silent.
    Each line is said once per process (a fit re-reads its scene at every run)."""
    if parts:
        count = sum(c for c, _ in parts)
        line = (f"{source}: {key}: dropped {count} of {total} cells: "
                + "; ".join(what for _, what in parts))
        if line not in _WARNED:         # once: Scene.updated re-reads the geometry
            _WARNED.add(line)
            LOG.warning(line)


_WARNED = set()


def read_text(path, source, key):
    """The text of a file the scene names, or a SceneError naming the file and key."""
    path = Path(path)
    try:
        return path.read_text()
    except FileNotFoundError:
        raise SceneError(source, key, f"no such file {str(path)!r}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise SceneError(source, key, f"cannot read {str(path)!r} ({exc})") from None


def read_points(path, source="<points>", key="geometry.file"):
    """Cell centres from a CSV file: one ``x,y`` or ``x,y,z`` per line.

    Blank lines and lines starting with ``#`` are skipped; the first other line may be a
    header (if it is not numbers).  Returns (P, line numbers)."""
    path = Path(path)
    text = read_text(path, source, key)
    rows, lines, width, first = [], [], None, True
    for number, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        fields = [f.strip() for f in stripped.split(",")]
        try:
            values = [float(f) for f in fields]
        except ValueError:
            if first:                                    # a header line
                first = False
                continue
            raise SceneError(source, key, f"{path.name}, line {number}: expected 2 or 3 "
                                          f"numbers separated by commas, got "
                                          f"{stripped!r}") from None
        first = False
        if len(values) not in (2, 3):
            raise SceneError(source, key, f"{path.name}, line {number}: expected 2 or 3 "
                                          f"numbers (x,y[,z]), got {len(values)}")
        if width is None:
            width, width_line = len(values), number
        elif len(values) != width:
            raise SceneError(source, key, f"{path.name}, line {number}: {len(values)} "
                                          f"coordinates, but line {width_line} has {width}")
        if not all(math.isfinite(v) for v in values):
            raise SceneError(source, key, f"{path.name}, line {number}: coordinates must "
                                          f"be finite, got {stripped!r}")
        rows.append(values)
        lines.append(number)
    if not rows:
        raise SceneError(source, key, f"{path.name}: no cell centres in the file")
    return np.array(rows, float), np.array(lines)


def read_columns(path: str | Path, columns: dict, source: str = "<points>",
                 key: str = "geometry.columns", file_key: str = "geometry.file"
                 ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray]:
    """Cell centres from any CSV with a header, by column name.

    Parameters
    ----------
    path : path
        The CSV file; blank lines and lines starting with ``#`` are skipped, the first
        other line is the header.
    columns : dict
        ``x``, ``y`` (and optionally ``z``, ``label``) -> header name, e.g.
        ``{"x": "centroid-1", "y": "centroid-0", "label": "label"}``.
    source, key, file_key : str
        File and keys named by the refusals.

    Returns
    -------
    P : (n, 2 or 3) array
        The coordinates, in file units.
    labels : (n,) int array or None
        The ``label`` column, if mapped (integers).
    lines : (n,) int array
        The file line of each row.
    """
    if not isinstance(columns, dict) or not columns:
        raise SceneError(source, key, "must be a table such as { x = \"centroid-1\", "
                                      "y = \"centroid-0\" }")
    for name, header in columns.items():
        if name not in COLUMN_KEYS:
            raise SceneError(source, f"{key}.{name}", f"unknown column role (allowed: "
                                                      f"{', '.join(COLUMN_KEYS)})")
        if not isinstance(header, str) or not header:
            raise SceneError(source, f"{key}.{name}", f"must be a column name, got "
                                                      f"{header!r}")
    for need in ("x", "y"):
        if need not in columns:
            raise SceneError(source, f"{key}.{need}", "missing (x and y are needed)")
    header, rows = read_csv(path, source, file_key)
    if header is None:
        raise SceneError(source, file_key, f"{Path(path).name}: no header line")
    roles = [r for r in COLUMN_KEYS if r in columns]
    index = {}
    for role in roles:
        if columns[role] not in header:
            raise SceneError(source, f"{key}.{role}",
                             f"= {columns[role]!r}: no such column in {Path(path).name} "
                             f"(columns: {', '.join(header)})")
        index[role] = header.index(columns[role])
    if not rows:
        raise SceneError(source, file_key, f"{Path(path).name}: no data rows")
    values = np.empty((len(rows), len(roles)))
    lines = np.array([line for line, _ in rows])
    for r, (line, cells) in enumerate(rows):
        for c, role in enumerate(roles):
            cell = cells[index[role]] if index[role] < len(cells) else ""
            try:
                values[r, c] = float(cell)
            except ValueError:
                raise SceneError(source, file_key,
                                 f"{Path(path).name}, line {line}, column "
                                 f"{columns[role]!r}: {cell!r} is not a number") from None
            if not math.isfinite(values[r, c]):
                raise SceneError(source, file_key,
                                 f"{Path(path).name}, line {line}, column "
                                 f"{columns[role]!r}: {cell!r} is not a finite number")
    coords = [c for c, role in enumerate(roles) if role != "label"]
    labels = None
    if "label" in roles:
        labels = values[:, roles.index("label")]
        bad = np.flatnonzero(labels != np.round(labels))
        if bad.size:
            raise SceneError(source, file_key,
                             f"{Path(path).name}, line {lines[bad[0]]}, column "
                             f"{columns['label']!r}: {labels[bad[0]]:g} is not an "
                             f"integer label")
        labels = labels.astype(np.int64)
    return values[:, coords], labels, lines


def read_csv(path: str | Path, source: str, key: str) -> tuple[list | None, list]:
    """The header (list of names, or None if the first row is numeric) and the data rows
    ``(line number, cells)`` of a CSV file; blank and ``#`` lines skipped."""
    path = Path(path)
    text = read_text(path, source, key)
    rows = [(n, [c.strip() for c in row]) for n, row in
            enumerate(csv.reader(text.splitlines()), 1)
            if row and "".join(row).strip() and not row[0].lstrip().startswith("#")]
    if not rows:
        return None, []
    first = rows[0][1]
    try:
        [float(c) for c in first]
    except ValueError:
        return first, rows[1:]
    return None, rows


def write_points(path, P, header=True):
    """Write cell centres as a points CSV (``x,y[,z]``, one per line)."""
    P = np.asarray(P, float)
    cols = "xyz"[:P.shape[1]]
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, P, delimiter=",", fmt="%.6f",
               header=",".join(cols) if header else "", comments="")
