"""A run as one labelled :class:`xarray.Dataset`, and its netCDF file.

Variables and dimensions (:func:`to_xarray`):

* over ``time`` (s): ``strain`` (1), ``force`` and ``force_fixed`` (force units),
  ``stress`` (stress units, with ``[units]`` and a thickness) and the mean over the
  bars of every state (``mean_L``, ``mean_P``, ...), as in ``series.csv``;
* the fields, over ``time`` when they are recorded at the series' times (else over
  their own ``field_time``: ``[output] fields_every``): ``x`` over (time, ``node``,
  ``dim``) in length units, and every per-bar array of ``fields.npz`` over (time,
  ``bar``); ``X`` (node, dim) is the reference configuration and ``bars`` (bar,
  ``end``) the node pairs;
* a remodelling run (issue 13) adds ``alive`` over (time, ``bar``) as bytes, 1 where
  the bar exists at that time and 0 where not (netCDF-3 has no booleans: read it with
  ``ds.alive.astype(bool)``); ``bar`` then runs over every bar that existed, and the
  per-bar arrays are NaN where a bar did not exist.  A run without remodelling has
  no ``alive``;
* the moduli of an oscillating protocol over ``moduli_time`` (s): ``G_storage``,
  ``G_loss`` (force units per unit strain), ``delta`` (rad), ``G_storage_n`` (1), and
  ``E_storage``, ``E_loss`` (stress units) when ``moduli.csv`` has them.

Attributes: the ``units`` of length, force, stress and time (``summary.json``'s
``units``, the scene's ``[units]``, where stated, else "length units" / "force units" /
"stress units" / "s"), ``scene`` (the resolved scene: ``RUN/scene.toml``'s text when
there is one, else the scene's table as JSON, with ``scene_format`` saying which), the
run's ``summary`` (JSON) and the package ``versions`` (``summary.json``'s when the run
wrote them, else this environment's; with Python's and xarray's).  netCDF-3 names must
start with a letter: a branch's ``0_L`` is stored as ``branch0_L`` with its own name in
the variable's ``name`` attribute.
"""

from importlib import metadata
import json
from pathlib import Path
import sys

import numpy as np

from ..errors import DaetissueError
from . import rundir
from .rundir import load_run

UNNAMED = {"length": "length units", "force": "force units", "stress": "stress units",
           "time": "s"}


def units_of(summary: dict) -> dict:
    """The names of the units of length, force, stress and time of a run:
    ``summary.json``'s ``units`` (the scene's ``[units]``; one string is the length's)
    where stated, else "length units", "force units", "stress units", "s"."""
    given = summary.get("units") if isinstance(summary, dict) else None
    if isinstance(given, str):
        given = {"length": given}
    given = given if isinstance(given, dict) else {}
    return {k: str(given.get(k) or unnamed) for k, unnamed in UNNAMED.items()}


def package_versions(run_versions: dict | None = None) -> dict:
    """The versions of a run's packages (``run_versions``, as ``summary.json`` keeps
    them, else :func:`daetissue.results.rundir.package_versions` now), with Python's
    and xarray's; "absent" for a package not installed."""
    out = {"python": sys.version.split()[0], **(run_versions or rundir.package_versions())}
    try:
        out.setdefault("xarray", metadata.version("xarray"))
    except metadata.PackageNotFoundError:
        out.setdefault("xarray", None)
    return {k: "absent" if v is None else str(v) for k, v in out.items()}


def _name(key: str) -> str:
    """A netCDF-3 name: letters, digits and underscores, starting with a letter."""
    safe = key.replace("/", "_over_")
    return f"branch{safe}" if safe[:1].isdigit() else safe


def read_moduli(path: Path) -> dict | None:
    """``moduli.csv`` of a run directory as a dict of columns (None if absent or
    empty)."""
    csv = Path(path) / rundir.MODULI
    if not csv.exists():
        return None
    lines = csv.read_text().splitlines()
    if len(lines) < 2:
        return None
    table = np.loadtxt(lines[1:], delimiter=",", ndmin=2)
    return {n: table[:, c] for c, n in enumerate(lines[0].split(","))}


def _from_run(path: Path) -> dict:
    run = load_run(path)
    if not run.series:
        raise DaetissueError(f"{run.path}: no series.csv")
    scene = run.path / rundir.SCENE
    series = {k: v for k, v in run.series.items() if k != "t"}
    return {"t": run.series["t"], "series": series,
            "field_t": run.t, "x": run.x, "X": run.X, "bars": run.bars,
            "per_bar": run.arrays, "alive": run.alive, "moduli": read_moduli(run.path),
            "summary": run.summary,
            "scene": (scene.read_text(), "toml") if scene.exists() else None,
            "source": str(run.path)}


