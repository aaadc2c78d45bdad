"""Sweeps and ensembles: one run per combination of scene values, in parallel (issue 15).

    daetissue sweep SCENE --vary KEY=V1,V2,... [--vary KEY=START:STOP:N ...] [--zip]
                    [--seeds N] [--jobs N | --scheduler ADDRESS] [--out DIR] [--quiet]

Every combination of the varied dotted keys (:meth:`Scene.updated`) is one run, in its
own run directory ``DIR/run-NNNN/`` with the files of ``daetissue run`` and a
``sweep.json`` (the run's changes, the hash of its resolved scene, its scalar results).
``DIR/index.csv`` and ``DIR/index.nc`` list the runs (docs/sweeps.md).

Crash safety: a run is written into ``DIR/.partial/<run>.<token>/`` and renamed to
``DIR/<run>/`` when it has finished (a rename within one file system is atomic), so a
run directory under ``DIR`` is always complete.  Re-running the same sweep skips the
runs whose ``summary.json`` says ok and whose ``sweep.json`` holds the same scene hash.

Executors: ``jobs`` local worker processes (the standard library's
``ProcessPoolExecutor``, started with ``spawn`` and one BLAS/OpenMP thread each; a pool
that loses a worker is replaced and the lost runs are resubmitted), a Dask
``distributed.Client`` (its scheduler re-runs the tasks of a lost worker), or any
``concurrent.futures.Executor``.
"""

import builtins
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
import contextlib
from dataclasses import dataclass
import hashlib
import itertools
import json
import math
import multiprocessing
import os
from pathlib import Path
import shutil
import socket
import time
import uuid

import numpy as np

from ..errors import DaetissueError, SceneError
from ..results.recorder import ProgressLine

SEED_KEY = "geometry.seed"
PARTIAL = ".partial"          # runs in progress, renamed into DIR when finished
RECORD = "sweep.json"         # per run: changes, scene hash, status, scalars
THREAD_ENV = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS",
              "VECLIB_MAXIMUM_THREADS", "NUMEXPR_NUM_THREADS")
SCALARS = ("force_final", "G_storage_min", "G_storage_final", "t_half_relaxation_s")
LOCAL_RETRIES = 3             # a run whose worker died this often is marked failed
PARALLEL_PLAN = 256           # from this many runs on, the workers validate the plan
PLAN_CHUNK = 64               # combinations per validation task


class SweepError(DaetissueError):
    """A sweep cannot start: a bad --vary, an empty range, a refused combination."""


@dataclass
class Run:
    """One planned run: its directory name, the changes and the hash of its validated
    scene (what resuming compares, and what the worker's rebuilt scene must match)."""

    run: str
    changes: dict
    digest: str


# -- the plan --------------------------------------------------------------------------

def _value(text):
    """A --vary value as TOML would read it: integer, float, true/false, else a string."""
    text = text.strip()
    if text in ("true", "false"):
        return text == "true"
    for cast in (int, float):
        try:
            return cast(text)
        except ValueError:
            pass
    return text


def parse_vary(text):
    """``KEY=V1,V2,...`` or ``KEY=START:STOP:N`` (N values from START to STOP, both
    included, evenly spaced) -> (key, values).

    Parameters
    ----------
    text : str
        The argument of one ``--vary``.

    Returns
    -------
    tuple of (str, list)
    """
    key, eq, values = text.partition("=")
    key = key.strip()
    if not eq or not key:
        raise SweepError(f"sweep: --vary {text!r}: expected KEY=V1,V2,... or "
                         f"KEY=START:STOP:N")
    parts = values.split(":")
    if len(parts) == 3:
        start, stop, n = (_value(p) for p in parts)
        if not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                   for v in (start, stop)) or not isinstance(n, int) or isinstance(n, bool):
            raise SweepError(f"sweep: --vary {text}: a range is START:STOP:N with numbers "
                             f"START, STOP and an integer N")
        if n < 1:
            raise SweepError(f"sweep: --vary {text}: an empty range (N = {n}; give N >= 1)")
        return key, [float(v) for v in np.linspace(start, stop, n)]
    if not values.strip():
        raise SweepError(f"sweep: --vary {text}: no values")
    items = values.split(",")
    if any(not v.strip() for v in items):
        raise SweepError(f"sweep: --vary {text}: an empty value between commas")
    return key, [_value(v) for v in items]


