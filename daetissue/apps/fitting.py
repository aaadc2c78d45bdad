"""Least-squares fitting of law parameters to a measured curve (thesis 4.5.2, 5.2).

The thesis minimises, with Matlab's lsqcurvefit,

    E(p) = sum_i (sigma(p)_i - sigma_exp,i)^2                                     (5.1)

for a force (stress) relaxation curve, and for the fluidisation experiment the unweighted
sum of the squared differences of delta and G' at 5% and 10% stretch (4.5.2).  Here
:func:`fit` minimises ``sum_i (w_i (model_i(p) - data_i))^2`` with
``scipy.optimize.least_squares`` (trust-region reflective, bounds), one IDA run of the
scene per evaluation of the model:

* force data (``t, force``): the model's force at the data times (the scene's output
  times are set to them);
* moduli data (``t, G_storage, delta``): G' and delta of the model over sliding windows
  of whole cycles of the scene's oscillation (4.23, :func:`observables.moduli_series`),
  interpolated to the data times.  G' (force per strain) and delta (rad) have different
  sizes: by default each series is divided by the RMS of its data (``weights="scale"``),
  ``weights="none"`` is the thesis's plain sum.

The Jacobian of the residuals is taken by finite differences (forward by default, or
central) in steps relative to each parameter; the 95% confidence intervals come from it
at the optimum: covariance s^2 (J^T J)^-1 with s^2 = SSR / (m - p), and Student's t with
m - p degrees of freedom.  They assume independent Gaussian errors of one variance (after
weighting) and a model linear in the parameters over the interval (docs/fitting.md).
"""

import csv
from dataclasses import dataclass, field
import json
import logging
import math
from pathlib import Path
import time

import numpy as np

from ..errors import DaetissueError, SceneError
from ..options import FIT_JACOBIANS, JACOBIANS, SIGMAS, is_number
from ..results.recorder import ProgressLine
from .identifiability import identifiability, profile as profile_likelihood

FORCE, MODULI = ("t", "force"), ("t", "G_storage", "delta")
ON_FAILURE = ("penalty", "raise")
MODULI_STEP = 1e-6      # force step of the moduli's derivatives, relative to max |force|
LOG = logging.getLogger("daetissue.fit")
BOUND_RULES = {"positive": (0.0, math.inf), "nonnegative": (0.0, math.inf),
               "finite": (-math.inf, math.inf)}


class FitError(DaetissueError):
    """A fit cannot start or cannot go on (bad data, parameters, bounds, failed runs)."""


JACOBIANS_KEPT = 4   # sensitivity Jacobians kept by point: the trial points since the last accepted one
EAGER_COST = 2.0     # a sensitivity run in plain runs, before the fit has measured one


class NoSensitivities(FitError):
    """The run gave no sensitivities (a scene without unknowns): finite differences."""


# -- data ------------------------------------------------------------------------------

@dataclass
class Data:
    """A measured curve: ``kind`` "force" (series ``force``) or "moduli" (``G_storage``,
    ``delta`` in rad), sampled at the times ``t`` (s)."""

    kind: str
    t: np.ndarray
    series: dict
    source: str = "<data>"

    @property
    def m(self):
        return self.t.size * len(self.series)


def _check_series(t, series, source, lines=None):
    """Times increasing, every series finite and as long; ``lines``: the file's line of
    each row, for the messages."""
    where = (lambda i: f"line {lines[i]}") if lines else (lambda i: f"row {i + 1}")
    t = np.asarray(t, float)
    if t.ndim != 1 or t.size == 0:
        raise FitError(f"{source}: no data rows")
    steps = np.diff(t)
    if np.any(steps <= 0):
        i = int(np.argmax(steps <= 0)) + 1
        raise FitError(f"{source}: {where(i)}: t = {t[i]:g} is not after t = {t[i - 1]:g} "
                       f"(times must increase)")
    for name, v in series.items():
        if v.shape != t.shape:
            raise FitError(f"{source}: {name} has {v.size} values for {t.size} times")
        if not np.all(np.isfinite(v)):
            i = int(np.argmax(~np.isfinite(v)))
            raise FitError(f"{source}: {where(i)}: {name} = {v[i]} is not a finite number")
    return t


