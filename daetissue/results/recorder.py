"""The solution at output times: in memory (:class:`Result`) and on disk, as it goes.

Files written in the run directory (interface.md):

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
"""

from dataclasses import dataclass, field
import json
import math
import os
from pathlib import Path
import sys
import time

import numpy as np


BATCH = 64            # output states whose observables are computed by one call
BATCH_UNKNOWNS = 4096  # above this, one by one: a padded batch costs more than it saves


@dataclass
class Result:
    """A finished (or stopped) run, in the spirit of scipy's OdeResult."""

    t: np.ndarray
    strain: np.ndarray
    force: np.ndarray
    force_fixed: np.ndarray
    x: np.ndarray                      # (times, nodes, dim)
    states: dict                       # name -> (times, bars)
    fields: dict                       # name -> (times, bars): length, tension, law fields
    bars: np.ndarray
    success: bool
    status: str                        # "ok" | "failed" | "interrupted"
    message: str
    method: str
    steps: int = 0
    residual_evals: int = 0
    jacobian_evals: int = 0
    events: list = field(default_factory=list)
    wall_time_s: float = 0.0
    n_nodes: int = 0
    n_bars: int = 0
    n_unknowns: int = 0
    t_failed: float | None = None
    timing: dict = field(default_factory=dict)
    options: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)    # restarts, switches, linear_solver, ...
    final_state: tuple | None = None   # (y, ydot, drive) at the last output (keep_state)
    _moduli_source: object = field(default=None, repr=False)
    _moduli: dict | None = field(default=None, repr=False)

    @property
    def moduli(self):
        """t, G_storage, G_loss, delta, G_storage_n of an oscillating protocol (None
        without one): computed on first access (rheometry.moduli_table)."""
        if self._moduli is None and self._moduli_source is not None and len(self.t):
            from ..analysis.linear_probe import moduli_table
            try:
                self._moduli = moduli_table(self._moduli_source)
            except (ValueError, RuntimeError):      # too short a run for one cycle
                self._moduli = None
            self._moduli_source = None
        return self._moduli

    def summary(self):
        out = {"method": self.method, "status": self.status, "message": self.message,
               "wall_time_s": round(self.wall_time_s, 6), "steps": self.steps,
               "residual_evals": self.residual_evals, "jacobian_evals": self.jacobian_evals,
               "events": len(self.events), "n_nodes": self.n_nodes, "n_bars": self.n_bars,
               "n_unknowns": self.n_unknowns,
               "t_end": float(self.t[-1]) if len(self.t) else None,
               "t_failed": self.t_failed, "options": self.options, **self.stats}
        if self.timing:
            out["timing_s"] = self.timing
        return out


class Progress:
    """A progress line on stderr for runs longer than a couple of seconds."""

    def __init__(self, t_end, enabled=True, stream=None):
        self.t_end, self.enabled = t_end, enabled
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.start = time.perf_counter()
        self.last = self.start
        self.shown = False

    def update(self, t, steps):
        if not self.enabled:
            return
        now = time.perf_counter()
        elapsed = now - self.start
        if elapsed < 2.0 or now - self.last < (0.5 if self.tty else 10.0):
            return
        self.last = now
        frac = min(max(t / self.t_end, 1e-12), 1.0)
        left = elapsed * (1 - frac) / frac
        line = (f"daetissue: t = {t:.4g} of {self.t_end:g} s ({100 * frac:.0f}%), "
                f"{steps} steps, {elapsed:.1f} s elapsed, about {left:.0f} s left")
        self.stream.write(("\r" + line.ljust(90)) if self.tty else line + "\n")
        self.stream.flush()
        self.shown = True

    def close(self):
        if self.enabled and self.shown and self.tty:
            self.stream.write("\n")
            self.stream.flush()


