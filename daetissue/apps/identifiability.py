"""What a fit's data determine (issue 14, point 5): the scaled Fisher information, the
least-identifiable parameter combinations, and profile-likelihood intervals.

With the weighted residuals r(p) = w (model(p) - data) and their Jacobian J at the
estimate, the Fisher information of the relative parameters ln p is

    F = D J^T J D / s^2,        D = diag(|p|),

s^2 the residuals' variance (1 when the weights are the data's known 1/sigma,
``sigma="absolute"``; SSR / (m - p) otherwise).  F's singular values are those of
J D / s squared; the right singular vector v of a small one is a combination
sum_i v_i d(ln p_i) the data hardly see: its standard error is 1/sqrt(sigma_F).  The
profile of parameter i, chi2_i(c) = min over the others of SSR(p_i = c) / s^2, gives
the interval where chi2_i - chi2_min stays below the 95% quantile q: for a model linear
in its parameters it is the Wald interval p_i -+ sqrt(q) stderr_i exactly.
"""

import math

import numpy as np

SMALLEST = 2            # combinations reported: those of the smallest singular values
TERM = 0.1              # coefficients below this are left out of a combination's text
PROFILE_STEPS = 8       # grid points on each side of the estimate, at most
PROFILE_STEP = 0.5      # grid spacing in Wald half-widths
PROFILE_RELATIVE = 0.1  # grid spacing relative to the estimate when its stderr is inf


def parameter_scale(x: np.ndarray, typical: np.ndarray | None = None) -> np.ndarray:
    """|x|, or ``typical`` (default 1) where x is 0: the D of the scaled Fisher
    information."""
    x = np.asarray(x, float)
    typical = np.ones_like(x) if typical is None else np.asarray(typical, float)
    return np.where(x != 0, np.abs(x), typical)


def identifiability(J: np.ndarray, x: np.ndarray, names, s2: float = 1.0,
                    covariance: np.ndarray | None = None,
                    typical: np.ndarray | None = None) -> dict:
    """The identifiability report of an estimate.

    Parameters
    ----------
    J : (m, p) array
        Jacobian of the weighted residuals at the estimate ``x``.
    x : (p,) array
        The estimate.
    names : sequence of str
        The parameters' names.
    s2 : float
        Variance of the weighted residuals (1 with weights 1/sigma of known errors).
    covariance : (p, p) array, optional
        The estimate's covariance, for the correlations (default s2 (J^T J)^-1; a
        rank-deficient J gives NaN correlations).
    typical : (p,) array, optional
        Scale of a parameter whose estimate is 0.

    Returns
    -------
    dict
        ``fisher_singular_values`` (decreasing, of D J^T J D / s2: dimensionless),
        ``condition`` (largest / smallest), ``combinations`` (for the ``SMALLEST``
        smallest singular values: ``singular_value``, ``relative_stderr`` =
        1/sqrt(singular value), ``coefficients`` name -> v_i of sum v_i d(ln p_i),
        the first of size >= TERM positive, and ``text``), ``correlation`` (p x p),
        ``names``.
    """
    J, x = np.asarray(J, float), np.asarray(x, float)
    names = list(names)
    scaled = J * parameter_scale(x, typical) / math.sqrt(s2)
    _, S, Vt = np.linalg.svd(scaled, full_matrices=False)
    fisher = S**2
    combinations = []
    for k in range(len(S) - 1, max(len(S) - 1 - SMALLEST, -1), -1):
        v = Vt[k] * leading_sign(Vt[k])
        combinations.append({
            "singular_value": float(fisher[k]),
            "relative_stderr": float(1 / math.sqrt(fisher[k])) if fisher[k] > 0
            else math.inf,
            "coefficients": dict(zip(names, map(float, v))),
            "text": combination_text(names, v)})
    if covariance is None:
        covariance = _covariance(J, s2)
    sd = np.sqrt(np.diag(covariance))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = np.asarray(covariance) / np.outer(sd, sd)
    return {"names": names, "fisher_singular_values": [float(f) for f in fisher],
            "condition": float(fisher[0] / fisher[-1]) if fisher[-1] > 0 else math.inf,
            "combinations": combinations, "correlation": corr}


