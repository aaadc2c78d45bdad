"""Fits on forward sensitivities and their identifiability report (issue 14, point 5):
the optimum of finite differences, the cost counted, the scaled Fisher information of
the Maxwell hold (3.38) against its closed-form Jacobian, a non-identifiable pair,
profile intervals of a linear model against the Wald intervals, the fallback."""

import json
import logging
import math

import numpy as np
import pytest
from scipy.stats import chi2

import daetissue
from daetissue.apps.cli import main
from daetissue.apps.fitting import FitError, fit, write_data

from conftest import POROUS_BAR, bar_scene, toml_text

RAMP_HOLD = {"strain": [[0.0, 0.0], [1.0, 0.3]], "end": 6.0}            # 3.5.3
ACTIVE = {"type": "active", "k": 1.0, "gamma": 0.5}
K, ETA, EPS0 = 1.3, 2.1, 0.3                                            # (3.38)


def active_data(seed=3, every=0.1):
    scene = daetissue.scene_from_dict(bar_scene(ACTIVE, RAMP_HOLD, {"every": every}))
    r = daetissue.simulate(scene, rtol=1e-11, atol=1e-14)
    noise = 0.01 * np.abs(r.force).max()
    return scene, {"t": r.t, "force": r.force + noise
                   * np.random.default_rng(seed).standard_normal(r.t.size)}


def test_the_sensitivity_jacobian_reaches_the_finite_difference_optimum_and_counts():
    scene, data = active_data()
    x0 = {"k": 1.6, "gamma": 0.25}
    sens = fit(scene, data, ["k", "gamma"], x0=x0)                  # the default
    fd = fit(scene, data, ["k", "gamma"], x0=x0, jacobian="finite-difference")
    assert sens.jacobian_method == "sensitivity" and sens.jacobian_reason == ""
    assert fd.jacobian_method == "finite-difference"
    for n in ("k", "gamma"):
        # the same least-squares problem (the residuals of sensitivity runs at the
        # rtol of the plain runs), stopped at
        # gtol 1e-10: the optima agree far below their standard errors (~3e-3)
        assert sens.parameters[n] == pytest.approx(fd.parameters[n], rel=1e-7)
        assert sens.stderr[n] == pytest.approx(fd.stderr[n], rel=1e-4)
    # one plain run at x0 (the unit of the cost), then one sensitivity run per point:
    # x0's Jacobian and every later residual evaluation, whose Jacobian, when
    # least_squares accepts the point, is the run's (every point is accepted in this
    # fit, so every one is evaluated so; none for finite differences)
    c = sens.cost
    assert c["runs"] == 1 and c["sensitivity_runs"] == sens.nfev
    assert sens.n_runs == 1 + sens.nfev and sens.njev <= sens.nfev
    assert fd.cost["runs"] == fd.nfev + 2 * fd.njev and fd.cost["sensitivity_runs"] == 0
    for r in (sens, fd):
        assert r.cost["runs_equivalent"] == pytest.approx(
            r.cost["model_wall_s"] / r.cost["run_wall_s"], rel=1e-12)
        assert 0 < r.cost["run_wall_s"] < r.cost["model_wall_s"] < r.wall_time_s
        # the history: one row per point evaluated, in order (least_squares' points;
        # with finite differences each run's), the optimum's RMS the best of them
        h = r.history
        assert h.shape == ((sens.nfev if r is sens else fd.n_runs), 3)
        assert np.all(np.diff(h[:, 0]) >= 0)
        assert h[:, 2].min() == pytest.approx(r.residual_rms, rel=1e-12)
        assert h[-1, 0] <= r.wall_time_s


def test_a_point_is_evaluated_by_a_sensitivity_run_when_that_is_cheaper_on_average():
    from daetissue.apps.fitting import eager_evaluation
    # a sensitivity run of cost c per point, against a plain run and, for the accepted
    # fraction a of the points, a sensitivity run: c < 1 + a c
    assert eager_evaluation(0, 0, 50.0)               # nothing rejected yet: a = 1
    assert eager_evaluation(1, 3, 1.9) and not eager_evaluation(1, 3, 2.1)   # a = 1/2
    assert not eager_evaluation(0, 9, 1.2)            # a = 0.1: 1.2 > 1.12
    assert eager_evaluation(0, 9, 1.1)                # 1.1 < 1.11