def _from_result(result, scene=None) -> dict:
    series = {"strain": result.strain, "force": result.force,
              "force_fixed": result.force_fixed}
    with np.errstate(all="ignore"):
        series.update({f"mean_{k}": np.nanmean(v, axis=1) if np.size(v) else
                       np.full(len(result.t), np.nan) for k, v in result.states.items()})
    text = None
    if scene is not None:
        text = (json.dumps(scene.raw, default=str), "json")
    return {"t": result.t, "series": series, "field_t": result.fields_t, "x": result.x,
            "X": getattr(result, "X", None), "bars": result.bars,
            "per_bar": {**result.states, **result.fields},
            "alive": getattr(result, "alive", None), "moduli": result.moduli,
            "summary": result.summary(), "scene": text, "source": "<result>"}


def to_xarray(result_or_run, scene=None) -> "xarray.Dataset":
    """The run as an :class:`xarray.Dataset` (see the module's description).

    Parameters
    ----------
    result_or_run : Result or path-like
        A :class:`~daetissue.results.result.Result` of ``simulate``, or a run
        directory written by ``daetissue run``.
    scene : Scene, optional
        The scene of a Result, stored (as JSON) in the ``scene`` attribute.

    Returns
    -------
    xarray.Dataset
    """
    import xarray as xr

    d = (_from_run(Path(result_or_run)) if isinstance(result_or_run, (str, Path))
         else _from_result(result_or_run, scene))
    units = units_of(d["summary"])
    t, ft = np.asarray(d["t"], float), np.asarray(d["field_t"], float)
    field_time = "time" if ft.shape == t.shape and np.array_equal(ft, t) else "field_time"
    x = np.asarray(d["x"], float)
    dims = ["x", "y", "z"][:x.shape[2]]
    coords = {"time": ("time", t, {"units": "s", "long_name": "time"}),
              "node": np.arange(x.shape[1]), "bar": np.arange(len(d["bars"])),
              "dim": dims, "end": [0, 1]}
    if field_time != "time":
        coords["field_time"] = ("field_time", ft, {"units": "s"})
    data = {}
    for key, v in d["series"].items():
        unit = ("1" if key == "strain" else units["force"] if key.startswith("force")
                else units["stress"] if key == "stress" else "")
        data[_name(key)] = ("time", np.asarray(v, float), {"units": unit, "name": key})
    data["x"] = ((field_time, "node", "dim"), x,
                 {"units": units["length"], "long_name": "node positions"})
    if d["X"] is not None:
        data["X"] = (("node", "dim"), np.asarray(d["X"], float),
                     {"units": units["length"], "long_name": "reference positions"})
    data["bars"] = (("bar", "end"), np.asarray(d["bars"], np.int32),
                    {"long_name": "node ids of each bar"})
    for key, v in d["per_bar"].items():
        data[_name(key)] = ((field_time, "bar"), np.asarray(v, float), {"name": key})
    if d["alive"] is not None:
        data["alive"] = ((field_time, "bar"), np.asarray(d["alive"], bool).astype(np.int8),
                         {"long_name": "whether the bar exists (remodelling)",
                          "flag_values": np.array([0, 1], np.int8),
                          "flag_meanings": "absent exists"})
    m = d["moduli"]
    if m is not None and len(m.get("t", ())):
        coords["moduli_time"] = ("moduli_time", np.asarray(m["t"], float), {"units": "s"})
        for key, unit in (("G_storage", f"{units['force']} per unit strain"),
                          ("G_loss", f"{units['force']} per unit strain"),
                          ("delta", "rad"), ("G_storage_n", "1"),
                          ("E_storage", units["stress"]), ("E_loss", units["stress"])):
            if key in m:
                data[key] = ("moduli_time", np.asarray(m[key], float), {"units": unit})
    versions = package_versions(d["summary"].get("versions"))
    attrs = {"title": f"daetissue run {d['source']}",
             **{f"units_{k}": v for k, v in units.items()},
             "summary": json.dumps(d["summary"], default=str),
             "versions": json.dumps(versions),
             **{f"version_{k.replace('-', '_')}": v for k, v in versions.items()}}
    if d["scene"] is not None:
        attrs["scene"], attrs["scene_format"] = d["scene"]
    return xr.Dataset(data, coords=coords, attrs=attrs)


def write_netcdf(ds: "xarray.Dataset", path: Path) -> Path:
    """Write ``ds`` to a netCDF-3 file with xarray's scipy engine (no netCDF4 library
    needed).

    Parameters
    ----------
    ds : xarray.Dataset
        What :func:`to_xarray` gives.
    path : Path
        The file; its directory is created.

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    ds.to_netcdf(path, engine="scipy")
    return path