def leading_sign(v: np.ndarray) -> float:
    """The sign that makes the first coefficient of size >= TERM positive (a singular
    vector's sign is arbitrary; ties in size, as two equal branches give, are common)."""
    big = np.abs(v) >= TERM * np.abs(v).max()
    return float(np.sign(v[np.argmax(big)])) or 1.0


def _covariance(J, s2):
    """s2 (J^T J)^-1, NaN where J is rank-deficient."""
    _, S, Vt = np.linalg.svd(J, full_matrices=False)
    if S[-1] <= S[0] * max(J.shape) * np.finfo(float).eps:
        return np.full((J.shape[1],) * 2, np.nan)
    return s2 * (Vt.T / S**2) @ Vt


def combination_text(names, v) -> str:
    """``0.707 ln(k) - 0.707 ln(c1)``: the terms of a combination with |v_i| >= TERM."""
    terms = [(c, n) for c, n in zip(v, names) if abs(c) >= TERM]
    text = ""
    for j, (c, n) in enumerate(terms):
        sign = "-" if c < 0 else ("+" if j else "")
        text += (f" {sign} " if j else sign) + f"{abs(c):.3g} ln({n})"
    return text.strip()


def profile(ssr, x: np.ndarray, ssr_min: float, lo: np.ndarray, hi: np.ndarray,
            names, s2: float,
            half: np.ndarray, threshold: float) -> dict:
    """Profile-likelihood intervals: each parameter fixed on a grid, the others
    re-optimised (``ssr``), until the profile rises by ``threshold``.

    Parameters
    ----------
    ssr : callable
        (i, value, start) -> (SSR, x_others) with parameter i held at ``value``, the
        others re-optimised from ``start`` (the full vector); None if that fails.
    x : (p,) array
        The estimate.
    ssr_min : float
        The SSR there.
    lo, hi : (p,) arrays
        The bounds.
    names : sequence of str
    s2 : float
        The residual variance that scales SSR to chi-square.
    half : (p,) array
        The Wald 95% half-widths (the grid's unit: ``PROFILE_STEP`` of them; where
        infinite, ``PROFILE_RELATIVE`` of |x_i|).
    threshold : float
        The rise of chi-square that bounds the interval (the 95% quantile).

    Returns
    -------
    dict
        name -> ``values``, ``delta_chi2`` (the grid, increasing values, the estimate
        included), ``interval`` (lo, hi; -inf / inf where the profile stays below the
        threshold up to the grid's end or a bound), ``wald`` (lo, hi); and
        ``threshold``.
    """
    out = {"threshold": float(threshold)}
    for i, name in enumerate(names):
        step = (PROFILE_STEP * half[i] if math.isfinite(half[i]) and half[i] > 0 else
                PROFILE_RELATIVE * (abs(x[i]) or 1.0))
        points = {0.0: 0.0}
        ends = []
        for sign in (1.0, -1.0):
            start, end = x.copy(), sign * math.inf
            for k in range(1, PROFILE_STEPS + 1):
                value = x[i] + sign * k * step
                if not lo[i] <= value <= hi[i]:
                    break
                got = ssr(i, value, start)
                if got is None:
                    break
                rise = (got[0] - ssr_min) / s2
                points[value - x[i]] = rise
                start = got[1]
                if rise >= threshold:
                    end = crossing(points, sign, threshold) + x[i]
                    break
            ends.append(end)
        values = np.array(sorted(points)) + x[i]
        out[name] = {"values": values.tolist(),
                     "delta_chi2": [points[v] for v in sorted(points)],
                     "interval": (float(ends[1]), float(ends[0])),
                     "wald": (float(x[i] - half[i]), float(x[i] + half[i]))}
    return out


