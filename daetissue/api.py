"""One entry point, :func:`simulate`: a scene in, a :class:`~daetissue.results.result.Result` out.

The path of one run: the scene's unknowns' layout and DAE graph
(daetissue.dae.system), the integrator chosen by ``method`` (daetissue.solvers),
driven over the protocol by the one driver (daetissue.solvers.driver), the recorder
collecting the outputs and streaming the run directory (daetissue.results), the
moduli computed at the end (daetissue.analysis).  The keyword options override the
scene's ``[solver]`` table.
"""

from .analysis.linear_probe import ProbeTap, moduli_table
from .dae.system import System
from .errors import DaetissueError, SolverError
from .options import IDA_OPTIONS, LINEAR_SOLVERS, METHODS, SWITCHING, THETA_OPTIONS
from .results.recorder import Recorder
from .solvers import _sundials
from .solvers.driver import run_protocol, without_unknowns
from .solvers.ida import IDA
from .solvers.theta import Theta


def simulate(scene, method=None, *, rtol=None, atol=None, dt=None, theta=None,
             max_steps=None, switching=None, linear_solver=None, out=None, progress=False,
             profile=False, keep_state=False):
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
    out : path, optional
        Directory to stream series.csv, summary.json and fields.npz into.
    progress : bool
        Print a progress line on stderr for runs longer than a few seconds.
    profile : bool
        Measure the time spent in the residual, Jacobian and event callbacks.
    keep_state : bool
        Keep (y, ydot, drive) of the last output in ``result.final_state``.

    Returns
    -------
    Result
        Bad input raises SceneError / DaetissueError; a failure of the integrator
        during the run does not raise: it returns the partial Result with status
        "failed" and a message saying when and why.
    """
    opts = dict(scene.solver)
    for key, value in (("method", method), ("rtol", rtol), ("atol", atol), ("dt", dt),
                       ("theta", theta), ("max_steps", max_steps),
                       ("switching", switching), ("linear_solver", linear_solver)):
        if value is not None:
            opts[key] = value
    if opts["method"] not in METHODS:
        raise DaetissueError(f"method {opts['method']!r}: must be one of {', '.join(METHODS)}")
    for key in ("rtol", "atol", "dt"):
        if not float(opts[key]) > 0:
            raise DaetissueError(f"{key} = {opts[key]}: must be > 0")
    if not 0 <= float(opts["theta"]) <= 1:
        raise DaetissueError(f"theta = {opts['theta']}: must lie in [0, 1]")
    for key, allowed in (("linear_solver", LINEAR_SOLVERS), ("switching", SWITCHING)):
        if opts[key] not in allowed:
            raise DaetissueError(f"{key} {opts[key]!r}: must be one of "
                                 f"{', '.join(map(repr, allowed))}")
    system = System(scene)
    if opts["method"] == "ida":
        _sundials.refuse_leaking_restarts(opts["linear_solver"], opts["switching"],
                                          system.nsw)
    shown = {k: opts[k] for k in (IDA_OPTIONS if opts["method"] == "ida" else
                                  THETA_OPTIONS)}
    tap = ProbeTap(system) if scene.protocol.probe == "linear" else None
    recorder = Recorder(system, opts["method"], out, shown, progress, keep_state,
                        taps=[tap] if tap else [])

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
            integrator = _integrator(system, recorder, opts, profile)
            stats = run_protocol(system, recorder, integrator)
    except SolverError as exc:
        stats = integrator.stats if integrator is not None else {"steps": recorder.steps}
        return recorder.finish("failed", str(exc), _counted(stats, recorder),
                               t_failed=exc.t, moduli=moduli)
    except KeyboardInterrupt:
        stats = integrator.stats if integrator is not None else {"steps": recorder.steps}
        recorder.finish("interrupted", "interrupted by the user (or a signal) at "
                        f"t = {recorder.last_time or 0:g}", _counted(stats, recorder))
        raise
    timing = stats.pop("timing", None)
    return recorder.finish("ok", "the run reached the end of the protocol",
                           _counted(stats, recorder), timing=timing, moduli=moduli)


def _integrator(system, recorder, opts, profile):
    """The integrator of ``opts["method"]`` with its options."""
    if opts["method"] == "ida":
        return IDA(system, recorder, rtol=opts["rtol"], atol=opts["atol"],
                   max_steps=opts["max_steps"], switching=opts["switching"],
                   profile=profile, linear_solver=opts["linear_solver"])
    return Theta(system, recorder, dt=opts["dt"], theta=opts["theta"],
                 tol=opts["newton_tol"], maxiter=opts["newton_maxiter"])


def _counted(stats, recorder):
    """The integrator's counts with the number of events recorded."""
    return {**stats, "events": len(recorder.events)}
