"""The run directory: every file of it written and read here, and nowhere else.

``series.csv``    t,strain,force first, then force_fixed and the mean of each state;
                  rows are appended and flushed at least every second of wall time
``summary.json``  method, status ("running" | "ok" | "failed" | "interrupted"), message,
                  counts; rewritten when the run starts and when it ends
``fields.npz``    t, x (times x nodes x dim), X (reference positions), bars, one array
                  per state (times x bars), tension, length and the law's fields;
                  written at the end, and while the run goes whenever its data have
                  doubled (at most every 10 s), atomically: a killed run keeps the
                  last copy, and all copies together write about twice the final size
``events.csv``    time, kind, bar, detail of every located event (when there are any)
``moduli.csv``    t, G_storage, G_loss, delta, G_storage_n when the protocol oscillates

:class:`RunWriter` writes them as a run goes; :func:`load_run` reads them back into a
:class:`Run`: every per-bar array of ``fields.npz`` and the derived ratios ``L/L0`` and
``l/L0`` (nodal stresses are derived in daetissue.analysis.fields).  The reference
configuration is the array ``X`` of ``fields.npz`` when it is there, otherwise the
positions at the first output time, ``x[0]`` (the rest state of a run that starts from
rest; not for a run started from another run's state); L0 = |X_j - X_i|.
"""

from dataclasses import dataclass, field
import json
import math
import os
from pathlib import Path

import numpy as np

from ..errors import DaetissueError

SERIES, SUMMARY, FIELDS, EVENTS, MODULI = ("series.csv", "summary.json", "fields.npz",
                                           "events.csv", "moduli.csv")
MODULI_COLUMNS = ("t", "G_storage", "G_loss", "delta", "G_storage_n")


@dataclass
class Run:
    path: Path
    t: np.ndarray
    x: np.ndarray                     # (times, nodes, dim)
    bars: np.ndarray
    X: np.ndarray                     # reference positions (nodes, dim)
    arrays: dict                      # name -> (times, bars)
    series: dict                      # column -> (rows,)
    summary: dict
    cache: dict = field(default_factory=dict, repr=False)   # derived fields, by output

    @property
    def dim(self):
        return self.x.shape[2]

    @property
    def L0(self):
        X = self.X
        return np.linalg.norm(X[self.bars[:, 1]] - X[self.bars[:, 0]], axis=1)

    def bar_fields(self):
        names = sorted(self.arrays)
        if "L" in self.arrays:
            names.append("L/L0")
        if "length" in self.arrays:
            names.append("l/L0")
        return names

    def bar_field(self, name):
        """(times, bars) values of a per-bar field."""
        if name in self.arrays:
            return self.arrays[name]
        if name == "L/L0" and "L" in self.arrays:
            return self.arrays["L"] / self.L0[None, :]
        if name == "l/L0" and "length" in self.arrays:
            return self.arrays["length"] / self.L0[None, :]
        raise DaetissueError(f"{self.path}: no bar field {name!r} (bar fields: "
                             f"{', '.join(self.bar_fields())})")

    def index_of(self, times):
        """Output indices nearest to the requested times."""
        times = np.atleast_1d(np.asarray(times, float))
        return np.unique(np.abs(self.t[None, :] - times[:, None]).argmin(axis=1))


def jsonable(v):
    """A JSON value for numpy scalars and arrays (non-finite floats become null)."""
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.floating,)):
        return float(v) if math.isfinite(v) else None
    if isinstance(v, np.ndarray):
        return v.tolist()
    return str(v)


class RunWriter:
    """Writes one run's files into ``out_dir`` as the run goes.

    Parameters
    ----------
    out_dir : path
        Created if needed; the files of an earlier run there are replaced or removed.
    columns : sequence of str
        The columns of ``series.csv``.
    """

    def __init__(self, out_dir, columns):
        self.dir = Path(out_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        for name in (EVENTS, FIELDS, MODULI):
            (self.dir / name).unlink(missing_ok=True)
        self._csv = open(self.dir / SERIES, "w", buffering=1 << 16)
        self._csv.write(",".join(columns) + "\n")

    def append(self, rows):
        """Rows (2-D array) appended to series.csv, whole lines at a time."""
        self._csv.write("".join(",".join(f"{v:.17g}" for v in row) + "\n" for row in rows))

    def flush(self):
        self._csv.flush()

    def close(self):
        self._csv.close()

    def _atomic(self, name, write):
        """Write a file through a temporary one and a rename (a kill keeps the last)."""
        stem, dot, ext = name.rpartition(".")
        tmp = self.dir / f"{stem}.tmp.{ext}"
        write(tmp)
        os.replace(tmp, self.dir / name)

    def fields(self, arrays):
        """fields.npz from a dict of arrays."""
        self._atomic(FIELDS, lambda tmp: np.savez(tmp, **arrays))

    def summary(self, summary):
        """summary.json from a dict."""
        self._atomic(SUMMARY, lambda tmp: tmp.write_text(
            json.dumps(summary, indent=2, default=jsonable) + "\n"))

    def events(self, events):
        """events.csv from (t, kind, bar, detail) rows (nothing if there are none)."""
        if not events:
            return
        with open(self.dir / EVENTS, "w") as fh:
            fh.write("t,kind,bar,detail\n")
            for t, kind, bar, detail in events:
                fh.write(f"{t:.17g},{kind},{bar},{detail}\n")

    def moduli(self, table):
        """moduli.csv from the moduli table (nothing without rows)."""
        if table is None or not len(table["t"]):
            return
        np.savetxt(self.dir / MODULI, np.column_stack([table[k] for k in MODULI_COLUMNS]),
                   delimiter=",", header=",".join(MODULI_COLUMNS), comments="", fmt="%.12g")


def load_run(path):
    """Read a run directory written by ``daetissue run`` / ``simulate(out=...)``."""
    path = Path(path)
    if not path.is_dir():
        raise DaetissueError(f"{path}: no such run directory")
    npz = path / FIELDS
    if not npz.exists():
        raise DaetissueError(f"{path}: no fields.npz (not a run directory, or the run "
                             f"has not written its fields yet)")
    try:
        with np.load(npz) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError) as exc:
        raise DaetissueError(f"{npz}: cannot be read ({exc})") from None
    for key in ("t", "x", "bars"):
        if key not in arrays:
            raise DaetissueError(f"{npz}: no array {key!r}")
    t, x, bars = arrays.pop("t"), arrays.pop("x"), arrays.pop("bars").astype(np.int64)
    if len(t) == 0:
        raise DaetissueError(f"{npz}: no output time recorded")
    X = arrays.pop("X", None)
    X = x[0] if X is None or np.shape(X) != x.shape[1:] else X
    per_bar = {k: v for k, v in arrays.items() if v.shape == (len(t), len(bars))}
    series = {}
    csv = path / SERIES
    if csv.exists():
        lines = csv.read_text().splitlines()
        if len(lines) > 1:
            names = lines[0].split(",")
            table = np.loadtxt(lines[1:], delimiter=",", ndmin=2)
            series = {n: table[:, c] for c, n in enumerate(names)}
    summary = {}
    if (path / SUMMARY).exists():
        summary = json.loads((path / SUMMARY).read_text())
    return Run(path, t, x, bars, X, per_bar, series, summary)
