"""The solution at output times, collected as a run goes and streamed to its directory.

The integrators hand every output state to :class:`Recorder` (``record``,
``record_many``) and every located event (``event``); it computes the observables in
batches, keeps the arrays of the :class:`~daetissue.results.result.Result`, passes each
state to its taps (the linear probe is one, handed in by ``simulate``), streams the
series into the run directory (daetissue.results.rundir) and shows progress.

With remodelling the bars change during the run (:meth:`Recorder.rebuilt`): every bar
that ever existed has a global id (the initial bars 0..nb0-1, then each new one in
order of creation; a bar removed and created again later gets a new id), the fields
are kept over all of them with NaN where a bar did not exist, ``alive`` says which
existed, and every change is logged (``bar_removed`` / ``bar_added`` events, and the
force just before and after it in topology.csv).
"""

import sys
import time

import numpy as np

from ..errors import SolverError
from .result import Result
from .rundir import (OutputError, RunWriter, StreamedFields, load_series, read_fields,
                     read_parts)

BATCH = 64            # output states whose observables are computed by one call
BATCH_UNKNOWNS = 4096  # above this, one by one: a padded batch costs more than it saves
FLUSH_EVERY = 1.0      # s of wall time between flushes of the pending states
FIELDS_EVERY = 10.0    # s of wall time at least between rewrites of fields.npz
# the integrators' counts that summary.json reports besides steps and evaluations
STATS = ("engine", "engine_fallbacks", "restarts", "switches", "max_newton_evals",
         "linear_solver",
         "preconditioner_setups", "preconditioner_solves",
         "preconditioner_factorisations", "sensitivities", "sensitivity_error_test",
         "sensitivity_phase_ends", "sensitivity_method", "sensitivity_iterations",
         "sensitivity_setups", "topology_changes", "bars_removed", "bars_added",
         "topology_stops", "topology_unsettled", "topology_holding",
         "topology_withdrawn", "nodes_detached")


class ProgressLine:
    """One progress line on stderr: rewritten in place on a terminal, one line per
    update in a log file; a newline after the last one on a terminal."""

    WIDTH = 90

    def __init__(self, enabled=True, stream=None):
        self.enabled = enabled
        self.stream = stream or sys.stderr
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self.start = self.last = time.perf_counter()
        self.shown = False

    def show(self, line):
        self.stream.write(("\r" + line.ljust(self.WIDTH)) if self.tty else line + "\n")
        self.stream.flush()
        self.shown = True

    def close(self):
        if self.enabled and self.shown and self.tty:
            self.stream.write("\n")
            self.stream.flush()


class Progress(ProgressLine):
    """A run's progress line, for runs longer than a couple of seconds."""

    def __init__(self, t_end, enabled=True, stream=None):
        super().__init__(enabled, stream)
        self.t_end = t_end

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
        self.show(f"daetissue: t = {t:.4g} of {self.t_end:g} s ({100 * frac:.0f}%), "
                  f"{steps} steps, {elapsed:.1f} s elapsed, about {left:.0f} s left")