def maxwell_hold(t_end=4.0, every=0.05):
    return daetissue.scene_from_dict(bar_scene({"type": "maxwell", "k": 1.0, "eta": 1.0},
                                               {"strain": [[0.0, EPS0]], "end": t_end},
                                               {"every": every}))


def test_identifiability_of_the_maxwell_hold_is_that_of_its_closed_form_jacobian():
    """force = k eps0 exp(-k t / eta) (3.38), data with known errors sigma (weights
    1/sigma, sigma="absolute"): the scaled Fisher information D J^T W J D, its least
    identifiable direction and the correlations from the closed-form derivatives."""
    t = np.arange(0.0, 4.0 + 1e-9, 0.05)
    sigma = 0.002 * (1 + t)                           # errors growing along the curve
    force = EPS0 * K * np.exp(-K * t / ETA)
    data = {"t": t, "force": force + sigma * np.random.default_rng(2).standard_normal(t.size)}
    r = fit(maxwell_hold(), data, ["k", "eta"], weights={"force": 1 / sigma},
            sigma="absolute", rtol=1e-11, atol=1e-14)
    assert r.success and r.jacobian_method == "sensitivity"
    k, eta = r.parameters["k"], r.parameters["eta"]
    decay = np.exp(-k * t / eta)
    J = np.column_stack([EPS0 * decay * (1 - k * t / eta),          # d/dk
                         EPS0 * k * decay * k * t / eta**2]) / sigma[:, None]   # d/deta
    scaled = J * np.array([k, eta])
    fisher = np.linalg.eigvalsh(scaled.T @ scaled)[::-1]
    report = r.identifiability
    np.testing.assert_allclose(report["fisher_singular_values"], fisher, rtol=1e-6)
    v = np.linalg.eigh(scaled.T @ scaled)[1][:, 0]                  # smallest
    v *= np.sign(v[np.argmax(np.abs(v) >= 0.1 * np.abs(v).max())])   # first term > 0
    got = report["combinations"][0]
    np.testing.assert_allclose([got["coefficients"]["k"], got["coefficients"]["eta"]], v,
                               atol=1e-6)
    assert got["relative_stderr"] == pytest.approx(fisher[-1] ** -0.5, rel=1e-6)
    cov = np.linalg.inv(J.T @ J)
    corr = cov[0, 1] / math.sqrt(cov[0, 0] * cov[1, 1])
    assert abs(corr) > 0.3                            # not a trivial 0
    assert report["correlation"][0][1] == pytest.approx(corr, rel=1e-6)
    assert r.correlation[0, 1] == pytest.approx(corr, rel=1e-6)
    assert r.stderr["k"] == pytest.approx(math.sqrt(cov[0, 0]), rel=1e-6)


def test_two_identical_branches_are_not_identifiable_and_the_report_says_which():
    """Two Maxwell branches with the same constants: only the sum of their k is seen,
    so the scaled Fisher information is singular along ln(0.k) - ln(1.k)."""
    law = {"type": "generalized", "k_spring": 0.3,
           "branch": [{"type": "maxwell", "k": 0.6, "eta": 1.5},
                      {"type": "maxwell", "k": 0.6, "eta": 1.5}]}
    scene = daetissue.scene_from_dict(bar_scene(law, {"strain": [[0.0, 0.0], [0.5, 0.2]],
                                                      "end": 4.0}, {"every": 0.1}))
    r0 = daetissue.simulate(scene, rtol=1e-11, atol=1e-14)
    noise = 1e-3 * np.random.default_rng(5).standard_normal(r0.t.size)
    r = fit(scene, {"t": r0.t, "force": r0.force + noise}, ["k_spring", "0.k", "1.k"],
            max_nfev=3)
    report = r.identifiability
    sv = report["fisher_singular_values"]
    assert sv[-1] < 1e-10 * sv[0] and sv[-2] > 1e-3 * sv[0]
    comb = report["combinations"][0]["coefficients"]
    assert comb["0.k"] == pytest.approx(1 / math.sqrt(2), abs=1e-6)
    assert comb["1.k"] == pytest.approx(-1 / math.sqrt(2), abs=1e-6)
    assert comb["k_spring"] == pytest.approx(0.0, abs=1e-6)
    assert report["combinations"][0]["text"] == "0.707 ln(0.k) - 0.707 ln(1.k)"


