"""The run directory: every file of it written and read here, and nowhere else.

``series.csv``    t,strain,force first, then force_fixed and the mean of each state;
                  rows are appended and flushed at least every second of wall time
``summary.json``  method, status ("running" | "ok" | "failed" | "interrupted"), message,
                  counts; rewritten when the run starts and when it ends
``fields.npz``    t, x (times x nodes x dim), X (reference positions), bars, one array
                  per state (times x bars), tension, length and the law's fields;
                  written at the end, and while the run goes whenever its data have
                  doubled (at most every 10 s), atomically: a killed run keeps the
                  last copy, and all copies together write about twice the final size;
                  with remodelling ``bars`` is every bar that existed, ``alive``
                  (times x bars, bool) which did at each output, NaN where one did not
``events.csv``    time, kind, bar, detail of every located event (when there are any);
                  with remodelling ``bar_removed`` / ``bar_added`` rows, ``bar`` the
                  bar's row in fields.npz's ``bars``, ``detail`` its nodes ``i-j``
``topology.csv``  remodelling only: t, force_before, force_after, removed, added of
                  every change of the bars (the force jump of the rule)
``moduli.csv``    t, G_storage, G_loss, delta, G_storage_n when the protocol oscillates
``scene.toml``    the scene as run, fully resolved (absolute file names, the solver
                  options used): ``daetissue run RUN/scene.toml`` repeats the run
``checkpoint.npz`` the integrator's state (y, ydot), the phase, the number of rows kept
                  and the scene, every ``[output] checkpoint_every`` wall seconds, so
                  that ``--resume`` continues a killed run (deleted when a run ends ok)

A new run into a used directory first removes every file of the old run (the files
above, and the pictures and exports made from it: PNG, GIF, VTK, netCDF); other
files are left alone.  Every file rewritten during a run goes through a temporary file
and a rename, and
``series.csv`` grows by whole lines: a kill at any moment leaves files that parse and
agree (a reader drops a last line without its newline).

:class:`RunWriter` writes them as a run goes; :func:`load_run` reads them back into a
:class:`Run`: every per-bar array of ``fields.npz`` and the derived ratios ``L/L0`` and
``l/L0`` (nodal stresses are derived in daetissue.analysis.fields).  The reference
configuration is the array ``X`` of ``fields.npz`` when it is there, otherwise the
positions at the first output time, ``x[0]`` (the rest state of a run that starts from
rest; not for a run started from another run's state); L0 = |X_j - X_i|.

**Remodelling runs** (issue 13): ``bars`` lists every bar that existed during the run
(the initial bars first, then each new one in order of creation) and ``alive`` (times x
bars, bool) says which existed at each output time; every per-bar array is NaN where
its bar did not exist.  :attr:`Run.alive` is that array (None for a run without
remodelling, whose bars all live throughout), :meth:`Run.alive_at` and
:meth:`Run.bars_at` give the mask and the node pairs of one output, and
:func:`read_events` the topology events.
"""

from dataclasses import dataclass, field
import json
import math
import os
from pathlib import Path

import numpy as np

from ..errors import DaetissueError, SolverError

SERIES, SUMMARY, FIELDS, EVENTS, MODULI, CHECKPOINT, SCENE, SENSITIVITIES = (
    "series.csv", "summary.json", "fields.npz", "events.csv", "moduli.csv", "checkpoint.npz",
    "scene.toml", "sensitivities.csv")
TOPOLOGY = "topology.csv"
TOPOLOGY_COLUMNS = ("t", "force_before", "force_after", "removed", "added")
RUN_FILES = (SERIES, SUMMARY, FIELDS, EVENTS, MODULI, CHECKPOINT, SCENE, SENSITIVITIES,
             TOPOLOGY)
# what the pictures and exports of an earlier run left (removed with its files)
PICTURES = ("*.png", "*.gif", "*.vtu", "*.pvd", "*.nc")
PACKAGES = ("daetissue", "numpy", "scipy", "casadi", "scikit-sundae", "matplotlib")
MODULI_COLUMNS = ("t", "G_storage", "G_loss", "delta", "G_storage_n")
STRESS_MODULI = ("E_storage", "E_loss")         # with [units] and a thickness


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
    alive: np.ndarray | None = None   # (times, bars) bool; None: every bar throughout

    @property
    def dim(self):
        return self.x.shape[2]

    @property
    def remodels(self):
        """Whether the bars change during the run (``fields.npz`` has ``alive``)."""
        return self.alive is not None

    def alive_at(self, k):
        """(bars,) bool: the bars that exist at output ``k`` (all without remodelling)."""
        return np.ones(len(self.bars), bool) if self.alive is None else self.alive[k]

    def bars_at(self, k):
        """(alive bars, 2) node pairs at output ``k``: the network of that time."""
        return self.bars if self.alive is None else self.bars[self.alive[k]]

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


