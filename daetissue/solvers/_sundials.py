"""The edge with scikit-sundae: every workaround for its behaviour, in one place.

Each function answers one measured behaviour of scikit-sundae 1.2 (SUNDIALS 7):

* :func:`keep_alive` -- an IDA object with the sparse (SuperLU_MT) solver that was
  initialised but never factorised crashes the interpreter when it is freed (segfault
  or ``free(): invalid pointer``), e.g. when a callback raises on its first call;
* :func:`reset_events` -- the event history lives on the ``eventsfn`` object and
  accumulates across ``solve``/``init_step``; after one terminal event every later call
  stops at once unless the history is cleared (scikit-sundae has no public reset);
* :func:`refuse_leaking_restarts` -- the SuperLU_MT path leaks its factor storage at
  every re-initialisation (~0.4 MB each at 646 unknowns: 24 GB for the 14,000 restarts of
  exact switching on a 20 x 20 grid), and renewing the solver object crashes when the old
  one is freed;
* :func:`captured_output` -- SUNDIALS prints its own messages to stdout; they are kept
  for the failure message instead of interleaving with the output;
* :func:`make_ida` -- scikit-sundae warns that its own sparse finite differences are
  unused when a Jacobian is given: that is the point, so the warning is silenced;
* :data:`FAILURE_HINTS` -- IDA's failures do not raise: a status is returned, and these
  are what daetissue tells the user for each;
* :data:`WRAPPER_ERRORS` -- but some statuses the wrapper does not know raise from its
  own code instead (found by fuzzing: ``KeyError: -60`` from ``IDA.step`` for a force
  table jumping to 1e300); they are turned into a failure with the time.
"""

import contextlib
import ctypes
import io
import warnings

import numpy as np
import sksundae as sun

from ..errors import DaetissueError

_KEEP_ALIVE = []            # sparse IDA objects that must never be freed (see above)

# IDA return statuses (SUNDIALS' IDA_TOO_MUCH_WORK, IDA_ERR_FAIL, IDA_CONV_FAIL)
TOO_MUCH_WORK, ERROR_TEST_FAILURES, CONVERGENCE_FAILURES = -1, -3, -4
ROOT_RETURN = 2
FAILURE_HINTS = {
    TOO_MUCH_WORK: "more than max_steps = {max_steps} steps between two output times; "
                   "raise [solver] max_steps, output more often, or loosen rtol",
    ERROR_TEST_FAILURES: "error test failures: the solution is not smooth here or the "
                         "tolerances are too tight for the problem's scale",
    CONVERGENCE_FAILURES: "Newton (corrector) failures: the equilibrium Jacobian may be "
                          "singular (the DAE leaving index 1) or the state may have left "
                          "the model's domain",
}
OTHER_FAILURE = "see the SUNDIALS message"
# IDA's largest BDF order (SUNDIALS' default, 5): orders 4 and 3 cost more steps and
# residuals on the porous grids (50 x 50: 322 -> 372 -> 528 steps; studies/scale.py,
# part "candidates", 24 Dec, docs/performance.md)
MAX_ORDER = 5
WRAPPER_ERRORS = (KeyError, IndexError, ValueError, RuntimeError)


def wrapper_failure(exc, t):
    """The message of an exception raised by scikit-sundae itself at about time t."""
    return (f"IDA failed near t = {t:.10g}: scikit-sundae raised {type(exc).__name__} "
            f"({exc}); the state or the protocol is out of the integrator's range")


def make_ida(resfn, **options):
    """``sksundae.ida.IDA(resfn, **options)`` without the unused-FD warning (and with
    MAX_ORDER unless the options give one)."""
    options.setdefault("max_order", MAX_ORDER)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return sun.ida.IDA(resfn, **options)


def preconditioner(setup, solve):
    """scikit-sundae's preconditioner object for (psetup, psolve) callbacks."""
    return sun.ida.IDAPrecond(setup, solve)


def jacobian_product(setup, solve):
    """scikit-sundae's Jacobian-vector product object for (jvsetup, jvsolve)."""
    return sun.ida.IDAJacTimes(setup, solve)


def keep_alive(solver, factorised):
    """Keep a sparse IDA object alive for ever if it never factorised (see above).

    A list alone is not enough: the interpreter frees module globals at exit, and the
    crash then comes at shutdown.  One reference more than Python will ever release
    keeps the object (a few kilobytes) until the process ends."""
    if not factorised:
        _KEEP_ALIVE.append(solver)
        ctypes.pythonapi.Py_IncRef(ctypes.py_object(solver))


def reset_events(fn):
    """Forget the events recorded on an ``eventsfn`` (scikit-sundae keeps them on the
    function object, in private lists and a counter)."""
    for name in ("_i", "_t", "_y", "_yp"):
        getattr(fn, name, []).clear()
    if hasattr(fn, "_i_cnt"):
        fn._i_cnt[:] = 0


def events_found(fn):
    """Which root functions fired since the last reset (a boolean per root recorded),
    then reset."""
    found = np.any(np.asarray(fn._i), axis=0) if fn._i else np.zeros(1, bool)
    reset_events(fn)
    return found


def refuse_leaking_restarts(linear_solver, switching, n_switch):
    """Refuse the combination that re-initialises a SuperLU_MT solver at every
    porosity switch (see above)."""
    if switching == "exact" and n_switch and linear_solver == "sparse":
        raise DaetissueError("linear_solver 'sparse' cannot be combined with switching "
                             "'exact': SuperLU_MT leaks memory at every restart; use "
                             "'condensed' (what 'auto' takes with exact switching) or "
                             "'dense'")


@contextlib.contextmanager
def captured_output():
    """Collect what SUNDIALS prints to stdout during the block; yields the buffer."""
    buffer = io.StringIO()
    with contextlib.redirect_stdout(buffer):
        yield buffer


def last_step_size(text):
    """The step size h of SUNDIALS' last message (" ... and h = 1.2e-05, ..."), or ""."""
    said = [line.strip() for line in text.splitlines() if line.strip()]
    if said and " and h = " in said[-1]:
        return said[-1].split(" and h = ")[1].split(",")[0]
    return ""
