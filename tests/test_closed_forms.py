"""The single-bar closed forms of the thesis (Ch. 3), integrated by IDA."""

import math

import numpy as np
import pytest

import daetissue
from daetissue.analysis.moduli import harmonic_moduli

from conftest import POROUS_BAR, bar_scene


def active_ramp_hold(k, gamma, c, t_ramp, t):
    """Stress of an active bar (L0 = 1) under l = 1 + c t up to t_ramp, then held.

    Ramp (3.36); hold (3.37), started from the resting length the ramp left,
    L(t) = L1 - (L1 - L(t_ramp)) exp(-gamma (t - t_ramp)).
    """
    t = np.asarray(t, float)
    ramp = np.minimum(t, t_ramp)
    L = 1 + c * ramp - c / gamma * (1 - np.exp(-gamma * ramp))
    sigma = k * (1 - np.exp(-gamma * ramp)) / (gamma / c + gamma * ramp
                                                - (1 - np.exp(-gamma * ramp)))
    L1 = 1 + c * t_ramp
    hold = t > t_ramp
    L_hold = L1 - (L1 - L) * np.exp(-gamma * (t - t_ramp))
    return np.where(hold, k * (L1 - L_hold) / L_hold, sigma)


def test_active_ramp_and_hold_match_3_36_and_3_37():
    k, gamma, c, t_ramp = 1.3, 0.7, 0.3, 1.0
    scene = daetissue.scene_from_dict(bar_scene(
        {"type": "active", "k": k, "gamma": gamma},
        {"strain": [[0.0, 0.0], [t_ramp, c * t_ramp]], "end": 6.0}, {"every": 0.05}))
    result = daetissue.simulate(scene, rtol=1e-9, atol=1e-12)
    assert result.success, result.message
    exact = active_ramp_hold(k, gamma, c, t_ramp, result.t)
    positive = result.t > 0
    rel = np.abs(result.force[positive] - exact[positive]) / np.abs(exact[positive])
    assert rel[result.t[positive] <= t_ramp].max() < 1e-9      # (3.36)
    assert rel[result.t[positive] > t_ramp].max() < 2e-7       # (3.37)
    # the resting length follows (3.36) too
    L = result.states["L"][:, 0]
    ramp = result.t <= t_ramp
    L_exact = 1 + c * result.t - c / gamma * (1 - np.exp(-gamma * result.t))
    assert np.abs(L[ramp] - L_exact[ramp]).max() < 1e-10


def test_active_bar_under_small_oscillation_has_moduli_3_39():
    k, gamma, f, eps0 = 1.0, 2.0, 0.75, 1e-3
    omega = 2 * math.pi * f
    scene = daetissue.scene_from_dict(bar_scene(
        {"type": "active", "k": k, "gamma": gamma},
        {"strain": [[0.0, 0.0]], "end": 12.0,
         "oscillation": {"amplitude": eps0, "frequency": f, "start": 0.0, "end": 12.0}},
        {"every": 0.01}))
    result = daetissue.simulate(scene, rtol=1e-9, atol=1e-13)
    assert result.success, result.message
    # after the transient exp(-gamma t) has died out: whole cycles from t = 4 s
    G1, G2, delta, amp = harmonic_moduli(result.t, result.strain, result.force, f, 4.0,
                                         12.0, t0=0.0)
    assert amp == pytest.approx(eps0, rel=2e-15)
    assert G1 == pytest.approx(k * omega**2 / (omega**2 + gamma**2), rel=5e-5)
    assert G2 == pytest.approx(k * gamma * omega / (omega**2 + gamma**2), rel=5e-5)
    assert delta == pytest.approx(math.atan(gamma / omega), rel=5e-6)


def test_porous_law_without_damage_and_porosity_rate_is_the_active_law():
    protocol = {"strain": [[0.0, 0.0], [2.0, 0.1], [4.0, 0.0]], "end": 30.0,
                "oscillation": {"amplitude": 0.01, "frequency": 0.75, "start": 4.0,
                                "end": 30.0}}
    P0 = 1.3
    porous = dict(POROUS_BAR, c1=0.0, c2_plus=0.0, c2_minus=0.0, P0=P0)
    active = {"type": "active", "k": POROUS_BAR["k"], "gamma": POROUS_BAR["gamma0"] * P0}
    out = {"every": 0.05}
    a = daetissue.simulate(daetissue.scene_from_dict(bar_scene(porous, protocol, out)),
                           rtol=1e-11, atol=1e-13)
    b = daetissue.simulate(daetissue.scene_from_dict(bar_scene(active, protocol, out)),
                           rtol=1e-11, atol=1e-13)
    assert a.success and b.success
    assert np.abs(a.states["P"] - P0).max() == 0.0
    assert np.abs(a.force - b.force).max() < 1e-9 * np.abs(b.force).max()