def read_data(path):
    """Read a data CSV: ``t, force`` or ``t, G_storage, delta`` (delta in rad; a header
    ``t,G_storage,delta_deg`` gives it in degrees).  The header line is optional: without
    it, 2 columns are force data and 3 columns moduli data.  Blank lines and lines
    starting with ``#`` are skipped.  Refusals are one line naming the file and line."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise FitError(f"{path}: no such data file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise FitError(f"{path}: cannot read the data file ({exc})") from None
    rows = [(n, [c.strip() for c in row]) for n, row in
            enumerate(csv.reader(text.splitlines()), 1)
            if row and "".join(row).strip() and not row[0].lstrip().startswith("#")]
    if not rows:
        raise FitError(f"{path}: no data rows")
    line, first = rows[0]
    expected = "expected 't,force' (force data) or 't,G_storage,delta' (moduli data)"
    degrees = False
    if not all(is_number(c) for c in first):          # a header
        names = [c.lower() for c in first]
        if names == ["t", "force"]:
            columns = FORCE
        elif names in (["t", "g_storage", "delta"], ["t", "g_storage", "delta_deg"]):
            columns, degrees = MODULI, names[2] == "delta_deg"
        else:
            raise FitError(f"{path}: line {line}: columns {','.join(first)!r}: {expected}")
        rows = rows[1:]
        if not rows:
            raise FitError(f"{path}: no data rows after the header")
    elif len(first) in (2, 3):
        columns = FORCE if len(first) == 2 else MODULI
    else:
        raise FitError(f"{path}: line {line}: {len(first)} columns: {expected}")
    values = np.empty((len(rows), len(columns)))
    for r, (line, row) in enumerate(rows):
        if len(row) != len(columns):
            raise FitError(f"{path}: line {line}: {len(row)} columns, expected "
                           f"{len(columns)} ({', '.join(columns)})")
        for c, cell in enumerate(row):
            if not is_number(cell):
                raise FitError(f"{path}: line {line}, column {columns[c]}: {cell!r} is "
                               f"not a number")
            values[r, c] = float(cell)
            if not math.isfinite(values[r, c]):
                raise FitError(f"{path}: line {line}, column {columns[c]}: {cell!r} is "
                               f"not a finite number")
    t, series = values[:, 0], {name: values[:, c] for c, name in enumerate(columns)
                               if c > 0}
    if degrees:
        series["delta"] = np.radians(series["delta"])
    _check_series(t, series, str(path), [line for line, _ in rows])
    return Data("force" if columns == FORCE else "moduli", t, series, str(path))


def as_data(data):
    """A :class:`Data` from a path, a Data, or a mapping ``{"t": ..., "force": ...}`` /
    ``{"t": ..., "G_storage": ..., "delta": ...}``."""
    if isinstance(data, Data):
        return data
    if isinstance(data, (str, Path)):
        return read_data(data)
    if isinstance(data, dict):
        keys = tuple(data)
        for columns, kind in ((FORCE, "force"), (MODULI, "moduli")):
            if set(keys) == set(columns):
                series = {k: np.asarray(data[k], float).ravel() for k in columns[1:]}
                t = _check_series(np.asarray(data["t"], float).ravel(), series, "<data>")
                return Data(kind, t, series)
        raise FitError(f"data: keys {', '.join(keys)}: expected t, force or "
                       f"t, G_storage, delta")
    raise FitError(f"data: {type(data).__name__}: give a CSV path or a mapping of arrays")


def write_data(path, data):
    """Write a :class:`Data` (or mapping) as a CSV with its header."""
    data = as_data(data)
    columns = FORCE if data.kind == "force" else MODULI
    table = np.column_stack([data.t] + [data.series[c] for c in columns[1:]])
    np.savetxt(path, table, delimiter=",", header=",".join(columns), comments="",
               fmt="%.12g")


# -- parameters ----------------------------------------------------------------------

def scene_key(name):
    """Scene-file path of a law parameter: ``k`` -> ``law.k``, ``1.gamma`` (branch 1 of
    a generalized law) -> ``law.branch[1].gamma``."""
    branch, dot, sub = name.partition(".")
    return f"law.branch[{branch}].{sub}" if dot and branch.isdigit() else f"law.{name}"


def _spec(law, name):
    branch, dot, sub = name.partition(".")
    owner = law.branches[int(branch)] if dot and branch.isdigit() else law
    return next(s for s in owner.SPEC if s.name == (sub if dot else name))


def _parameters(scene, parameters, bounds, x0):
    law = scene.law
    names = tuple(parameters)
    if not names:
        raise FitError("no parameters to fit (give --parameters NAME ...)")
    known = law.param_names
    for name in names:
        if name not in known:
            raise FitError(f"parameter {name!r}: not a parameter of the {law.kind} law of "
                           f"{scene.source} (its parameters: {', '.join(known)})")
    if len(set(names)) < len(names):
        twice = next(n for n in names if names.count(n) > 1)
        raise FitError(f"parameter {twice!r} is given twice")
    for label, table in (("bounds", bounds), ("x0", x0)):
        for name in table or {}:
            if name not in names:
                raise FitError(f"{label} of {name!r}: not among the fitted parameters "
                               f"({', '.join(names)})")
    try:
        start = np.array([float((x0 or {}).get(n, law.params[n])) for n in names])
    except (TypeError, ValueError):
        bad = next(n for n in names if not is_number(str((x0 or {}).get(n, 0))))
        raise FitError(f"x0 of {bad!r}: {x0[bad]!r} is not a number") from None
    lo, hi = np.empty(len(names)), np.empty(len(names))
    for i, name in enumerate(names):
        rule = BOUND_RULES[_spec(law, name).rule]
        b = (bounds or {}).get(name, rule)
        try:
            lo[i], hi[i] = (float(v) for v in b)
        except (TypeError, ValueError):
            raise FitError(f"bounds of {name!r}: {b!r}: give (lower, upper)") from None
        if not lo[i] < hi[i]:
            raise FitError(f"bounds of {name!r}: lower {lo[i]:g} is not below upper "
                           f"{hi[i]:g}")
        if not (math.isfinite(start[i]) and lo[i] <= start[i] <= hi[i]):
            raise FitError(f"bounds of {name!r}: x0 = {start[i]:g} lies outside "
                           f"[{lo[i]:g}, {hi[i]:g}]")
    return names, start, lo, hi


# -- the model at the data ---------------------------------------------------------

def _oscillation(scene):
    """(frequency, start, end) of the scene's oscillation (table or phase protocol)."""
    raw = scene.raw.get("protocol", {})
    if raw.get("probe", "signal") != "signal":
        raise FitError(f"{scene.source}: protocol.probe = {raw['probe']!r}: moduli fits "
                       f"integrate the oscillation (probe = 'signal')")
    if "oscillation" in raw:
        o = raw["oscillation"]
        return (float(o["frequency"]), float(o.get("start", 0.0)),
                float(o.get("end", scene.protocol.end)))
    segments = ([] if scene.protocol.has_conditions else
                [s for s in scene.protocol.segments() if s.amplitude])
    if not segments:
        raise FitError(f"{scene.source}: moduli data need an oscillation of fixed times "
                       f"(protocol.oscillation, or phases with durations)")
    omegas = {s.omega for s in segments}
    if len(omegas) > 1:
        raise FitError(f"{scene.source}: the phases oscillate at {len(omegas)} frequencies; "
                       f"moduli fits need one")
    return omegas.pop() / (2 * math.pi), segments[0].t0, segments[-1].t1


def moduli_options(scene, moduli=None):
    """The oscillation's frequency (Hz) and the moduli window options of a moduli fit:
    ``window_cycles`` (default the scene's ``output.moduli_cycles``, else 4),
    ``step_cycles`` (1), ``start`` and ``end`` (s, the oscillation's), ``drift`` (2, the
    polynomial degree removed, an integer), with ``moduli`` replacing any of them.
    Unknown or invalid options raise FitError."""
    freq, start, stop = _oscillation(scene)
    opts = {"window_cycles": float(scene.raw.get("output", {}).get(
        "moduli_cycles", 4.0)), "step_cycles": 1.0, "start": start, "end": stop,
            "drift": 2}
    unknown = set(moduli or {}) - set(opts)
    if unknown:
        raise FitError(f"moduli option {sorted(unknown)[0]!r}: unknown (allowed: "
                       f"{', '.join(opts)})")
    opts.update(moduli or {})
    for key, value in opts.items():
        if (isinstance(value, bool) or not isinstance(value, (int, float))
                or not math.isfinite(value)
                or (key in ("window_cycles", "step_cycles") and value <= 0)
                or (key == "drift" and (value < 0 or value != int(value)))):
            raise FitError(f"moduli option {key} = {value!r}: must be "
                           + ("an integer >= 0" if key == "drift" else
                              "> 0" if key.endswith("cycles") else "a number"))
    opts["drift"] = int(opts["drift"])
    return freq, opts


