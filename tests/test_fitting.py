"""Parameter fitting (issue 7, point 5): recovery of the parameters that made synthetic
data, the confidence intervals, the moduli fit against (3.39), refusals, the command."""

import json
import math

import numpy as np
import pytest

import daetissue
from daetissue.apps.cli import main
from daetissue.apps.fitting import FitError, fit, read_data, write_data

from conftest import bar_scene, toml_text

RAMP_HOLD = {"strain": [[0.0, 0.0], [1.0, 0.3]], "end": 10.0}        # 3.5.3
ACTIVE = {"type": "active", "k": 1.0, "gamma": 0.5}


def ramp_scene():
    return daetissue.scene_from_dict(bar_scene(ACTIVE, RAMP_HOLD, {"every": 0.05}))


def truth_curve(scene):
    """Data from a run two decades tighter than the fits' rtol 1e-9, so that the model
    at the truth does not reproduce the data bit for bit."""
    result = daetissue.simulate(scene, rtol=1e-11, atol=1e-14)
    assert result.success, result.message
    return result.t, result.force


def test_synthetic_fit_with_noise_recovers_its_parameters_within_the_95_ci():
    """One noisy dataset (fixed seed).  An interval misses the truth in 5% of the
    datasets (seed 7 is one: its noise has a sample deviation of 0.87); the coverage
    rate over many datasets is measured in studies/fitting.py."""
    scene = ramp_scene()
    t, force = truth_curve(scene)
    noise = 0.01 * np.abs(force).max()                    # 1% of the peak force
    data = {"t": t, "force": force + noise * np.random.default_rng(3).standard_normal(t.size)}
    r = fit(scene, data, ["k", "gamma"], x0={"k": 1.6, "gamma": 0.25},
            jacobian="finite-difference")
    assert r.success and r.dof == t.size - 2 and not r.notes
    for name, true in ACTIVE.items():
        if name == "type":
            continue
        lo, hi = r.ci95[name]
        assert lo < true < hi
        assert abs(r.parameters[name] - true) < 0.01 * true
        assert 0 < r.stderr[name] < 0.01 * true
    # s estimates the noise, and the interval is t_0.975 standard errors wide each side
    assert r.residual_rms == pytest.approx(noise, rel=0.15)
    assert r.ci95["k"][1] - r.parameters["k"] == pytest.approx(1.972 * r.stderr["k"],
                                                               rel=1e-3)
    # one run per residual evaluation and per Jacobian column (forward differences);
    # the covariance reuses the runs of the last Jacobian
    assert r.n_runs == r.nfev + 2 * r.njev


def test_noise_free_three_branch_fit_recovers_the_published_values():
    scene = daetissue.load_scene("models/relaxation_three_branch_active.toml")
    t, force = truth_curve(scene)
    names = ["k_spring", "0.k", "1.k", "0.gamma", "1.gamma"]
    truth = dict(zip(names, (0.27, 0.97, 0.73, 0.98, 0.08)))
    start = {n: v * f for (n, v), f in zip(truth.items(), (1.3, 0.7, 1.4, 0.6, 1.5))}
    r = fit(scene, {"t": t, "force": force}, names, x0=start)
    assert r.success
    for n in names:
        assert r.parameters[n] == pytest.approx(truth[n], rel=1e-6)
    assert r.residual_rms < 1e-8


def test_moduli_fit_of_an_active_bar_recovers_k_and_gamma_from_3_39():
    """G', delta of (3.39) as data, the time-domain moduli of the run as the model."""
    k, gamma, f = 1.3, 0.7, 0.75
    scene = daetissue.scene_from_dict(bar_scene(
        {"type": "active", "k": 1.0, "gamma": 1.0},
        {"strain": [[0.0, 0.0]], "end": 16.0,
         "oscillation": {"amplitude": 1e-3, "frequency": f, "start": 0.0, "end": 16.0}},
        {"every": 0.05}))
    w = 2 * math.pi * f
    t = np.arange(8.0, 12.01, 0.5)                  # the transient exp(-gamma t) has died
    data = {"t": t, "G_storage": np.full(t.size, k * w**2 / (w**2 + gamma**2)),
            "delta": np.full(t.size, math.atan(gamma / w))}
    # finite differences: the moduli's derivatives on sensitivities are
    # test_fit_sensitivity.py's (a sensitivity run of one bar costs several plain ones)
    r = fit(scene, data, ["k", "gamma"], jacobian="finite-difference")
    assert r.success and r.kind == "moduli"
    assert r.parameters["k"] == pytest.approx(k, rel=1e-4)
    assert r.parameters["gamma"] == pytest.approx(gamma, rel=1e-4)
    assert set(r.curve) == {"t", "G_storage", "delta"}