class OutputError(SolverError):
    """Writing the run directory failed during the run (a full disk, ...)."""


class RunWriter:
    """Writes one run's files into ``out_dir`` as the run goes.

    Parameters
    ----------
    out_dir : path
        Created if needed; the files of an earlier run there are replaced or removed.
    columns : sequence of str
        The columns of ``series.csv``.
    keep_rows : int, optional
        Resume: keep the first ``keep_rows`` rows of ``series.csv`` and append after them.

    Raises DaetissueError (one line) when the directory cannot be written before the
    run; OutputError (the run stops, what was written stays) when a write fails during it.
    """

    def __init__(self, out_dir, columns, keep_rows=None):
        self.dir = Path(out_dir)
        try:
            if self.dir.exists() and not self.dir.is_dir():
                raise DaetissueError(f"{self.dir}: is a file, not a run directory")
            self.dir.mkdir(parents=True, exist_ok=True)
            if keep_rows is None:
                remove_run_files(self.dir)
                self._csv = open(self.dir / SERIES, "w")
                self._csv.write(",".join(columns) + "\n")
            else:
                lines = _series_lines(self.dir / SERIES)[:keep_rows + 1]
                self._csv = open(self.dir / SERIES, "w")
                self._csv.write("".join(line + "\n" for line in lines))
            self._csv.flush()
        except OSError as exc:
            raise DaetissueError(f"{self.dir}: cannot write the run directory "
                                 f"({exc.strerror or exc})") from None
        self._lines = []

    def _guarded(self, what, write):
        try:
            write()
        except OSError as exc:
            raise OutputError(f"writing {self.dir / what} failed: {exc.strerror or exc}; "
                              f"the files written before are kept") from None

    def append(self, rows):
        """Rows (2-D array) for series.csv: written by whole lines at the next flush."""
        self._lines.append("".join(",".join(f"{v:.17g}" for v in row) + "\n"
                                   for row in rows))

    def flush(self):
        """Write the pending rows in one call (whole lines) and flush."""
        if self._lines:
            text, self._lines = "".join(self._lines), []

            def write():
                self._csv.write(text)
                self._csv.flush()
            self._guarded(SERIES, write)

    def close(self):
        self.flush()
        self._csv.close()

    def _atomic(self, name, write):
        """Write a file through a temporary one and a rename (a kill keeps the last)."""
        stem, dot, ext = name.rpartition(".")
        tmp = self.dir / f"{stem}.tmp.{ext}"

        def both():
            write(tmp)
            os.replace(tmp, self.dir / name)
        self._guarded(name, both)

    def fields(self, arrays):
        """fields.npz from a dict of arrays."""
        self._atomic(FIELDS, lambda tmp: np.savez(tmp, **arrays))

    def summary(self, summary):
        """summary.json from a dict, with the versions of the packages that ran it."""
        summary = {**summary, "versions": package_versions()}
        self._atomic(SUMMARY, lambda tmp: tmp.write_text(
            json.dumps(summary, indent=2, default=jsonable) + "\n"))

    def scene(self, text):
        """scene.toml: the scene as run (TOML text)."""
        self._atomic(SCENE, lambda tmp: tmp.write_text(text))

    def events(self, events):
        """events.csv from (t, kind, bar, detail) rows (nothing if there are none)."""
        if not events:
            return
        text = "t,kind,bar,detail\n" + "".join(f"{t:.17g},{kind},{bar},{detail}\n"
                                               for t, kind, bar, detail in events)
        self._atomic(EVENTS, lambda tmp: tmp.write_text(text))

    def topology(self, rows):
        """topology.csv: one row (t, force_before, force_after, removed, added) per
        change of the bars (written, header only, even without a change)."""
        text = ",".join(TOPOLOGY_COLUMNS) + "\n" + "".join(
            f"{t:.17g},{fb:.17g},{fa:.17g},{r},{a}\n" for t, fb, fa, r, a in rows)
        self._atomic(TOPOLOGY, lambda tmp: tmp.write_text(text))

    def moduli(self, table):
        """moduli.csv from the moduli table (nothing without rows)."""
        if table is None or not len(table["t"]):
            return
        names = list(MODULI_COLUMNS) + [k for k in STRESS_MODULI if k in table]
        self._atomic(MODULI, lambda tmp: np.savetxt(
            tmp, np.column_stack([table[k] for k in names]), delimiter=",",
            header=",".join(names), comments="", fmt="%.17g"))

    def sensitivities(self, times, table):
        """sensitivities.csv: columns ``t``, then ``d(force)/d(<name>)`` for every name
        of ``table`` (name -> {"force": array over times, ...}), one row per output."""
        if not table:
            return
        names = list(table)
        header = ",".join(["t"] + [f"d(force)/d({name})" for name in names])
        self._atomic(SENSITIVITIES, lambda tmp: np.savetxt(
            tmp, np.column_stack([times] + [table[k]["force"] for k in names]),
            delimiter=",", header=header, comments="", fmt="%.17g"))

    def checkpoint(self, state, meta):
        """checkpoint.npz: the arrays of ``state`` and the JSON of ``meta``."""
        self._atomic(CHECKPOINT, lambda tmp: np.savez(
            tmp, meta=np.array(json.dumps(meta, default=jsonable)), **state))

    def drop_checkpoint(self):
        (self.dir / CHECKPOINT).unlink(missing_ok=True)