def crossing(points: dict, sign: float, threshold: float) -> float:
    """Where the profile (offset -> rise) crosses ``threshold`` on the side ``sign``:
    the quadratic through the last three points of that side (the estimate included),
    exact for a model linear in its parameters."""
    side = sorted((d for d in points if d * sign >= 0), key=abs)[-3:]
    d = np.array(side)
    c = np.polyfit(d, [points[v] for v in side], len(side) - 1)
    roots = np.roots(c - np.r_[np.zeros(len(side) - 1), threshold])
    a, b = sorted(abs(d[-2:]))
    real = [r.real for r in roots if abs(r.imag) <= 1e-9 * abs(r)
            and a - 1e-12 * b <= sign * r.real <= b * (1 + 1e-12)]
    if real:
        return float(real[0])
    # not quadratic enough: linear between the last two points
    a, b = d[-2], d[-1]
    ra, rb = points[a], points[b]
    return float(a + (threshold - ra) * (b - a) / (rb - ra))


# -- pictures --------------------------------------------------------------------------

def identifiability_figure(report: dict):
    """The report as a :class:`~matplotlib.figure.Figure`: the scaled Fisher
    information's singular values (log scale), the least-identifiable combination's
    coefficients, and the correlation matrix."""
    from matplotlib.figure import Figure

    names = report["names"]
    p = len(names)
    fig = Figure(figsize=(13, 4.2), layout="constrained")
    ax_sv, ax_v, ax_c = fig.subplots(1, 3)
    sv = np.maximum(np.asarray(report["fisher_singular_values"], float), 1e-300)
    ax_sv.semilogy(np.arange(1, p + 1), sv, "o-", color="C0")
    ax_sv.set_xticks(np.arange(1, p + 1))
    ax_sv.set_xlabel("index")
    ax_sv.set_ylabel("singular value of D J^T W J D")
    ax_sv.set_title("scaled Fisher information", fontsize=10)
    comb = report["combinations"][0]
    ax_v.bar(np.arange(p), [comb["coefficients"][n] for n in names], color="C3")
    ax_v.axhline(0, color="0.3", lw=0.8)
    ax_v.set_xticks(np.arange(p), names, rotation=45 if p > 3 else 0)
    ax_v.set_ylabel("coefficient of d ln(p)")
    ax_v.set_title(f"least identifiable (relative stderr {comb['relative_stderr']:.2g})",
                   fontsize=10)
    corr = np.asarray(report["correlation"], float)
    image = ax_c.imshow(corr, vmin=-1, vmax=1, cmap="RdBu_r")
    for i in range(p):
        for j in range(p):
            if np.isfinite(corr[i, j]):
                ax_c.text(j, i, f"{corr[i, j]:.2f}", ha="center", va="center",
                          fontsize=8)
    ax_c.set_xticks(np.arange(p), names, rotation=45 if p > 3 else 0)
    ax_c.set_yticks(np.arange(p), names)
    ax_c.set_title("correlations of the estimates", fontsize=10)
    fig.colorbar(image, ax=ax_c, shrink=0.8)
    return fig


def profile_figure(profiles: dict, names, estimates: dict):
    """One panel per parameter: the profile's rise of chi-square over the grid, the
    Wald parabola through the 95% half-width, the threshold and both intervals."""
    from matplotlib.figure import Figure

    p = len(names)
    fig = Figure(figsize=(4.2 * p, 3.8), layout="constrained")
    axes = np.atleast_1d(fig.subplots(1, p))
    q = profiles["threshold"]
    for ax, n in zip(axes, names):
        prof = profiles[n]
        v, rise = np.asarray(prof["values"]), np.asarray(prof["delta_chi2"])
        x, (w_lo, w_hi) = estimates[n], prof["wald"]
        ax.plot(v, rise, "o-", ms=3.5, color="C0", label="profile")
        if np.isfinite(w_hi - w_lo) and w_hi > w_lo:
            grid = np.linspace(v.min(), v.max(), 200)
            ax.plot(grid, q * ((grid - x) / (0.5 * (w_hi - w_lo))) ** 2, "--",
                    color="0.5", lw=1, label="Wald")
        ax.axhline(q, color="C3", lw=0.8, label=f"95% ({q:.2f})")
        for end in prof["interval"]:
            if np.isfinite(end):
                ax.axvline(end, color="C3", lw=0.8, ls=":")
        ax.set_xlabel(n)
        ax.set_ylabel("rise of chi-square")
        ax.set_ylim(0, max(1.5 * q, float(np.nanmax(rise)) * 1.05))
        ax.legend(frameon=False, fontsize=8)
    return fig
