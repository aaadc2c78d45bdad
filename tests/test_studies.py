"""The figure-reproduction studies (studies/fig_*.py) run in their quick form, and what
they compute has the shape the thesis describes (issue 7, point 4).  The full studies
run outside the tests and write docs/figures."""

import csv
import importlib
import math
from pathlib import Path
import sys

import numpy as np
import pytest

STUDIES = Path(__file__).resolve().parents[1] / "studies"
sys.path.insert(0, str(STUDIES))


def quick(name, tmp_path, outputs):
    """Run studies/<name>.py in its quick form into tmp_path; check its files."""
    summary = importlib.import_module(name).main(quick=True, out=tmp_path)
    for f in outputs:
        assert (tmp_path / f).stat().st_size > 0, f
    rows = list(csv.DictReader(open(tmp_path / f"{name}_summary.csv")))
    assert len(rows) == len(summary)
    return summary


def test_fig_3_5_to_3_7_nonlinear_maxwell_bar(tmp_path):
    s = quick("fig_3_5_to_3_7", tmp_path, ["fig_3_5_to_3_7.png", "fig_3_5_to_3_7.csv"])
    # Fig. 3.5b: the softening grows with alpha
    k_min = [s[f"3.5 eta0=4 alpha={a} min k_eff"] for a in (1, 10, 20, 30)]
    assert np.all(np.diff(k_min) < -0.1) and k_min[-1] < 0.45
    # the effective stiffness of the CSV (10 significant digits) is (3.19) at its
    # elastic strain
    rows = [r for r in csv.DictReader(open(tmp_path / "fig_3_5_to_3_7.csv"))
            if r["case"] == "3.5 alpha=30 eta0=4"]
    ee = np.array([float(r["ee"]) for r in rows])
    k = np.array([float(r["k_eff"]) for r in rows])
    assert np.abs(k - np.exp(-30 * ee**2) * (1 - 60 * ee**2)).max() < 1e-9
    # Fig. 3.6: with eta0 = 4 the viscosity cannot fall by 50% (docs/laws.md: at most
    # 16%); with eta0 = 1/4 it does, and the stiffness barely changes
    assert s["3.6 eta0=4 min eta/eta0 with beta=100"] > 0.84
    assert s["3.6 eta0=0.25 min eta/eta0 with beta=100"] < 0.5
    assert s["3.6 eta0=0.25 max |k_eff(beta=100) - k_eff(beta=0)|"] < 0.05
    # Fig. 3.7b: delta starts at atan(k0/eta0) and rises more for larger stretches
    assert s["3.7 eta0=4 u_max=0.05 delta at rest"] == pytest.approx(math.atan(0.25))
    peaks = [s[f"3.7 eta0=4 u_max={u:g} max delta"] for u in (0.05, 0.1, 0.15, 0.2)]
    assert np.all(np.diff(peaks) > 0) and peaks[0] > math.atan(0.25)
    # "recovers after approximately one time unit": only with eta0/k0 = 1/4
    assert s["3.5 eta0=0.25 alpha=30 stress recovery time (5%)"] < 1.0


def test_fig_3_9_active_and_maxwell_coincide_at_small_strain(tmp_path):
    s = quick("fig_3_9", tmp_path, ["fig_3_9.png", "fig_3_9.csv"])
    for key in [k for k in s if "closed form" in k]:
        assert s[key] < 1e-8, key                       # (3.32), (3.34), (3.37), (3.38)
    small = s["creep sigma0=0.02 (l_active - l_maxwell)/(l_maxwell - 1) at t=1"]
    large = s["creep sigma0=0.2 (l_active - l_maxwell)/(l_maxwell - 1) at t=1"]
    assert 0 < small < 0.01 < 0.04 < large              # equal as sigma0/k -> 0
    assert s["relaxation eps0=0.01 max (maxwell - active)/(k eps0)"] < 0.003
    assert s["relaxation eps0=1 max (maxwell - active)/(k eps0)"] > 0.15


def test_fig_4_8_4_9_porous_bar_fluidises_and_recovers(tmp_path):
    s = quick("fig_4_8_4_9", tmp_path, ["fig_4_8.png", "fig_4_8.csv", "fig_4_9.png",
                                         "fig_4_9.csv"])
    # Fig. 4.8: L follows the stretch and lags it; P rises while c2+ acts, then decays
    # at c2- = 0.0012/s
    assert 2.0 < s["4.8 t of max L (s)"] < 3.0 and 1.06 < s["4.8 max L"] < 1.1
    assert s["4.8 first switch to c2- (P stops rising) (s)"] == \
        pytest.approx(s["4.8 t of max P (s)"], abs=0.1)
    assert s["4.8 late decay rate -dln(P - 1)/dt (1/s)"] == pytest.approx(0.0012, rel=0.01)
    for eps, drop in ((0.05, 0.011), (0.1, 0.020)):
        # Fig. 4.9: G' drops after the stretch, then recovers; delta rises, then falls
        assert 1 - s[f"4.9 {eps:g} linear G'_n at 10 s"] == pytest.approx(drop, rel=0.1)
        assert s[f"4.9 {eps:g} linear G'_n at 100 s"] > s[f"4.9 {eps:g} linear G'_n at 10 s"]
        assert s[f"4.9 {eps:g} linear delta at 10 s"] > s[f"4.9 {eps:g} linear delta_rest"]
        assert s[f"4.9 {eps:g} linear delta at 100 s"] < s[f"4.9 {eps:g} linear delta at 10 s"]
        assert 0.15 < s[f"4.9 {eps:g} linear delta_rest"] < 0.5       # the experiments' range
        # amplitude 1e-2: the signal's moduli within 1% of the linearised ones, and the
        # oscillation ratchets the porosity above its small-amplitude value
        assert s[f"4.9 {eps:g} amplitude 0.01 max |G' / G'_linear - 1| after 20 s"] < 0.01
        assert s[f"4.9 {eps:g} amplitude 0.01 P at the end"] > \
            s[f"4.9 {eps:g} linear P at 104 s (the end of the signal runs)"] + 3e-4


