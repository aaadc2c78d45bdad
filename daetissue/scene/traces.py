"""Measured traces as protocols: a stretch or force recorded against time (CSV).

The protocol is piecewise linear through the trace's breakpoints and held at the last
value until ``protocol.end``.  With ``breakpoints = "all"`` every sample is a
breakpoint, so the protocol passes through every data point.  With ``"kinks"`` (the
default) only the samples where the slope changes are: walking along the trace from the
last breakpoint b, sample i becomes a breakpoint when the slope of the next interval,
(v[i+1] - v[i]) / (t[i+1] - t[i]), differs from the slope of the chord from b to i by
more than ``kink`` times the trace's largest interval slope.  A ramp-and-hold sampled
at a thousand points is then the three knots it was made of, and the integrators (which
stop and restart at every breakpoint) do not restart at every sample of a noisy hold.
"""

import math
from pathlib import Path

import numpy as np

from ..errors import SceneError
from .points import read_csv

BREAKPOINTS = ("kinks", "all")
DEFAULT_KINK = 0.05


def read_trace(path: str | Path, columns: dict | None = None, scale: float = 1.0,
               source: str = "<trace>", key: str = "protocol.strain_file",
               columns_key: str = "protocol.columns"
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Times and values of a trace CSV.

    Parameters
    ----------
    path : path
        CSV file; blank lines and ``#`` lines skipped; a header line is needed when
        ``columns`` names the columns.
    columns : dict, optional
        ``{"t": header name, "value": header name}``; default the first two columns.
    scale : float
        Multiplies the values (0.01 for a stretch in percent).
    source, key, columns_key : str
        File and keys named by the refusals.

    Returns
    -------
    t, values : (n,) arrays
        Times (s) from exactly 0, strictly increasing; values finite.
    lines : (n,) int array
        The file line of each sample.

    Refused with the file's line number: a non-number, NaN or infinite cell, a time
    that does not increase, and a first time other than 0.
    """
    name = Path(path).name
    header, rows = read_csv(path, source, key)
    if columns is None:
        index = (0, 1)
        names = header[:2] if header else ("column 1", "column 2")
    else:
        if not isinstance(columns, dict) or set(columns) != {"t", "value"} or not all(
                isinstance(v, str) for v in columns.values()):
            raise SceneError(source, columns_key, "must be { t = \"header of the times\", "
                                                  "value = \"header of the values\" }")
        if header is None:
            raise SceneError(source, key, f"{name}: no header line to find the columns "
                                          f"{columns['t']!r}, {columns['value']!r} in")
        for role in ("t", "value"):
            if columns[role] not in header:
                raise SceneError(source, f"{columns_key}.{role}",
                                 f"= {columns[role]!r}: no such column in {name} "
                                 f"(columns: {', '.join(header)})")
        index = (header.index(columns["t"]), header.index(columns["value"]))
        names = (columns["t"], columns["value"])
    if not rows:
        raise SceneError(source, key, f"{name}: no data rows")
    data = np.empty((len(rows), 2))
    lines = np.array([line for line, _ in rows])
    for r, (line, cells) in enumerate(rows):
        for c in (0, 1):
            cell = cells[index[c]] if index[c] < len(cells) else ""
            try:
                data[r, c] = float(cell)
            except ValueError:
                raise SceneError(source, key, f"{name}, line {line}: {names[c]} = {cell!r} "
                                              f"is not a number") from None
            if not math.isfinite(data[r, c]):
                raise SceneError(source, key, f"{name}, line {line}: {names[c]} = {cell!r} "
                                              f"is not a finite number")
    t, v = data[:, 0], data[:, 1] * scale
    if t[0] != 0:
        raise SceneError(source, key, f"{name}, line {lines[0]}: the trace starts at "
                                      f"t = {t[0]:g}; it must start at t = 0")
    steps = np.diff(t)
    if np.any(steps <= 0):
        i = int(np.argmax(steps <= 0)) + 1
        raise SceneError(source, key, f"{name}, line {lines[i]}: t = {t[i]:g} is not after "
                                      f"t = {t[i - 1]:g} (times must increase)")
    if len(t) < 2:
        raise SceneError(source, key, f"{name}: a trace needs at least 2 samples")
    return t, v, lines


def breakpoints(t: np.ndarray, v: np.ndarray, kink: float = DEFAULT_KINK) -> np.ndarray:
    """The samples kept as breakpoints by the ``"kinks"`` rule (module doc).

    Parameters
    ----------
    t, v : (n,) arrays
        Times (increasing) and values of the trace.
    kink : float
        The slope change that makes a breakpoint, as a fraction of the largest
        interval slope |v[i+1] - v[i]| / (t[i+1] - t[i]).

    Returns
    -------
    int array
        Indices: the first, the last, and each sample where the next slope leaves the
        slope of the chord from the previous breakpoint by more than the threshold.
    """
    slopes = np.diff(v) / np.diff(t)
    scale = np.abs(slopes).max()
    if scale == 0:
        return np.array([0, len(t) - 1])
    tol = kink * scale
    keep, b = [0], 0
    for i in range(1, len(t) - 1):      # sequential: each chord starts at the last kink
        chord = (v[i] - v[b]) / (t[i] - t[b])
        if abs(slopes[i] - chord) > tol:
            keep.append(i)
            b = i
    keep.append(len(t) - 1)
    return np.array(keep)