class Model:
    """The scene's prediction of the data as a function of the fitted parameters."""

    def __init__(self, scene, data, names, rtol, atol, moduli=None):
        self.names, self.rtol, self.atol, self.data = names, rtol, atol, data
        end = scene.protocol.end
        src = data.source
        if data.t[0] < 0 or data.t[-1] > end:
            bad = data.t[0] if data.t[0] < 0 else data.t[-1]
            raise FitError(f"{src}: t = {bad:g} lies outside the scene's protocol "
                           f"[0, {end:g}] s")
        if data.kind == "force":
            self.scene = scene.updated({"output.times": [float(t) for t in data.t],
                                        "output.every": None})
        else:
            freq, opts = moduli_options(scene, moduli)
            self.frequency, self.moduli = freq, opts
            period, width = 1 / freq, opts["window_cycles"] / freq
            step = opts["step_cycles"] * period
            n = math.floor((opts["end"] - opts["start"] - width) / step + 1e-9) + 1
            if n < 2:
                raise FitError(f"{scene.source}: the oscillation [{opts['start']:g}, "
                               f"{opts['end']:g}] s holds fewer than two windows of "
                               f"{opts['window_cycles']:g} cycles")
            first = opts["start"] + 0.5 * width
            last = first + (n - 1) * step
            outside = data.t[(data.t < first - 1e-9) | (data.t > last + 1e-9)]
            if outside.size:
                raise FitError(f"{src}: t = {outside[0]:g} lies outside the centres "
                               f"[{first:g}, {last:g}] s of the model's moduli windows "
                               f"({opts['window_cycles']:g} cycles from t = "
                               f"{opts['start']:g} to {opts['end']:g} s)")
            # the harmonic fit needs a few samples per cycle; keep the scene's sampling
            # if it has them (the data were presumably processed like it)
            spacing = np.diff(scene.output_times).max()
            self.scene = (scene if spacing <= period / 8 else
                          scene.updated({"output.every": period / 16, "output.times": None}))
        self.keys = [scene_key(n) for n in names]
        self.runs = self.failed = self.sensitivity_runs = 0
        self.wall = self.sensitivity_wall = 0.0     # s in the runs, plain and sensitivity
        self.plain_walls = []                       # s of each plain run, the first at x0
        self.unknowns = None                        # the system's, from the first run
        self.last_failure = ""

    def __call__(self, x):
        """Model values at the data, series by series; None if the run failed."""
        result = self._run(x)
        return None if result is None else self._values(result)

    def derivatives(self, x):
        """The model values' derivatives by the fitted parameters, series -> (n, p),
        from one run with the forward sensitivities (docs/sensitivities.md); None if
        the run failed."""
        both = self.values_and_derivatives(x)
        return None if both is None else both[1]

    def values_and_derivatives(self, x):
        """(values, derivatives) at x from one sensitivity run, or None if it failed:
        what a sensitivity fit evaluates at every point (the Jacobian at an accepted
        point then costs nothing more)."""
        result = self._run(x, sensitive=True)
        if result is None:
            return None
        values = self._values(result)
        if values is None:
            return None
        if result.sensitivities is None:          # no unknowns: nothing integrated
            raise NoSensitivities(f"{self.scene.source} has no unknowns whose "
                                  f"sensitivities IDA would integrate")
        columns = [result.sensitivities[k]["force"] for k in self.keys]
        if self.data.kind == "force":
            idx = self._index(result.t)
            return values, {"force": np.column_stack([c[idx] for c in columns])}
        # moduli: the window fits are linear in the force, G' and delta smooth functions
        # of the fitted coefficients; strain-controlled (checked), the strain does not
        # depend on the parameters: central differences along each d(force)/dp, with a
        # step of MODULI_STEP of the force's size (no runs, only window fits)
        out = {k: np.empty((self.data.t.size, len(columns))) for k in ("G_storage", "delta")}
        size = np.abs(result.force).max()
        for j, c in enumerate(columns):
            h = MODULI_STEP * size / max(np.abs(c).max(), 1e-300)
            up = self._moduli(result.t, result.strain, result.force + h * c)
            down = self._moduli(result.t, result.strain, result.force - h * c)
            if up is None or down is None:
                return self._fail("too few moduli windows in the run")
            for k in out:
                out[k][:, j] = (up[k] - down[k]) / (2 * h)
        return values, out

    def _run(self, x, sensitive=False):
        """The run at x (timed), or None (counted as failed)."""
        from ..api import simulate

        if sensitive:
            self.sensitivity_runs += 1
        else:
            self.runs += 1
        try:
            scene = self.scene.updated({k: float(v) for k, v in zip(self.keys, x)})
        except SceneError as exc:              # a combination the law refuses
            return self._fail(str(exc))
        # the theta-scheme has a step, not tolerances (simulate refuses them there)
        tolerances = ({} if scene.solver["method"] == "theta" else
                      {"rtol": self.rtol, "atol": self.atol})
        if sensitive and tolerances:
            from ..solvers.sensitivity import small_augmented
            # the sensitivities in IDA's error test where the augmented system is small
            # (a bar: with its dense LU that costs about as much as leaving them out --
            # six on the Fig. 4.7 bar 1.68 against 1.57 plain runs -- and is 10x more
            # accurate, docs/sensitivities.md); elsewhere out of it (simulate's default)
            tolerances["sensitivity_error_test"] = (
                self.unknowns is not None and small_augmented(self.unknowns, len(self.keys)))
        started = time.perf_counter()
        result = simulate(scene, sensitivities=self.keys if sensitive else None,
                          **tolerances)
        if self.unknowns is None:
            self.unknowns = result.n_unknowns
        wall = time.perf_counter() - started
        if sensitive:
            self.sensitivity_wall += wall
        else:
            self.wall += wall
            self.plain_walls.append(wall)
        if not result.success:
            return self._fail(result.message)
        return result

    def _index(self, t):
        return np.clip(np.searchsorted(t, self.data.t - 1e-9), 0, t.size - 1)

    def _values(self, result):
        t = result.t
        if self.data.kind == "force":
            idx = self._index(t)
            if np.abs(t[idx] - self.data.t).max() > 1e-9 * max(1.0, t[-1]):
                return self._fail("the run did not record the data times")
            return {"force": result.force[idx]}
        m = self._moduli(t, result.strain, result.force)
        return self._fail("too few moduli windows in the run") if m is None else m

    def _moduli(self, t, strain, force):
        """G' and delta at the data times from the signals, or None."""
        from ..analysis.moduli import moduli_series

        o = self.moduli
        m = moduli_series(t, strain, force, self.frequency, o["start"], o["end"],
                          o["window_cycles"], o["step_cycles"], drift=o["drift"])
        if m["t"].size < 2:
            return None
        return {k: np.interp(self.data.t, m["t"], m[k]) for k in ("G_storage", "delta")}

    def _fail(self, message):
        self.failed += 1
        self.last_failure = message
        return None


# -- the fit ---------------------------------------------------------------------------

