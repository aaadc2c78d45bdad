"""Heterogeneous tissues: law parameters per bar (``[[law.region]]``, ``law.bar_parameters``).

The ``[law]`` table gives every bar its parameters; then

* each ``[[law.region]]`` table, in order, gives the bars whose midpoint satisfies its
  ``where`` predicate (``x_below``, ``y_above``, ... as for boundary sets: coordinate
  <= / >= value, all keys must hold) the parameters it names -- a later region
  overrides an earlier one where they overlap;
* or ``bar_parameters = "params.csv"`` (relative to the scene file) gives one row per
  bar, in bar order, with a header naming the parameters it sets (the others keep the
  law's values).

The result is ``Scene.bar_params``: an (n_bars, n_params) float array in
``law.param_names`` order (None for a homogeneous tissue).  Parameters are named as in
``law.param_names``: ``k``, ``gamma0``; for a generalized law ``k_spring``, ``"0.k"``,
``"1.gamma"`` (quoted TOML keys).  Every value obeys the law's rules (a region's values
are checked by building the law with them).
"""

import copy
from pathlib import Path

import numpy as np

from ..errors import SceneError
from ..options import is_number
from ..model.laws import law_from_table
from . import geometry as geo
from .points import read_csv

KEYS = ("region", "bar_parameters")


def split_law_table(table: dict) -> tuple[dict, dict]:
    """The ``[law]`` table without the per-bar keys, and those keys."""
    if not isinstance(table, dict):
        return table, {}
    law = {k: v for k, v in table.items() if k not in KEYS}
    return law, {k: table[k] for k in KEYS if k in table}


def _with_values(table, values):
    """A copy of a law table with ``values`` (param_names spelling) written in."""
    out = copy.deepcopy(table)
    for name, value in values.items():
        branch, dot, sub = name.partition(".")
        if dot and branch.isdigit():
            out["branch"][int(branch)][sub] = value
        else:
            out[name] = value
    return out


def midpoints(geometry) -> np.ndarray:
    """Reference midpoints of the bars, (n_bars, dim), in length units."""
    return 0.5 * (geometry.X[geometry.bars[:, 0]] + geometry.X[geometry.bars[:, 1]])


def bar_params(table: dict, extra: dict, law, geometry, source: str = "<scene>",
               base: Path = Path(".")) -> np.ndarray | None:
    """The per-bar parameter array of a scene (module doc), or None.

    Parameters
    ----------
    table : dict
        The ``[law]`` table without ``region`` and ``bar_parameters``.
    extra : dict
        Those keys, as :func:`split_law_table` returns them.
    law : Law
        The law built from ``table``.
    geometry : Geometry
        Bars and reference positions.
    source, base : str, Path
        The scene file (for messages) and its directory (for ``bar_parameters``).

    Returns
    -------
    (n_bars, n_params) array or None
        Columns in ``law.param_names`` order.
    """
    if not extra:
        return None
    if "region" in extra and "bar_parameters" in extra:
        raise SceneError(source, "law", "give either [[law.region]] tables or "
                                        "law.bar_parameters, not both")
    names = law.param_names
    params = np.tile(law.param_values, (geometry.n_bars, 1))
    if "bar_parameters" in extra:
        return _from_file(extra["bar_parameters"], law, params, geometry, source, base)
    regions = extra["region"]
    if not isinstance(regions, list) or not regions or not all(
            isinstance(r, dict) for r in regions):
        raise SceneError(source, "law.region", "must be an array of tables "
                                               "([[law.region]])")
    mid = midpoints(geometry)
    for i, region in enumerate(regions):
        key = f"law.region[{i}]"
        where = region.get("where")
        if not isinstance(where, dict) or not where:
            raise SceneError(source, f"{key}.where",
                             "missing: a predicate table such as { x_below = 40.0 } "
                             f"(keys {', '.join(geo.PREDICATES)})" if where is None else
                             "must be a predicate table such as { x_below = 40.0 }")
        for sub, bound in where.items():
            if sub not in geo.PREDICATES:
                raise SceneError(source, f"{key}.where.{sub}",
                                 f"unknown predicate (allowed: {', '.join(geo.PREDICATES)})")
            if geo.PREDICATES[sub][0] >= geometry.dim:
                raise SceneError(source, f"{key}.where.{sub}",
                                 f"the geometry is {geometry.dim}D (no z coordinate)")
            if (isinstance(bound, bool) or not isinstance(bound, (int, float))
                    or not np.isfinite(bound)):
                raise SceneError(source, f"{key}.where.{sub}",
                                 f"must be a finite number, got {bound!r}")
        values = {k: v for k, v in region.items() if k != "where"}
        if not values:
            raise SceneError(source, key, f"sets no parameter (give some of "
                                          f"{', '.join(names)})")
        for name in values:
            if name not in names:
                raise SceneError(source, f"{key}.{name}",
                                 f"not a parameter of this {law.kind} law (its parameters: "
                                 f"{', '.join(names)})")
        # the law's own checks, on the law with the region's values, name the key
        local = law_from_table(_with_values(table, values), source, key)
        selected = np.ones(geometry.n_bars, bool)
        for sub, bound in where.items():
            axis, which = geo.PREDICATES[sub]
            c = mid[:, axis]
            selected &= (c <= bound) if which == "below" else (c >= bound)
        if not selected.any():
            raise SceneError(source, f"{key}.where",
                             f"= {where}: selects no bar (bar midpoints span "
                             + ", ".join(f"{'xyz'[a]} {mid[:, a].min():g}..{mid[:, a].max():g}"
                                         for a in range(geometry.dim)) + ")")
        cols = [names.index(n) for n in values]
        params[np.ix_(selected, cols)] = local.param_values[cols]
    return params


