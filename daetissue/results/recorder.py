"""The solution at output times, collected as a run goes and streamed to its directory.

The integrators hand every output state to :class:`Recorder` (``record``,
``record_many``) and every located event (``event``); it computes the observables in
batches, keeps the arrays of the :class:`~daetissue.results.result.Result`, passes each
state to its taps (the linear probe is one, handed in by ``simulate``), streams the
series into the run directory (daetissue.results.rundir) and shows progress.
"""

import sys
import time

import numpy as np

from .result import Result
from .rundir import RunWriter

BATCH = 64            # output states whose observables are computed by one call
BATCH_UNKNOWNS = 4096  # above this, one by one: a padded batch costs more than it saves
FLUSH_EVERY = 1.0      # s of wall time between flushes of the pending states
FIELDS_EVERY = 10.0    # s of wall time at least between rewrites of fields.npz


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
        Objects whose ``take(t, y, yd, drive)`` sees every recorded state.
    """

    def __init__(self, system, method, out_dir=None, options=None, progress=False,
                 keep_state=False, taps=()):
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
        self.events = []
        self.started = time.perf_counter()
        self.progress = Progress(system.scene.protocol.end, progress)
        self.steps = 0
        law = system.law
        self.state_names = tuple(law.states)
        self.field_names = system.bar.observe_names
        # bars outside the system (moving rigidly) keep their rest values
        self._rest_bar_values = self._rest_observables()
        self._last_flush = self._last_npz = time.perf_counter()
        self._npz_rows = 1
        self.writer = None
        if out_dir is not None:
            cols = ["t", "strain", "force", "force_fixed"] + [f"mean_{s}" for s in
                                                                self.state_names]
            self.writer = RunWriter(out_dir, cols)
            self.writer.summary(self._result("running", "the run is in progress",
                                             False).summary())

    def _rest_observables(self):
        """Observables of the bars outside the system (moving rigidly, at rest)."""
        s, L = self.system, self.system.layout
        rigid = np.setdiff1d(np.arange(L.n_bars_total), L.bar_ids)
        if rigid.size == 0:
            return np.zeros((0, len(self.field_names)))
        X = L.X_flat.reshape(L.n_nodes, L.dim)
        i, j = L.bars_all[rigid].T
        n = rigid.size
        values = s.bar.observe.map(n)(X[i].T, X[j].T, L.L0_all[rigid][None, :],
                                      L.z_rest[rigid].T, np.zeros((L.nz, n)),
                                      np.zeros((L.nsw, n)), np.repeat(s.params[:, None], n, 1))
        return np.array(values).T

    # -- collecting ------------------------------------------------------------------
    def record(self, t, y, yd, drive, strain):
        """Take the state at an output time.  Observables are computed in batches of
        BATCH states by one mapped CasADi call (an output then costs about a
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

    def _taken(self, t):
        """After states were taken: flush (batches, at least every second), progress."""
        now = time.perf_counter()
        if len(self._pending) >= BATCH or now - self._last_flush > FLUSH_EVERY:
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
        for i in range(0, len(pending), BATCH):
            self._flush_batch(pending[i:i + BATCH])

    def _flush_batch(self, pending):
        """_flush for at most BATCH states."""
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
            out = s.evaluate_many(s.f_observe, Y, YD, drives, BATCH)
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
        self.x += list(X)
        self.z += list(Z)
        self.per_bar += list(per_bar)
        if self.writer is not None:
            means = Z.mean(axis=1) if nb else np.zeros((k, nz))
            self.writer.append(np.column_stack([times, strains, out[:, 0], out[:, 1], means]))

    def event(self, t, kind, bar=-1, detail=""):
        self.events.append((float(t), kind, int(bar), str(detail)))

    # -- finishing -------------------------------------------------------------------
    def arrays(self):
        self._flush()
        L = self.system.layout
        n_out = len(self.t)
        nbars = L.n_bars_total
        states = {}
        Z = np.array(self.z).reshape(n_out, L.nb, L.nz) if n_out else np.zeros((0, L.nb, L.nz))
        for c, name in enumerate(self.state_names):
            a = np.empty((n_out, nbars))
            a[:, :] = L.z_rest[:, c][None, :]
            a[:, L.bar_ids] = Z[:, :, c]
            states[name] = a
        fields = {}
        P = np.array(self.per_bar) if n_out else np.zeros((0, L.nb, len(self.field_names)))
        rigid = np.setdiff1d(np.arange(nbars), L.bar_ids)
        for c, name in enumerate(self.field_names):
            a = np.empty((n_out, nbars))
            a[:, L.bar_ids] = P[:, :, c]
            if rigid.size:
                a[:, rigid] = self._rest_bar_values[:, c][None, :]
            fields[name] = a
        x = np.array(self.x) if n_out else np.zeros((0, L.n_nodes, L.dim))
        return states, fields, x

    def _result(self, status, message, success, stats=None, t_failed=None, timing=None):
        stats = stats or {}
        states, fields, x = self.arrays()
        s, L = self.system, self.system.layout
        return Result(
            t=np.array(self.t), strain=np.array(self.strain), force=np.array(self.force),
            force_fixed=np.array(self.force_fixed), x=x, states=states, fields=fields,
            bars=L.bars_all.copy(), success=success, status=status,
            message=message, method=self.method, steps=stats.get("steps", self.steps),
            residual_evals=stats.get("residual_evals", 0),
            jacobian_evals=stats.get("jacobian_evals", 0), events=list(self.events),
            wall_time_s=time.perf_counter() - self.started, n_nodes=L.n_nodes,
            n_bars=L.n_bars_total, n_unknowns=L.n, t_failed=t_failed,
            timing=timing or {}, options=self.options,
            stats={k: stats[k] for k in ("restarts", "switches", "max_newton_evals",
                                         "linear_solver") if k in stats})

    def _write_fields(self):
        states, fields, x = self.arrays()
        arrays = {"t": np.array(self.t), "x": x, "bars": self.system.layout.bars_all,
                  "X": self.system.scene.geometry.X}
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

    def _finish(self, status, message, stats, t_failed, timing, moduli):
        self._flush()
        result = self._result(status, message, status == "ok", stats, t_failed, timing)
        result.final_state = self.last_state
        if moduli is not None and len(result.t):
            result.moduli = moduli(result)
        self.progress.close()
        if self.writer is not None:
            self.writer.close()
            self._write_fields()
            self.writer.moduli(result.moduli)
            self.writer.events(self.events)
            self.writer.summary(result.summary())
        return result