def test_several_data_sets_are_fitted_together():
    """As the thesis fits its 5% and 10% stretches at once (4.5.2): one parameter
    vector, the residuals of both curves."""
    scenes = [daetissue.scene_from_dict(bar_scene(
        ACTIVE, {"strain": [[0.0, 0.0], [1.0, eps]], "end": 6.0}, {"every": 0.1}))
        for eps in (0.1, 0.3)]
    data = [dict(zip(("t", "force"), truth_curve(s))) for s in scenes]
    r = fit(scenes, data, ["k", "gamma"], x0={"k": 0.5, "gamma": 1.0},
            jacobian="finite-difference")
    assert r.success and len(r.curves) == 2 and r.dof == 2 * 61 - 2
    assert set(r.residual_rms_by_series) == {"force[0]", "force[1]"}
    assert r.parameters["k"] == pytest.approx(1.0, rel=1e-6)
    assert r.parameters["gamma"] == pytest.approx(0.5, rel=1e-6)
    with pytest.raises(FitError) as err:
        fit(scenes, data[:1], ["k"])
    assert str(err.value) == "give one data set per scene (2 scenes, 1 data sets)"


def test_scene_updated_reaches_a_branch_and_refuses_a_missing_one():
    scene = daetissue.load_scene("models/relaxation_three_branch_active.toml")
    assert scene.updated({"law.branch[1].gamma": 0.1}).law.params["1.gamma"] == 0.1
    with pytest.raises(daetissue.SceneError) as err:
        scene.updated({"law.branch[2].gamma": 0.1})
    assert str(err.value) == ("models/relaxation_three_branch_active.toml: "
                              "law.branch[2].gamma: no entry branch[2] (the scene has 2 "
                              "branch tables)")


EXPECTED = "expected 't,force' (force data) or 't,G_storage,delta' (moduli data)"


@pytest.mark.parametrize("text, message", [
    (None, "no such data file"),
    ("t,stress\n0,1\n1,2\n", f"line 1: columns 't,stress': {EXPECTED}"),
    ("0,1,2,3\n1,2,3,4\n", f"line 1: 4 columns: {EXPECTED}"),
    ("t,force\n0,0\n1\n", "line 3: 1 columns, expected 2 (t, force)"),
    ("t,force\n0,0\n1,abc\n", "line 3, column force: 'abc' is not a number"),
    ("# a comment\n0,0\n1,nan\n", "line 3, column force: 'nan' is not a finite number"),
    ("t,force\n0,0\n2,1\n1,2\n", "line 4: t = 1 is not after t = 2 (times must increase)"),
    ("t,force\n", "no data rows after the header"),
])
def test_data_file_refusals_are_one_line(tmp_path, text, message):
    path = tmp_path / "data.csv"
    if text is not None:
        path.write_text(text)
    with pytest.raises(FitError) as err:
        read_data(path)
    assert str(err.value) == f"{path}: {message}"