def combinations(vary, zip=False, seeds=None):
    """The changes of every run: the product of the values of each key (or, with
    ``zip``, the values taken together), each repeated on ``seeds`` synthetic tissues
    (``geometry.seed`` = 0 .. seeds-1, the innermost loop).

    Parameters
    ----------
    vary : dict
        Dotted scene key -> list of values.
    zip : bool
        Take the i-th value of every key together (all lists as long).
    seeds : int or None
        Repeat each combination on this many tissues.

    Returns
    -------
    list of dict
    """
    keys = list(vary)
    if not keys and not seeds:
        raise SweepError("sweep: nothing to vary (give --vary KEY=V1,V2,... or --seeds N)")
    for key, values in vary.items():
        if isinstance(values, (str, bytes)) or not hasattr(values, "__len__"):
            raise SweepError(f"sweep: {key}: give a list of values, got {values!r}")
        if len(values) == 0:
            raise SweepError(f"sweep: {key}: an empty range (no values)")
    lists = [[v.item() if isinstance(v, np.generic) else v for v in vary[k]] for k in keys]
    if zip and len({len(v) for v in lists}) > 1:
        lengths = ", ".join(f"{k} has {len(v)}" for k, v in builtins.zip(keys, lists))
        raise SweepError(f"sweep: --zip needs as many values for every key ({lengths})")
    if not zip:
        for key, values in builtins.zip(keys, lists):
            seen = set()
            for v in values:
                # 1 and 1.0 are one scene value (and one coordinate of index.nc)
                same = (float(v) if isinstance(v, (int, float)) and not isinstance(v, bool)
                        else repr(v))
                if same in seen:
                    raise SweepError(f"sweep: {key}: the value {v!r} is given twice")
                seen.add(same)
    rows = (builtins.zip(*lists) if zip and keys else itertools.product(*lists))
    combos = [dict(builtins.zip(keys, row)) for row in rows]
    if seeds is not None:
        if isinstance(seeds, bool) or not isinstance(seeds, int) or seeds < 1:
            raise SweepError(f"sweep: --seeds {seeds!r}: must be an integer >= 1")
        if SEED_KEY in vary:
            raise SweepError(f"sweep: give either --seeds or --vary {SEED_KEY}, not both")
        combos = [{**c, SEED_KEY: s} for c in combos for s in range(seeds)]
    return combos


def _describe(changes):
    return ", ".join(f"{k} = {v!r}" for k, v in changes.items())


