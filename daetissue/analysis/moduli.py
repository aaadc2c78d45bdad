"""Quantities computed from a run's signals and fields.

Harmonic moduli (4.23): over whole cycles of an oscillation eps0 sin(omega (t - t0)),
the force is projected on sin and cos; the in-phase part gives the storage modulus
G' = (sigma0/eps0) cos(delta), the quadrature part the loss modulus G'', and
delta = atan(G''/G').  For one bar of unit length and cross-section the force is the
stress; for a tissue the moduli are those of the whole sample (force per strain).
"""

import math

import numpy as np


SAMPLE_SLACK = 1e-9      # samples this close outside a window still belong to it (s)
MIN_SAMPLES = 8          # fewer samples than this in a window: no fit


def _window_fits(t, signals, omega, starts, n_cycles, period, t0, drift):
    """Least-squares fits of every window at once.

    Each window [a, a + n_cycles period] (a in ``starts``) fits every signal (columns of
    ``signals``) by sin, cos and a polynomial drift of degree ``drift`` in the centred
    time; rows of padded windows are zero and do not change the fit.  Returns the
    coefficients (windows, 3 + drift, signals) and the windows' sample counts.
    """
    lo = np.searchsorted(t, starts - SAMPLE_SLACK, side="left")
    hi = np.searchsorted(t, starts + n_cycles * period + SAMPLE_SLACK, side="right")
    count = hi - lo
    width = max(int(count.max(initial=0)), 1)
    idx = lo[:, None] + np.arange(width)[None, :]
    valid = idx < hi[:, None]
    idx = np.minimum(idx, len(t) - 1)
    tau = np.where(valid, t[idx] - t0, 0.0)
    n = np.maximum(count, 1)[:, None]
    mean = tau.sum(axis=1, keepdims=True) / n
    span = (np.where(valid, tau, -np.inf).max(axis=1, keepdims=True)
            - np.where(valid, tau, np.inf).min(axis=1, keepdims=True))
    centred = (tau - mean) / np.maximum(np.where(count[:, None] > 0, span, 1.0), 1e-300)
    basis = np.stack([np.sin(omega * tau), np.cos(omega * tau)]
                     + [centred**k for k in range(drift + 1)], axis=2)
    basis *= valid[:, :, None]
    rhs = signals[idx] * valid[:, :, None]
    coef = np.full((len(starts), basis.shape[2], signals.shape[1]), np.nan)
    fit = count >= max(MIN_SAMPLES, basis.shape[2])
    if fit.any():
        Q, R = np.linalg.qr(basis[fit])
        coef[fit] = np.linalg.solve(R, np.einsum("wmk,wms->wks", Q, rhs[fit]))
    return coef, count


def _moduli(coef):
    """G', G'', delta, eps0 from the fitted sin/cos coefficients of strain and force
    (rotated so that the strain is a pure sine: the force's phase relative to it)."""
    s_sin, s_cos, f_sin, f_cos = coef[:, 0, 0], coef[:, 1, 0], coef[:, 0, 1], coef[:, 1, 1]
    eps_amp = np.hypot(s_sin, s_cos)
    f_amp = np.hypot(f_sin, f_cos)
    delta = np.arctan2(f_cos, f_sin) - np.arctan2(s_cos, s_sin)
    delta = (delta + math.pi) % (2 * math.pi) - math.pi
    G = f_amp / eps_amp
    return G * np.cos(delta), G * np.sin(delta), delta, eps_amp


def harmonic_moduli(t, strain, force, frequency, t_start, t_end, t0=None, drift=2):
    """G', G'', delta from the signals over [t_start, t_end] (whole cycles), (4.23).

    The strain oscillation is taken as eps0 sin(omega (t - t0)) (t0 defaults to
    t_start); eps0 and the force amplitudes are found by least squares together with
    a polynomial drift (degree ``drift``) of each signal, which removes a slowly
    relaxing mean.  Right after a stretch the mean relaxes faster than any low
    polynomial follows over a window: use windows that start later, or the moduli of
    the linearised DAE.

    Parameters
    ----------
    t, strain, force : arrays
        The signals at increasing times (s; strain; force units).
    frequency : float
        Of the oscillation (Hz).
    t_start, t_end : float
        The window (s); cut to whole cycles.

    Returns
    -------
    (G_storage, G_loss, delta, eps0) : floats (force per strain, rad, strain)
    """
    t, strain, force = (np.asarray(a, float) for a in (t, strain, force))
    period = 1.0 / frequency
    n_cycles = math.floor((t_end - t_start) / period + 1e-9)
    if n_cycles < 1:
        raise ValueError("the window holds less than one whole cycle")
    coef, count = _window_fits(t, np.column_stack([strain, force]), 2 * math.pi * frequency,
                               np.array([float(t_start)]), n_cycles, period,
                               t_start if t0 is None else t0, drift)
    if count[0] < MIN_SAMPLES:
        raise ValueError("too few samples in the window (output more often)")
    return tuple(float(v[0]) for v in _moduli(coef))


def moduli_series(t, strain, force, frequency, start, end, window_cycles=1.0,
                  step_cycles=None, t0=None, drift=2):
    """G', G'', delta over sliding windows of whole cycles of an oscillation.

    Windows of ``window_cycles`` periods, moved by ``step_cycles`` periods (default:
    the window), from ``start`` to ``end``; ``t0`` is the phase origin of the
    oscillation (default ``start``).  Returns a dict of arrays: ``t`` (window centres),
    ``G_storage``, ``G_loss``, ``delta`` (rad) and ``amplitude`` (the strain amplitude
    found in each window).  Windows without enough samples are skipped.  All windows
    are fitted at once (one batched QR).
    """
    t, strain, force = (np.asarray(a, float) for a in (t, strain, force))
    period = 1.0 / frequency
    width = window_cycles * period
    step = (step_cycles or window_cycles) * period
    n_windows = 0
    while start + n_windows * step + width <= end + 1e-9 * period:
        n_windows += 1
    # the same float sums as stepping a += step, window by window
    starts = np.empty(n_windows)
    a = start
    for k in range(n_windows):
        starts[k] = a
        a += step
    n_cycles = math.floor(width / period + 1e-9)
    empty = {k: np.zeros(0) for k in ("t", "G_storage", "G_loss", "delta", "amplitude")}
    if n_windows == 0 or n_cycles < 1:
        return empty
    coef, count = _window_fits(t, np.column_stack([strain, force]), 2 * math.pi * frequency,
                               starts, n_cycles, period, start if t0 is None else t0, drift)
    keep = count >= MIN_SAMPLES
    G1, G2, delta, amp = _moduli(coef[keep])
    return {"t": starts[keep] + 0.5 * width, "G_storage": G1, "G_loss": G2,
            "delta": delta, "amplitude": amp}
