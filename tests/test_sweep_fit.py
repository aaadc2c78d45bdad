"""Fits in parallel (issue 15): the Jacobian's columns on workers, several data files
jointly or separately, multi-start fits."""

import json

import numpy as np
import pytest

import daetissue
from daetissue.apps.cli import main
from daetissue.apps.fitting import fit, write_data
from daetissue.apps.parallel_fit import fit_parallel, start_points

from conftest import bar_scene, toml_text
from test_sweep import worker_pool

RAMP_HOLD = {"strain": [[0.0, 0.0], [1.0, 0.3]], "end": 6.0}          # 3.5.3


def scene(k=1.0, gamma=0.5):
    return daetissue.scene_from_dict(bar_scene({"type": "active", "k": k, "gamma": gamma},
                                               RAMP_HOLD, {"every": 0.2}))


def data(k, gamma=0.5):
    r = daetissue.simulate(scene(k, gamma), rtol=1e-11, atol=1e-14)
    return {"t": r.t, "force": r.force}


@pytest.fixture(scope="module")
def pool():
    with worker_pool() as p:
        yield p


def test_the_jacobian_on_workers_gives_the_serial_fit(pool):
    """The same trial points, the same runs: the parallel fit is the serial one."""
    d = data(1.3, 0.7)
    x0 = {"k": 0.8, "gamma": 0.4}
    serial = fit(scene(), d, ["k", "gamma"], x0=x0, jacobian="finite-difference")
    parallel = fit(scene(), d, ["k", "gamma"], x0=x0, executor=pool)
    assert parallel.parameters == serial.parameters
    assert parallel.n_runs == serial.n_runs and parallel.njev == serial.njev
    assert parallel.parameters["k"] == pytest.approx(1.3, rel=1e-6)
    assert parallel.parameters["gamma"] == pytest.approx(0.7, rel=1e-6)


def test_start_points_are_drawn_in_the_bounds():
    points = start_points(scene(), ["k", "gamma"], {"gamma": (0.1, 2.0)}, {"k": 2.0},
                          starts=50, seed=4)
    assert points[0] == {"k": 2.0, "gamma": 0.5}
    k = np.array([p["k"] for p in points[1:]])
    gamma = np.array([p["gamma"] for p in points[1:]])
    assert np.all((0.2 <= k) & (k <= 20.0))          # a decade either side of k's start
    assert np.all((0.1 <= gamma) & (gamma <= 2.0))
    assert np.log10(k / 2.0).min() < -0.5 < 0.5 < np.log10(k / 2.0).max()
    assert start_points(scene(), ["k"], starts=3, seed=4) == \
        start_points(scene(), ["k"], starts=3, seed=4)           # reproducible


def test_multi_start_keeps_the_best_fit(pool):
    d = data(1.3, 0.7)
    [best] = fit_parallel(scene(), [d], ["k", "gamma"], starts=3, seed=1, executor=pool)
    listed = [s["residual_rms"] for s in best.options["starts"]]
    assert len(listed) == 3 and best.residual_rms == min(listed)
    assert best.notes[-1].startswith("best of 3 starts (seed 1); residual RMS of each: ")
    assert best.parameters["k"] == pytest.approx(1.3, rel=1e-6)


def test_cli_fits_files_separately_in_parallel_and_jointly(tmp_path, capsys):
    path = tmp_path / "ramp.toml"
    path.write_text(toml_text(bar_scene({"type": "active", "k": 1.0, "gamma": 0.5},
                                        RAMP_HOLD, {"every": 0.2})))
    for k in (1.0, 2.0):
        write_data(tmp_path / f"k{k:g}.csv", data(k))
    files = [str(tmp_path / "k1.csv"), str(tmp_path / "k2.csv")]
    out = tmp_path / "fits"
    assert main(["fit", str(path), *files, "--parameters", "k", "--separately",
                 "--jobs", "2", "--out", str(out)]) == 0
    for k, stem in ((1.0, "k1"), (2.0, "k2")):
        saved = json.loads((out / stem / "fit.json").read_text())
        assert saved["parameters"]["k"] == pytest.approx(k, rel=1e-6)
    # jointly: one k for both curves; the force is linear in k, so the least-squares k
    # is sum(f1 f) / sum(f1^2) with f1 the force at k = 1: (1 + 2) / 2 for these data
    assert main(["fit", str(path), *files, "--parameters", "k",
                 "--out", str(tmp_path / "joint")]) == 0
    saved = json.loads((tmp_path / "joint" / "fit.json").read_text())
    assert saved["parameters"]["k"] == pytest.approx(1.5, rel=1e-6)
    assert len(saved["curves"]) == 2
    printed = capsys.readouterr().out
    assert f"fitted to 62 times of {files[0]}, {files[1]}" in printed
