"""One entry point, :func:`simulate`: a scene in, a :class:`~daetissue.results.result.Result` out.

The path of one run: the scene's unknowns' layout and DAE graph
(daetissue.dae.system), the integrator chosen by ``method`` (daetissue.solvers),
driven over the protocol by the one driver (daetissue.solvers.driver), the recorder
collecting the outputs and streaming the run directory (daetissue.results), the
moduli computed at the end (daetissue.analysis).  The keyword options override the
scene's ``[solver]`` table.
"""

import sys

import numpy as np

from .analysis.linear_probe import ProbeTap, moduli_table
from .dae.system import System
from .errors import DaetissueError, SolverError
from .options import ENGINES, IDA_OPTIONS, LINEAR_SOLVERS, METHODS, SWITCHING, THETA_OPTIONS
from .results.recorder import Recorder
from .results.rundir import read_checkpoint, read_summary
from .scene.writing import resolved, toml_text
from .solvers import _sundials
from .solvers.driver import run_protocol, without_unknowns
from .solvers.casadi_ida import CompiledIDA, choose_engine
from .solvers.native import NativeIDA
from .solvers.ida import IDA
from .solvers.sensitivity import SegmentSensitivities
from .solvers.staggered import sensitivity_integrator
from .solvers.theta_sensitivity import ThetaSensitivity
from .solvers.theta import Theta