def _from_file(value, law, params, geometry, source, base):
    """``law.bar_parameters``: one CSV row per bar, a header of parameter names."""
    key = "law.bar_parameters"
    if not isinstance(value, str) or not value:
        raise SceneError(source, key, "must be the name of a CSV file")
    path = Path(value) if Path(value).is_absolute() else Path(base) / value
    header, rows = read_csv(path, source, key)
    names = law.param_names
    if header is None:
        raise SceneError(source, key, f"{path.name}: needs a header naming the parameters "
                                      f"({', '.join(names)})")
    for h in header:
        if h not in names:
            raise SceneError(source, key, f"{path.name}: column {h!r} is not a parameter "
                                          f"of this {law.kind} law ({', '.join(names)})")
    if len(rows) != geometry.n_bars:
        raise SceneError(source, key, f"{path.name}: {len(rows)} rows for "
                                      f"{geometry.n_bars} bars (one row per bar, in bar "
                                      f"order)")
    rules = dict(_rules(law))
    for line, cells in rows:
        if len(cells) != len(header):
            raise SceneError(source, key, f"{path.name}, line {line}: {len(cells)} values "
                                          f"for {len(header)} columns")
    table = np.empty((len(rows), len(header)))
    for r, (line, cells) in enumerate(rows):
        try:
            table[r] = [float(c) for c in cells]
        except ValueError:
            c = next(c for c, cell in enumerate(cells) if not is_number(cell))
            raise SceneError(source, key, f"{path.name}, line {line}: {header[c]} = "
                                          f"{cells[c]!r} is not a number") from None
    for c, name in enumerate(header):
        v, rule = table[:, c], rules[name]
        bad = ~np.isfinite(v) | ((v <= 0) if rule == "positive" else
                                 (v < 0) if rule == "nonnegative" else False)
        if bad.any():
            r = int(np.argmax(bad))
            raise SceneError(source, key, f"{path.name}, line {rows[r][0]}: {name} = "
                                          f"{v[r]:g} breaks the law's rule ({rule})")
        params[:, names.index(name)] = v
    return params


def _rules(law):
    """(param name, rule) of every parameter of a law, in ``param_names`` spelling."""
    for name in law.param_names:
        branch, dot, sub = name.partition(".")
        owner = law.branches[int(branch)] if dot and branch.isdigit() else law
        spec = next(s for s in owner.SPEC if s.name == (sub if dot else name))
        yield name, spec.rule