class Recorder:
    """Collects the solution at output times and streams it to a run directory."""

    def __init__(self, system, method, out_dir=None, options=None, progress=False,
                 keep_state=False):
        self.system = system
        self.keep_state = keep_state
        self.last_state = None
        self.first_state = None
        scene = system.scene
        self.linear_moduli = []
        self._pending = []
        self.probe = None
        if scene.protocol.probe == "linear":
            from ..analysis.linear_probe import LinearProbe
            self.probe = LinearProbe(system)
        self.method = method
        self.options = dict(options or {})
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.t, self.strain, self.force, self.force_fixed = [], [], [], []
        self.x, self.z, self.per_bar = [], [], []
        self.events = []
        self.started = time.perf_counter()
        self.progress = Progress(system.scene.protocol.end, progress)
        self.steps = 0
        law = system.law
        self.state_names = tuple(law.states)
        self.field_names = system.bar.observe_names
        # bars outside the system (moving rigidly) keep their rest values
        self._rest_bar_values = self._rest_observables()
        self._csv = None
        self._last_flush = self._last_npz = time.perf_counter()
        self._npz_rows = 1
        if self.out_dir is not None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            self._csv = open(self.out_dir / "series.csv", "w", buffering=1 << 16)
            cols = ["t", "strain", "force", "force_fixed"] + [f"mean_{s}" for s in
                                                                self.state_names]
            self._csv.write(",".join(cols) + "\n")
            for name in ("events.csv", "fields.npz"):
                (self.out_dir / name).unlink(missing_ok=True)
            self._write_summary(self._result("running", "the run is in progress", False))

    def _rest_observables(self):
        """Observables of the bars outside the system (moving rigidly, at rest)."""
        s = self.system
        rigid = np.setdiff1d(np.arange(s.n_bars_total), s.bar_ids)
        if rigid.size == 0:
            return np.zeros((0, len(self.field_names)))
        X = s.X_flat.reshape(s.n_nodes, s.dim)
        i, j = s.scene.geometry.bars[rigid].T
        n = rigid.size
        values = s.bar.observe.map(n)(X[i].T, X[j].T, s.L0_all[rigid][None, :],
                                      s.z_rest[rigid].T, np.zeros((s.nz, n)),
                                      np.zeros((s.nsw, n)), np.repeat(s.params[:, None], n, 1))
        return np.array(values).T

    # -- collecting ------------------------------------------------------------------
    def record(self, t, y, yd, drive, strain):
        """Take the state at an output time.  Observables are computed in batches of
        BATCH states by one mapped CasADi call (an output then costs about a
        microsecond instead of ten), at least every second of wall time."""
        s = self.system
        if self.keep_state:
            self.last_state = (y.copy(), yd.copy(), np.array(drive, float))
        if self.first_state is None:      # the reference of G'_n: the state at t = 0
            self.first_state = (y.copy(), yd.copy(), np.array(drive, float))
        if self.probe is not None:
            amplitude, frequency, start, end = s.scene.protocol.oscillation
            if start <= t <= end:
                G = self.probe.modulus(y, yd, drive, frequency)[0]
                self.linear_moduli.append((t, G.real, G.imag))
        self._pending.append((float(t), y, yd, drive, float(strain)))
        self._taken(t)

    def record_many(self, times, Y, YD, drives, strains):
        """Take several output states at once (rows of Y, YD, drives): what record()
        does for each, without its per-call work where nothing else is kept."""
        if self.keep_state or self.first_state is None or self.probe is not None:
            for row in zip(times, Y, YD, drives, strains):
                self.record(*row)
            return
        self._pending.extend(zip(np.asarray(times, float).tolist(), Y, YD, drives,
                                 np.asarray(strains, float).tolist()))
        self._taken(float(times[-1]))

    def _taken(self, t):
        """After states were taken: flush (batches, at least every second), progress."""
        now = time.perf_counter()
        if len(self._pending) >= BATCH or now - self._last_flush > 1.0:
            self._flush()
            self._last_flush = now
            if self._csv is not None:
                self._csv.flush()
                # rewrite fields.npz when its data have doubled (all the rewrites
                # together write about twice the final file) and 10 s have passed
                if len(self.t) >= 2 * self._npz_rows and now - self._last_npz > 10.0:
                    self._write_fields()
        self.progress.update(t, self.steps)

    @property
    def last_time(self):
        """The last output time taken (pending or not), or None."""
        if self._pending:
            return self._pending[-1][0]
        return self.t[-1] if self.t else None

    def _flush(self):
        """Observables of the pending states, appended to the series (and CSV)."""
        pending, self._pending = self._pending, []
        for i in range(0, len(pending), BATCH):
            self._flush_batch(pending[i:i + BATCH])

    def _flush_batch(self, pending):
        """_flush for at most BATCH states."""
        s = self.system
        k = len(pending)
        # a few states, or large ones: one by one, not a padded batch of 64 (at 78k
        # unknowns the batch's construction alone took 0.5 s)
        Y = np.array([p[1] for p in pending]).reshape(k, s.n)
        if k < BATCH // 4 or s.n > BATCH_UNKNOWNS:
            out = np.array([np.concatenate(
                [np.atleast_1d(v).ravel() for v in s.observe(p[1], p[2], p[3])])
                for p in pending])
        else:
            YD = np.array([p[2] for p in pending]).reshape(k, s.n)
            drives = np.array([np.asarray(p[3], float) for p in pending])
            out = s.evaluate_many(s.f_observe, Y, YD, drives, BATCH)
        nn, dim, nb, nz = s.n_nodes, s.dim, s.nb, s.nz
        Z = s.z_rest_active[None] + Y[:, s.n_x:].reshape(k, nb, nz)
        X = out[:, 2:2 + nn * dim].reshape(k, nn, dim)
        per_bar = out[:, 2 + nn * dim:].reshape(k, nb, len(s.bar.observe_names))
        times = [p[0] for p in pending]
        strains = [p[4] for p in pending]
        self.t += times
        self.strain += strains
        self.force += out[:, 0].tolist()
        self.force_fixed += out[:, 1].tolist()
        self.x += list(X)
        self.z += list(Z)
        self.per_bar += list(per_bar)
        if self._csv is not None:
            means = Z.mean(axis=1) if nb else np.zeros((k, nz))
            rows = np.column_stack([times, strains, out[:, 0], out[:, 1], means])
            self._csv.write("".join(",".join(f"{v:.17g}" for v in row) + "\n"
                                    for row in rows))

    def event(self, t, kind, bar=-1, detail=""):
        self.events.append((float(t), kind, int(bar), str(detail)))

    # -- finishing -------------------------------------------------------------------
    def arrays(self):
        self._flush()
        s = self.system
        n_out = len(self.t)
        nbars = s.n_bars_total
        states = {}
        Z = np.array(self.z).reshape(n_out, s.nb, s.nz) if n_out else np.zeros((0, s.nb, s.nz))
        for c, name in enumerate(self.state_names):
            a = np.empty((n_out, nbars))
            a[:, :] = s.z_rest[:, c][None, :]
            a[:, s.bar_ids] = Z[:, :, c]
            states[name] = a
        fields = {}
        P = np.array(self.per_bar) if n_out else np.zeros((0, s.nb, len(self.field_names)))
        rigid = np.setdiff1d(np.arange(nbars), s.bar_ids)
        for c, name in enumerate(self.field_names):
            a = np.empty((n_out, nbars))
            a[:, s.bar_ids] = P[:, :, c]
            if rigid.size:
                a[:, rigid] = self._rest_bar_values[:, c][None, :]
            fields[name] = a
        x = np.array(self.x) if n_out else np.zeros((0, s.n_nodes, s.dim))
        return states, fields, x

    def _result(self, status, message, success, stats=None, t_failed=None, timing=None):
        stats = stats or {}
        states, fields, x = self.arrays()
        s = self.system
        return Result(
            t=np.array(self.t), strain=np.array(self.strain), force=np.array(self.force),
            force_fixed=np.array(self.force_fixed), x=x, states=states, fields=fields,
            bars=s.scene.geometry.bars.copy(), success=success, status=status,
            message=message, method=self.method, steps=stats.get("steps", self.steps),
            residual_evals=stats.get("residual_evals", 0),
            jacobian_evals=stats.get("jacobian_evals", 0), events=list(self.events),
            wall_time_s=time.perf_counter() - self.started, n_nodes=s.n_nodes,
            n_bars=s.n_bars_total, n_unknowns=s.n, t_failed=t_failed,
            timing=timing or {}, options=self.options,
            stats={k: stats[k] for k in ("restarts", "switches", "max_newton_evals",
                                         "linear_solver") if k in stats})

    def _write_fields(self):
        states, fields, x = self.arrays()
        tmp = self.out_dir / "fields.tmp.npz"
        arrays = {"t": np.array(self.t), "x": x, "bars": self.system.scene.geometry.bars,
                  "X": self.system.scene.geometry.X}
        arrays.update(fields)
        arrays.update(states)
        np.savez(tmp, **arrays)
        os.replace(tmp, self.out_dir / "fields.npz")
        self._last_npz = time.perf_counter()
        self._npz_rows = len(self.t)

    def _write_summary(self, result):
        tmp = self.out_dir / "summary.tmp.json"
        tmp.write_text(json.dumps(result.summary(), indent=2, default=_jsonable) + "\n")
        os.replace(tmp, self.out_dir / "summary.json")

    def finish(self, status, message, stats=None, t_failed=None, timing=None):
        """Write everything and return the Result.  Interrupted while writing (Ctrl-C,
        SIGTERM), the summary says "interrupted" and the interrupt goes on."""
        try:
            return self._finish(status, message, stats, t_failed, timing)
        except KeyboardInterrupt:
            if self.out_dir is not None and status != "interrupted":
                self._write_summary(self._result(
                    "interrupted", f"interrupted while the output was written (the run "
                    f"itself had ended: {message})", False, stats, t_failed, None))
            raise

    def _finish(self, status, message, stats, t_failed, timing):
        self._flush()
        result = self._result(status, message, status == "ok", stats, t_failed, timing)
        result.final_state = self.last_state
        result._moduli_source = self
        self.progress.close()
        if self.out_dir is not None:
            self._csv.close()
            self._write_fields()
            if result.moduli is not None and len(result.moduli["t"]):   # computed here
                names = ("t", "G_storage", "G_loss", "delta", "G_storage_n")
                np.savetxt(self.out_dir / "moduli.csv",
                           np.column_stack([result.moduli[k] for k in names]),
                           delimiter=",", header=",".join(names), comments="", fmt="%.12g")
            if self.events:
                with open(self.out_dir / "events.csv", "w") as fh:
                    fh.write("t,kind,bar,detail\n")
                    for t, kind, bar, detail in self.events:
                        fh.write(f"{t:.17g},{kind},{bar},{detail}\n")
            self._write_summary(result)
        return result


def _jsonable(v):
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (np.floating,)):
        return float(v) if math.isfinite(v) else None
    if isinstance(v, np.ndarray):
        return v.tolist()
    return str(v)