class StreamedFields:
    """Per-output fields streamed to raw files in ``RUN/fields.parts`` as the run goes
    (nothing of them kept in memory), read back as memory maps to write fields.npz.

    ``append`` takes rows of every array (name -> (k, ...) array); a provisional row
    (the latest output, kept only until the next one is) is overwritten by the next
    append.  Memory maps stay valid after the parts are removed (at the end of the run).
    An array whose rows change shape (remodelling: more bars) continues in a new part
    file, ``name.<k>.bin``; ``arrays(pad=...)`` then joins the parts, padded.
    """

    def __init__(self, folder, resume=None):
        self.dir = Path(folder) / "fields.parts"
        self.dir.mkdir(parents=True, exist_ok=True)
        self.files, self.shapes, self.rows = {}, {}, 0
        self.provisional = False
        self.earlier = {}                    # name -> [(rows, shape, path)] of parts before
        if resume is not None:               # (rows, shapes, provisional) of a checkpoint
            self.rows, shapes, self.provisional = resume
            for name, shape in shapes.items():
                self.shapes[name] = tuple(shape)
                fh = self.files[name] = open(self.dir / f"{name}.bin", "r+b")
                fh.truncate(self.rows * int(np.prod(shape)) * 8)
                fh.seek(0, os.SEEK_END)

    def state(self):
        """(rows, shapes, provisional): what a checkpoint needs to reopen the parts."""
        for fh in self.files.values():
            fh.flush()
        return self.rows, {k: list(v) for k, v in self.shapes.items()}, self.provisional

    def _rows_in_file(self, name):
        """Rows of ``name`` in its current part file."""
        return self.rows - sum(r for r, _, _ in self.earlier.get(name, []))

    def append(self, arrays, provisional=False):
        if self.provisional:                 # the last row was provisional: replace it
            self.rows -= 1
            for name, fh in self.files.items():
                fh.seek(self._rows_in_file(name) * int(np.prod(self.shapes[name])) * 8)
                fh.truncate()
        for name, rows in arrays.items():
            rows = np.ascontiguousarray(rows, dtype=float)
            if name in self.files and rows.shape[1:] != self.shapes[name]:
                # a new shape (more bars): close this part, continue in a new one
                fh = self.files.pop(name)
                fh.flush()
                parts = self.earlier.setdefault(name, [])
                parts.append((self._rows_in_file(name), self.shapes[name], fh))
            if name not in self.files:
                k = len(self.earlier.get(name, []))
                file = self.dir / (f"{name}.bin" if k == 0 else f"{name}.{k}.bin")
                self.files[name] = open(file, "w+b")
                self.shapes[name] = rows.shape[1:]
            self.files[name].write(rows.tobytes())
        self.rows += len(next(iter(arrays.values())))
        self.provisional = provisional

    def arrays(self, pad=None):
        """name -> memory map (rows, ...) of everything appended; an array continued in
        several parts (its rows grew, ``pad`` given) is joined in memory, each row
        padded with ``pad`` to the last part's shape."""
        out = {}
        for name, fh in self.files.items():
            fh.flush()
            rows = self._rows_in_file(name)
            shape = (rows,) + self.shapes[name]
            last = (np.memmap(fh, dtype=float, mode="r", shape=shape) if rows
                    else np.zeros(shape))
            earlier = self.earlier.get(name)
            if not earlier:
                out[name] = last
                continue
            if pad is None:
                raise ValueError(f"{name}: rows of several shapes; arrays(pad=...) "
                                 f"joins them")
            joined = np.full((self.rows,) + self.shapes[name], pad)
            at = 0
            for n, part_shape, part in earlier:
                data = (np.memmap(part, dtype=float, mode="r", shape=(n,) + part_shape)
                        if n else np.zeros((n,) + part_shape))
                joined[(slice(at, at + n),) + tuple(slice(0, d) for d in part_shape)] = data
                at += n
            joined[at:] = last
            out[name] = joined
        return out

    def close(self, remove=True):
        """Close the parts; remove them (``remove``), or keep them for a resume."""
        for fh in self.files.values():
            fh.close()
        for parts in self.earlier.values():
            for _, _, fh in parts:
                fh.close()
        if remove:
            for path in self.dir.glob("*.bin"):
                path.unlink()
            self.dir.rmdir()


