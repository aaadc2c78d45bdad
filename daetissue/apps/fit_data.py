"""Experimental data for fits: mapped columns, units, and known standard deviations.

A laboratory CSV rarely has the columns ``t,force``: :func:`read_measured` reads any CSV
with a header through a column mapping (the scene's ``columns = {...}`` spelling),
multiplies each column by a scale (units: minutes -> s, nN -> the force unit of ``k``,
percent -> fraction), and may take a standard-deviation column per series.

With standard deviations sigma_i the fit minimises the chi-square

    chi^2(p) = sum_i ((model_i(p) - data_i) / sigma_i)^2

(weights 1/sigma_i: :func:`sigma_weights`), and the parameters' covariance is either

* ``absolute``: (J^T J)^-1 with J the Jacobian of the weighted residuals -- the sigmas
  are taken as the data's true errors (SciPy's ``curve_fit(absolute_sigma=True)``), the
  95% intervals use the normal quantile 1.96;
* ``rescaled``: s^2 (J^T J)^-1 with s^2 = chi^2_min / (m - p) -- only the sigmas'
  ratios are trusted (``absolute_sigma=False``, and what :func:`fitting.fit` does with
  any weights), with Student's t on m - p degrees of freedom.

:func:`covariance` computes both; the fit report states which one was used.
"""

import math
from pathlib import Path

import numpy as np

from ..errors import SceneError
from ..scene.points import read_csv
from .fitting import (FORCE, MODULI, Data, FitError, _check_series, interval_factor,  # noqa: F401 (sigma_weights: re-exported)
                      sigma_weights, uncertainty)

SIGMA = ("absolute", "rescaled")


class MeasuredData(Data):
    """A :class:`fitting.Data` with ``sigma``: series name -> standard deviations (one
    per data point, the series' units), or an empty dict when the file has none."""

    def __init__(self, kind, t, series, source="<data>", sigma=None):
        super().__init__(kind, t, series, source)
        self.sigma = dict(sigma or {})


def read_measured(path: str | Path, columns: dict, scale: dict | None = None
                  ) -> "MeasuredData":
    """Read a measured curve through a column mapping.

    Parameters
    ----------
    path : path
        CSV with a header line (blank and ``#`` lines skipped).
    columns : dict
        Role -> header name.  Roles: ``t`` and either ``force`` or ``G_storage`` and
        ``delta`` (rad; ``delta_deg`` for degrees); optionally ``sigma_force``,
        ``sigma_G_storage``, ``sigma_delta`` (``sigma`` alone for force data): the
        standard deviation of that series, in the units of its column.
    scale : dict, optional
        Role -> factor multiplying that column (``{"t": 60.0}`` for minutes); a
        sigma column takes its series' factor.

    Returns
    -------
    MeasuredData
        Times in s, series (and sigmas) in model units.  Refused in one line (FitError
        naming the file, line and column): a missing column, a non-number, times not
        increasing, a sigma <= 0.
    """
    path, scale = Path(path), dict(scale or {})
    if not isinstance(columns, dict) or "t" not in columns:
        raise FitError(f"{path}: columns: give a mapping with t and the series, e.g. "
                       f"{{'t': 'time_s', 'force': 'F', 'sigma': 'sd'}}")
    columns = dict(columns)
    if "sigma" in columns:
        columns["sigma_force"] = columns.pop("sigma")
    degrees = "delta_deg" in columns
    if degrees:
        columns["delta"] = columns.pop("delta_deg")
        if "delta_deg" in scale:
            scale["delta"] = scale.pop("delta_deg")
    if "force" in columns:
        kind, names = "force", FORCE[1:]
    elif "G_storage" in columns and "delta" in columns:
        kind, names = "moduli", MODULI[1:]
    else:
        raise FitError(f"{path}: columns {', '.join(columns)}: map 'force' (force data) "
                       f"or 'G_storage' and 'delta' (moduli data)")
    roles = ("t",) + names + tuple(f"sigma_{n}" for n in names)
    unknown = [r for r in columns if r not in roles] + [r for r in scale if r not in roles]
    if unknown:
        raise FitError(f"{path}: column role {unknown[0]!r}: unknown (allowed: "
                       f"{', '.join(roles)})")
    for role, factor in scale.items():
        if (isinstance(factor, bool) or not isinstance(factor, (int, float))
                or not math.isfinite(factor) or factor == 0):
            raise FitError(f"{path}: scale of {role}: {factor!r} must be a non-zero number")
    try:
        header, rows = read_csv(path, str(path), "data")
    except SceneError as exc:
        raise FitError(str(exc)) from None
    if header is None:
        raise FitError(f"{path}: no header line to find the columns in")
    for role, name in columns.items():
        if name not in header:
            raise FitError(f"{path}: column {name!r} ({role}) not in the header "
                           f"(columns: {', '.join(header)})")
    if not rows:
        raise FitError(f"{path}: no data rows after the header")
    values = {}
    for role, name in columns.items():
        c = header.index(name)
        col = np.empty(len(rows))
        for r, (line, cells) in enumerate(rows):
            cell = cells[c] if c < len(cells) else ""
            try:
                col[r] = float(cell)
            except ValueError:
                raise FitError(f"{path}: line {line}, column {name}: {cell!r} is not a "
                               f"number") from None
        factor = scale.get(role.removeprefix("sigma_"), 1.0)
        values[role] = col * (abs(factor) if role.startswith("sigma_") else factor)
    lines = [line for line, _ in rows]
    series = {n: values[n] for n in names}
    if degrees:
        series["delta"] = np.radians(series["delta"])
    sigma = {}
    for n in names:
        if f"sigma_{n}" not in values:
            continue
        s = values[f"sigma_{n}"]
        s = np.radians(s) if degrees and n == "delta" else s
        bad = ~(np.isfinite(s) & (s > 0))
        if bad.any():
            i = int(np.argmax(bad))
            raise FitError(f"{path}: line {lines[i]}, column {columns[f'sigma_{n}']}: "
                           f"sigma = {s[i]:g} must be a finite number > 0")
        sigma[n] = s
    t = _check_series(values["t"], series, str(path), lines)
    return MeasuredData(kind, t, series, str(path), sigma)


def covariance(J: np.ndarray, r: np.ndarray, absolute: bool) -> tuple[np.ndarray, float]:
    """The parameters' covariance and the 95% interval half-width factor.

    Parameters
    ----------
    J : (m, p) array
        Jacobian of the weighted residuals r = (model - data)/sigma at the optimum.
    r : (m,) array
        The weighted residuals there.
    absolute : bool
        True: the sigmas are the data's errors, cov = (J^T J)^-1, factor = the normal
        quantile 1.959964; False: cov = s^2 (J^T J)^-1, s^2 = r.r / (m - p), factor =
        Student's t(0.975, m - p) (:func:`daetissue.apps.fitting.uncertainty`).

    Returns
    -------
    cov : (p, p) array
        Infinite when J is rank-deficient.
    factor : float
        Multiply the standard errors sqrt(diag(cov)) by it for the 95% intervals.
    """
    J, r = np.asarray(J, float), np.asarray(r, float)
    cov, _, _, notes = uncertainty(J, r, absolute)
    if notes:                                  # rank-deficient: no intervals
        return cov, math.nan
    return cov, interval_factor(absolute, J.shape[0] - J.shape[1])
