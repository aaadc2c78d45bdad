"""Reading a run directory back (``series.csv``, ``summary.json``, ``fields.npz``) and the
fields that pictures and VTK files show: every per-bar array of ``fields.npz``, the
derived ratios ``L/L0`` and ``l/L0``, and nodal stresses (:mod:`daetissue.stress`).

The reference configuration is the array ``X`` of ``fields.npz`` when it is there,
otherwise the positions at the first output time, ``x[0]`` (the rest state of a run that
starts from rest; not for a run started from another run's state); L0 = |X_j - X_i|.
"""

from dataclasses import dataclass, field
import json
from pathlib import Path

import numpy as np

from ..errors import DaetissueError

_COMPONENT = {"xx": (0, 0), "yy": (1, 1), "zz": (2, 2), "xy": (0, 1), "xz": (0, 2),
              "yz": (1, 2)}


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
    _stress: dict = field(default_factory=dict, repr=False)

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

    def nodal_fields(self):
        comps = ("xx", "yy", "xy") if self.dim == 2 else ("xx", "yy", "zz", "xy", "xz", "yz")
        return [f"stress_{c}" for c in comps] + ["stress_mean"]

    def bar_field(self, name):
        """(times, bars) values of a per-bar field."""
        if name in self.arrays:
            return self.arrays[name]
        if name == "L/L0" and "L" in self.arrays:
            return self.arrays["L"] / self.L0[None, :]
        if name == "l/L0" and "length" in self.arrays:
            return self.arrays["length"] / self.L0[None, :]
        raise DaetissueError(f"{self.path}: no field {name!r} (bar fields: "
                             f"{', '.join(self.bar_fields())}; node fields: "
                             f"{', '.join(self.nodal_fields())})")

    def stress(self, k):
        """Nodal stress at output k: (sigma (nodes, d, d), unresolved mask)."""
        if k not in self._stress:
            from ..analysis.stress import nodal_stress
            if "tension" not in self.arrays:
                raise DaetissueError(f"{self.path}: fields.npz has no 'tension'")
            self._stress[k] = nodal_stress(self.x[k], self.bars, self.arrays["tension"][k])
        return self._stress[k]

    def nodal_field(self, name, k):
        """(nodes,) values of a nodal field at output k, and the unresolved mask."""
        if name not in self.nodal_fields():
            raise DaetissueError(f"{self.path}: no node field {name!r} (node fields: "
                                 f"{', '.join(self.nodal_fields())})")
        sigma, bad = self.stress(k)
        if name == "stress_mean":
            return np.trace(sigma, axis1=1, axis2=2) / self.dim, bad
        p, q = _COMPONENT[name[len("stress_"):]]
        return sigma[:, p, q], bad

    def is_nodal(self, name):
        return name.startswith("stress_")

    def index_of(self, times):
        """Output indices nearest to the requested times."""
        times = np.atleast_1d(np.asarray(times, float))
        return np.unique(np.abs(self.t[None, :] - times[:, None]).argmin(axis=1))


def load_run(path):
    """Read a run directory written by ``daetissue run`` / ``simulate(out=...)``."""
    path = Path(path)
    if not path.is_dir():
        raise DaetissueError(f"{path}: no such run directory")
    npz = path / "fields.npz"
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
    csv = path / "series.csv"
    if csv.exists():
        lines = csv.read_text().splitlines()
        if len(lines) > 1:
            names = lines[0].split(",")
            table = np.loadtxt(lines[1:], delimiter=",", ndmin=2)
            series = {n: table[:, c] for c, n in enumerate(names)}
    summary = {}
    if (path / "summary.json").exists():
        summary = json.loads((path / "summary.json").read_text())
    return Run(path, t, x, bars, X, per_bar, series, summary)