def simulate(scene, method=None, *, rtol=None, atol=None, dt=None, theta=None,
             max_steps=None, switching=None, linear_solver=None, engine=None, out=None,
             progress=False, profile=False, keep_state=False, resume=False,
             keep_fields=True, sensitivities=None, sensitivity_error_test=None,
             sensitivity_method=None):
    """Integrate ``scene`` and return a Result (``success`` False if the run failed).

    Parameters
    ----------
    scene : daetissue.scene.Scene
    method : {"ida", "theta"}, optional
        "ida" (adaptive, SUNDIALS IDA) or "theta" (the thesis's fixed-step scheme);
        default from the scene's [solver] table.
    rtol, atol : float, optional
        IDA tolerances (relative; absolute, in the units of the unknowns).
    dt, theta : float, optional
        theta-scheme step (s) and weight (1 backward Euler, 1/2 trapezoidal).
    max_steps : int, optional
        IDA steps allowed between two output times.
    switching : {"continuous", "recorded", "exact"}, optional
        Porosity switches: step over the kink, locate and log every crossing, or (IDA)
        restart at every crossing.
    linear_solver : {"auto", "dense", "sparse", "condensed"}, optional
        IDA's linear algebra: dense LU, SuperLU_MT on the whole iteration matrix, GMRES
        preconditioned by the exact solve through the positions only, or by size.
    engine : {"auto", "scikit-sundae", "casadi"}, optional
        Who calls IDA's residual: scikit-sundae, through Python callbacks, or CasADi's
        IDAS plugin, from C (daetissue.solvers.casadi_ida); "auto" takes CasADi's
        where the run needs no root function, sensitivity or callback timing and the
        system is small (docs/integrators.md).
    out : path, optional
        Directory to stream series.csv, summary.json and fields.npz into.
    progress : bool
        Print a progress line on stderr for runs longer than a few seconds.
    profile : bool
        Measure the time spent in the residual, Jacobian and event callbacks.
    keep_state : bool
        Keep (y, ydot, drive) of the last output in ``result.final_state``.
    keep_fields : bool
        With ``out``, False streams the fields to ``out`` as the run goes instead of
        keeping them in memory (the Result's fields are then memory maps of the file
        parts): what ``daetissue run`` does.
    resume : bool
        Continue the run in ``out`` from its checkpoint (written every
        ``[output] checkpoint_every`` wall seconds): the rows already written are kept.
        Refused if the scene changed (the [solver] table may); without a checkpoint
        the run starts from the beginning.
    sensitivities : sequence of str, optional
        Dotted scene keys (``law.k``, ``law.branch[1].gamma``, ``protocol.amplitude``)
        whose forward sensitivities IDA integrates with the run (docs/sensitivities.md):
        ``result.sensitivities[name]`` holds ``"force"`` and ``"mean_<state>"`` arrays
        over ``result.t``; with ``out``, also sensitivities.csv.
    sensitivity_error_test : bool, optional
        Include the sensitivities in IDA's error test (IDAS's errconS; default
        False, as IDAS's: the steps are those of the run without sensitivities;
        docs/sensitivities.md measures the difference).
    sensitivity_method : {"staggered", "augmented"}, optional
        How IDA integrates them: staggered on its own steps (the default from 390
        unknowns on, out of the error test without root functions) or as one
        augmented DAE (the default otherwise); docs/sensitivities.md.

    Returns
    -------
    Result
        Bad input raises SceneError / DaetissueError; a failure of the integrator
        during the run does not raise: it returns the partial Result with status
        "failed" and a message saying when and why.
    """
    opts = solver_options(scene, method=method, rtol=rtol, atol=atol, dt=dt, theta=theta,
                          max_steps=max_steps, switching=switching,
                          linear_solver=linear_solver, engine=engine)
    if sensitivities is not None:
        _refuse_sensitivities(opts["method"], resume, sensitivity_error_test,
                              sensitivity_method)
    _refuse_with_remodelling(scene, opts, resume, sensitivities)
    _warn_coarse_sampling(scene)
    system = System(scene)
    if opts["method"] == "ida":
        _sundials.refuse_leaking_restarts(opts["linear_solver"], opts["switching"],
                                          system.nsw)
        # "casadi" where it cannot run is refused here, before anything is written
        run_opts = dict(opts, engine=choose_engine(system, opts, profile, sensitivities,
                                                   sensitivity_method))
    else:
        run_opts = opts
    shown = {k: opts[k] for k in (IDA_OPTIONS if opts["method"] == "ida" else
                                  THETA_OPTIONS)}
    checkpoint = _checkpoint_to_resume(scene, out, opts["method"]) if resume else None
    tap = ProbeTap(system) if scene.protocol.probe == "linear" else None
    recorder = Recorder(system, opts["method"], out, shown, progress, keep_state,
                        taps=[tap] if tap else [], checkpoint_every=scene.checkpoint_every,
                        resume=checkpoint, keep_fields=keep_fields)
    if recorder.writer is not None:
        recorder.writer.scene(toml_text(resolved(scene, {"method": opts["method"], **shown})))
    from_checkpoint, steps_before = None, 0
    if checkpoint is not None:
        state, meta = checkpoint
        from_checkpoint, steps_before = (meta["context"], meta["t"], state["y"]), meta["steps"]

    def moduli(result):
        try:
            return moduli_table(result, system, recorder.first_state, tap)
        except (ValueError, RuntimeError):          # too short a run for one cycle
            return None

    integrator = None
    try:
        if system.n == 0:
            stats = without_unknowns(system, recorder)
        else:
            integrator = _integrator(system, recorder, run_opts, profile, sensitivities,
                                     sensitivity_error_test, sensitivity_method)
            stats = run_protocol(system, recorder, integrator, resume=from_checkpoint)
    except SolverError as exc:
        stats = integrator.stats if integrator is not None else {"steps": recorder.steps}
        return _with_sensitivities(recorder.finish(
            "failed", str(exc), _counted(stats, recorder, steps_before), t_failed=exc.t,
            moduli=moduli), integrator, recorder)
    except KeyboardInterrupt:
        stats = integrator.stats if integrator is not None else {"steps": recorder.steps}
        recorder.finish("interrupted", "interrupted by the user (or a signal) at "
                        f"t = {recorder.last_time or 0:g}", _counted(stats, recorder, steps_before))
        raise
    timing = stats.pop("timing", None)
    return _with_sensitivities(recorder.finish(
        "ok", "the run reached the end of the protocol",
        _counted(stats, recorder, steps_before), timing=timing, moduli=moduli),
        integrator, recorder)