def test_fig_4_11_tissue_fluidises_mostly_in_its_vertical_bars(tmp_path):
    s = quick("fig_4_11", tmp_path, ["fig_4_11.png", "fig_4_11.csv"])
    for tissue in ("grid", "bar"):
        assert s[f"{tissue} 0.1 G'/G'(0) at 10 s"] < s[f"{tissue} 0.05 G'/G'(0) at 10 s"] < 0.995
        assert s[f"{tissue} 0.1 G'/G'(0) at 54 s"] > s[f"{tissue} 0.1 G'/G'(0) at 10 s"]
        assert s[f"{tissue} 0.1 max delta after 8 s"] > s[f"{tissue} 0.1 delta_rest"]
    for when in (4, 10):
        vertical = s[f"grid 0.1 mean P - 1 of vertical bars at {when} s"]
        assert vertical > 2 * s[f"grid 0.1 mean P - 1 of diagonal bars at {when} s"]
        assert vertical > 10 * abs(s[f"grid 0.1 mean P - 1 of horizontal bars at {when} s"])
    # the prestressed grid starts stress-free (its tensions relaxed) but porous
    assert s["prestress: largest |tension| at its end"] < 1e-3
    assert s["prestress: largest P at its end"] > 1.05
    assert s["grid prestressed 0.1 G'_rest"] < s["grid 0.1 G'_rest"]


def test_fig_5_4_5_5_two_branches_relax_at_one_rate(tmp_path):
    s = quick("fig_5_4_5_5", tmp_path, ["fig_5_4_5_5.png", "fig_5_4_5_5.csv"])
    for model in ("active", "maxwell"):
        r2, r10 = (s[f"5.4 {model} relaxation rate at {t} s (1/s)"] for t in (2, 10))
        assert r2 / r10 == pytest.approx(1.0, abs=0.07)
        assert s[f"5.4 {model} stress at 30 s"] == \
            pytest.approx(s[f"5.4 {model} sigma_inf = k_spring eps0"], rel=1e-6)
    assert s["5.4 maxwell relaxation rate at 10 s (1/s)"] == pytest.approx(0.78 / 0.76,
                                                                           rel=1e-4)


def test_fig_5_7_5_8_three_branches_relax_at_two_rates(tmp_path):
    s = quick("fig_5_7_5_8", tmp_path, ["fig_5_7_5_8.png", "fig_5_7_5_8.csv"])
    for model, slow in (("active", 0.08), ("maxwell", 0.69 / 6.91)):
        r2, r30 = (s[f"5.7 {model} relaxation rate at {t} s (1/s)"] for t in (2, 30))
        assert r2 > 3 * r30
        assert r30 == pytest.approx(slow, rel=0.03)
    assert s["5.7 max |active - maxwell| / active peak"] < 0.1     # the two fits agree


def test_fig_5_10_tissue_fit_is_a_uniform_rescaling(tmp_path):
    s = quick("fig_5_10", tmp_path, ["fig_5_10.png", "fig_5_10.csv"])
    for tissue in ("bar", "grid"):
        # the thesis's tissue fit divides k_spring, kA, kB by 1.50, 1.52, 1.51: the stress
        # is divided by about 1.5 at every time
        assert 0.66 < s[f"{tissue} fit/p0 stress ratio min"]
        assert s[f"{tissue} fit/p0 stress ratio max"] < 0.6667
    # the same relaxation shape as one bar, at a different stiffness
    assert s["grid p0 max |stress/peak - bar stress/peak|"] < 0.02
    assert s["grid p0 peak stress / bar p0 peak stress"] > 1.2
    assert s["grid p0 relaxation rate at 5 s"] == \
        pytest.approx(s["bar p0 relaxation rate at 5 s"], rel=0.02)


def test_fig_5_11_5_13_hardening_needs_quadratic_elasticity(tmp_path):
    s = quick("fig_5_11_5_13", tmp_path, ["fig_5_11_5_13.png", "fig_5_11_5_13.csv"])
    for model in ("active", "maxwell"):                 # Fig. 5.11: no hardening
        assert s[f"5.11 {model} 10%/s largest slope rise"] < 1e-9
        assert s[f"5.11 {model} 10%/s slope at 100%"] < 0.5 * s[f"5.11 {model} 10%/s slope at 0%"]
    for case in ("linear, ec = 0", "linear, ec = 0.1"):
        assert s[f"5.13 bar {case} largest slope rise (first 50%)"] < 1e-9
    for case in ("quadratic, ec = 0", "quadratic, ec = 0.1"):
        assert s[f"5.13 bar {case} largest slope rise (first 50%)"] > 0.2
        assert 0.25 < s[f"5.13 bar {case} strain of the largest slope (first 50%)"] < 0.5
    # the contractile bar starts at its homeostatic tension kA ec |ec|
    assert s["5.13 bar quadratic, ec = 0.1 stress at the start of the stretch"] == \
        pytest.approx(0.73 * 0.01, rel=0.02)