def scene_hash(scene):
    """A hash of the resolved scene: its table (after the changes) and the arrays that
    files bring in (positions, bars, a start state), so a changed points file or
    prestress file is not taken for the same scene."""
    def canonical(v):         # 1 and 1.0 are the same scene value
        if isinstance(v, dict):
            return {k: canonical(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [canonical(x) for x in v]
        return float(v) if isinstance(v, int) and not isinstance(v, bool) else v

    h = hashlib.sha256(json.dumps(canonical(scene.raw), sort_keys=True,
                                  default=repr).encode())
    for a in (scene.geometry.X, scene.geometry.bars):
        h.update(np.ascontiguousarray(a).tobytes())
    for name, v in sorted((scene.initial or {}).items()):
        if name != "source":
            h.update(name.encode() + np.ascontiguousarray(v).tobytes())
    return h.hexdigest()[:20]


def _combinations(scene, vary, zip, seeds):
    if seeds is not None and scene.raw["geometry"].get("type") != "synthetic":
        raise SweepError(f"sweep: --seeds needs a geometry of type 'synthetic' "
                         f"({scene.source} has type {scene.raw['geometry'].get('type')!r})")
    return combinations(vary, zip, seeds)


def _resolve(scene, i, changes):
    """The hash of combination ``i``'s validated scene, or a SweepError naming it."""
    try:
        s = scene.updated(changes)
    except SceneError as exc:
        raise SweepError(f"sweep: run {i} ({_describe(changes)}): {exc}") from None
    except (AttributeError, TypeError):   # a dotted key through a value, not a table
        raise SweepError(f"sweep: run {i} ({_describe(changes)}): a key goes through "
                         f"a value that is not a table") from None
    return scene_hash(s)


def _resolve_chunk(scene, start, chunk):
    """Hashes of combinations start, start + 1, ... or the message of the first one
    refused (what a worker computes when the plan is validated in parallel)."""
    out = []
    for i, changes in enumerate(chunk, start):
        try:
            out.append(_resolve(scene, i, changes))
        except SweepError as exc:
            return str(exc)
    return out


def plan(scene, vary, zip=False, seeds=None, executor=None):
    """Every run of a sweep, each scene built by :meth:`Scene.updated` and validated
    before anything runs; the first refused combination raises one SweepError line
    naming the run, its keys and values and the scene's reason.  Only the hashes are
    kept (a worker builds its scene again from the base scene and the changes).

    Parameters
    ----------
    executor : concurrent.futures.Executor, optional
        Validate on it, PLAN_CHUNK combinations per task (for large sweeps: a scene of
        the 300-cell monolayer takes tens of ms to validate).

    Returns
    -------
    list of Run
    """
    combos = _combinations(scene, vary, zip, seeds)
    if executor is None:
        digests = [_resolve(scene, i, c) for i, c in enumerate(combos)]
    else:
        futures = [executor.submit(_resolve_chunk, scene, i, combos[i:i + PLAN_CHUNK])
                   for i in range(0, len(combos), PLAN_CHUNK)]
        digests = []
        for f in futures:               # in order: the first refused one is named
            part = f.result()
            if isinstance(part, str):
                for g in futures:
                    g.cancel()
                raise SweepError(part)
            digests += part
    width = max(4, len(str(len(combos) - 1)))
    return [Run(f"run-{i:0{width}d}", c, d) for i, (c, d) in enumerate(builtins.zip(
        combos, digests))]


# -- one run (in a worker) -------------------------------------------------------------

def half_relaxation_time(t, strain, force):
    """Time (s) from the start of the final hold until |force| first falls to half its
    value at that start.

    The hold is the trailing stretch of outputs at constant strain (it starts at the
    first of them: exact when the last knot is an output time, else late by less than
    one output interval).  Between outputs log|force| is interpolated linearly (exact
    for an exponential decay).

    Returns
    -------
    float or None
        None without a hold of at least three outputs after a change of strain (or
        with zero force at its start); NaN if the force never halves.
    """
    t, s, F = (np.asarray(a, float) for a in (t, strain, force))
    if s.size < 4:
        return None
    held = np.abs(s - s[-1]) <= 1e-12 * max(1.0, np.abs(s).max())
    moving = np.flatnonzero(~held)
    if moving.size == 0 or s.size - (moving[-1] + 1) < 3:
        return None
    k = moving[-1] + 1
    F = np.abs(F[k:])
    if not F[0] > 0:
        return None
    below = np.flatnonzero(F <= F[0] / 2)
    if below.size == 0:
        return math.nan
    j = below[0]
    if F[j] > 0:
        a, b, target = np.log(F[j - 1]), np.log(F[j]), np.log(F[0] / 2)
    else:
        a, b, target = F[j - 1], F[j], F[0] / 2
    frac = (a - target) / (a - b)
    return float(t[k + j - 1] + frac * (t[k + j] - t[k + j - 1]) - t[k])


def scalars(result):
    """A run's scalar results: ``force_final``; ``G_storage_min`` and ``G_storage_final``
    (force per strain) when the protocol oscillates; ``t_half_relaxation_s`` when the
    protocol ends in a hold (:func:`half_relaxation_time`)."""
    out = {"force_final": float(result.force[-1]) if len(result.t) else math.nan}
    moduli = result.moduli
    if moduli is not None and len(moduli["G_storage"]):
        G = np.asarray(moduli["G_storage"], float)
        finite = G[np.isfinite(G)]
        out["G_storage_min"] = float(finite.min()) if finite.size else math.nan
        out["G_storage_final"] = float(G[-1])
    half = half_relaxation_time(result.t, result.strain, result.force)
    if half is not None:
        out["t_half_relaxation_s"] = half
    return out


def _write_json(path, data):
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1, default=repr) + "\n")
    os.replace(tmp, path)