@dataclass
class FitResult:
    """Estimates, their uncertainty, the fitted curves and the cost of the fit.

    ``parameters``, ``stderr``: dict name -> value; ``ci95``: name -> (lo, hi);
    ``covariance``, ``correlation``: p x p in the order of ``names``;
    ``residual_rms``: RMS of the weighted residuals (data units with unit weights);
    ``residual_rms_by_series``: RMS of model - data per series, unweighted (series of
    the i-th of several data sets are named ``force[i]``, ``delta[i]``);
    ``curve``: t, and per series the data, the fitted model and the residual (the first
    data set; ``curves``: all of them);
    ``n_runs``: simulations used (plain and sensitivity runs), ``nfev``/``njev``: least_squares' residual / Jacobian
    evaluations; ``jacobian``: of the weighted residuals at the optimum;
    ``jacobian_method``: "sensitivity" or "finite-difference" (``jacobian_reason``: why
    not the sensitivities, if not asked for); ``cost``: ``runs``,
    ``sensitivity_runs``, ``failed_runs``, ``model_wall_s`` (s in the model runs),
    ``run_wall_s`` (s of one plain run: the median of the fit's), ``x0_run_wall_s``
    (the first, at x0) and ``runs_equivalent`` (model_wall_s / run_wall_s);
    ``identifiability``: :func:`identifiability.identifiability` at the optimum;
    ``profile``: the profile-likelihood intervals when asked for
    (:func:`identifiability.profile`, with their ``cost``); ``history``: one row per
    point the fit evaluated (x0, trial points, finite differences' points), in order:
    wall and CPU seconds since the fit began and the weighted residual RMS there.
    """

    names: tuple
    parameters: dict
    stderr: dict
    ci95: dict
    covariance: np.ndarray
    correlation: np.ndarray
    residual_rms: float
    residual_rms_by_series: dict
    success: bool
    message: str
    n_runs: int
    n_failed_runs: int
    wall_time_s: float
    nfev: int
    njev: int
    kind: str
    x0: dict
    bounds: dict
    dof: int
    s2: float
    weights: list
    curves: list = field(repr=False)
    jacobian: np.ndarray = field(repr=False)
    jacobian_method: str = "finite-difference"
    jacobian_reason: str = ""
    cost: dict = field(default_factory=dict)
    identifiability: dict = field(default_factory=dict, repr=False)
    profile: dict | None = field(default=None, repr=False)
    options: dict = field(default_factory=dict)
    notes: list = field(default_factory=list)
    history: np.ndarray = field(default=None, repr=False)

    @property
    def curve(self):
        return self.curves[0]

    def table(self):
        """The estimates as a text table: value, standard error, 95% interval."""
        width = max(9, max(len(n) for n in self.names))
        lines = [f"{'parameter':<{width}} {'value':>12} {'stderr':>11}   95% CI"]
        for n in self.names:
            lo, hi = self.ci95[n]
            lines.append(f"{n:<{width}} {self.parameters[n]:12.6g} {self.stderr[n]:11.3g}"
                         f"   [{lo:.6g}, {hi:.6g}]")
        return "\n".join(lines)

    def summary(self):
        """The cost and identifiability lines of the printed summary."""
        c, rep = self.cost, self.identifiability
        lines = [f"cost: {c['runs']} runs + {c['sensitivity_runs']} sensitivity runs "
                 f"= {c['runs_equivalent']:.1f} runs-equivalent ({c['model_wall_s']:.2f} s"
                 f" in the model, one run {c['run_wall_s']:.3g} s); Jacobian: "
                 f"{self.jacobian_method}"
                 + (f" ({self.jacobian_reason})" if self.jacobian_reason else "")]
        sv = ", ".join(f"{v:.3g}" for v in rep["fisher_singular_values"])
        lines.append(f"identifiability: singular values of the scaled Fisher "
                     f"information {sv} (condition {rep['condition']:.3g})")
        for comb in rep["combinations"][:1]:
            lines.append(f"least identifiable: {comb['text']} (relative stderr "
                         f"{comb['relative_stderr']:.3g})")
        p = len(self.names)
        pairs = [(abs(rep["correlation"][i][j]), i, j) for i in range(p)
                 for j in range(i + 1, p) if np.isfinite(rep["correlation"][i][j])]
        if pairs:
            _, i, j = max(pairs)
            lines.append(f"largest correlation: {self.names[i]}-{self.names[j]} "
                         f"{rep['correlation'][i][j]:.3f}")
        if self.profile:
            for n in self.names:
                lo, hi = self.profile[n]["interval"]
                lines.append(f"profile 95% interval of {n}: [{lo:.6g}, {hi:.6g}]")
            lines.append(f"profiles: {self.profile['cost']['runs_equivalent']:.1f} "
                         f"runs-equivalent")
        return "\n".join(lines)

    def to_json(self):
        """Everything but the Jacobian, as JSON types (inf and nan as strings)."""
        def clean(v):
            if isinstance(v, dict):
                return {k: clean(x) for k, x in v.items()}
            if isinstance(v, (list, tuple, np.ndarray)):
                return [clean(x) for x in (v.tolist() if isinstance(v, np.ndarray) else v)]
            if isinstance(v, (float, np.floating)):
                return float(v) if math.isfinite(v) else str(float(v))
            return v.item() if isinstance(v, np.generic) else v
        keys = ("names", "parameters", "stderr", "ci95", "covariance", "correlation",
                "residual_rms", "residual_rms_by_series", "success", "message", "n_runs",
                "n_failed_runs", "wall_time_s", "nfev", "njev", "kind", "x0", "bounds",
                "dof", "s2", "weights", "jacobian_method", "jacobian_reason", "cost",
                "identifiability", "profile", "options", "notes")
        out = {k: clean(getattr(self, k)) for k in keys}
        out["curve" if len(self.curves) == 1 else "curves"] = clean(
            self.curves[0] if len(self.curves) == 1 else self.curves)
        return out


def _weights(data, weights):
    """Per-series weights: None -> unit for force data, "scale" for moduli data;
    "none" -> 1; "scale" -> 1 / RMS of the series' data; or a dict series -> number or
    array (one weight per data point)."""
    if weights is None:
        weights = "none" if data.kind == "force" else "scale"
    out = {}
    for name, v in data.series.items():
        if isinstance(weights, str) and weights == "none":
            w = 1.0
        elif isinstance(weights, str) and weights == "scale":
            rms = float(np.sqrt(np.mean(v**2)))
            if rms == 0:
                raise FitError(f"{data.source}: {name} is zero everywhere: give weights")
            w = 1.0 / rms
        elif isinstance(weights, dict):
            if set(weights) != set(data.series):
                raise FitError(f"weights: give one for each series "
                               f"({', '.join(data.series)}), got {', '.join(weights)}")
            w = np.asarray(weights[name], float)
            if w.shape not in ((), v.shape) or not np.all(np.isfinite(w) & (w > 0)):
                raise FitError(f"weights of {name}: must be > 0, one number or one per "
                               f"data point ({v.size})")
        else:
            raise FitError(f"weights = {weights!r}: give 'none', 'scale' or a dict of "
                           f"weights per series")
        out[name] = w
    return out


def _check_arguments(scene, data, jac, on_failure, diff_step):
    """The scenes and data sets of a fit (one each, or lists of the same length), the
    options checked; returns (scenes, datas, several)."""
    from ..scene import load_scene

    several = isinstance(scene, (list, tuple))
    scenes = list(scene) if several else [scene]
    datas = list(data) if several and isinstance(data, (list, tuple)) else [data]
    if len(scenes) != len(datas) or not scenes:
        raise FitError(f"give one data set per scene ({len(scenes)} scenes, "
                       f"{len(datas)} data sets)")
    scenes = [load_scene(s) if isinstance(s, (str, Path)) else s for s in scenes]
    if jac not in JACOBIANS:
        raise FitError(f"jac = {jac!r}: must be 'forward' or 'central'")
    if on_failure not in ON_FAILURE:
        raise FitError(f"on_failure = {on_failure!r}: must be 'penalty' or 'raise'")
    if not (0 < diff_step < 0.1):
        raise FitError(f"diff_step = {diff_step}: must lie in (0, 0.1)")
    return scenes, [as_data(d) for d in datas], several


class FitProgress(ProgressLine):
    """A fit's progress line on stderr, for fits longer than FIRST seconds: the points
    evaluated, the runs, the best weighted residual RMS so far, the time elapsed
    (rewritten in place every EVERY_TTY s on a terminal, a line every EVERY_LOG s in a
    log)."""

    FIRST, EVERY_TTY, EVERY_LOG = 2.0, 0.5, 10.0

    def update(self, history, models):
        """After a new point: ``history`` the fit's rows (wall, CPU, RMS), ``models``
        its Models (their run counts); the line is made only when it is shown."""
        if not self.enabled:
            return
        now = time.perf_counter()
        elapsed = now - self.start
        if elapsed < self.FIRST or now - self.last < (self.EVERY_TTY if self.tty
                                                      else self.EVERY_LOG):
            return
        self.last = now
        runs = sum(mo.runs + mo.sensitivity_runs for mo in models)
        best = min(h[2] for h in history)
        self.show(f"daetissue fit: {len(history)} points, {runs} runs, best weighted RMS "
                  f"{best:.4g}, {elapsed:.1f} s elapsed")