def remove_run_files(folder):
    """Remove the files of an earlier run in ``folder`` (nothing else)."""
    folder = Path(folder)
    earlier = (folder / SUMMARY).exists() or (folder / SERIES).exists()
    for name in RUN_FILES:
        (folder / name).unlink(missing_ok=True)
    if earlier:
        for pattern in PICTURES:
            for path in folder.glob(pattern):
                if path.is_file():
                    path.unlink()


_VERSIONS = {}


def package_versions():
    """The installed versions of daetissue and the packages it runs on."""
    if not _VERSIONS:
        from importlib import metadata

        for name in PACKAGES:
            try:
                _VERSIONS[name] = metadata.version(name)
            except metadata.PackageNotFoundError:
                _VERSIONS[name] = None
    return dict(_VERSIONS)


def _series_lines(path):
    """The complete lines of series.csv (a last line without its newline is dropped)."""
    text = Path(path).read_text()
    lines = text.split("\n")
    return lines[:-1]              # after the last newline: empty, or a partial line


def read_checkpoint(path):
    """(state arrays, meta dict) of a run directory's checkpoint, or None."""
    file = Path(path) / CHECKPOINT
    if not file.exists():
        return None
    try:
        with np.load(file) as data:
            state = {k: data[k] for k in data.files if k != "meta"}
            meta = json.loads(str(data["meta"]))
    except (OSError, ValueError, KeyError) as exc:
        raise DaetissueError(f"{file}: cannot be read ({exc})") from None
    return state, meta


def load_series(path):
    """The columns of a run directory's series.csv (whole lines only)."""
    lines = _series_lines(Path(path) / SERIES)
    names = lines[0].split(",")
    table = (np.loadtxt(lines[1:], delimiter=",", ndmin=2) if len(lines) > 1
             else np.zeros((0, len(names))))
    return {n: table[:, c] for c, n in enumerate(names)}


def read_summary(path):
    """summary.json of a run directory as a dict ({} if there is none)."""
    file = Path(path) / SUMMARY
    if not file.exists():
        return {}
    try:
        return json.loads(file.read_text())
    except (OSError, ValueError):
        return {}


def read_parts(path, rows, shapes):
    """The first ``rows`` rows of a run's streamed field parts (memory maps)."""
    folder = Path(path) / "fields.parts"
    return {name: np.memmap(folder / f"{name}.bin", dtype=float, mode="r",
                            shape=(rows,) + tuple(shape)) if rows else
            np.zeros((0,) + tuple(shape)) for name, shape in shapes.items()}


def read_fields(path):
    """The arrays of a run directory's fields.npz."""
    with np.load(Path(path) / FIELDS) as data:
        return {k: data[k] for k in data.files}


def check_alive(alive, n_times, n_bars, where):
    """``alive`` of fields.npz as a (times, bars) bool array, or one DaetissueError line
    naming ``where`` (the file) and what is wrong."""
    alive = np.asarray(alive)
    if alive.shape != (n_times, n_bars):
        raise DaetissueError(f"{where}: alive has shape {alive.shape}; it must be (times, "
                             f"bars) = ({n_times}, {n_bars})")
    if alive.dtype != bool and not np.isin(alive, (0, 1)).all():
        raise DaetissueError(f"{where}: alive must hold booleans (0 or 1)")
    return alive.astype(bool)


def read_events(path):
    """The rows of a run directory's events.csv as a dict of columns ``t`` (s),
    ``kind``, ``bar`` (int; -1 where the event names no bar) and ``detail`` (str);
    empty columns when there is no file."""
    file = Path(path) / EVENTS
    out = {"t": np.zeros(0), "kind": [], "bar": np.zeros(0, np.int64), "detail": []}
    if not file.exists():
        return out
    rows = [line.split(",", 3) for line in _series_lines(file)[1:] if line]
    rows = [r + [""] * (4 - len(r)) for r in rows]
    out["t"] = np.array([float(r[0]) for r in rows])
    out["kind"] = [r[1] for r in rows]
    out["bar"] = np.array([int(r[2]) if r[2].strip().lstrip("-").isdigit() else -1
                           for r in rows], np.int64)
    out["detail"] = [r[3] for r in rows]
    return out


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
    alive = arrays.pop("alive", None)
    if alive is not None:
        alive = check_alive(alive, len(t), len(bars), npz)
    per_bar = {k: v for k, v in arrays.items() if v.shape == (len(t), len(bars))}
    series = load_series(path) if (path / SERIES).exists() else {}
    if series and not len(series["t"]):
        series = {}
    summary = read_summary(path)
    return Run(path, t, x, bars, X, per_bar, series, summary, alive=alive)