class Recorder:
    """Collects the solution at output times and streams it to a run directory.

    Parameters
    ----------
    system : daetissue.dae.system.System
    method : str
        The integrator's name, for the summary.
    out_dir : path, optional
        The run directory (daetissue.results.rundir); nothing is written without it.
    options : dict
        The solver options, for the summary.
    progress : bool
        Show a progress line on stderr for runs longer than a few seconds.
    keep_state : bool
        Keep (y, ydot, drive) of the last output in ``Result.final_state``.
    taps : sequence
        Objects whose ``take(t, y, yd, drive)`` sees every recorded state (and whose
        ``rows`` list is kept in checkpoints).
    checkpoint_every : float, optional
        Wall seconds between checkpoints (with ``out_dir``; 0 or None: none).
    keep_fields : bool
        With ``out_dir``, False streams the fields to disk as the run goes instead of
        keeping them in memory (the Result's fields are then memory maps of them).
    resume : (state, meta), optional
        A checkpoint (daetissue.results.rundir.read_checkpoint) to continue from: the
        rows it counts are kept, the rest of the files rewritten.
    """

    def __init__(self, system, method, out_dir=None, options=None, progress=False,
                 keep_state=False, taps=(), checkpoint_every=None, resume=None,
                 keep_fields=True):
        self.system = system
        self.keep_state = keep_state
        self.taps = tuple(taps)
        self.last_state = None
        self.first_state = None
        self._pending = []
        self.method = method
        self.options = dict(options or {})
        self.t, self.strain, self.force, self.force_fixed = [], [], [], []
        self.x, self.z, self.per_bar = [], [], []
        self.field_t = []                  # the output times whose fields are kept
        self._tail = None                  # the latest output's fields, if not kept
        scene = system.scene
        self.fields_every = scene.fields_every
        self.stress_scale = scene.stress_scale
        self.events = []
        self.started = time.perf_counter()
        self.progress = Progress(system.scene.protocol.end, progress)
        self.steps = 0
        law = system.law
        self.state_names = tuple(law.states)
        self.field_names = system.bar.observe_names
        # bars outside the system (moving rigidly) keep their rest values
        self._rest_bar_values = self._rest_observables()
        self._rigid = np.setdiff1d(np.arange(system.layout.n_bars_total),
                                   system.layout.bar_ids)
        # the global id of every bar of the current layout, and every bar that existed
        self.remodelling = getattr(scene, "remodelling", None) is not None
        self.ids = np.arange(system.layout.n_bars_total)
        self.bars_ever = [tuple(b) for b in system.layout.bars_all.tolist()]
        self._id_of = {b: k for k, b in enumerate(self.bars_ever)}
        self.topology_rows = []          # (t, force before, force after, removed, added)
        self._rows = []                  # remodelling, in memory: expanded rows per output
        self.alive = None
        self.streamed = None             # StreamedFields, or fields in memory
        self._last_flush = self._last_npz = time.perf_counter()
        self._npz_rows = 1
        self.writer = None
        # 0 (or None) turns checkpoints off
        # (none with remodelling: a run that remodels cannot be resumed)
        self.checkpoint_every = checkpoint_every if out_dir is not None and \
            checkpoint_every and getattr(scene, "remodelling", None) is None else None
        self.context = None                # the running phase, for checkpoints
        self.checkpoints, self.checkpoint_seconds = 0, 0.0
        self._last_checkpoint = time.perf_counter()
        if out_dir is not None:
            cols = (["t", "strain", "force", "force_fixed"]
                    + [f"mean_{s}" for s in self.state_names]
                    + (["stress"] if self.stress_scale is not None else []))
            self.writer = RunWriter(out_dir, cols,
                                    None if resume is None else resume[1]["rows"])
            if not keep_fields:
                self.streamed = StreamedFields(out_dir)
            if resume is not None:
                self._restore(*resume)
            self.writer.summary(self._result("running", "the run is in progress",
                                             False).summary())

    def _rest_observables(self):
        """Observables of the bars outside the system (moving rigidly, at rest)."""
        s, L = self.system, self.system.layout
        rigid = L.passive_bars()
        if rigid.size == 0:
            return np.zeros((0, len(self.field_names)))
        X = L.X_flat.reshape(L.n_nodes, L.dim)
        i, j = L.bars_all[rigid].T
        n = rigid.size
        values = s.bar.observe.map(n)(X[i].T, X[j].T, L.L0_all[rigid][None, :],
                                      L.z_rest[rigid].T, np.zeros((L.nz, n)),
                                      np.zeros((L.nsw, n)), s.parameters_of(rigid))
        return np.array(values).T

    # -- collecting ------------------------------------------------------------------
    def record(self, t, y, yd, drive, strain):
        """Take the state at an output time.  Observables are computed in batches of
        ``system.batch`` states by one mapped CasADi call (an output then costs about a
        microsecond instead of ten), at least every second of wall time."""
        if self.keep_state:
            self.last_state = (y.copy(), yd.copy(), np.array(drive, float))
        if self.first_state is None:      # the reference of G'_n: the state at t = 0
            self.first_state = (y.copy(), yd.copy(), np.array(drive, float))
        for tap in self.taps:
            tap.take(t, y, yd, drive)
        self._pending.append((float(t), y, yd, drive, float(strain)))
        self._taken(t)

    def record_many(self, times, Y, YD, drives, strains):
        """Take several output states at once (rows of Y, YD, drives): what record()
        does for each, without its per-call work where nothing else is kept."""
        if self.keep_state or self.first_state is None or self.taps:
            for row in zip(times, Y, YD, drives, strains):
                self.record(*row)
            return
        self._pending.extend(zip(np.asarray(times, float).tolist(), Y, YD, drives,
                                 np.asarray(strains, float).tolist()))
        self._taken(float(times[-1]))

    def phase(self, context):
        """The running phase as the driver describes it (a JSON-able dict): what a
        checkpoint needs to restart the protocol there."""
        self.context = context

    def _taken(self, t):
        """After states were taken: flush (batches, at least every second), checkpoint
        (every checkpoint_every s), progress."""
        now = time.perf_counter()
        if (self.checkpoint_every is not None and self.context is not None
                and now - self._last_checkpoint >= self.checkpoint_every):
            self._checkpoint(self._pending[-1])
            self._last_checkpoint = self._last_flush = time.perf_counter()
        elif (len(self._pending) >= self.system.batch
              or now - self._last_flush > FLUSH_EVERY):
            self._flush()
            self._last_flush = now
            if self.writer is not None:
                self.writer.flush()
                # rewrite fields.npz when its data have doubled (all the rewrites
                # together write about twice the final file) and 10 s have passed
                if len(self.t) >= 2 * self._npz_rows and now - self._last_npz > FIELDS_EVERY:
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
        batch = self.system.batch
        for i in range(0, len(pending), batch):
            self._flush_batch(pending[i:i + batch])

    def _flush_batch(self, pending):
        """_flush for at most ``system.batch`` states."""
        s, L = self.system, self.system.layout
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
            out = s.evaluate_many(s.f_observe, Y, YD, drives)
        nn, dim, nb, nz = L.n_nodes, L.dim, L.nb, L.nz
        Z = L.z_rest_active[None] + Y[:, L.n_x:].reshape(k, nb, nz)
        X = out[:, 2:2 + nn * dim].reshape(k, nn, dim)
        per_bar = out[:, 2 + nn * dim:].reshape(k, nb, len(s.bar.observe_names))
        times = [p[0] for p in pending]
        strains = [p[4] for p in pending]
        self.t += times
        self.strain += strains
        self.force += out[:, 0].tolist()
        self.force_fixed += out[:, 1].tolist()
        self._keep_fields(times, X, Z, per_bar)
        if self.writer is not None:
            means = Z.mean(axis=1) if nb else np.zeros((k, nz))
            columns = [times, strains, out[:, 0], out[:, 1], means]
            if self.stress_scale is not None:
                columns.append(out[:, 0] * self.stress_scale)
            self.writer.append(np.column_stack(columns))

    def _keep_fields(self, times, X, Z, per_bar):
        """Keep the fields of the outputs at least ``fields_every`` apart (all without
        it); the latest output's are kept aside (provisionally), so that the end is
        always there.  Streamed to disk, or kept in memory."""
        if self.remodelling:
            return self._keep_remodelled(times, X, Z, per_bar)
        if self.fields_every is None:                   # every output
            self.field_t += list(times)
            if self.streamed is not None:
                states, fields = self._expand(Z, per_bar)
                self.streamed.append({"x": X, **states, **fields})
            else:
                self.x += list(X)
                self.z += list(Z)
                self.per_bar += list(per_bar)
            return
        for k, tk in enumerate(times):
            kept = (not self.field_t
                    or tk >= self.field_t[-1] + self.fields_every * (1 - 1e-9))
            if kept:
                self.field_t.append(tk)
            if self.streamed is not None:
                states, fields = self._expand(Z[k:k + 1], per_bar[k:k + 1])
                self.streamed.append({"x": X[k:k + 1], **states, **fields},
                                     provisional=not kept)
                self._tail = None if kept else (tk,)
            elif kept:
                self.x.append(X[k])
                self.z.append(Z[k])
                self.per_bar.append(per_bar[k])
                self._tail = None
            else:
                self._tail = (tk, X[k], Z[k], per_bar[k])

    def _expand(self, Z, P):
        """States and fields (name -> (k, bars)) from the system's bars' Z (k, nb, nz)
        and observables P (k, nb, fields); the bars outside the system keep their rest
        values.  Without remodelling the columns are the bars of the tissue; with it,
        every bar that existed so far (by global id), NaN for those that do not exist
        now."""
        L = self.system.layout
        k = len(Z)
        nbars = len(self.bars_ever) if self.remodelling else L.n_bars_total
        ids = self.ids
        states, fields = {}, {}
        for c, name in enumerate(self.state_names):
            a = np.full((k, nbars), np.nan)
            a[:, ids] = L.z_rest[:, c][None, :]
            a[:, ids[L.bar_ids]] = Z[:, :, c]
            states[name] = a
        rigid = self._rigid
        for c, name in enumerate(self.field_names):
            a = np.full((k, nbars), np.nan)
            a[:, ids[L.bar_ids]] = P[:, :, c]
            if rigid.size:
                a[:, ids[rigid]] = self._rest_bar_values[:, c][None, :]
            fields[name] = a
        return states, fields

    # -- remodelling -----------------------------------------------------------------
    def rebuilt(self, system, removed, added, t):
        """The bars changed at t (removed and added: (i, j) pairs): the states taken so
        far are flushed with the old system, the new bars get global ids, the events
        are logged, and the taps that can follow (``tap.rebuilt(system)``) are told."""
        self._flush()
        for b in removed:
            self.event(t, "bar_removed", self._id_of.pop(b), f"{b[0]}-{b[1]}")
        for b in added:
            self._id_of[b] = len(self.bars_ever)
            self.bars_ever.append(b)
            self.event(t, "bar_added", self._id_of[b], f"{b[0]}-{b[1]}")
        before, ids_before = self.system.layout, self.ids
        self.system = system
        L = system.layout
        # a bar of the old layout keeps its id; the others (the added ones) are looked
        # up: a vectorised match instead of a dict look-up per bar (at 2000 cells the
        # look-ups took 2.4 ms and the lists 3.4 ms of the 11 ms of CPU of this call)
        at = before.rows_of(L.bars_all)
        if added:
            at[np.isin(L.bars_all[:, 0] * L.n_nodes + L.bars_all[:, 1],
                       [i * L.n_nodes + j for i, j in added])] = -1
        self.ids = np.where(at >= 0, ids_before[np.maximum(at, 0)], -1)
        for k in np.flatnonzero(at < 0):
            self.ids[k] = self._id_of[tuple(L.bars_all[k].tolist())]
        self._rigid = L.passive_bars()
        self._rest_bar_values = self._rest_observables()
        for tap in self.taps:
            if not hasattr(tap, "rebuilt"):
                raise SolverError(f"remodelling at t = {t:g}: {type(tap).__name__} "
                                  f"cannot follow a change of the bars", t)
            tap.rebuilt(system)

    def topology_change(self, t, force_before, force_after, removed, added):
        """The force just before and just after a change of the bars at t."""
        self.topology_rows.append((float(t), float(force_before), float(force_after),
                                   len(removed), len(added)))

    def _keep_remodelled(self, times, X, Z, per_bar):
        """_keep_fields with remodelling: rows over every bar so far, with ``alive``."""
        states, fields = self._expand(Z, per_bar)
        alive = np.zeros((len(times), len(self.bars_ever)))
        alive[:, self.ids] = 1.0
        rows = {"x": X, **states, **fields, "alive": alive}
        for k, tk in enumerate(times):
            kept = (self.fields_every is None or not self.field_t
                    or tk >= self.field_t[-1] + self.fields_every * (1 - 1e-9))
            if kept:
                self.field_t.append(tk)
            row = {name: a[k:k + 1] for name, a in rows.items()}
            if self.streamed is not None:
                self.streamed.append(row, provisional=not kept)
                self._tail = None if kept else (tk,)
            elif kept:
                self._rows.append(row)
                self._tail = None
            else:
                self._tail = (tk, row)

    def _remodelled_arrays(self):
        """arrays() with remodelling: every row padded to every bar that existed."""
        L = self.system.layout
        width = len(self.bars_ever)
        if self.streamed is not None:
            got = self.streamed.arrays(pad=np.nan)
            rows = [got] if "x" in got else []
        else:
            rows = self._rows + ([self._tail[1]] if self._tail is not None else [])
        names = self.state_names + tuple(self.field_names) + ("alive",)
        out = {}
        for name in names:
            parts = [r[name] for r in rows if name in r]
            n = sum(len(p) for p in parts)
            a = np.full((n, width), np.nan)
            at = 0
            for p in parts:
                a[at:at + len(p), :p.shape[1]] = p
                at += len(p)
            out[name] = a
        self.alive = np.nan_to_num(out.pop("alive"), nan=0.0).astype(bool)
        x = (np.concatenate([r["x"] for r in rows]) if rows
             else np.zeros((0, L.n_nodes, L.dim)))
        return ({n: out[n] for n in self.state_names},
                {n: out[n] for n in self.field_names}, x)

    def event(self, t, kind, bar=-1, detail=""):
        self.events.append((float(t), kind, int(bar), str(detail)))

    # -- finishing -------------------------------------------------------------------
    def arrays(self):
        """(states, fields, x, field times): the kept fields as arrays over their output
        times, every bar of the tissue (the bars outside the system at rest); memory
        maps of the streamed parts when the fields are streamed."""
        self._flush()
        L = self.system.layout
        field_t = list(self.field_t) + ([self._tail[0]] if self._tail is not None else [])
        if self.remodelling:
            return (*self._remodelled_arrays(), np.array(field_t))
        if self.streamed is not None:
            arrays = self.streamed.arrays()
            x = arrays.pop("x") if "x" in arrays else np.zeros((0, L.n_nodes, L.dim))
            states = {n: arrays.get(n, np.zeros((0, L.n_bars_total)))
                      for n in self.state_names}
            fields = {n: arrays.get(n, np.zeros((0, L.n_bars_total)))
                      for n in self.field_names}
            return states, fields, x, np.array(field_t)
        xs, zs, ps = self.x, self.z, self.per_bar
        if self._tail is not None:
            xs, zs, ps = xs + [self._tail[1]], zs + [self._tail[2]], ps + [self._tail[3]]
        n_out = len(field_t)
        Z = np.array(zs).reshape(n_out, L.nb, L.nz) if n_out else np.zeros((0, L.nb, L.nz))
        P = np.array(ps) if n_out else np.zeros((0, L.nb, len(self.field_names)))
        states, fields = self._expand(Z, P)
        x = np.array(xs) if n_out else np.zeros((0, L.n_nodes, L.dim))
        return states, fields, x, np.array(field_t)

    def _result(self, status, message, success, stats=None, t_failed=None, timing=None):
        stats = stats or {}
        states, fields, x, field_t = self.arrays()
        s, L = self.system, self.system.layout
        return Result(
            t=np.array(self.t), strain=np.array(self.strain), force=np.array(self.force),
            force_fixed=np.array(self.force_fixed), x=x, states=states, fields=fields,
            bars=self.bar_list(), success=success, status=status,
            message=message, method=self.method, steps=stats.get("steps", self.steps),
            residual_evals=stats.get("residual_evals", 0),
            jacobian_evals=stats.get("jacobian_evals", 0), events=list(self.events),
            wall_time_s=time.perf_counter() - self.started, n_nodes=L.n_nodes,
            n_bars=len(self.bar_list()), n_unknowns=L.n, t_failed=t_failed,
            timing=timing or {}, options=self.options,
            stats={**{k: stats[k] for k in STATS if k in stats},
                   **({"checkpoints": self.checkpoints,
                       "checkpoint_s": round(self.checkpoint_seconds, 6)}
                      if self.checkpoints else {})},
            fields_t=field_t, units=s.scene.units,
            alive=self.alive.copy() if self.remodelling else None)

    def bar_list(self):
        """The bars of fields.npz: the tissue's, or with remodelling every bar that
        existed (by global id)."""
        if self.remodelling:
            return np.array(self.bars_ever, np.int64).reshape(-1, 2)
        return self.system.layout.bars_all.copy()

    def _write_fields(self):
        states, fields, x, field_t = self.arrays()
        scene = self.system.scene
        arrays = {"t": field_t, "x": x, "bars": self.bar_list(),
                  "X": scene.geometry.X}
        if self.remodelling:
            arrays["alive"] = self.alive
        if scene.geometry.labels is not None:
            arrays["labels"] = scene.geometry.labels
        arrays.update(fields)
        arrays.update(states)
        self.writer.fields(arrays)
        self._last_npz = time.perf_counter()
        self._npz_rows = len(self.t)

    def finish(self, status, message, stats=None, t_failed=None, timing=None, moduli=None):
        """Write everything and return the Result; ``moduli(result)`` (optional) gives
        its moduli table.  Interrupted while writing (Ctrl-C, SIGTERM), the summary
        says "interrupted" and the interrupt goes on."""
        try:
            return self._finish(status, message, stats, t_failed, timing, moduli)
        except KeyboardInterrupt:
            if self.writer is not None and status != "interrupted":
                self.writer.summary(self._result(
                    "interrupted", f"interrupted while the output was written (the run "
                    f"itself had ended: {message})", False, stats, t_failed, None).summary())
            raise

    def _checkpoint(self, last):
        """Flush, write fields.npz, and save the state of the last taken output with
        what the driver needs to continue from it (rundir's checkpoint.npz)."""
        t, y, yd, drive, _ = last
        start = time.perf_counter()
        self._flush()
        self.writer.flush()
        state = {"y": y, "yd": yd, "first_y": self.first_state[0],
                 "first_yd": self.first_state[1], "first_drive": self.first_state[2],
                 "field_t": np.array(self.field_t, float)}
        for k, tap in enumerate(self.taps):
            state[f"tap{k}"] = np.array(tap.rows, float).reshape(-1, 3)
        meta = {"context": self.context, "t": float(t), "rows": len(self.t),
                "events": self.events, "steps": self.steps, "method": self.method,
                "scene": self.system.scene.raw, "parts": None}
        if self.streamed is not None:
            # the fields are on disk already: a checkpoint costs the same at any length
            meta["parts"] = self.streamed.state()
        else:
            self._write_fields()
        self.writer.checkpoint(state, meta)
        self.checkpoint_seconds += time.perf_counter() - start
        self.checkpoints += 1

    def _restore(self, state, meta):
        """The rows, events and taps of a checkpoint (its fields from the streamed
        parts, or from fields.npz)."""
        n = meta["rows"]
        series = load_series(self.writer.dir)
        self.t = series["t"][:n].tolist()
        self.strain = series["strain"][:n].tolist()
        self.force = series["force"][:n].tolist()
        self.force_fixed = series["force_fixed"][:n].tolist()
        parts = meta.get("parts")
        if parts is not None:                   # streamed: the rows are in the parts
            rows, shapes, provisional = parts
            self.field_t = state["field_t"].tolist()
            self._tail = (meta["t"],) if provisional else None
            if self.streamed is not None:
                self.streamed = StreamedFields(self.writer.dir, resume=parts)
                self.x, self.z, self.per_bar = [], [], []
            else:
                fields = read_parts(self.writer.dir, rows, shapes)
                self._keep_restored(fields, rows - bool(provisional))
                self._tail = None
        else:
            fields = read_fields(self.writer.dir)
            m = int(np.searchsorted(fields["t"], meta["t"], side="right"))   # fields kept
            self.field_t = fields["t"][:m].tolist()
            if self.streamed is not None:               # back into the streamed parts
                self.streamed.append({"x": fields["x"][:m],
                                      **{n: fields[n][:m] for n in self.state_names},
                                      **{n: fields[n][:m] for n in self.field_names}})
            else:
                self._keep_restored(fields, m)
        self.events = [tuple(e) for e in meta["events"]]
        self.steps = meta["steps"]
        self.first_state = (state["first_y"], state["first_yd"], state["first_drive"])
        for k, tap in enumerate(self.taps):
            tap.rows = [tuple(r) for r in state[f"tap{k}"]]
        self._npz_rows = n

    def _keep_restored(self, fields, m):
        """The first m rows of restored fields (name -> (rows, ...)) kept in memory."""
        L = self.system.layout
        self.x = list(np.array(fields["x"][:m]))
        Z = np.stack([np.asarray(fields[s][:m])[:, L.bar_ids] for s in self.state_names],
                     axis=2) if self.state_names else np.zeros((m, L.nb, 0))
        self.z = list(Z)
        P = np.stack([np.asarray(fields[f][:m])[:, L.bar_ids] for f in self.field_names],
                     axis=2)
        self.per_bar = list(P)
        self.field_t = self.field_t[:m]

    def _finish(self, status, message, stats, t_failed, timing, moduli):
        self._flush()
        result = self._result(status, message, status == "ok", stats, t_failed, timing)
        result.final_state = self.last_state
        if moduli is not None and len(result.t):
            result.moduli = moduli(result)
        self.progress.close()
        if self.writer is not None:
            try:
                self.writer.close()
                self._write_fields()
                self.writer.moduli(result.moduli)
                self.writer.events(self.events)
                if self.remodelling:
                    self.writer.topology(self.topology_rows)
                if status == "ok":
                    self.writer.drop_checkpoint()
                self.writer.summary(result.summary())
                if self.streamed is not None:   # fields.npz holds them now; a run that
                    self.streamed.close(remove=status == "ok")   # may resume keeps them
            except OutputError as exc:          # a full disk: say so, keep the rest
                result.status, result.success = "failed", False
                result.message = f"{message}; then {exc}"
                try:
                    self.writer.summary(result.summary())
                except OutputError:
                    pass
        return result
