"""Quantities computed from a run's signals and fields.

Harmonic moduli (4.23): over whole cycles of an oscillation eps0 sin(omega (t - t0)),
the force is projected on sin and cos; the in-phase part gives the storage modulus
G' = (sigma0/eps0) cos(delta), the quadrature part the loss modulus G'', and
delta = atan(G''/G').  For one bar of unit length and cross-section the force is the
stress; for a tissue the moduli are those of the whole sample (force per strain).
"""

import math

import numpy as np


def harmonic_moduli(t, strain, force, frequency, t_start, t_end, t0=None, drift=2):
    """G', G'', delta from the signals over [t_start, t_end] (whole cycles).

    The strain oscillation is taken as eps0 sin(omega (t - t0)) (t0 defaults to
    t_start); eps0 and the force amplitudes are found by least squares together with
    a polynomial drift (degree ``drift``) of each signal, which removes a slowly
    relaxing mean.  Right after a stretch the mean relaxes faster than any low
    polynomial follows over a window: use windows that start later, or the moduli of
    the linearised DAE.  Returns (G_storage, G_loss, delta, eps0).
    """
    t, strain, force = (np.asarray(a, float) for a in (t, strain, force))
    omega = 2 * math.pi * frequency
    period = 1.0 / frequency
    n_cycles = math.floor((t_end - t_start) / period + 1e-9)
    if n_cycles < 1:
        raise ValueError("the window holds less than one whole cycle")
    t_end = t_start + n_cycles * period
    inside = (t >= t_start - 1e-9) & (t <= t_end + 1e-9)
    if inside.sum() < 8:
        raise ValueError("too few samples in the window (output more often)")
    t0 = t_start if t0 is None else t0
    tau = t[inside] - t0
    centred = (tau - tau.mean()) / max(np.ptp(tau), 1e-300)
    basis = np.column_stack([np.sin(omega * tau), np.cos(omega * tau)]
                            + [centred**k for k in range(drift + 1)])
    coef_s, *_ = np.linalg.lstsq(basis, strain[inside], rcond=None)
    coef_f, *_ = np.linalg.lstsq(basis, force[inside], rcond=None)
    # rotate so that the strain is a pure sine: phase of the force relative to the strain
    eps_amp = math.hypot(coef_s[0], coef_s[1])
    phase_eps = math.atan2(coef_s[1], coef_s[0])
    f_amp = math.hypot(coef_f[0], coef_f[1])
    phase_f = math.atan2(coef_f[1], coef_f[0])
    delta = phase_f - phase_eps
    delta = (delta + math.pi) % (2 * math.pi) - math.pi
    G_storage = f_amp / eps_amp * math.cos(delta)
    G_loss = f_amp / eps_amp * math.sin(delta)
    return G_storage, G_loss, delta, eps_amp


def moduli_series(t, strain, force, frequency, start, end, window_cycles=1.0,
                  step_cycles=None, t0=None, drift=2):
    """G', G'', delta over sliding windows of whole cycles of an oscillation.

    Windows of ``window_cycles`` periods, moved by ``step_cycles`` periods (default:
    the window), from ``start`` to ``end``; ``t0`` is the phase origin of the
    oscillation (default ``start``).  Returns a dict of arrays: ``t`` (window centres),
    ``G_storage``, ``G_loss``, ``delta`` (rad) and ``amplitude`` (the strain amplitude
    found in each window).  Windows without enough samples are skipped.
    """
    period = 1.0 / frequency
    width = window_cycles * period
    step = (step_cycles or window_cycles) * period
    out = {k: [] for k in ("t", "G_storage", "G_loss", "delta", "amplitude")}
    a = start
    while a + width <= end + 1e-9 * period:
        try:
            G1, G2, d, amp = harmonic_moduli(t, strain, force, frequency, a, a + width,
                                             t0=start if t0 is None else t0, drift=drift)
        except ValueError:
            a += step
            continue
        for key, v in zip(out, (a + 0.5 * width, G1, G2, d, amp)):
            out[key].append(v)
        a += step
    return {k: np.array(v) for k, v in out.items()}
