"""Fitting to experimental data (issue 16, Build 2): mapped columns and units, a
standard-deviation column, absolute against rescaled covariance."""

import json

import numpy as np
import pytest
from scipy.optimize import curve_fit

import daetissue
from daetissue.apps.fit_data import covariance, read_measured, sigma_weights
from daetissue.apps.fitting import FitError, fit


def test_columns_units_and_sigma_are_mapped(tmp_path):
    (tmp_path / "lab.csv").write_text("# rheometer export\nsample,time_min,F_nN,sd_nN\n"
                                      "a,0,0.0,0.5\nb,0.5,2.0,0.5\nc,1.0,3.0,0.25\n")
    d = read_measured(tmp_path / "lab.csv", {"t": "time_min", "force": "F_nN",
                                             "sigma": "sd_nN"},
                      scale={"t": 60.0, "force": 1e-3})
    assert d.kind == "force"
    np.testing.assert_array_equal(d.t, [0.0, 30.0, 60.0])
    np.testing.assert_allclose(d.series["force"], [0.0, 2e-3, 3e-3], rtol=1e-15)
    np.testing.assert_allclose(d.sigma["force"], [5e-4, 5e-4, 2.5e-4], rtol=1e-15)
    np.testing.assert_allclose(sigma_weights(d)["force"], [2000.0, 2000.0, 4000.0])


def test_moduli_with_delta_in_degrees(tmp_path):
    (tmp_path / "m.csv").write_text("t,Gp,d_deg,sd_d\n10,1.0,30,3\n20,0.9,45,3\n")
    d = read_measured(tmp_path / "m.csv", {"t": "t", "G_storage": "Gp", "delta_deg": "d_deg",
                                           "sigma_delta": "sd_d"})
    assert d.kind == "moduli"
    np.testing.assert_allclose(d.series["delta"], [np.pi / 6, np.pi / 4])
    np.testing.assert_allclose(d.sigma["delta"], np.radians([3.0, 3.0]))
    with pytest.raises(FitError, match="no standard deviations for G_storage"):
        sigma_weights(d)


@pytest.mark.parametrize("text, columns, expected", [
    ("t,F\n0,1\n", {"t": "t", "force": "F_nN"},
     "column 'F_nN' (force) not in the header (columns: t, F)"),
    ("t,F,s\n0,1,0.1\n1,2,0\n", {"t": "t", "force": "F", "sigma": "s"},
     "line 3, column s: sigma = 0 must be a finite number > 0"),
    ("t,F\n0,1\n1,x\n", {"t": "t", "force": "F"}, "line 3, column F: 'x' is not a number"),
    ("t,F\n0,1\n0,2\n", {"t": "t", "force": "F"}, "line 3: t = 0 is not after t = 0"),
    ("t,F\n0,1\n", {"t": "t", "stress": "F"}, "map 'force' (force data) or 'G_storage'"),
])
def test_bad_data_files_are_refused_in_one_line(tmp_path, text, columns, expected):
    (tmp_path / "d.csv").write_text(text)
    with pytest.raises(FitError) as info:
        read_measured(tmp_path / "d.csv", columns)
    assert expected in str(info.value) and "\n" not in str(info.value)


def test_covariance_matches_curve_fit_absolute_and_rescaled():
    rng = np.random.default_rng(1)
    x = np.linspace(0, 1, 30)
    sigma = 0.05 + 0.1 * x
    y = 0.3 + 2.0 * x + sigma * rng.standard_normal(x.size)
    line = lambda x, a, b: a + b * x
    for absolute in (True, False):
        p, pcov = curve_fit(line, x, y, sigma=sigma, absolute_sigma=absolute)
        J = np.column_stack([1 / sigma, x / sigma])
        r = (line(x, *p) - y) / sigma
        cov, factor = covariance(J, r, absolute)
        np.testing.assert_allclose(cov, pcov, rtol=1e-6)
        assert factor == pytest.approx(1.959964 if absolute else 2.048407, abs=1e-6)