def two_branch_active(every=0.4):
    law = {"type": "generalized", "k_spring": 0.27,
           "branch": [{"type": "active", "k": 0.97, "gamma": 0.98}]}
    return daetissue.scene_from_dict(bar_scene(law, {"strain": [[0.0, 0.0], [1.0, 0.3]],
                                                     "end": 10.0}, {"every": every}))


@pytest.mark.parametrize("sigma", ["absolute", "rescaled"])
def test_the_profile_interval_of_a_linear_model_is_the_wald_interval(sigma):
    """The active branch's resting length does not depend on k (3.24), so the force is
    linear in k_spring and 0.k: the profile of chi-square is the Wald parabola and its
    95% interval the Wald interval, with the chi-square quantile for known errors."""
    scene = two_branch_active()
    r0 = daetissue.simulate(scene, rtol=1e-11, atol=1e-14)
    sd = 0.004
    data = {"t": r0.t, "force": r0.force + sd * np.random.default_rng(8).standard_normal(
        r0.t.size)}
    weights = {"force": 1 / sd} if sigma == "absolute" else None
    r = fit(scene, data, ["k_spring", "0.k"], x0={"k_spring": 0.3, "0.k": 0.8},
            weights=weights, sigma=sigma, profile=True, jacobian="finite-difference")
    if sigma == "absolute":
        assert r.profile["threshold"] == pytest.approx(chi2.ppf(0.95, 1), rel=1e-12)
    for n in r.names:
        lo, hi = r.profile[n]["interval"]
        wlo, whi = r.ci95[n]
        assert (lo, hi) == pytest.approx((wlo, whi), abs=1e-6 * (whi - wlo))
        assert r.profile[n]["wald"] == pytest.approx((wlo, whi), rel=1e-12)
    assert r.profile["cost"]["runs"] > 0


def test_a_scene_without_sensitivities_falls_back_with_one_logged_line(caplog):
    """Exact switching restarts at every porosity switch, whose sensitivity jumps are
    not implemented: finite differences, said once."""
    scene = daetissue.scene_from_dict(bar_scene(
        POROUS_BAR, {"strain": [[0.0, 0.0], [1.0, 0.05]], "end": 2.0}, {"every": 0.1},
        {"switching": "exact"}))
    r0 = daetissue.simulate(scene)
    data = {"t": r0.t, "force": r0.force}
    with caplog.at_level(logging.WARNING, logger="daetissue.fit"):
        r = fit(scene, data, ["k"], x0={"k": 1.2 * POROUS_BAR["k"]}, max_nfev=2)
    reason = "<scene> switches its porosities 'exact', whose sensitivities are not implemented"
    assert r.jacobian_method == "finite-difference" and r.jacobian_reason == reason
    assert [rec.getMessage() for rec in caplog.records] == [
        f"fit: finite-difference Jacobian: {reason}"]
    assert r.to_json()["jacobian_method"] == "finite-difference"
    with pytest.raises(FitError) as err:
        fit(scene, data, ["k"], jacobian="sensitivity")
    assert str(err.value) == f"jacobian 'sensitivity': {reason}"
    with pytest.raises(FitError) as err:
        fit(scene, data, ["k"], jacobian="adjoint")
    assert str(err.value) == ("jacobian = 'adjoint': must be one of 'sensitivity', "
                              "'finite-difference'")