def solver_options(scene, **given):
    """The scene's ``[solver]`` table overridden by the options ``given`` (None: not
    given), checked: DaetissueError for a value out of range or an option of the
    other integrator (it would be silently ignored)."""
    opts = dict(scene.solver)
    given = {key: value for key, value in given.items() if value is not None}
    opts.update(given)
    if opts["method"] not in METHODS:
        raise DaetissueError(f"method {opts['method']!r}: must be one of {', '.join(METHODS)}")
    other = THETA_OPTIONS if opts["method"] == "ida" else IDA_OPTIONS
    for key in given:
        if key in other:
            raise DaetissueError(f"{key} does not apply to method {opts['method']!r} "
                                 f"(it is an option of "
                                 f"{'the theta-scheme' if opts['method'] == 'ida' else 'IDA'})")
    for key in ("rtol", "atol", "dt"):
        if not float(opts[key]) > 0:
            raise DaetissueError(f"{key} = {opts[key]}: must be > 0")
    if not 0 <= float(opts["theta"]) <= 1:
        raise DaetissueError(f"theta = {opts['theta']}: must lie in [0, 1]")
    for key, allowed in (("linear_solver", LINEAR_SOLVERS), ("switching", SWITCHING),
                         ("engine", ENGINES)):
        if opts[key] not in allowed:
            raise DaetissueError(f"{key} {opts[key]!r}: must be one of "
                                 f"{', '.join(map(repr, allowed))}")
    return opts


def _refuse_sensitivities(method, resume, error_test=None, sensitivity_method=None):
    """Sensitivities are integrated from the start of the run; the error test and the
    choice of method are IDA's."""
    if method != "ida" and error_test:
        raise DaetissueError("sensitivity_error_test applies to method 'ida' only: the "
                             "theta-scheme has no error test")
    if method != "ida" and sensitivity_method is not None:
        raise DaetissueError("sensitivity_method applies to method 'ida' only: the "
                             "theta-scheme differentiates its own steps")
    if resume:
        raise DaetissueError("sensitivities cannot be resumed from a checkpoint "
                             "(the checkpoint holds no sensitivities): run afresh")


def _refuse_with_remodelling(scene, opts, resume, sensitivities):
    """What a remodelling run does not support, refused in one line."""
    if getattr(scene, "remodelling", None) is None:
        return
    where = f"{scene.source}: [remodelling]"
    if sensitivities is not None:
        raise DaetissueError(f"{where}: sensitivities are not supported with remodelling "
                             "(the unknowns change at every change of the bars)")
    if resume:
        raise DaetissueError(f"{where}: a remodelling run cannot be resumed from a "
                             "checkpoint (none is written); run afresh")
    if opts["method"] == "ida" and opts["switching"] != "continuous" and scene.law.n_switch:
        raise DaetissueError(f"{where}: switching {opts['switching']!r} is not supported "
                             "with remodelling; use 'continuous'")
    if scene.bar_params is not None:
        raise DaetissueError(f"{where}: per-bar law parameters ([[law.region]], "
                             "law.bar_parameters) are not supported with remodelling "
                             "(a new bar would need its own)")


def _with_sensitivities(result, integrator, recorder):
    """``result`` with the sensitivities of a SensitivityIDA run over result.t (and
    sensitivities.csv in the run directory; their names and phase ends are in the
    summary already, through the integrator's stats)."""
    if isinstance(integrator, SegmentSensitivities):
        result.sensitivities = integrator.table(result.t)
        if result.final_state is not None and integrator.final is not None:
            result.final_sensitivities = integrator.final
        if recorder.writer is not None:
            recorder.writer.sensitivities(result.t, result.sensitivities)
    return result