def _measured_bar(tmp_path, seed):
    """An elastic bar (k = 1) and a noisy measured force k e of it with k = 1.3 and a
    standard-deviation column, written as f.csv with named columns and read back:
    (scene, data, strain e, sigma, force)."""
    scene = daetissue.scene_from_dict({
        "geometry": {"type": "bar"}, "law": {"type": "elastic", "k": 1.0},
        "protocol": {"strain": [[0.0, 0.0], [4.0, 0.1]], "end": 4.0}})
    t = np.linspace(0.5, 4.0, 15)
    e = 0.1 * t / 4.0
    sigma = 0.002 + 0.01 * e
    force = 1.3 * e + sigma * np.random.default_rng(seed).standard_normal(t.size)
    np.savetxt(tmp_path / "f.csv", np.column_stack([t, force, sigma]), delimiter=",",
               header="time,F,sd", comments="", fmt="%.17g")
    data = read_measured(tmp_path / "f.csv", {"t": "time", "force": "F", "sigma": "sd"})
    return scene, data, e, sigma, force


def test_a_weighted_fit_of_one_bar_has_the_closed_form_estimate_and_error(tmp_path):
    """An elastic bar's force is k times the strain: the weighted least-squares estimate
    is sum(e d / s^2) / sum(e^2 / s^2), its absolute standard error 1 / sqrt(sum(e^2/s^2))."""
    scene, data, e, sigma, force = _measured_bar(tmp_path, seed=4)
    result = fit(scene, data, ["k"], weights=sigma_weights(data))
    w = 1 / sigma**2
    k_hat = np.sum(w * e * force) / np.sum(w * e**2)
    assert result.parameters["k"] == pytest.approx(k_hat, rel=1e-7)
    r = result.curve["force"]["residual"] / sigma
    cov, factor = covariance(result.jacobian, r, absolute=True)
    assert np.sqrt(cov[0, 0]) == pytest.approx(1 / np.sqrt(np.sum(w * e**2)), rel=1e-5)
    rescaled, _ = covariance(result.jacobian, r, absolute=False)
    # the rescaled error is the fit's own (s^2 (J^T J)^-1 of the same weighted residuals)
    assert np.sqrt(rescaled[0, 0]) == pytest.approx(result.stderr["k"], rel=1e-9)


def test_fit_with_known_errors_takes_them_from_the_data(tmp_path):
    """fit(sigma="absolute") on data with a standard-deviation column weights by 1/sigma
    itself and gives the absolute standard error 1/sqrt(sum(e^2/s^2)) and the normal
    quantile's interval; the default rescales by the residuals' variance."""
    scene, data, e, sigma, force = _measured_bar(tmp_path, seed=5)
    absolute = fit(scene, data, ["k"], sigma="absolute")
    w = 1 / sigma**2
    assert absolute.parameters["k"] == pytest.approx(np.sum(w * e * force)
                                                    / np.sum(w * e**2), rel=1e-7)
    se = 1 / np.sqrt(np.sum(w * e**2))
    assert absolute.stderr["k"] == pytest.approx(se, rel=1e-5)
    lo, hi = absolute.ci95["k"]
    assert (hi - lo) / 2 == pytest.approx(1.959963984540054 * se, rel=1e-5)
    assert absolute.options["sigma"] == "absolute"
    rescaled = fit(scene, data, ["k"])
    s2 = np.sum(w * (force - rescaled.parameters["k"] * e) ** 2) / (e.size - 1)
    assert rescaled.stderr["k"] == pytest.approx(np.sqrt(s2) * se, rel=1e-5)
    with pytest.raises(FitError, match="^sigma = 'known': must be one of 'rescaled', "
                                       "'absolute'$"):
        fit(scene, data, ["k"], sigma="known")


def test_fit_command_reads_mapped_columns_with_known_errors(tmp_path, capsys):
    from daetissue.apps.cli import main

    scene = tmp_path / "bar.toml"
    scene.write_text('[geometry]\ntype = "bar"\n[law]\ntype = "elastic"\nk = 1.0\n'
                     '[protocol]\nstrain = [[0.0, 0.0], [4.0, 0.1]]\nend = 4.0\n')
    _, _, e, sigma, force = _measured_bar(tmp_path, seed=6)
    code = main(["fit", str(scene), str(tmp_path / "f.csv"), "--parameters", "k",
                 "--columns", "t=time,force=F,sigma=sd", "--sigma", "absolute",
                 "--out", str(tmp_path / "fit")])
    assert code == 0
    w = 1 / sigma**2
    k_hat = np.sum(w * e * force) / np.sum(w * e**2)
    report = json.loads((tmp_path / "fit" / "fit.json").read_text())
    assert report["parameters"]["k"] == pytest.approx(k_hat, rel=1e-7)
    assert report["stderr"]["k"] == pytest.approx(1 / np.sqrt(np.sum(w * e**2)), rel=1e-5)
    assert report["options"]["sigma"] == "absolute"