class StackedResidual:
    """r(x) = w (model(x) - data), series after series, data set after data set.

    Runs are cached by x (the last ``4 (p + 2)`` points: those of the last Jacobian);
    :meth:`raw` is None where a run fails, :meth:`__call__` then returns ``penalty``
    everywhere (10 times the largest |r(x0)| + |w data|) or raises (``on_failure``).
    """

    def __init__(self, models, datas, ws, names, on_failure="penalty", progress=False):
        self.models, self.datas, self.names = models, datas, names
        self.progress = FitProgress(progress)
        self.on_failure = on_failure
        self.w = np.concatenate([w[k] * np.ones(d.t.size) for d, w in zip(datas, ws)
                                 for k in d.series])
        self.y = self.w * np.concatenate([d.series[k] for d in datas for k in d.series])
        self.m, self.cache, self.jcache, self.penalty = self.y.size, {}, {}, None
        self._keep = 4 * (len(names) + 2)
        # with sensitivity Jacobians (set by fit after the plain run at x0) a point can
        # be evaluated by a sensitivity run: least_squares asks for the Jacobian at each
        # point it accepts, which is then known -- one sensitivity run per accepted
        # point instead of a plain run and then a sensitivity run; a rejected point
        # costs a sensitivity run where a plain one would do (:meth:`eager`)
        self.sensitive = False
        self.evaluated = self.accepted = 0     # points after x0; those then accepted
        self.asked = set()                     # the points whose Jacobian was asked for
        # every new point's (wall s, CPU s since the fit began, weighted residual RMS)
        self.history, self.clock = [], (time.perf_counter(), time.process_time())

    def raw(self, x, done=None):
        """The residual at x, or None if a model run failed; ``done``: the models'
        values computed elsewhere (:func:`model_values` on a worker), counted here as
        their runs."""
        key = np.asarray(x, float).tobytes()
        if key not in self.cache:
            parts, jparts = [], []
            eager = done is None and self.sensitive and self.eager()
            if self.sensitive:
                self.evaluated += 1
            for j, (model, d) in enumerate(zip(self.models, self.datas)):
                if eager:
                    got = model.values_and_derivatives(x)
                    values = None if got is None else got[0]
                    if got is not None:
                        jparts += [got[1][k] for k in d.series]
                elif done is None:
                    values = model(x)
                else:
                    values, message = done[j] if j < len(done) else (None, "")
                    model.runs += 1
                    if values is None:
                        model._fail(message)
                if values is None:
                    parts = None
                    break
                parts += [values[k] for k in d.series]
            self.cache[key] = (None if parts is None else
                               np.concatenate(parts) * self.w - self.y)
            if parts is not None:
                r = self.cache[key]
                self.history.append((time.perf_counter() - self.clock[0],
                                     time.process_time() - self.clock[1],
                                     math.sqrt(float(r @ r) / self.m)))
                self.progress.update(self.history, self.models)
            if parts is not None and eager:
                self._keep_jacobian(key, np.vstack(jparts) * self.w[:, None])
            if len(self.cache) > self._keep:       # keep the points of the last Jacobian
                self.cache.pop(next(iter(self.cache)))
        return self.cache[key]

    def derivatives(self, x):
        """The Jacobian of r at x from one sensitivity run per model (the last point's
        kept), or None if a run failed."""
        key = np.asarray(x, float).tobytes()
        if self.sensitive and key in self.cache and key not in self.asked:
            self.accepted += 1
        self.asked.add(key)
        if key not in self.jcache:
            parts = []
            for model, d in zip(self.models, self.datas):
                got = model.derivatives(x)
                if got is None:
                    parts = None
                    break
                parts += [got[k] for k in d.series]
            self._keep_jacobian(key, None if parts is None else
                                np.vstack(parts) * self.w[:, None])
        return self.jcache[key]

    def eager(self) -> bool:
        """Whether to evaluate the next point by a sensitivity run: if its Jacobian is
        likely enough to be asked for.  With a the fraction of the points accepted so
        far (1 before any) and c the cost of a sensitivity run in plain runs (medians
        of the fit's runs; 2 before the first), a sensitivity run per point costs c,
        a plain run and then, if accepted, a sensitivity run 1 + a c: eager when
        c < 1 + a c."""
        walls = [(np.median(m.plain_walls), m.sensitivity_wall / m.sensitivity_runs)
                 for m in self.models if m.plain_walls and m.sensitivity_runs]
        plain = sum(w[0] for w in walls)
        cost = sum(w[1] for w in walls) / plain if walls and plain > 0 else EAGER_COST
        return eager_evaluation(self.accepted, self.evaluated, cost)

    def _keep_jacobian(self, key, J):
        """Keep the Jacobian at the point ``key`` (the last JACOBIANS_KEPT points)."""
        self.jcache[key] = J
        while len(self.jcache) > JACOBIANS_KEPT:
            self.jcache.pop(next(iter(self.jcache)))

    def failure(self):
        """The last failure of each model, joined."""
        return "; ".join(mo.last_failure for mo in self.models if mo.last_failure)

    def start(self, x0):
        """r(x0), which must succeed; sets the penalty from it."""
        r0 = self.raw(x0)
        if r0 is None:
            raise FitError(f"the model run at x0 failed: {self.failure()}")
        self.penalty = 10.0 * (np.abs(r0).max() + np.abs(self.y).max())
        return r0

    def __call__(self, x):
        r = self.raw(x)
        if r is None:
            if self.on_failure == "raise":
                raise FitError(f"the model run failed at {_fmt(self.names, x)}: "
                               f"{self.failure()}")
            return np.full(self.m, self.penalty)
        return r


def eager_evaluation(accepted: int, evaluated: int, cost: float) -> bool:
    """Whether a sensitivity fit should evaluate its next point by a sensitivity run
    (residual and Jacobian at once) rather than a plain run.

    Parameters
    ----------
    accepted, evaluated : int
        Points evaluated so far (after x0) and how many of them least_squares then
        asked the Jacobian of (accepted); the fraction a = (accepted + 1) /
        (evaluated + 1) is 1 before any.
    cost : float
        A sensitivity run's cost in plain runs, c.

    Returns
    -------
    bool
        c < 1 + a c: a sensitivity run per point costs c, a plain run and then, with
        probability a, a sensitivity run costs 1 + a c.
    """
    a = (accepted + 1) / (evaluated + 1)
    return cost < 1 + a * cost


def fd_column(fun, x, f0, i, h, lo, hi, central=False):
    """Column i of the finite-difference Jacobian of ``fun`` at x: a step ``h`` up (down
    if that leaves [lo, hi], or if the run up fails), central differences when asked
    and the other side is inside the bounds and runs.  ``fun`` returns None for a
    failed run; the column is None if both sides fail."""
    sides = (1.0, -1.0) if x[i] + h <= hi[i] else (-1.0, 1.0)
    for sign in sides:
        if not lo[i] <= x[i] + sign * h <= hi[i]:
            continue
        xp = x.copy()
        xp[i] += sign * h
        fp = fun(xp)
        if fp is None:
            continue
        if central:
            xm = x.copy()
            xm[i] -= sign * h
            fm = fun(xm) if lo[i] <= xm[i] <= hi[i] else None
            if fm is not None:
                return (fp - fm) / (2 * sign * h)
        return (fp - f0) / (sign * h)
    return None