def _integrator(system, recorder, opts, profile, sensitivities=None, error_test=None,
                sensitivity_method=None):
    """The integrator of ``opts["method"]`` with its options (``opts["engine"]``
    resolved: "casadi", "native" or "scikit-sundae")."""
    if sensitivities is not None:
        if system.n == 0:
            raise DaetissueError("sensitivities: the scene has no unknowns to "
                                 "differentiate")
        if opts["method"] == "theta":
            return ThetaSensitivity(system, recorder, sensitivities, dt=opts["dt"],
                                    theta=opts["theta"], tol=opts["newton_tol"],
                                    maxiter=opts["newton_maxiter"])
        return sensitivity_integrator(system, recorder, sensitivities, error_test,
                                      sensitivity_method, rtol=opts["rtol"],
                                      atol=opts["atol"],
                                      max_steps=opts["max_steps"],
                                      switching=opts["switching"], profile=profile,
                                      engine=opts.get("engine", "scikit-sundae"))
    if opts["method"] == "ida":
        engine = {"casadi": CompiledIDA, "native": NativeIDA}.get(opts["engine"], IDA)
        return engine(system, recorder, rtol=opts["rtol"], atol=opts["atol"],
                      max_steps=opts["max_steps"], switching=opts["switching"],
                      profile=profile, linear_solver=opts["linear_solver"])
    return Theta(system, recorder, dt=opts["dt"], theta=opts["theta"],
                 tol=opts["newton_tol"], maxiter=opts["newton_maxiter"])


def _counted(stats, recorder, steps_before=0):
    """The integrator's counts (with the steps before a resumed checkpoint) and the
    number of events recorded."""
    return {**stats, "steps": stats.get("steps", 0) + steps_before,
            "events": len(recorder.events)}


def _checkpoint_to_resume(scene, out, method):
    """The checkpoint of the run in ``out`` to continue, or None (start afresh);
    refused in one line when the scene or the method changed, or the run is complete."""
    if out is None:
        raise DaetissueError("resume needs the run directory (out)")
    found = read_checkpoint(out)
    if found is None:
        summary = read_summary(out)
        if summary.get("status") == "ok":
            raise DaetissueError(f"{out}: the run there is complete; nothing to resume")
        return None
    state, meta = found
    changed = changed_keys(meta["scene"], scene.raw, ignore=("solver",
                                                            "output.checkpoint_every"))
    if changed:
        raise DaetissueError(f"{out}: the scene changed since the checkpoint "
                             f"({', '.join(changed)}); resume refused")
    if meta["method"] != method:
        raise DaetissueError(f"{out}: the run was made with method {meta['method']!r}, "
                             f"not {method!r}; resume refused")
    return found


def changed_keys(old, new, ignore=(), prefix=""):
    """The dotted keys whose values differ between two scene dictionaries."""
    out = []
    for key in sorted(set(old) | set(new)):
        dotted = f"{prefix}{key}"
        if dotted in ignore:
            continue
        a, b = old.get(key), new.get(key)
        if isinstance(a, dict) and isinstance(b, dict):
            out += changed_keys(a, b, ignore, f"{dotted}.")
        elif a != b:
            out.append(dotted)
    return out


MODULI_SAMPLES = 8           # outputs per cycle the moduli from the signals need at least
_warned = set()


def _warn_coarse_sampling(scene):
    """Say once (per scene name, on stderr) when the outputs sample an oscillation too
    coarsely for the moduli from the signals."""
    osc = scene.protocol.oscillation
    if osc is None or scene.protocol.probe != "signal" or scene.name in _warned:
        return
    amplitude, frequency, start, end = osc
    times = scene.output_times
    inside = times[(times >= start) & (times <= end)]
    spacing = float(np.max(np.diff(inside))) if inside.size > 1 else end - start
    if spacing * frequency > 1.0 / MODULI_SAMPLES:
        _warned.add(scene.name)
        sys.stderr.write(
            f"daetissue: warning: {scene.source}: the outputs are {spacing:g} s apart, "
            f"{1 / (spacing * frequency):.2g} per cycle of the {frequency:g} Hz "
            f"oscillation; the moduli need at least {MODULI_SAMPLES} (set [output] "
            f"every <= {1 / (MODULI_SAMPLES * frequency):.3g}, or probe = \"linear\")\n")