def test_parameter_and_bound_refusals(tmp_path):
    scene = ramp_scene()
    data = {"t": [0.0, 1.0, 2.0, 3.0], "force": [0.0, 0.2, 0.1, 0.05]}
    cases = [
        (dict(parameters=["k", "foo"]), "parameter 'foo': not a parameter of the active "
                                        "law of <scene> (its parameters: k, gamma, ec)"),
        (dict(parameters=["k"], bounds={"k": (2.0, 3.0)}),
         "bounds of 'k': x0 = 1 lies outside [2, 3]"),
        (dict(parameters=["k"], bounds={"gamma": (0, 1)}),
         "bounds of 'gamma': not among the fitted parameters (k)"),
        (dict(parameters=["k"], bounds={"k": (3.0, 2.0)}),
         "bounds of 'k': lower 3 is not below upper 2"),
        (dict(parameters=["k", "gamma", "ec", "k"]), "parameter 'k' is given twice"),
    ]
    for kwargs, message in cases:
        with pytest.raises(FitError) as err:
            fit(scene, data, **kwargs)
        assert str(err.value) == message
    with pytest.raises(FitError) as err:
        fit(scene, {"t": [0.0, 20.0], "force": [0.0, 0.0]}, ["k"])
    assert str(err.value) == "<data>: t = 20 lies outside the scene's protocol [0, 10] s"
    # a start the law refuses is a failed run at x0, reported with the law's message
    porous = daetissue.scene_from_dict(bar_scene(
        {"type": "porous", "k": 1.0, "gamma0": 1.0, "c1": 1.0, "c2_plus": 0.01,
         "c2_minus": 0.001, "c3": 4.0, "P0": 1.0}, RAMP_HOLD))
    with pytest.raises(FitError) as err:
        fit(porous, data, ["c2_minus"], x0={"c2_minus": 0.02})
    assert str(err.value) == ("the model run at x0 failed: <scene>: law.c2_minus: = 0.02 "
                              "exceeds c2_plus = 0.01 (the model needs c2_plus >= "
                              "c2_minus)")


def test_cli_fit_writes_fit_json_and_png(tmp_path, capsys):
    scene_path = tmp_path / "ramp.toml"
    scene_path.write_text(toml_text(bar_scene(ACTIVE, RAMP_HOLD, {"every": 0.05})))
    t, force = truth_curve(ramp_scene())
    rng = np.random.default_rng(3)
    write_data(tmp_path / "data.csv", {"t": t[::4], "force": force[::4] + 0.002
                                       * rng.standard_normal(t[::4].size)})
    out = tmp_path / "fit"
    assert main(["fit", str(scene_path), str(tmp_path / "data.csv"), "--parameters", "k",
                 "gamma", "--x0", "k=1.5", "--bounds", "gamma=0.01:5",
                 "--jacobian", "finite-difference", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "95% CI" in printed and f"-> {out / 'fit.json'}" in printed
    saved = json.loads((out / "fit.json").read_text())
    assert saved["names"] == ["k", "gamma"] and saved["success"] is True
    assert saved["bounds"]["gamma"] == [0.01, 5.0] and saved["x0"]["k"] == 1.5
    for n in ("k", "gamma"):
        lo, hi = saved["ci95"][n]
        assert lo < ACTIVE[n] < hi
    assert len(saved["curve"]["force"]["model"]) == t[::4].size
    assert (out / "fit.png").stat().st_size > 10000
    # bad input: one line, exit 2, nothing written
    assert main(["fit", str(scene_path), str(tmp_path / "none.csv"), "--parameters", "k",
                 "--out", str(tmp_path / "never")]) == 2
    err = capsys.readouterr().err
    assert err == f"daetissue: error: {tmp_path / 'none.csv'}: no such data file\n"
    assert not (tmp_path / "never").exists()


def test_the_fitting_study_runs_in_its_quick_form(tmp_path):
    """studies/fitting.py, the Jacobian table and the noise-free 5.3.2 fits, written
    into a temporary directory (the full study writes docs/figures)."""
    import csv
    import subprocess
    import sys
    from pathlib import Path

    script = Path(__file__).resolve().parents[1] / "studies" / "fitting.py"
    done = subprocess.run([sys.executable, str(script), "--quick", "--only",
                           "jacobian,three_branch", "--out", str(tmp_path)],
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    rows = list(csv.DictReader(open(tmp_path / "fitting_three_branch.csv")))
    assert {r["case"] for r in rows} == {"three-branch active", "three-branch maxwell"}
    assert max(abs(float(r["rel_error"])) for r in rows) < 1e-6
    jac = {(r["rtol"], r["step"]): float(r["max_rel_error"])
           for r in csv.DictReader(open(tmp_path / "fitting_jacobian.csv"))}
    assert jac[("1e-09", "forward 1e-05")] < 2e-5           # the default step's error
    assert (tmp_path / "fitting_three_branch.png").exists()
