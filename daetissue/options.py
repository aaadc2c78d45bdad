"""The names of every choice a scene or the command line offers, and one number checker.

Layer 0: every other layer may import from here, so a choice is spelled once (the
scene reader validates against it, the command line offers it, the solvers dispatch on
it) and a number is checked the same way wherever it comes from.
"""

import math

from .errors import SceneError

METHODS = ("ida", "theta")                              # integrators
SWITCHING = ("continuous", "recorded", "exact")         # porosity-switch treatments
LINEAR_SOLVERS = ("auto", "dense", "sparse", "condensed")   # IDA's linear algebra
ENGINES = ("auto", "scikit-sundae", "casadi", "native")  # who calls IDA's residual
PROBES = ("signal", "linear")                           # where the moduli come from
SHAPES = ("rect", "disc")                               # synthetic tissues
PACKINGS = ("hex", "random")
DIAGONALS = ("one", "both", "none")                     # grid bars across each square
CELLS = ("voronoi", "barycentric", "none")              # cell pictures
VTK_FORMATS = ("binary", "ascii")                       # VTK data arrays
FIT_JACOBIANS = ("sensitivity", "finite-difference")    # fit: how J is formed
JACOBIANS = ("forward", "central")                      # fit: finite differences
WEIGHTINGS = ("none", "scale")                          # fit: named residual weights
SIGMAS = ("rescaled", "absolute")                       # fit: covariance from relative
                                                        # weights or known errors

# the units of a scene's [units] table (daetissue.scene.units): name -> SI factor
LENGTH = {"m": 1.0, "mm": 1e-3, "um": 1e-6, "nm": 1e-9}
TIME = {"s": 1.0, "ms": 1e-3, "min": 60.0, "h": 3600.0}
STRESS = {"Pa": 1.0, "kPa": 1e3, "MPa": 1e6}
FORCE = {"N": 1.0, "mN": 1e-3, "uN": 1e-6, "nN": 1e-9, "pN": 1e-12, "fN": 1e-15}

# which [solver] options belong to which integrator (the others are refused)
IDA_OPTIONS = ("rtol", "atol", "max_steps", "switching", "linear_solver", "engine")
THETA_OPTIONS = ("dt", "theta", "newton_tol", "newton_maxiter")

SOLVER_DEFAULTS = {"method": "ida", "rtol": 1e-6, "atol": 1e-9, "dt": 0.01, "theta": 0.5,
                   "max_steps": 100000, "newton_tol": 1e-10, "newton_maxiter": 25,
                   "switching": "continuous", "linear_solver": "auto",
                   "engine": "auto"}

RULES = ("finite", "positive", "nonnegative", "unit")


def number(value, source, key, rule="finite", integer=False, hint=""):
    """``value`` as a float (an int with ``integer``), or a SceneError naming the file
    and key.

    Parameters
    ----------
    value : object
        What the scene gave.
    source, key : str
        The file (or ``<scene>``) and the dotted key, for the message.
    rule : {"finite", "positive", "nonnegative", "unit"}
        ``unit`` is the closed interval [0, 1].
    integer : bool
        Refuse non-integral values and return an int.
    hint : str
        Said after a negative value's refusal under ``nonnegative``.
    """
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SceneError(source, key, f"must be a number, got {value!r}")
    if integer and not (isinstance(value, int) or float(value).is_integer()):
        raise SceneError(source, key, f"= {value}: must be an integer")
    value = float(value)
    if not math.isfinite(value):
        raise SceneError(source, key, f"= {value}: must be a finite number")
    if rule == "positive" and not value > 0:
        raise SceneError(source, key, f"= {value:g}: must be > 0")
    if rule == "nonnegative" and value < 0:
        raise SceneError(source, key, f"= {value:g}: must be >= 0{hint}")
    if rule == "unit" and not 0 <= value <= 1:
        raise SceneError(source, key, f"= {value:g}: must lie in [0, 1]")
    return int(value) if integer else value


def is_number(text):
    """Whether a text (a CSV cell) reads as a number."""
    try:
        float(text)
    except ValueError:
        return False
    return True


def choice(value, allowed, source, key):
    """``value`` if it is one of ``allowed``, else a SceneError listing them."""
    if value not in allowed:
        raise SceneError(source, key, f"= {value!r}: must be one of "
                                      f"{', '.join(map(repr, allowed))}")
    return value