def fd_jacobian(fun, x: np.ndarray, f0: np.ndarray, steps: np.ndarray,
                lo: np.ndarray | None = None, hi: np.ndarray | None = None,
                central: bool = False) -> tuple[np.ndarray, list[int]]:
    """The finite-difference Jacobian of ``fun`` at x, one :func:`fd_column` per
    parameter with the steps ``steps`` (absolute, one per parameter).

    Parameters
    ----------
    fun : callable
        x -> residual vector, or None where the run fails.
    x, f0 : arrays
        The point and ``fun(x)``.
    steps : array
        Step of each parameter.
    lo, hi : arrays, optional
        Bounds that no evaluation leaves (default unbounded).
    central : bool
        Central instead of one-sided differences.

    Returns
    -------
    (J, failed)
        The (m, p) Jacobian and the indices of the columns that could not be formed
        (their entries are NaN).
    """
    x = np.asarray(x, float)
    p = x.size
    lo = np.full(p, -np.inf) if lo is None else lo
    hi = np.full(p, np.inf) if hi is None else hi
    J = np.full((np.size(f0), p), np.nan)
    failed = []
    for i in range(p):
        column = fd_column(fun, x, f0, i, steps[i], lo, hi, central)
        if column is None:
            failed.append(i)
        else:
            J[:, i] = column
    return J, failed


def uncertainty(J: np.ndarray, r: np.ndarray, absolute: bool = False):
    """Covariance, standard errors, 95% half-widths and notes of a least-squares
    estimate.

    cov = s^2 (J^T J)^-1 from the SVD J = U S V^T, with s^2 = r.r / (m - p); the
    half-widths are Student's t(0.975, m - p) times the standard errors.  With
    ``absolute`` the residuals are weighted by the data's known errors (r = (model -
    data)/sigma): cov = (J^T J)^-1 and the half-widths are the normal quantile
    1.959964 times the standard errors.  A rank-deficient J gives an infinite
    covariance and a note.

    Parameters
    ----------
    J : (m, p) array
        Jacobian of the (weighted) residuals at the optimum.
    r : (m,) array
        The residuals there.

    Returns
    -------
    (cov, stderr, ci, notes)
        Covariance (p, p), standard errors (p,), 95% half-widths (p,) (the interval of
        parameter i is x_i -+ ci_i), and a list of notes.
    """
    m, p = J.shape
    dof = m - p
    s2 = 1.0 if absolute else float(r @ r) / dof
    _, S, Vt = np.linalg.svd(J, full_matrices=False)
    notes = []
    rank = int(np.sum(S > S[0] * max(m, p) * np.finfo(float).eps)) if S[0] > 0 else 0
    if rank < p:
        cov = np.full((p, p), np.inf)
        notes.append(f"the Jacobian has rank {rank} < {p}: the parameters are not all "
                     f"identifiable from these data; no confidence intervals")
    else:
        cov = s2 * (Vt.T / S**2) @ Vt
    stderr = np.sqrt(np.diag(cov))
    return cov, stderr, interval_factor(absolute, dof) * stderr, notes


def _curves(datas, ws, r, several):
    """Per data set: t and, per series, data, model and (unweighted) residual; and the
    residual RMS per series."""
    curves, rms, offset = [], {}, 0
    for j, (d, w) in enumerate(zip(datas, ws)):
        curve = {"t": d.t}
        for k in d.series:
            rk = r[offset:offset + d.t.size] / (w[k] * np.ones(d.t.size))
            curve[k] = {"data": d.series[k], "model": d.series[k] + rk, "residual": rk}
            rms[k if not several else f"{k}[{j}]"] = float(np.sqrt(np.mean(rk**2)))
            offset += d.t.size
        curves.append(curve)
    return curves, rms


