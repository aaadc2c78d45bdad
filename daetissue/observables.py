"""Quantities computed from a run's signals and fields.

Harmonic moduli (4.23): over whole cycles of an oscillation eps0 sin(omega (t - t0)),
the force is projected on sin and cos; the in-phase part gives the storage modulus
G' = (sigma0/eps0) cos(delta), the quadrature part the loss modulus G'', and
delta = atan(G''/G').  For one bar of unit length and cross-section the force is the
stress; for a tissue the moduli are those of the whole sample (force per strain).
"""

import math

import numpy as np


def harmonic_moduli(t, strain, force, frequency, t_start, t_end, t0=None):
    """G', G'', delta from the signals over [t_start, t_end] (whole cycles).

    The strain oscillation is taken as eps0 sin(omega (t - t0)) (t0 defaults to
    t_start); eps0 and the force amplitudes are found by least squares together with
    a linear drift of each signal, which removes a slowly relaxing mean.  Returns
    (G_storage, G_loss, delta, eps0).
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
    basis = np.column_stack([np.sin(omega * tau), np.cos(omega * tau),
                             np.ones_like(tau), tau - tau.mean()])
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
