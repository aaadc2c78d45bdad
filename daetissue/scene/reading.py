"""Scene files (TOML, docs/scenes.md): reading, validation, and the :class:`Scene` object.

Every scene is validated completely before anything runs; each refusal is one
:class:`~daetissue.errors.SceneError` line naming the file, the key and the reason.
"""

import copy
from dataclasses import dataclass, field
import math
from pathlib import Path
import re
import tomllib

import numpy as np

from . import geometry as geo
from . import regions, traces
from ..errors import SceneError
from ..options import (ENGINES, LINEAR_SOLVERS, METHODS, PROBES, SOLVER_DEFAULTS,
                       SWITCHING, choice, number)
from ..model.laws import law_from_table
from . import protocol
from .protocol import Protocol
from .mechanism import check_held
from .points import ISOLATED, default_filter
from .units import read_units, stress_scale

SECTIONS = {
    "name": None,
    "geometry": {"type", "length", "nx", "ny", "nz", "spacing", "spacing_z", "diagonals",
                 "file", "filter", "columns", "scale", "isolated", "min_area", "pixel_size",
                 "connectivity", "cells", "shape", "packing", "seed", "jitter", "aspect"},
    "law": None,                       # checked by the law itself
    "boundary": {"fixed", "driven", "direction", "tolerance"},
    "protocol": {"strain", "force", "end", "oscillation", "phase", "probe", "strain_file",
                 "force_file", "columns", "scale", "breakpoints", "kink"},
    "output": {"every", "times", "moduli_cycles", "fields_every", "checkpoint_every"},
    "units": None,                     # checked by units.read_units
    "solver": {"method", "rtol", "atol", "dt", "theta", "max_steps", "newton_tol",
               "newton_maxiter", "switching", "linear_solver", "engine"},
    "initial": None,                   # a run's fields.npz to start from (prestress)
    "remodelling": {"boundary", "transfer"},   # connectivity that follows the tissue
}
TRANSFERS = ("tensor",)            # [remodelling] transfer: how new bars get their states
DELAUNAY_TYPES = ("points", "synthetic", "labels")   # geometries from filtered Delaunay
OSCILLATION_KEYS = {"amplitude", "frequency", "start", "end"}
PHASE_KEYS = {"control", "value", "rate", "target", "duration", "until", "oscillation"}
CONDITION_KEYS = {"force_below", "force_above", "strain_below", "strain_above"}
MAX_OUTPUT_TIMES = 10**7           # rows of series.csv: about a gigabyte


@dataclass
class Boundary:
    fixed: np.ndarray        # node ids held at their reference positions
    driven: np.ndarray       # node ids moved rigidly by eps(t) H along `direction`
    axis: int                # stretch direction (0, 1, 2)
    H: float                 # reference distance fixed -> driven along the axis (> 0)
    sign: float              # +1 if the driven side lies at larger coordinate


@dataclass(frozen=True)
class Remodelling:
    """``[remodelling]``: the bars follow the filtered Delaunay triangulation of the
    current cell centres (docs/remodelling.md)."""

    boundary: bool = True      # re-apply the r/R boundary filter (False: interior flips)
    transfer: str = "tensor"   # new bars' states from nodal tensors (3.26)-(3.28)
    tol: float = 0.2           # the r/R threshold (geometry.filter)