def _move_into_place(tmp, final):
    """Rename the finished run directory ``tmp`` to ``final``, replacing an older one (a
    failed run being redone, or a second attempt of a task the scheduler re-ran)."""
    for _ in range(3):
        try:
            os.rename(tmp, final)
            return
        except OSError:
            if not final.exists():
                raise
            old = tmp.parent / f"{final.name}.old.{uuid.uuid4().hex[:8]}"
            try:
                os.rename(final, old)
            except FileNotFoundError:     # another attempt moved it meanwhile
                continue
            shutil.rmtree(old, ignore_errors=True)
    os.rename(tmp, final)


def run_one(base, run, changes, out, digest):
    """Integrate one run of a sweep, ``base.updated(changes)``, into ``out/.partial/``
    and rename it to ``out/<run>`` when it has finished (what a worker executes).  A
    scene that does not hash to ``digest`` here (other files at the scene's paths on
    this worker) is not run: its status is failed.

    Returns
    -------
    dict
        ``run``, ``status``, ``message``, ``steps``, ``wall_time_s`` and
        ``cpu_time_s`` (set-up and integration, s; the CPU time of the worker process)
        and the :func:`scalars`.
    """
    from ..api import simulate

    out = Path(out)
    tmp = out / PARTIAL / f"{run}.{uuid.uuid4().hex[:8]}"
    tmp.mkdir(parents=True)
    record = {"run": run, "changes": changes, "scene_hash": digest, "pid": os.getpid(),
              "host": socket.gethostname(), "status": "running"}
    _write_json(tmp / RECORD, record)
    started, cpu = time.perf_counter(), time.process_time()
    try:
        scene = base.updated(changes)
        scene.name = base.name
        if scene_hash(scene) != digest:
            raise DaetissueError(f"{run}: the scene built on {record['host']} differs "
                                 f"from the validated one (do the workers see the "
                                 f"scene's files at the same paths?)")
        result = simulate(scene, out=tmp)
        row = {"status": result.status, "message": result.message, "steps": result.steps,
               **scalars(result)}
    except DaetissueError as exc:
        row = {"status": "failed", "message": str(exc), "steps": 0}
    except Exception as exc:          # noqa: BLE001 -- one broken run must not stop the rest
        row = {"status": "failed", "message": f"{type(exc).__name__}: {exc}", "steps": 0}
    row["wall_time_s"] = time.perf_counter() - started
    row["cpu_time_s"] = time.process_time() - cpu
    record.update(row)
    _write_json(tmp / RECORD, record)
    _move_into_place(tmp, out / run)
    return {"run": run, **row}