def fit(scene, data, parameters, bounds: dict | None = None, x0: dict | None = None, *,
        weights=None, sigma: str = "rescaled", jac: str = "forward", diff_step: float = 1e-5, rtol: float = 1e-9,
        atol: float = 1e-12, moduli: dict | None = None, ftol: float = 1e-10,
        xtol: float = 1e-10, gtol: float = 1e-10, max_nfev: int | None = None,
        on_failure: str = "penalty", verbose: int = 0,
        executor=None, jacobian: str | None = None,
        profile: bool = False, progress: bool = False) -> "FitResult":
    """Fit law ``parameters`` of ``scene`` to ``data`` by least squares (5.1).

    Parameters
    ----------
    scene : Scene, path, or list of them
        A list is fitted together (the thesis fits its 5% and 10% stretches at once,
        4.5.2); ``data`` is then a list of the same length and ``weights`` apply to
        each data set.
    data : path, Data or dict
        A CSV (``t, force`` or ``t, G_storage, delta``), a :class:`Data`, or a mapping
        of arrays with those keys.
    parameters : list of str
        Names as the law names them (``Law.param_names``: ``k``, ``gamma0``; for a
        generalized law ``k_spring``, ``0.k``, ``1.gamma``).
    bounds : dict, optional
        name -> (lower, upper); default from the law's rules ((0, inf) for positive
        and nonnegative parameters).
    x0 : dict, optional
        name -> start value; default the (first) scene's value.
    weights : None, "none", "scale" or dict
        None: unit for force data, "scale" for moduli data; "scale" divides each series
        by the RMS of its data; a dict gives the weights per series.
    sigma : {"rescaled", "absolute"}
        How the covariance is scaled: "rescaled" by the residuals' variance (the
        weights are relative), "absolute" taking the weighted residuals as divided by
        the data's known standard deviations.  Data read with a standard-deviation
        column (daetissue.apps.fit_data.read_measured) are weighted by 1/sigma when no
        ``weights`` are given.
    jacobian : {"sensitivity", "finite-difference"}, optional
        How the Jacobian is formed: from one run with the forward sensitivities of the
        fitted parameters (docs/sensitivities.md), or by finite differences.  Default:
        "sensitivity" where every scene supports them, else finite differences, with
        one logged line saying why (the choice and the reason are in the result); with
        an ``executor``, finite differences (whose columns run on its workers).
    jac : {"forward", "central"}
        Finite differences (p or 2p runs per Jacobian) in steps ``diff_step`` relative
        to each parameter.
    rtol, atol : float
        IDA tolerances of every model run.
    moduli : dict, optional
        Window options of the moduli (:func:`moduli_options`).
    ftol, xtol, gtol, max_nfev, verbose
        Passed to ``scipy.optimize.least_squares``.
    executor : concurrent.futures.Executor, optional
        The runs of a finite-difference Jacobian's columns go to it at once
        (daetissue.apps.parallel_fit: local processes or a Dask client).
    profile : bool
        Also compute profile-likelihood intervals (:func:`identifiability.profile`):
        each parameter fixed on a grid around its estimate, the others re-optimised.
    progress : bool
        Show a progress line on stderr (:class:`FitProgress`) for fits longer than a
        couple of seconds (``daetissue fit`` does, unless ``--quiet``).
    on_failure : {"penalty", "raise"}
        "penalty": a trial point whose run fails (or whose parameters the law refuses)
        gets a residual far above any real one, so the trust region rejects the step
        and shrinks; "raise": stop with a FitError.  A failure at x0 or in a Jacobian
        (after trying the other side) always raises.

    Returns
    -------
    FitResult
        Estimates, standard errors, 95% intervals, curves, costs (``cost``: runs and
        sensitivity runs, and their wall time in runs-equivalent, that is over the wall
        time of one plain run, :func:`fit_cost`) and the identifiability report.  Bad input raises
        FitError (one line).
    """
    from scipy.optimize import least_squares

    started = time.perf_counter()
    scenes, datas, several = _check_arguments(scene, data, jac, on_failure, diff_step)
    for s in scenes[1:]:                     # every law must have the parameters
        _parameters(s, parameters, bounds, x0)
    names, start, lo, hi = _parameters(scenes[0], parameters, bounds, x0)
    p, m = len(names), sum(d.m for d in datas)
    if m <= p:
        raise FitError(f"{datas[0].source}: {m} data values for {p} parameters: a fit "
                       f"with confidence intervals needs more values than parameters")
    if sigma not in SIGMAS:
        raise FitError(f"sigma = {sigma!r}: must be one of {', '.join(map(repr, SIGMAS))}")
    ws = [_weights(d, sigma_weights(d) if weights is None and getattr(d, "sigma", None)
                   else weights) for d in datas]
    if executor is not None and jacobian is None:     # what the workers parallelise
        method, reason = "finite-difference", "its columns run on the executor's workers"
    else:
        method, reason = jacobian_method(scenes, datas, names, jacobian)
    models = [Model(s, d, names, rtol, atol, moduli) for s, d in zip(scenes, datas)]
    residual = StackedResidual(models, datas, ws, names, on_failure, progress)
    residual.start(start)       # a plain run: the unit of the fit's cost
    residual.sensitive = method == "sensitivity"
    typical = np.where(start != 0, np.abs(start), 1.0)

    def jacobian_fn(x, f0=None, columns=None):
        """From the sensitivity run at x, or finite differences in steps relative to
        each parameter (1e-3 of its start value near zero; ``columns`` only); with an
        ``executor`` the first point of every difference runs there at once."""
        nonlocal method, reason
        x = np.asarray(x, float)
        if method == "sensitivity":
            try:
                J = residual.derivatives(x)
            except NoSensitivities as exc:
                method, reason = "finite-difference", str(exc)
                residual.sensitive = False
                LOG.warning("fit: finite-difference Jacobian: %s", reason)
                return jacobian_fn(x, f0, columns)
            if J is not None:
                return J if columns is None else J[:, columns]
            raise FitError(f"the sensitivity run at {_fmt(names, x)} failed "
                           f"({residual.failure()}); try jacobian='finite-difference'")
        f0 = residual(x) if f0 is None else f0
        steps = diff_step * np.maximum(np.abs(x), 1e-3 * typical)
        cols = list(range(p)) if columns is None else list(columns)
        if executor is not None:
            prefetch(executor, models, residual, x, steps, lo, hi, jac == "central", cols)
        J = np.empty((f0.size, len(cols)))
        for c, i in enumerate(cols):
            column = fd_column(residual.raw, x, f0, i, steps[i], lo, hi, jac == "central")
            if column is None:
                raise FitError(f"the Jacobian column of {names[i]} cannot be formed: "
                               f"the runs on both sides of {_fmt(names, x)} failed "
                               f"({residual.failure()})")
            J[:, c] = column
        return J

    res = least_squares(residual, start, jac=jacobian_fn, bounds=(lo, hi), method="trf",
                        x_scale="jac", ftol=ftol, xtol=xtol, gtol=gtol, max_nfev=max_nfev,
                        verbose=verbose)
    x = res.x
    r = residual(x)
    J = jacobian_fn(x, r)   # at the optimum (the cached runs make it free if known)
    cov, stderr, half, notes = uncertainty(J, r, absolute=sigma == "absolute")
    dof, ssr = m - p, float(r @ r)
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(stderr, stderr)
    near = 1e-6 * np.minimum(np.maximum(np.abs(x), 1e-3 * typical), hi - lo)
    for i, n in enumerate(names):
        if min(x[i] - lo[i], hi[i] - x[i]) <= near[i]:
            notes.append(f"{n} = {x[i]:g} is at its bound: its interval assumes an "
                         f"unconstrained optimum and does not hold")
    cost = fit_cost(models)
    runs, failed = cost["runs"] + cost["sensitivity_runs"], cost["failed_runs"]
    if failed:
        notes.append(f"{failed} of {runs} model runs failed (the last: "
                     f"{residual.failure()})")
    curves, rms = _curves(datas, ws, r, several)
    report = identifiability(J, x, names, 1.0 if sigma == "absolute" else ssr / dof,
                             cov if np.all(np.isfinite(cov)) else None, typical)
    profiles = None
    if profile:
        before = fit_cost(models)

        def profile_ssr(i, value, at):
            """SSR with parameter i at ``value``, the others re-optimised from ``at``."""
            free = [j for j in range(p) if j != i]

            def full(z):
                q = np.array(at, float)
                q[free], q[i] = z, value
                return q
            z = np.clip(np.asarray(at, float)[free], lo[free], hi[free])
            if free:
                z = least_squares(lambda z: residual(full(z)), z,
                                  jac=lambda z: jacobian_fn(full(z), None, free),
                                  bounds=(lo[free], hi[free]), method="trf",
                                  x_scale="jac", ftol=ftol, xtol=xtol, gtol=gtol,
                                  max_nfev=max_nfev).x
            rq = residual.raw(full(z))
            return None if rq is None else (float(rq @ rq), full(z))

        profiles = profile_likelihood(
            profile_ssr, x, ssr, lo, hi, names, 1.0 if sigma == "absolute" else ssr / dof,
            half, interval_factor(sigma == "absolute", dof) ** 2)
        after = fit_cost(models)
        profiles["cost"] = {k: after[k] - before[k] for k in
                            ("runs", "sensitivity_runs", "model_wall_s")}
        profiles["cost"]["runs_equivalent"] = (profiles["cost"]["model_wall_s"]
                                               / after["run_wall_s"])
        for n in names:
            lo_p, hi_p = profiles[n]["interval"]
            if not (math.isfinite(lo_p) and math.isfinite(hi_p)):
                notes.append(f"the profile of {n} stays below the 95% threshold up to "
                             f"the end of its grid or a bound: its interval is open")
    residual.progress.close()
    return FitResult(
        names=names, parameters=dict(zip(names, map(float, x))),
        stderr=dict(zip(names, map(float, stderr))),
        ci95={n: (float(x[i] - half[i]), float(x[i] + half[i]))
              for i, n in enumerate(names)},
        covariance=cov, correlation=corr, residual_rms=math.sqrt(ssr / m),
        residual_rms_by_series=rms, success=bool(res.success), message=res.message,
        n_runs=runs, n_failed_runs=failed, wall_time_s=time.perf_counter() - started,
        nfev=int(res.nfev), njev=int(res.njev or 0),
        kind=datas[0].kind if len({d.kind for d in datas}) == 1 else "mixed",
        x0=dict(zip(names, map(float, start))),
        bounds={n: (float(lo[i]), float(hi[i])) for i, n in enumerate(names)},
        dof=dof, s2=ssr / dof,
        weights=[{k: (float(v) if np.ndim(v) == 0 else "per point") for k, v in w.items()}
                 for w in ws],
        curves=curves, jacobian=J, jacobian_method=method, jacobian_reason=reason,
        cost=cost, identifiability=report, profile=profiles,
        options={"jacobian": method, "jac": jac, "diff_step": diff_step, "rtol": rtol, "atol": atol,
                 "sigma": sigma,
                 "moduli": [getattr(mo, "moduli", None) for mo in models],
                 "scenes": [s.source for s in scenes], "data": [d.source for d in datas]},
        notes=notes, history=np.array(residual.history).reshape(-1, 3))