def test_cli_fit_reports_cost_identifiability_and_profiles(tmp_path, capsys):
    path = tmp_path / "maxwell.toml"
    path.write_text(toml_text(bar_scene({"type": "maxwell", "k": 1.0, "eta": 1.0},
                                        {"strain": [[0.0, EPS0]], "end": 4.0},
                                        {"every": 0.2})))
    t = np.arange(0.0, 4.0 + 1e-9, 0.2)
    write_data(tmp_path / "hold.csv", {"t": t, "force": EPS0 * K * np.exp(-K * t / ETA)
                                       + 1e-3 * np.random.default_rng(1).standard_normal(t.size)})
    out = tmp_path / "fit"
    assert main(["fit", str(path), str(tmp_path / "hold.csv"), "--parameters", "k", "eta",
                 "--jacobian", "finite-difference", "--profile", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "runs-equivalent" in printed and "Jacobian: finite-difference" in printed
    assert "least identifiable: " in printed and "profile 95% interval of eta: [" in printed
    saved = json.loads((out / "fit.json").read_text())
    assert saved["jacobian_method"] == "finite-difference"
    assert saved["cost"]["runs"] == saved["nfev"] + 2 * saved["njev"]
    assert len(saved["identifiability"]["fisher_singular_values"]) == 2
    for n in ("k", "eta"):
        lo, hi = saved["profile"][n]["interval"]
        assert lo < {"k": K, "eta": ETA}[n] < hi
    for name in ("fit.png", "identifiability.png", "profile.png"):
        assert (out / name).stat().st_size > 10000


def test_the_moduli_derivatives_are_central_differences_of_the_moduli():
    """G' and delta of sliding windows (4.23) differentiated along d(force)/dp against
    central differences of the model's moduli between two runs (steps 1e-3 relative:
    their error, from steps 1e-3 and 1e-4, is 4e-7 of the column's scale)."""
    from daetissue.apps.fitting import Model, as_data

    scene = daetissue.scene_from_dict(bar_scene(
        {"type": "active", "k": 1.3, "gamma": 0.7},
        {"strain": [[0.0, 0.0], [1.0, 0.05], [2.0, 0.05]], "end": 10.0,
         "oscillation": {"amplitude": 1e-2, "frequency": 0.75, "start": 2.0,
                         "end": 10.0}}, {"every": 0.05}))
    t = np.arange(5.0, 7.01, 0.5)
    data = as_data({"t": t, "G_storage": np.ones(t.size), "delta": np.ones(t.size)})
    model = Model(scene, data, ("k", "gamma"), 1e-11, 1e-14)
    x = np.array([1.3, 0.7])
    got = model.derivatives(x)
    fd = {k: np.empty((t.size, 2)) for k in got}
    for j in range(2):
        h = 1e-3 * x[j]
        up, down = model(x + h * np.eye(2)[j]), model(x - h * np.eye(2)[j])
        for k in fd:
            fd[k][:, j] = (up[k] - down[k]) / (2 * h)
    # delta = atan(gamma / omega) does not depend on k (3.39): its column is ~0
    assert np.abs(fd["delta"][:, 0]).max() < 1e-6 * np.abs(fd["delta"][:, 1]).max()
    for k in fd:
        scale = np.abs(fd[k]).max()
        assert scale > 1e-2
        np.testing.assert_allclose(got[k], fd[k], atol=2e-6 * scale)


def test_a_fit_shows_its_progress_on_stderr(capsys, monkeypatch):
    from daetissue.apps.fitting import FitProgress
    monkeypatch.setattr(FitProgress, "FIRST", 0.0)          # every point, at once
    monkeypatch.setattr(FitProgress, "EVERY_LOG", 0.0)
    scene, data = active_data()
    res = fit(scene, data, ["k", "gamma"], x0={"k": 1.6, "gamma": 0.25}, progress=True)
    lines = [ln for ln in capsys.readouterr().err.splitlines()
             if ln.startswith("daetissue fit: ")]
    assert len(lines) == len(res.history)                   # one per point (not a tty)
    assert lines[0].startswith("daetissue fit: 1 points, 1 runs, best weighted RMS ")
    assert f"best weighted RMS {res.residual_rms:.4g}," in lines[-1]
    quiet = fit(scene, data, ["k", "gamma"], x0={"k": 1.6, "gamma": 0.25})
    assert "daetissue fit:" not in capsys.readouterr().err and quiet.success