def finished_row(out, run):
    """The index row of a run already done for the same resolved scene (resume), or
    None if it must be (re)done: missing, unfinished, failed, or another scene."""
    d = Path(out) / run.run
    try:
        record = json.loads((d / RECORD).read_text())
        summary = json.loads((d / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    if summary.get("status") != "ok" or record.get("scene_hash") != run.digest:
        return None
    return {"run": run.run, **{k: record.get(k) for k in
                               ("status", "message", "steps", "wall_time_s",
                                "cpu_time_s", *SCALARS)
                               if k in record}}


# -- executing -------------------------------------------------------------------------

@contextlib.contextmanager
def one_thread_env():
    """BLAS / OpenMP thread counts set to 1 in ``os.environ`` while worker processes
    are started (a spawned process reads them before it loads its BLAS): the workers
    are the parallelism, and a BLAS thread pool per worker would oversubscribe."""
    saved = {k: os.environ.get(k) for k in THREAD_ENV}
    os.environ.update({k: "1" for k in THREAD_ENV})
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def default_jobs():
    """The cores this process may use."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def _failed(run, message):
    return {"run": run.run, "status": "failed", "message": message, "steps": 0,
            "wall_time_s": math.nan, "cpu_time_s": math.nan}


def _warm():
    """Import the integrators: what a new worker does before its first run."""
    from .. import api                   # noqa: F401
    from ..solvers import ida, theta     # noqa: F401
    return os.getpid()


def local_pool(jobs, wait=True):
    """A ``ProcessPoolExecutor`` of ``jobs`` spawned worker processes, all started now
    under :func:`one_thread_env` (the pool would start them lazily, from whatever
    thread submits), each importing the integrators; ``wait=False`` returns while they
    import (a sweep validates its plan meanwhile)."""
    pool = ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn"))
    with one_thread_env():               # a process is spawned by each submit here
        futures = [pool.submit(_warm) for _ in range(jobs)]
    if wait:
        for f in futures:
            f.result()
    return pool


def _stop(pool):
    """Shut a local pool down now: terminate its workers (the stdlib pool would wait
    for the tasks they are running)."""
    for p in list((getattr(pool, "_processes", None) or {}).values()):
        p.terminate()
    pool.shutdown(wait=False, cancel_futures=True)


def _drain(executor, base, runs, out, rows, bar):
    """Submit ``runs`` of the scene ``base`` to ``executor`` and collect their rows;
    returns the runs whose worker process died (a broken local pool), to be
    resubmitted."""
    futures = {executor.submit(run_one, base, r.run, r.changes, str(out), r.digest): r
               for r in runs}
    lost = []
    try:
        for f in as_completed(futures):
            r = futures[f]
            try:
                row = f.result()
            except BrokenProcessPool:
                lost.append(r)
                continue
            except Exception as exc:          # noqa: BLE001 -- e.g. Dask's KilledWorker
                row = _failed(r, f"the worker was lost ({type(exc).__name__}: {exc})")
            rows[r.run] = row
            bar.update(row["status"] == "ok")
    except KeyboardInterrupt:
        for f in futures:
            f.cancel()
        raise
    return lost


def _local(base, runs, out, jobs, rows, bar, pool=None):
    """``jobs`` spawned worker processes (``pool`` first, if given); a pool broken by
    a dead worker is replaced and its unfinished runs resubmitted (a run is given up
    after LOCAL_RETRIES deaths of a worker that had started it)."""
    deaths = {}
    todo = list(runs)
    while todo:
        pool = pool or local_pool(min(jobs, len(todo)))
        try:
            lost = _drain(pool, base, todo, out, rows, bar)
        except KeyboardInterrupt:
            # stop the runs in progress now; their half-written directories stay under
            # .partial/, which the next sweep clears
            _stop(pool)
            raise
        pool.shutdown(wait=True)
        pool = None
        started = set()
        for p in (Path(out) / PARTIAL).glob("run-*.*"):     # the dead runs' directories
            started.add(p.name.split(".")[0])
            shutil.rmtree(p, ignore_errors=True)
        todo = []
        for r in lost:
            deaths[r.run] = deaths.get(r.run, 0) + (r.run in started)
            if deaths[r.run] >= LOCAL_RETRIES:
                rows[r.run] = _failed(r, f"its worker process died {LOCAL_RETRIES} times")
                bar.update(False)
            else:
                todo.append(r)


def _connect(address):
    try:
        from distributed import Client
    except ImportError:
        raise SweepError("sweep: --scheduler needs Dask distributed "
                         "(pip install 'daetissue[cluster]')") from None
    try:
        return Client(address, timeout="10s")
    except (OSError, TimeoutError, ValueError) as exc:
        raise SweepError(f"sweep: cannot reach the Dask scheduler at {address} "
                         f"({type(exc).__name__}: {exc})") from None


class SweepProgress(ProgressLine):
    """A progress line on stderr: runs done / total, failures, estimated time left."""

    WIDTH = 100

    def __init__(self, total, resumed, enabled=True, stream=None):
        super().__init__(enabled, stream)
        self.total, self.resumed = total, resumed
        self.done, self.failed = resumed, 0

    def line(self):
        elapsed = time.perf_counter() - self.start
        ran = self.done - self.resumed
        left = (f"about {elapsed / ran * (self.total - self.done):.0f} s left" if ran
                else "estimating the time left")
        resumed = f" ({self.resumed} resumed)" if self.resumed else ""
        return (f"daetissue sweep: {self.done}/{self.total} runs done{resumed}, "
                f"{self.failed} failed, {elapsed:.0f} s elapsed, {left}")

    def update(self, ok=True):
        self.done += 1
        self.failed += not ok
        if not self.enabled:
            return
        now = time.perf_counter()
        # a terminal gets every update; a log file a line every 10 s and the last one
        if not self.tty and now - self.last < 10.0 and self.done < self.total:
            return
        self.last = now
        self.show(self.line())


# -- the index -------------------------------------------------------------------------

def index_table(runs, rows):
    """The index as a pandas DataFrame: ``run``, ``status``, each varied key,
    ``wall_time_s``, ``cpu_time_s``, ``steps``, the scalar results that apply,
    ``message``."""
    import pandas as pd

    records = []
    for r in runs:
        row = rows.get(r.run) or {"status": "pending", "steps": 0,
                                  "message": "not run (the sweep was interrupted)"}
        # a list or table value (a protocol, say) is one coordinate: its JSON text
        values = {k: json.dumps(v) if isinstance(v, (list, dict)) else v
                  for k, v in r.changes.items()}
        rec = {"run": r.run, "status": row["status"], **values,
               "wall_time_s": row.get("wall_time_s", math.nan),
               "cpu_time_s": row.get("cpu_time_s", math.nan),
               "steps": int(row.get("steps") or 0)}
        rec.update({k: row.get(k, math.nan) for k in SCALARS})
        rec["message"] = row.get("message", "")
        records.append(rec)
    table = pd.DataFrame(records)
    # the moduli and the half-relaxation time only where the protocol has them
    empty = [k for k in SCALARS[1:] if table[k].isna().all()]
    return table.drop(columns=empty)


def write_index(out, table, keys, zip=False, source=""):
    """``out/index.csv`` and ``out/index.nc`` (each written to a temporary file and
    renamed): the netCDF file is an xarray Dataset whose dimensions are the varied keys
    (one dimension ``run`` with the keys as coordinates along it with ``zip``),
    written with the scipy (netCDF 3) engine."""
    out = Path(out)
    tmp = out / "index.csv.tmp"
    table.to_csv(tmp, index=False)
    os.replace(tmp, out / "index.csv")
    data = table.astype({"steps": np.int32})   # netCDF 3 has no 64-bit integers
    if zip or not keys:
        ds = data.set_index("run").to_xarray().set_coords(keys)
    else:
        ds = data.set_index(keys).to_xarray()
    ds.attrs.update({"scene": str(source), "varied": ", ".join(keys),
                     "layout": "zip" if zip else "product"})
    tmp = out / "index.nc.tmp"
    ds.to_netcdf(tmp, engine="scipy")
    os.replace(tmp, out / "index.nc")


# -- the entry point -------------------------------------------------------------------

def sweep(scene, vary, *, zip=False, seeds=None, jobs=None, client=None, out=None,
          executor=None, scheduler=None, progress=False):
    """Run ``scene`` once per combination of ``vary``'s values, in parallel.

    Parameters
    ----------
    scene : Scene or str or Path
        The base scene (or its file).
    vary : dict
        Dotted scene key (as :meth:`Scene.updated` takes it: ``"law.k"``,
        ``"law.branch[1].gamma"``, ``"protocol.end"``) -> list of values.
    zip : bool
        Take the values of all keys together instead of every combination.
    seeds : int, optional
        Repeat each combination on tissues of ``geometry.seed`` = 0 .. seeds-1 (a
        ``type = "synthetic"`` geometry only).
    jobs : int, optional
        Local worker processes (default: the cores available).
    client : distributed.Client, optional
        Run on a Dask cluster instead (its executor; ``jobs`` is ignored).
    out : str or Path, optional
        The sweep directory (default ``runs/<scene name>-batch``).
    executor : concurrent.futures.Executor, optional
        Any executor instead (it must be able to pickle a Scene).
    scheduler : str, optional
        The address of a running Dask scheduler (``tcp://HOST:PORT``), connected to
        once the plan is validated and closed at the end.
    progress : bool
        A progress line on stderr.

    Returns
    -------
    pandas.DataFrame
        The index (as ``index.csv``), one row per run in run order; ``attrs`` hold
        ``ran`` (runs executed now), ``resumed`` (skipped: already ok) and ``failed``.

    Every combination is validated before anything is written; the first refused one
    raises a one-line SweepError.  Runs that fail do not raise: their status is
    "failed" and their message says why.
    """
    from ..scene import load_scene

    if isinstance(scene, (str, Path)):
        scene = load_scene(scene)
    if jobs is not None and (isinstance(jobs, bool) or not isinstance(jobs, int)
                             or jobs < 1):
        raise SweepError(f"sweep: jobs = {jobs!r}: must be an integer >= 1")
    count = len(_combinations(scene, vary, zip, seeds))
    big = count >= PARALLEL_PLAN
    if scheduler is not None and client is None and executor is None:
        if not big:
            plan(scene, vary, zip, seeds)      # bad input refused before connecting
        with _connect(scheduler) as c:
            return sweep(scene, vary, zip=zip, seeds=seeds, client=c, out=out,
                         progress=progress)
    pool = None
    if executor is None and client is None:
        # the workers start and import while the plan is validated
        pool = local_pool(min(jobs or default_jobs(), count), wait=False)
    try:
        runs = plan(scene, vary, zip, seeds, executor=None if not big else (
            executor or pool or client.get_executor(pure=False)))
    except BaseException:
        if pool is not None:
            _stop(pool)
        raise
    try:
        return _execute(scene, runs, zip, jobs, client, executor, pool, out, progress)
    finally:
        if pool is not None:
            pool.shutdown(cancel_futures=True)


def _execute(scene, runs, zip, jobs, client, executor, pool, out, progress):
    """The runs of a validated plan that are not done yet, and the index."""
    keys = list(runs[0].changes)
    out = Path(out) if out is not None else Path("runs") / f"{scene.name}-batch"
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise SweepError(f"sweep: {out}: cannot make the sweep directory "
                         f"({exc.strerror or exc})") from None
    shutil.rmtree(out / PARTIAL, ignore_errors=True)     # left by a killed sweep
    rows = {r.run: finished_row(out, r) for r in runs}
    todo = [r for r in runs if rows[r.run] is None]
    rows = {k: v for k, v in rows.items() if v is not None}
    bar = SweepProgress(len(runs), len(runs) - len(todo), progress)
    complete = False
    try:
        if todo and executor is not None:
            for r in _drain(executor, scene, todo, out, rows, bar):
                rows[r.run] = _failed(r, "its worker process died")
                bar.update(False)
        elif todo and client is not None:
            # the base scene goes to every worker once, not with each of the tasks
            base = client.scatter(scene, broadcast=True)
            _drain(client.get_executor(pure=False), base, todo, out, rows, bar)
        elif todo:
            _local(scene, todo, out, jobs or default_jobs(), rows, bar, pool)
        complete = True
    finally:
        bar.close()
        if not complete:        # runs that finished while the sweep was being stopped
            rows.update({r.run: row for r in runs if r.run not in rows
                         for row in [finished_row(out, r)] if row is not None})
        table = index_table(runs, rows)
        write_index(out, table, keys, zip, scene.source)
        if complete:
            shutil.rmtree(out / PARTIAL, ignore_errors=True)
    table.attrs.update({"ran": len(todo), "resumed": len(runs) - len(todo),
                        "failed": int((table["status"] != "ok").sum())})
    return table


# -- the command line ------------------------------------------------------------------

def cli(args):
    """``daetissue sweep`` (its parser: :func:`daetissue.apps.cli.add_sweep`, which
    imports this module only when the command runs)."""
    from ..scene import load_scene

    scene = load_scene(args.scene)
    vary = {}
    for text in args.vary or ():
        key, values = parse_vary(text)
        if key in vary:
            raise SweepError(f"sweep: {key} is varied twice")
        vary[key] = values
    out = Path(args.out) if args.out else Path("runs") / f"{scene.name}-batch"
    table = sweep(scene, vary, zip=args.zip, seeds=args.seeds, jobs=args.jobs,
                  scheduler=args.scheduler, out=out, progress=not args.quiet)
    ok = int((table["status"] == "ok").sum())
    print(f"{scene.name}: {len(table)} runs, {ok} ok, {len(table) - ok} failed "
          f"({table.attrs['ran']} run now, {table.attrs['resumed']} already done) "
          f"-> {out / 'index.csv'}, {out / 'index.nc'}")
    return 0 if ok == len(table) else 1
