"""Physical units of a scene (``[units]``) and the stress of a monolayer.

The model has no units of its own: lengths are those of the geometry, times those of
the protocol, and a force is in the units of the laws' stiffnesses ``k`` (a bar's
tension is k times a strain).  ``[units]`` states what these are, so that outputs and
pictures can say it, and, for a monolayer of a given ``thickness``, turns the reaction
force on the driven boundary into a stress:

    stress = force / (driven boundary length x thickness),

the units of ``k`` being then those of stress x length^2 (Pa um^2 = pN).  The driven
boundary's length is the extent of the driven nodes across the stretch direction
(:func:`driven_length`).
"""

import numpy as np

from ..errors import SceneError
from ..options import FORCE, LENGTH, STRESS, TIME

KEYS = {"length": LENGTH, "time": TIME, "stress": STRESS}


def read_units(table: dict, source: str = "<scene>") -> dict:
    """The ``[units]`` table, checked.

    Parameters
    ----------
    table : dict
        The scene's ``[units]`` table (empty: no units stated).
    source : str
        The scene file, for the refusals.

    Returns
    -------
    dict
        ``length``, ``time``, ``stress`` (names, or None when not given),
        ``thickness`` (a positive number in length units, or None) and ``force``, the
        units of ``k`` implied by stress and length (or None).

    Refused: an unknown key, an unknown unit (the allowed ones listed), a thickness
    without a length unit, a non-positive thickness, a stress unit without a length.
    """
    if not isinstance(table, dict):
        raise SceneError(source, "units", "must be a table")
    out = {"length": None, "time": None, "stress": None, "thickness": None, "force": None}
    for key, value in table.items():
        if key == "thickness":
            if (isinstance(value, bool) or not isinstance(value, (int, float))
                    or not np.isfinite(value) or value <= 0):
                raise SceneError(source, "units.thickness",
                                 f"= {value!r}: must be a number > 0 (in length units)")
            out[key] = float(value)
        elif key in KEYS:
            if value not in KEYS[key]:
                raise SceneError(source, f"units.{key}",
                                 f"= {value!r}: unknown unit (one of "
                                 f"{', '.join(KEYS[key])})")
            out[key] = value
        else:
            raise SceneError(source, f"units.{key}", "unknown key (allowed: length, "
                                                     "stress, thickness, time)")
    for needs in ("thickness", "stress"):
        if out[needs] is not None and out["length"] is None:
            raise SceneError(source, f"units.{needs}", "needs units.length (the unit it "
                                                       "is measured against)")
    if out["stress"] is not None:
        out["force"] = force_unit(out["stress"], out["length"])
    return out


def force_unit(stress: str, length: str) -> str:
    """The name of stress x length^2 (``"Pa", "um"`` -> ``"pN"``), or the product
    spelled out when it is not a power-of-1000 multiple of the newton."""
    value = STRESS[stress] * LENGTH[length] ** 2
    for name, factor in FORCE.items():
        if np.isclose(value, factor, rtol=1e-9, atol=0):
            return name
    return f"{stress} {length}^2"


def driven_length(geometry, boundary) -> float:
    """The length of the driven boundary of a 2D tissue, in length units: the extent
    (max - min) of the driven nodes' coordinate across the stretch direction.

    Parameters
    ----------
    geometry : Geometry
        Reference positions ``X``.
    boundary : Boundary
        ``driven`` node ids and the stretch ``axis``.

    Returns
    -------
    float
        0 for a single driven node (a bar).
    """
    if geometry.dim != 2:
        raise ValueError("the driven boundary's length is defined for 2D tissues")
    across = 1 - boundary.axis
    return float(np.ptp(geometry.X[boundary.driven, across]))


def stress_scale(units: dict | None, geometry, boundary, source: str = "<scene>"
                 ) -> float | None:
    """The factor from the reaction force to the monolayer's stress.

    Parameters
    ----------
    units : dict or None
        As :func:`read_units` returns it.
    geometry, boundary : Geometry, Boundary
        The tissue and its driven nodes.
    source : str
        The scene file, for the refusals.

    Returns
    -------
    float or None
        1 / (driven boundary length x thickness), in 1 / length^2, for a 2D monolayer
        with a thickness (stress = force x it, in ``units["stress"]``); else None.

    Refused: a thickness on a 3D tissue (its driven face has an area of its own) or on
    a tissue whose driven nodes span no length (a bar).
    """
    if units is None or units["thickness"] is None:
        return None
    if geometry.dim != 2:
        raise SceneError(source, "units.thickness", "is for a 2D monolayer; this tissue "
                                                    "is 3D")
    width = driven_length(geometry, boundary)
    if width <= 0:
        raise SceneError(source, "units.thickness",
                         f"the driven boundary ({boundary.driven.size} node"
                         f"{'s' if boundary.driven.size > 1 else ''}) has no length across "
                         f"the stretch: a stress needs a monolayer's edge")
    return 1.0 / (width * units["thickness"])