def jacobian_method(scenes, datas, names, jacobian=None):
    """The Jacobian a fit uses and why: ("sensitivity", "") where every scene supports
    the sensitivities of ``names`` (or "finite-difference" is asked for); else
    ("finite-difference", the reason), logged in one line when not asked for, and a
    FitError when "sensitivity" is asked for."""
    if jacobian is not None and jacobian not in FIT_JACOBIANS:
        raise FitError(f"jacobian = {jacobian!r}: must be one of "
                       f"{', '.join(map(repr, FIT_JACOBIANS))}")
    if jacobian == "finite-difference":
        return jacobian, ""
    reason = next(filter(None, (sensitivity_refusal(s, d, names)
                                for s, d in zip(scenes, datas))), "")
    if not reason:
        return "sensitivity", ""
    if jacobian == "sensitivity":
        raise FitError(f"jacobian 'sensitivity': {reason}")
    LOG.warning("fit: finite-difference Jacobian: %s", reason)
    return "finite-difference", reason


def sensitivity_refusal(scene, data, names) -> str:
    """Why the forward sensitivities cannot give the Jacobian of a fit of ``names`` of
    ``scene`` to ``data`` ("" if they can): exact switching, per-bar parameters
    (regions), a parameter the rest state depends on, moduli data under force
    control (the refusals of daetissue.dae.sensitivity.parameter_indices and
    SensitivityIDA, checked before any run)."""
    from ..api import solver_options
    from ..dae.sensitivity import parameter_indices

    opts = solver_options(scene)
    if opts["method"] == "ida" and opts["switching"] == "exact":
        return (f"{scene.source} switches its porosities 'exact', whose sensitivities "
                f"are not implemented")
    if data.kind == "moduli" and scene.protocol.controls != {"strain"}:
        return (f"{scene.source}: moduli data under force control (the strain's "
                f"sensitivities are not recorded)")
    try:
        parameter_indices(scene, [scene_key(n) for n in names])
    except DaetissueError as exc:
        return str(exc)
    return ""


def fit_cost(models) -> dict:
    """Runs, sensitivity runs and failed runs of the models, their wall time (s), the
    wall time of one plain run (s, of all data sets: the median over the fit's plain
    runs, the first of them at x0 -- one run's wall time on a shared machine is too
    noisy a unit) and the ratio of the two: the fit's cost in runs-equivalent."""
    wall = sum(mo.wall + mo.sensitivity_wall for mo in models)
    reference = sum(float(np.median(mo.plain_walls)) if mo.plain_walls else 0.0
                    for mo in models)
    return {"runs": sum(mo.runs for mo in models),
            "sensitivity_runs": sum(mo.sensitivity_runs for mo in models),
            "failed_runs": sum(mo.failed for mo in models),
            "model_wall_s": wall, "run_wall_s": reference,
            "x0_run_wall_s": sum(mo.plain_walls[0] for mo in models if mo.plain_walls),
            "runs_equivalent": wall / reference if reference > 0 else math.inf}


def model_values(models, x):
    """Every model's values at x, or None and the failure's message (for a worker)."""
    out = []
    for model in models:
        values = model(x)
        out.append((values, model.last_failure if values is None else ""))
        if values is None:
            break
    return out


def prefetch(executor, models, residual, x, steps, lo, hi, central, columns=None):
    """Run the first point of every Jacobian column (both, for central differences;
    ``columns`` only) on ``executor`` at once, into the residual's cache."""
    points = []
    for i in range(x.size) if columns is None else columns:
        sides = (1.0, -1.0) if x[i] + steps[i] <= hi[i] else (-1.0, 1.0)
        for sign in sides[:2 if central else 1]:
            q = x.copy()
            q[i] += sign * steps[i]
            if lo[i] <= q[i] <= hi[i] and q.tobytes() not in residual.cache:
                points.append(q)
    futures = [executor.submit(model_values, models, q) for q in points]
    for q, future in zip(points, futures):
        residual.raw(q, future.result())


def sigma_weights(data) -> dict:
    """Weights for :func:`fit` from the data's standard deviations.

    Parameters
    ----------
    data : Data
        With a ``sigma`` (series -> standard deviations) for every series
        (daetissue.apps.fit_data.read_measured).

    Returns
    -------
    dict
        Series -> 1/sigma per data point: the residuals become (model - data)/sigma.
    """
    sigma = getattr(data, "sigma", {})
    missing = [n for n in data.series if n not in sigma]
    if missing:
        raise FitError(f"{data.source}: no standard deviations for {', '.join(missing)} "
                       f"(map a sigma_{missing[0]} column)")
    return {n: 1.0 / sigma[n] for n in data.series}


def interval_factor(absolute: bool, dof: int) -> float:
    """The 95% half-width over the standard error: the normal quantile with known
    errors (``absolute``), Student's t(0.975, dof) otherwise."""
    from scipy.stats import norm, t as student
    return float(norm.ppf(0.975) if absolute else student.ppf(0.975, dof))


def _fmt(names, x):
    return ", ".join(f"{n} = {v:.6g}" for n, v in zip(names, x))


# -- pictures --------------------------------------------------------------------------

def plot_fit(result, path, title=None):
    """:func:`fit_figure` written to ``path`` (PNG); returns ``path``."""
    fit_figure(result, title).savefig(path, dpi=120)
    return path


def fit_figure(result, title=None):
    """Data and fitted curve above residuals, a column per series, a pair of rows per
    data set (a :class:`~matplotlib.figure.Figure`)."""
    from matplotlib.figure import Figure

    labels = {"force": "force", "G_storage": "G'", "delta": "delta (rad)"}
    n_cols = max(len(c) - 1 for c in result.curves)
    n_sets = len(result.curves)
    fig = Figure(figsize=(5.5 * n_cols, 5.5 * n_sets), layout="tight")
    axes = fig.subplots(2 * n_sets, n_cols, squeeze=False,
                        gridspec_kw={"height_ratios": [3, 1.3] * n_sets})
    for j, curve in enumerate(result.curves):
        t = curve["t"]
        for c, k in enumerate(key for key in curve if key != "t"):
            v = curve[k]
            top, bottom = axes[2 * j, c], axes[2 * j + 1, c]
            top.plot(t, v["data"], "o", ms=2.5, color="0.45", label="data")
            top.plot(t, v["model"], "-", lw=1.4, color="C3", label="fit")
            top.set_ylabel(labels.get(k, k) + (f" [{j}]" if n_sets > 1 else ""))
            top.legend(frameon=False)
            bottom.plot(t, v["residual"], ".", ms=2.5, color="C0")
            bottom.axhline(0, color="0.3", lw=0.8)
            bottom.set_ylabel("fit - data")
            bottom.set_xlabel("t (s)")
    fit_text = ", ".join(f"{n} = {result.parameters[n]:.4g}" for n in result.names)
    fig.suptitle(title or fit_text, fontsize=10)
    return fig


def write_fit(result, out, title=None):
    """``fit.json``, ``fit.png``, ``identifiability.png`` and, with profiles,
    ``profile.png`` of a result into directory ``out``; returns their paths."""
    from .identifiability import identifiability_figure, profile_figure

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "fit.json").write_text(json.dumps(result.to_json(), indent=1) + "\n")
    plot_fit(result, out / "fit.png", title)
    files = [out / "fit.json", out / "fit.png", out / "identifiability.png"]
    identifiability_figure(result.identifiability).savefig(files[2], dpi=120)
    if result.profile:
        files.append(out / "profile.png")
        profile_figure(result.profile, result.names, result.parameters).savefig(
            files[3], dpi=120)
    return tuple(files)