@dataclass
class Scene:
    """A validated scene: geometry, law, boundary sets, protocol, output times, solver."""

    name: str
    source: str
    geometry: geo.Geometry
    law: object
    boundary: Boundary
    protocol: Protocol
    output_times: np.ndarray
    solver: dict
    raw: dict = field(repr=False, default_factory=dict)
    initial: dict | None = None   # start state: {"x": (nodes, dim), state: (bars,) ...}
    moduli_cycles: float = 1.0    # window of the moduli from the signals, in cycles
    checkpoint_every: float = 60.0  # wall seconds between checkpoints of a run on disk; 0: none
    #: per-bar law parameters, (n_bars, n_params) in ``law.param_names`` order, or None
    #: when every bar has the law's own values ([[law.region]], law.bar_parameters)
    bar_params: np.ndarray | None = None
    #: ``[units]``: length, time, stress, force (names) and thickness (length units);
    #: every entry None when the scene states no units
    units: dict = field(default_factory=lambda: read_units({}))
    #: 1 / (driven boundary length x thickness) for a 2D monolayer with a thickness:
    #: stress = force x stress_scale, in units.stress; else None
    stress_scale: float | None = None
    #: ``[output] fields_every``: seconds between the fields kept, or None (every output)
    fields_every: float | None = None
    #: ``[remodelling]``, or None: the bars of t = 0 for the whole run
    remodelling: Remodelling | None = None

    def updated(self, changes):
        """A new scene with dotted keys replaced, e.g. ``{"law.k": 2.0, "protocol.end": 24}``;
        an entry of an array of tables is indexed: ``{"law.branch[1].gamma": 0.08}``.

        Accepted spellings (exactly those :func:`daetissue.apps.fitting.scene_key`
        writes, and the tables of the file): ``section.key``, ``section.table.key``
        and ``section.array[i].key`` with ``i`` an entry of an existing array of
        tables; a whole ``section`` (``name``, ``initial``, ``{"law": {...}}``).
        Anything else (``law.branch.1.gamma``, ``law..k``, a key inside a number) is
        a SceneError listing these forms.  The result is validated exactly like a
        file.
        """
        data = copy.deepcopy(self.raw)
        for dotted, value in changes.items():
            table = data
            parts = dotted.split(".") if isinstance(dotted, str) else [""]
            top = len(parts) == 1 and parts[0] in SECTIONS      # a whole section
            if (len(parts) < 2 and not top) or "[" in parts[-1] or \
                    not all(_KEY_PART.fullmatch(p) for p in parts):
                raise SceneError(self.source, dotted, f"not a scene key; {_KEY_FORMS}")
            *parents, last = parts
            for key in parents:
                name, _, index = key.partition("[")
                if not index:
                    if isinstance(table.get(key), list):
                        raise SceneError(self.source, dotted,
                                         f"{key} is an array of tables: index it, "
                                         f"{key}[0]; {_KEY_FORMS}")
                    if key in table and not isinstance(table[key], dict):
                        raise SceneError(self.source, dotted,
                                         f"{key} is a value, not a table; {_KEY_FORMS}")
                    table = table.setdefault(key, {})
                    continue
                entries = table.get(name)       # "branch[1]": entry 1 of an existing array
                i = int(index.rstrip("]"))
                if not isinstance(entries, list) or i >= len(entries):
                    have = len(entries) if isinstance(entries, list) else 0
                    raise SceneError(self.source, dotted, f"no entry {key} (the scene has "
                                                          f"{have} {name} tables)")
                table = entries[i]
            if value is None:
                table.pop(last, None)
            else:
                table[last] = value
        return scene_from_dict(data, self.source, self._base)

    _base: Path = field(repr=False, default=Path("."))

    @property
    def folder(self):
        """The folder the scene's file names are relative to (the scene file's)."""
        return self._base


_KEY_PART = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\[[0-9]+\])?")
_KEY_FORMS = ("accepted: 'section.key' (law.k, protocol.end), 'section.table.key' "
              "(protocol.oscillation.frequency), 'section.array[i].key' "
              "(law.branch[1].gamma, protocol.phase[0].duration) and 'section' (law, name)")


