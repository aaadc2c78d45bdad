"""One entry point, :func:`simulate`: a scene in, a :class:`~daetissue.output.Result` out.

The model (the scene's assembled DAE), the integrator and its step control are kept
apart; ``method`` picks the integrator and the keyword options override the scene's
``[solver]`` table.
"""

from .dae.system import System
from .errors import DaetissueError, SolverError
from .options import IDA_OPTIONS, LINEAR_SOLVERS, METHODS, SWITCHING, THETA_OPTIONS
from .results.recorder import Recorder



def simulate(scene, method=None, *, rtol=None, atol=None, dt=None, theta=None,
             max_steps=None, switching=None, linear_solver=None, out=None, progress=False,
             profile=False, keep_state=False):
    """Integrate ``scene`` and return a Result (``success`` False if the run failed).

    method     "ida" (adaptive, SUNDIALS IDA) or "theta" (the thesis's fixed-step
               scheme); default from the scene's [solver] table
    rtol, atol IDA tolerances (relative; absolute, in the units of the unknowns)
    dt, theta  theta-scheme step (s) and weight (1 backward Euler, 1/2 trapezoidal)
    switching  porosity switches: "continuous" (step over the kink), "recorded" (locate
               and log every crossing), "exact" (IDA: restart at every crossing)
    out        directory to stream series.csv, summary.json and fields.npz into
    progress   print a progress line on stderr for runs longer than a few seconds
    profile    measure the time spent in the residual, Jacobian and event callbacks
    keep_state keep (y, ydot, drive) of the last output in ``result.final_state``
    linear_solver  IDA's linear algebra: "dense", "sparse" (SuperLU_MT on the whole
               iteration matrix), "condensed" (GMRES preconditioned by the exact solve
               through the positions only), or "auto" (by size; the default)

    Bad input raises SceneError / DaetissueError; a failure of the integrator during
    the run does not raise: it returns the partial Result with status "failed" and a
    message saying when and why.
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
    if (opts["method"] == "ida" and opts["switching"] == "exact" and system.nsw
            and opts["linear_solver"] == "sparse"):
        # measured: scikit-sundae's SuperLU_MT path leaks its factor storage at every
        # re-initialisation (~0.4 MB each at 646 unknowns: 24 GB for the 14,000 restarts
        # of exact switching on a 20 x 20 grid), and renewing the solver object crashes
        # the interpreter when the old one is freed
        raise DaetissueError("linear_solver 'sparse' cannot be combined with switching "
                             "'exact': SuperLU_MT leaks memory at every restart; use "
                             "'condensed' (what 'auto' takes with exact switching) or "
                             "'dense'")
    shown = {k: opts[k] for k in (IDA_OPTIONS if opts["method"] == "ida" else
                                  THETA_OPTIONS)}
    recorder = Recorder(system, opts["method"], out, shown, progress, keep_state)
    stats = {}
    try:
        if opts["method"] == "ida":
            from .solvers import ida
            stats = ida.integrate(system, recorder, rtol=opts["rtol"], atol=opts["atol"],
                                  max_steps=opts["max_steps"], switching=opts["switching"],
                                  profile=profile, linear_solver=opts["linear_solver"])
        else:
            from .solvers import theta as theta_scheme
            stats = theta_scheme.integrate(system, recorder, dt=opts["dt"],
                                           theta=opts["theta"], tol=opts["newton_tol"],
                                           maxiter=opts["newton_maxiter"])
    except SolverError as exc:
        return recorder.finish("failed", str(exc), stats or {"steps": recorder.steps},
                               t_failed=exc.t)
    except KeyboardInterrupt:
        recorder.finish("interrupted", "interrupted by the user (or a signal) at "
                        f"t = {recorder.last_time or 0:g}", {"steps": recorder.steps})
        raise
    return recorder.finish("ok", "the run reached the end of the protocol", stats,
                           timing=stats.pop("timing", None))