def load_scene(path):
    """Read and validate a scene file (TOML).  Raises SceneError with one clear line."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise SceneError(path, None, "no such scene file") from None
    except tomllib.TOMLDecodeError as exc:
        raise SceneError(path, None, f"not valid TOML ({exc})") from None
    scene = scene_from_dict(data, str(path), path.parent)
    if "name" not in data:
        scene.name = path.stem
    return scene


def scene_from_dict(data, source="<scene>", base=Path(".")):
    """Validate a scene given as a dictionary with the layout of the TOML file."""
    src = source
    for key in data:
        if key not in SECTIONS:
            raise SceneError(src, key, f"unknown section (allowed: {', '.join(SECTIONS)})")
    for key, allowed in SECTIONS.items():
        if allowed is None or key not in data:
            continue
        if not isinstance(data[key], dict):
            raise SceneError(src, key, "must be a table")
        for sub in data[key]:
            if sub not in allowed:
                raise SceneError(src, f"{key}.{sub}",
                                 f"unknown key (allowed: {', '.join(sorted(allowed))})")
    name = data.get("name", Path(str(source)).stem)
    if not isinstance(name, str) or not name:
        raise SceneError(src, "name", "must be a non-empty string")

    geometry = _geometry(data.get("geometry"), src, Path(base))
    if "law" not in data:
        raise SceneError(src, "law", "missing section")
    law_table, per_bar = regions.split_law_table(data["law"])
    law = law_from_table(law_table, src)
    bar_params = regions.bar_params(law_table, per_bar, law, geometry, src, Path(base))
    boundary = _boundary(data.get("boundary", {}), geometry, data["geometry"]["type"], src)
    units = read_units(data.get("units", {}), src)
    protocol = _protocol(data.get("protocol"), src, Path(base))
    output_times = _output_times(data.get("output", {}), protocol.end, src)
    cycles = _moduli_cycles(data.get("output", {}), src)
    fields_every = (_number(data["output"], "fields_every", src, "output", "positive")
                    if "fields_every" in data.get("output", {}) else None)
    solver = _solver(data.get("solver", {}), src)

    scene = Scene(name, src, geometry, law, boundary, protocol, output_times, solver,
                  copy.deepcopy(data))
    scene.moduli_cycles = cycles
    scene.checkpoint_every = _number(data.get("output", {}), "checkpoint_every", src,
                                     "output", "nonnegative", 60.0)
    scene.bar_params, scene.units, scene.fields_every = bar_params, units, fields_every
    scene.stress_scale = stress_scale(units, geometry, boundary, src)
    scene._base = Path(base)
    if "remodelling" in data:
        scene.remodelling = _remodelling(data["remodelling"], data["geometry"], geometry,
                                         src)
    if "initial" in data:
        scene.initial = _initial(data["initial"], geometry, law, Path(base), src, bar_params)
    check_held(scene)
    return scene


# -- sections ------------------------------------------------------------------------

def _number(table, key, src, prefix, rule="finite", default=None, integer=False):
    """table[key] checked by :func:`daetissue.options.number`, or ``default``."""
    if key not in table:
        if default is None:
            raise SceneError(src, f"{prefix}.{key}", "missing")
        return default
    return number(table[key], src, f"{prefix}.{key}", rule, integer)


def _geometry(table, src, base=Path(".")):
    if table is None:
        raise SceneError(src, "geometry", "missing section")
    kind = table.get("type")
    allowed = {"bar": {"type", "length"},
               "grid": {"type", "nx", "ny", "nz", "spacing", "spacing_z", "diagonals"},
               "points": {"type", "file", "filter", "columns", "scale", "isolated"},
               "labels": {"type", "file", "pixel_size", "connectivity", "filter",
                          "min_area", "isolated"},
               "synthetic": {"type", "cells", "shape", "packing", "seed", "jitter",
                             "spacing", "aspect", "filter"}}
    if not isinstance(kind, str) or kind not in allowed:     # [] or {} are unhashable
        raise SceneError(src, "geometry.type",
                         f"= {kind!r}: must be one of {', '.join(map(repr, allowed))}"
                         if kind is not None else f"missing (one of {', '.join(allowed)})")
    for key in table:
        if key not in allowed[kind]:
            raise SceneError(src, f"geometry.{key}", f"not used by geometry type {kind!r}")
    if kind == "bar":
        g = geo.bar(_number(table, "length", src, "geometry", "positive", 1.0))
    elif kind == "points":
        g = _points(table, src, base)
    elif kind == "labels":
        g = _labels(table, src, base)
    elif kind == "synthetic":
        from .synthetic import synthetic_geometry

        g = synthetic_geometry(table, src)
    else:
        nx = _number(table, "nx", src, "geometry", "positive", integer=True)
        ny = _number(table, "ny", src, "geometry", "positive", integer=True)
        nz = _number(table, "nz", src, "geometry", "positive", 1, integer=True)
        if nx < 2 or ny < 2:
            raise SceneError(src, "geometry.nx" if nx < 2 else "geometry.ny",
                             "a grid needs at least 2 nodes per side")
        spacing = _number(table, "spacing", src, "geometry", "positive", 1.0)
        if "spacing_z" in table and nz < 2:
            raise SceneError(src, "geometry.spacing_z", "used only with nz >= 2 layers")
        spacing_z = _number(table, "spacing_z", src, "geometry", "positive", spacing)
        diagonals = table.get("diagonals", "one")
        if diagonals not in ("one", "both", "none"):
            raise SceneError(src, "geometry.diagonals",
                             f"= {diagonals!r}: must be 'one', 'both' or 'none'")
        g = geo.grid(nx, ny, spacing, diagonals, nz, spacing_z)
    g.check(src)
    return g


def _file(table, src, base, what):
    """The path of ``geometry.file``, relative to the scene file."""
    name = table.get("file")
    if not isinstance(name, str) or not name:
        raise SceneError(src, "geometry.file", f"missing ({what})"
                         if name is None else f"= {name!r}: must be a file name")
    return Path(name) if Path(name).is_absolute() else Path(base) / name


def _remodelling(table, geometry_table, geometry, src):
    """``[remodelling]``: on 2D geometries made of a filtered Delaunay triangulation
    (points, synthetic, labels with connectivity = "delaunay") only."""
    kind = geometry_table["type"]
    if kind not in DELAUNAY_TYPES or geometry_table.get("connectivity",
                                                        "delaunay") != "delaunay":
        what = (f"type = {kind!r}" if kind not in DELAUNAY_TYPES
                else "connectivity = 'contacts'")
        raise SceneError(src, "remodelling", f"needs a 2D geometry of cell centres "
                                             f"(type = 'points', 'synthetic', or 'labels' "
                                             f"with connectivity = 'delaunay'); this "
                                             f"scene's geometry has {what}")
    if geometry.dim != 2:
        raise SceneError(src, "remodelling", f"is 2D only; this scene's cell centres "
                                             f"are {geometry.dim}D")
    boundary = table.get("boundary", True)
    if not isinstance(boundary, bool):
        raise SceneError(src, "remodelling.boundary", f"= {boundary!r}: must be true "
                                                      f"or false")
    transfer = table.get("transfer", "tensor")
    if not isinstance(transfer, str) or transfer not in TRANSFERS:
        raise SceneError(src, "remodelling.transfer",
                         f"= {transfer!r}: must be 'tensor' (new bars' states from nodal "
                         f"tensors (3.26)-(3.28), the only transfer now)")
    tol = float(geometry_table.get("filter", default_filter(2)))
    return Remodelling(boundary, transfer, tol)


def _points(table, src, base):
    """``type = "points"``: cell centres from a CSV, plain (x,y[,z]) or mapped by
    ``columns`` (then with an optional label column), times ``scale``."""
    from .points import points_geometry, read_columns, read_points

    path = _file(table, src, base, "a CSV of cell centres x,y[,z]")
    labels = None
    if "columns" in table:
        P, labels, lines = read_columns(path, table["columns"], src)
    else:
        P, lines = read_points(path, src, "geometry.file")
    P = P * _number(table, "scale", src, "geometry", "positive", 1.0)
    tol = _number(table, "filter", src, "geometry", "unit") if "filter" in table else None
    isolated = choice(table.get("isolated", "drop" if "columns" in table else "error"),
                      ISOLATED, src, "geometry.isolated")
    return points_geometry(P, tol, src, "geometry.file", lines, "geometry.filter",
                           isolated, labels)


def _labels(table, src, base):
    """``type = "labels"``: one node per label of a segmentation (scene/labels.py)."""
    from .labels import CONNECTIVITY, labels_geometry, read_label_image

    path = _file(table, src, base, "an integer label image, .tif or .npy")
    size = _number(table, "pixel_size", src, "geometry", "positive", 1.0)
    connectivity = choice(table.get("connectivity", "delaunay"), CONNECTIVITY, src,
                          "geometry.connectivity")
    if connectivity == "contacts" and "filter" in table:
        raise SceneError(src, "geometry.filter", "used only with connectivity = "
                                                 "'delaunay'")
    tol = _number(table, "filter", src, "geometry", "unit") if "filter" in table else None
    min_area = _number(table, "min_area", src, "geometry", "nonnegative", 0.0)
    isolated = choice(table.get("isolated", "drop"), ISOLATED, src, "geometry.isolated")
    image = read_label_image(path, src, "geometry.file")
    return labels_geometry(image, size, connectivity, tol, min_area, isolated, src,
                           "geometry.file")


def _node_set(value, geometry, src, key, tol=None):
    """Node ids from a side name (within ``tol`` of that side of the bounding box), a
    predicate table such as ``{ y_below = 0.5 }``, or a list of node ids."""
    if isinstance(value, str):
        if value not in geo.SIDES:
            raise SceneError(src, key, f"= {value!r}: not a side "
                                       f"(one of {', '.join(geo.SIDES)}) nor a list of node ids")
        if geo.SIDES[value][0] >= geometry.dim:
            raise SceneError(src, key, f"= {value!r}: the geometry is {geometry.dim}D "
                                       f"(no z side)")
        nodes = geo.side_nodes(geometry, value, tol)
    elif isinstance(value, dict):
        if not value:
            raise SceneError(src, key, "an empty predicate table; give one or more of "
                                       f"{', '.join(geo.PREDICATES)}")
        for sub, bound in value.items():
            if sub not in geo.PREDICATES:
                raise SceneError(src, f"{key}.{sub}", "unknown predicate (allowed: "
                                                      f"{', '.join(geo.PREDICATES)})")
            if geo.PREDICATES[sub][0] >= geometry.dim:
                raise SceneError(src, f"{key}.{sub}", f"the geometry is {geometry.dim}D "
                                                      f"(no z coordinate)")
            if (isinstance(bound, bool) or not isinstance(bound, (int, float))
                    or not math.isfinite(bound)):
                raise SceneError(src, f"{key}.{sub}", f"must be a finite number, got "
                                                      f"{bound!r}")
        nodes = geo.predicate_nodes(geometry, value)
    elif isinstance(value, list):
        if not all(isinstance(v, int) and not isinstance(v, bool) for v in value):
            raise SceneError(src, key, "node ids must be integers")
        nodes = np.array(value, dtype=np.int64)
        bad = nodes[(nodes < 0) | (nodes >= geometry.n_nodes)]
        if bad.size:
            raise SceneError(src, key, f"node {bad[0]} does not exist "
                                       f"(the geometry has nodes 0..{geometry.n_nodes - 1})")
    else:
        raise SceneError(src, key, "must be a side name, a predicate table such as "
                                   "{ y_below = 0.5 } or a list of node ids")
    nodes = np.unique(nodes)
    if nodes.size == 0:
        raise SceneError(src, key, "selects no node")
    return nodes


def _boundary(table, geometry, kind, src):
    defaults = {"bar": ([0], [1], "x")}.get(kind, ("bottom", "top", "y"))
    irregular = kind in ("points", "labels", "synthetic")
    # sides of an irregular tissue are bands half a mean bar length deep; a lattice's
    # sides are its exact outer rows
    tol = _number(table, "tolerance", src, "boundary", "positive",
                  0.5 * geo.mean_bar_length(geometry) if irregular else 0.0)
    tol = tol or None
    fixed = _node_set(table.get("fixed", defaults[0]), geometry, src, "boundary.fixed", tol)
    driven = _node_set(table.get("driven", defaults[1]), geometry, src, "boundary.driven",
                       tol)
    both = np.intersect1d(fixed, driven)
    if both.size:
        raise SceneError(src, "boundary", f"fixed and driven sets share node"
                                          f"{'s' if both.size > 1 else ''} "
                                          f"{', '.join(map(str, both[:5]))}")
    direction = table.get("direction", defaults[2])
    if (not isinstance(direction, str) or direction not in geo.AXES    # [] is unhashable
            or geo.AXES[direction] >= geometry.dim):
        raise SceneError(src, "boundary.direction",
                         f"= {direction!r}: must be one of "
                         f"{', '.join(list(geo.AXES)[:geometry.dim])}")
    axis = geo.AXES[direction]
    X = geometry.X[:, axis]
    H = X[driven].mean() - X[fixed].mean()
    scale = max(np.ptp(geometry.X, axis=0).max(), 1e-300)
    if abs(H) <= 1e-12 * scale:
        raise SceneError(src, "boundary", f"fixed and driven sets are at the same "
                                          f"{direction}: the stretch height H is zero")
    return Boundary(fixed, driven, axis, abs(H), float(np.sign(H)))


TRACE_KEYS = ("columns", "scale", "breakpoints", "kink")


def _protocol(table, src, base=Path(".")):
    if table is None:
        raise SceneError(src, "protocol", "missing section")
    forms = ("strain", "force", "phase", "strain_file", "force_file")
    tables = [k for k in forms if k in table]
    if len(tables) != 1:
        raise SceneError(src, "protocol",
                         "give exactly one of 'strain' (a table), 'force' (a table), "
                         "[[protocol.phase]] tables, 'strain_file' or 'force_file' (a "
                         "measured trace)" + (f"; found {', '.join(tables)}"
                                               if tables else ""))
    if not tables[0].endswith("_file"):
        for k in TRACE_KEYS:
            if k in table:
                raise SceneError(src, f"protocol.{k}", "used only with strain_file or "
                                                       "force_file")
    if tables[0] == "phase":
        return _phases(table, src)
    control = tables[0].removesuffix("_file")
    if tables[0].endswith("_file"):
        knots, key = _trace(table, tables[0], src, base), f"protocol.{tables[0]}"
    else:
        key = f"protocol.{control}"
        knots = table[control]
        if (not isinstance(knots, list) or not knots
                or not all(isinstance(k, list) and len(k) == 2 for k in knots)):
            raise SceneError(src, key, f"must be a list of [time, {control}] pairs")
        for i, k in enumerate(knots):
            for v in k:
                if (isinstance(v, bool) or not isinstance(v, (int, float))
                        or not math.isfinite(v)):
                    raise SceneError(src, f"{key}[{i}]",
                                     f"= {k}: time and {control} must be finite numbers")
    knots = np.array(knots, dtype=float)
    if knots[0, 0] != 0:
        raise SceneError(src, f"{key}[0]",
                         f"starts at t = {knots[0, 0]:g}: the first knot must be at t = 0")
    steps = np.diff(knots[:, 0])
    if np.any(steps <= 0):
        i = int(np.argmax(steps <= 0)) + 1
        raise SceneError(src, f"{key}[{i}]",
                         f"knot times must increase (t = {knots[i, 0]:g} after "
                         f"t = {knots[i - 1, 0]:g})")
    if control == "strain" and np.any(knots[:, 1] <= -1):
        i = int(np.argmax(knots[:, 1] <= -1))
        raise SceneError(src, f"{key}[{i}]",
                         f"strain {knots[i, 1]:g} <= -1 would invert the driven boundary")
    last = knots[-1, 0]
    end = _number(table, "end", src, "protocol", "finite", last)
    if end < last:
        raise SceneError(src, "protocol.end", f"= {end:g} is before the last knot "
                                              f"(t = {last:g})")
    if end <= 0:
        raise SceneError(src, "protocol.end", f"= {end:g}: the protocol must last some time")
    osc = None
    if "oscillation" in table:
        o = _table(table["oscillation"], OSCILLATION_KEYS, src, "protocol.oscillation")
        pre = "protocol.oscillation"
        osc = (_number(o, "amplitude", src, pre, "finite"),
               _number(o, "frequency", src, pre, "positive"),
               _number(o, "start", src, pre, "nonnegative", 0.0),
               _number(o, "end", src, pre, "finite", end))
        if osc[3] <= osc[2]:
            raise SceneError(src, f"{pre}.end", f"= {osc[3]:g} is not after its start "
                                                f"(t = {osc[2]:g})")
        if osc[3] > end:
            raise SceneError(src, f"{pre}.end", f"= {osc[3]:g} is after protocol.end "
                                                f"= {end:g}")
    probe = table.get("probe", "signal")
    if probe not in PROBES:
        raise SceneError(src, "protocol.probe", f"= {probe!r}: must be 'signal' (integrate "
                                                f"the oscillation) or 'linear'")
    if probe == "linear" and (osc is None or control != "strain"):
        raise SceneError(src, "protocol.probe", "'linear' needs a strain protocol with an "
                                                "oscillation (its frequency and window)")
    # with the linear probe the oscillation is not integrated: the run follows the
    # stretch alone and the moduli come from the linearised DAE at the output times
    phases = protocol.from_table(knots, end, control, None if probe == "linear" else osc)
    return Protocol(phases, end, osc, probe)


def _trace(table, which, src, base):
    """The knots (time, value) of a measured trace: its breakpoints (scene/traces.py)."""
    key = f"protocol.{which}"
    name = table[which]
    if not isinstance(name, str) or not name:
        raise SceneError(src, key, f"= {name!r}: must be a file name")
    path = Path(name) if Path(name).is_absolute() else Path(base) / name
    scale = _number(table, "scale", src, "protocol", "finite", 1.0)
    t, v, lines = traces.read_trace(path, table.get("columns"), scale, src, key)
    how = choice(table.get("breakpoints", "kinks"), traces.BREAKPOINTS, src,
                 "protocol.breakpoints")
    if how == "all" and "kink" in table:
        raise SceneError(src, "protocol.kink", "used only with breakpoints = 'kinks'")
    kink = _number(table, "kink", src, "protocol", "nonnegative", traces.DEFAULT_KINK)
    if which == "strain_file" and np.any(v <= -1):
        i = int(np.argmax(v <= -1))
        raise SceneError(src, key, f"{path.name}, line {lines[i]}: strain {v[i]:g} <= -1 "
                                   f"would invert the driven boundary")
    keep = traces.breakpoints(t, v, kink) if how == "kinks" else slice(None)
    return np.column_stack([t[keep], v[keep]])


def _table(value, allowed, src, key):
    if not isinstance(value, dict):
        raise SceneError(src, key, "must be a table")
    for sub in value:
        if sub not in allowed:
            raise SceneError(src, f"{key}.{sub}",
                             f"unknown key (allowed: {', '.join(sorted(allowed))})")
    return value


def _phases(table, src):
    """[[protocol.phase]] tables -> Phases (see daetissue/protocol.py)."""
    if "oscillation" in table or "probe" in table:
        key = "protocol.oscillation" if "oscillation" in table else "protocol.probe"
        raise SceneError(src, key, "with phases, give each phase its own oscillation = "
                                   "{amplitude, frequency} (the linear probe needs a table)")
    raw = table["phase"]
    if not isinstance(raw, list) or not raw:
        raise SceneError(src, "protocol.phase", "must be a non-empty array of tables "
                                                "([[protocol.phase]])")
    phases, total, open_ended = [], 0.0, False
    for i, p in enumerate(raw):
        key = f"protocol.phase[{i}]"
        p = _table(p, PHASE_KEYS, src, key)
        control = p.get("control", "strain")
        if control not in ("strain", "force"):
            raise SceneError(src, f"{key}.control", f"= {control!r}: must be 'strain' or "
                                                     f"'force'")
        phase = protocol.Phase(i, control)
        if "value" in p:
            phase.value = _number(p, "value", src, key)
            if control == "strain" and phase.value <= -1:
                raise SceneError(src, f"{key}.value", f"= {phase.value:g}: a strain <= -1 "
                                                      f"would invert the driven boundary")
        if "rate" in p and "target" in p:
            raise SceneError(src, key, "give either a rate or a target, not both")
        phase.rate = _number(p, "rate", src, key, "finite", 0.0)
        if "duration" in p:
            phase.duration = _number(p, "duration", src, key, "positive")
            total += phase.duration
        if "target" in p:
            phase.target = _number(p, "target", src, key)
            if phase.duration is None:
                raise SceneError(src, f"{key}.target", "a ramp to a target needs a duration")
        if "until" in p:
            phase.until = _condition(p["until"], src, f"{key}.until")
            _check_reachable(phase, src, key)
        if phase.duration is None and phase.until is None:
            raise SceneError(src, key, "a phase needs a duration or an end condition "
                                       "(until = { force_below = ... })")
        open_ended |= phase.duration is None
        if "oscillation" in p:
            o = _table(p["oscillation"], {"amplitude", "frequency"}, src,
                       f"{key}.oscillation")
            phase.amplitude = _number(o, "amplitude", src, f"{key}.oscillation")
            phase.frequency = _number(o, "frequency", src, f"{key}.oscillation", "positive")
        phases.append(phase)
    if open_ended and "end" not in table:
        raise SceneError(src, "protocol.end", "missing: a phase that ends only on a "
                                              "condition needs the latest time the run "
                                              "may reach")
    end = _number(table, "end", src, "protocol", "positive", total)
    return Protocol(phases, end)


def _condition(value, src, key):
    value = _table(value, CONDITION_KEYS | {"relative"}, src, key)
    which = [k for k in CONDITION_KEYS if k in value]
    if len(which) != 1:
        raise SceneError(src, key, f"give exactly one of {', '.join(sorted(CONDITION_KEYS))}")
    quantity, sense = which[0].split("_")
    relative = value.get("relative", False)
    if not isinstance(relative, bool):
        raise SceneError(src, f"{key}.relative", "must be true or false")
    threshold = _number(value, which[0], src, key)
    return protocol.Condition(quantity, sense, threshold, relative)


def _check_reachable(phase, src, key):
    """A condition on the controlled quantity itself must be reachable by its ramp."""
    cond = phase.until
    if cond.quantity != phase.control or phase.amplitude or phase.target is not None:
        return
    wrong = (cond.sense == "above" and phase.rate <= 0) or \
            (cond.sense == "below" and phase.rate >= 0)
    if wrong and not cond.relative:
        direction = "rises" if cond.sense == "above" else "falls"
        raise SceneError(src, f"{key}.until",
                         f"{cond.describe()} can never be met: the {phase.control} is "
                         f"prescribed with rate {phase.rate:g}, so it never {direction}; "
                         f"the target has the wrong sign for the control")


def _initial(value, geometry, law, base, src, bar_params=None):
    """The last state of an earlier run (prestress, as for the thesis's Fig. 4.10).

    From a remodelling run (its fields.npz has ``alive``, issue 13) the bars alive at
    its last output become the start connectivity: ``geometry.bars`` is replaced by
    them (in the order of the file's ``bars``) and ``geometry.simplices`` by the
    triangles they make (:func:`_triangles_of`); their states are those of that output.
    """
    if not isinstance(value, str):
        raise SceneError(src, "initial", "must be the path of a run's fields.npz")
    path = Path(value) if Path(value).is_absolute() else base / value
    try:
        with np.load(path) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except FileNotFoundError:
        raise SceneError(src, "initial", f"= {value!r}: no such file") from None
    except (OSError, ValueError) as exc:
        raise SceneError(src, "initial", f"= {value!r}: not a fields.npz ({exc})") from None
    for key in ("x", "bars"):
        if key not in arrays:
            raise SceneError(src, "initial", f"{value!r} has no array {key!r}")
    x, bars = arrays["x"], arrays["bars"]
    if x.ndim != 3 or x.shape[1:] != geometry.X.shape or x.shape[0] == 0:
        raise SceneError(src, "initial", f"{value!r} holds {x.shape[1]} nodes in "
                                         f"{x.shape[2]}D; the geometry has "
                                         f"{geometry.n_nodes} nodes in {geometry.dim}D"
                         if x.ndim == 3 else f"{value!r}: x is not (times, nodes, dim)")
    alive = _alive_at_end(arrays, value, src) if "alive" in arrays else None
    if alive is None and (bars.shape != geometry.bars.shape or
                          np.any(bars != geometry.bars)):
        raise SceneError(src, "initial", f"{value!r} has other bars than the geometry "
                                         f"({bars.shape[0]} against {geometry.n_bars})")
    out = {"x": x[-1].astype(float), "source": str(path)}
    for name in law.states:
        if name not in arrays:
            raise SceneError(src, "initial", f"{value!r} has no state {name!r} (the "
                                             f"{law.kind} law needs "
                                             f"{', '.join(law.states)})")
        out[name] = arrays[name][-1].astype(float)
        if alive is not None:
            out[name] = out[name][alive]
    if not all(np.all(np.isfinite(v)) for k, v in out.items() if k != "source"):
        raise SceneError(src, "initial", f"{value!r} holds non-finite values")
    if alive is not None:
        start = bars[alive].astype(np.int64)
        if bar_params is not None and not np.array_equal(start, geometry.bars):
            raise SceneError(src, "initial", f"{value!r} is a remodelling run whose "
                                             f"bars changed: per-bar parameters "
                                             f"([[law.region]], law.bar_parameters) "
                                             f"cannot follow them")
        geometry.bars = start
        if geometry.simplices is not None:
            geometry.simplices = _triangles_of(out["x"], start)
    return out


def _alive_at_end(arrays, value, src):
    """The bars alive at the last output of a remodelling run's fields.npz, checked:
    ``alive`` (times x bars) of 0/1, and ``bars`` node pairs of the geometry's nodes."""
    alive, bars, x = np.asarray(arrays["alive"]), arrays["bars"], arrays["x"]
    if alive.shape != (x.shape[0], len(bars)) or not np.isin(alive, (0, 1)).all():
        raise SceneError(src, "initial", f"{value!r}: alive must be (times, bars) = "
                                         f"({x.shape[0]}, {len(bars)}) booleans, not "
                                         f"{alive.dtype} {alive.shape}")
    if bars.ndim != 2 or bars.shape[1] != 2 or not np.issubdtype(bars.dtype, np.integer) \
            or (bars < 0).any() or (bars >= x.shape[1]).any():
        raise SceneError(src, "initial", f"{value!r}: bars must be pairs of node ids "
                                         f"0..{x.shape[1] - 1}")
    last = alive[-1].astype(bool)
    if not last.any():
        raise SceneError(src, "initial", f"{value!r}: no bar is alive at its last output")
    return last


def _triangles_of(x, bars):
    """(t, 3) triangles of the network ``bars`` at positions x: the Delaunay triangles
    of x whose three edges are bars (each output of a remodelling run is its filtered
    Delaunay triangulation, so these are its kept triangles)."""
    from scipy.spatial import Delaunay, QhullError
    n = len(x)
    try:
        tri = Delaunay(x).simplices
    except (QhullError, ValueError):
        return np.zeros((0, x.shape[1] + 1), np.int64)
    key = lambda a, b: np.minimum(a, b) * n + np.maximum(a, b)
    have = np.unique(key(bars[:, 0], bars[:, 1]))
    edges = [(i, j) for i in range(tri.shape[1]) for j in range(i + 1, tri.shape[1])]
    keep = np.all([np.isin(key(tri[:, i], tri[:, j]), have) for i, j in edges], axis=0)
    return tri[keep].astype(np.int64)


def _moduli_cycles(table, src):
    return _number(table, "moduli_cycles", src, "output", "positive", 1.0)


def _output_times(table, end, src):
    if "every" in table and "times" in table:
        raise SceneError(src, "output", "give either 'every' or 'times', not both")
    if "times" in table:
        times = table["times"]
        if not isinstance(times, list) or not all(
                isinstance(t, (int, float)) and not isinstance(t, bool) and math.isfinite(t)
                for t in times):
            raise SceneError(src, "output.times", "must be a list of finite numbers")
        times = np.asarray(times, float)
        outside = times[(times < 0) | (times > end)]
        if outside.size:
            raise SceneError(src, "output.times", f"t = {outside[0]:g} lies outside "
                                                  f"[0, {end:g}]")
    else:
        every = _number(table, "every", src, "output", "positive", end / 100)
        n = math.floor(end / every + 1e-9)
        if n >= MAX_OUTPUT_TIMES:          # numpy could not even allocate some of them
            raise SceneError(src, "output.every", f"= {every:g} gives {n + 1:.3g} output "
                                                  f"times over [0, {end:g}] (at most "
                                                  f"{MAX_OUTPUT_TIMES:.0e})")
        times = every * np.arange(n + 1)
    # a multiple of `every` that rounds to just past (or before) the end is the end
    times = times[np.abs(times - end) > 1e-9 * max(end, 1.0)]
    return np.unique(np.concatenate([[0.0], times[(times >= 0) & (times < end)], [end]]))


def _solver(table, src):
    out = dict(SOLVER_DEFAULTS)
    for key, value in table.items():
        if key in ("method", "linear_solver", "switching", "engine"):
            allowed = {"method": METHODS, "linear_solver": LINEAR_SOLVERS,
                       "switching": SWITCHING, "engine": ENGINES}[key]
            out[key] = choice(value, allowed, src, f"solver.{key}")
        elif key == "theta":
            out[key] = _number(table, key, src, "solver", "unit")
        elif key in ("max_steps", "newton_maxiter"):
            out[key] = _number(table, key, src, "solver", "positive", integer=True)
        else:
            out[key] = _number(table, key, src, "solver", "positive")
    return out
