"""The measurement studies (core timing, integrator table, switching, linear probe,
scaling, work-precision) run in a quick form, and what they measure is consistent."""

import csv
import importlib
from pathlib import Path
import sys

import numpy as np

STUDIES = Path(__file__).resolve().parents[1] / "studies"
sys.path.insert(0, str(STUDIES))


def run(name, tmp_path, *argv):
    importlib.import_module(name).main(["--out", str(tmp_path), *argv])


def rows(path):
    return list(csv.DictReader(open(path)))


def test_core_timing(tmp_path):
    run("core_timing", tmp_path, "--quick")
    table = rows(tmp_path / "core_timing.csv")
    assert {(r["scene"], r["rtol"]) for r in table} == {
        (s, t) for s in ("fluidisation_single_bar", "fluidisation_grid")
        for t in ("1e-06", "1e-08")}
    for r in table:
        assert r["status"] == "ok" and int(r["steps"]) > 0
        assert 0 < float(r["residual_s"]) < float(r["wall_s"])


def test_integrator_table(tmp_path):
    run("integrator_table", tmp_path, "--quick")
    table = rows(tmp_path / "integrator_table_quick.csv")
    assert float(table[0]["reference_agreement"]) < 1e-8      # two methods agree
    ida = [float(r["error"]) for r in table if r["method"] == "ida"]
    assert ida == sorted(ida, reverse=True) or ida[-1] < 1e-2 * ida[0]
    half = [float(r["error"]) for r in table if r["method"] == "theta" and r["theta"] == "0.5"]
    one = [float(r["error"]) for r in table if r["method"] == "theta" and r["theta"] == "1.0"]
    assert all(2.5 < a / b < 4.5 for a, b in zip(half, half[1:]))   # order 2
    assert all(1.7 < a / b < 2.3 for a, b in zip(one, one[1:]))     # order 1


def test_switching(tmp_path):
    run("switching", tmp_path, "--quick", "--only", "bar, 1%")
    table = [r for r in rows(tmp_path / "switching_quick.csv") if r["scene"].startswith("bar")]
    for rtol in ("1e-06", "1e-08"):
        by = {r["switching"]: r for r in table if r["rtol"] == rtol}
        assert by["continuous"]["steps"] == by["recorded"]["steps"]     # nothing changed
        assert by["continuous"]["force_error"] == by["recorded"]["force_error"]
        assert int(by["recorded"]["switches"]) == int(by["exact"]["switches"]) > 50


def test_linear_probe(tmp_path):
    run("linear_probe", tmp_path, "--quick")
    table = {float(r["amplitude"]): r for r in rows(tmp_path / "linear_probe_quick.csv")}
    assert float(table[1e-4]["G_storage_max_rel_diff"]) < 1e-3
    assert float(table[1e-3]["G_storage_max_rel_diff"]) < 1e-3
    # the ratchet: a finite oscillation raises P, the more the larger it is
    ratchet = [float(table[a]["ratchet"]) for a in (1e-3, 1e-2, 1e-1)]
    assert ratchet[0] < ratchet[1] < ratchet[2] and ratchet[2] > 0
    assert float(table[1e-3]["speedup"]) > 2


def test_scaling(tmp_path):
    run("scaling", tmp_path, "--sizes", "10", "--kinds", "grid", "--solvers", "condensed")
    (row,) = rows(tmp_path / "scaling.csv")
    assert row["status"] == "ok" and row["cells"] == "100" and row["bars"] == "261"
    assert row["linear_solver"] == "condensed" and float(row["peak_rss_mb"]) > 0


def test_work_precision(tmp_path):
    run("work_precision", tmp_path, "--quick", "--scenes", "branches")
    table = rows(tmp_path / "work_precision_branches.csv")
    ida = [float(r["error"]) for r in table if r["method"] == "ida" and r["status"] == "ok"]
    assert ida[-1] < 1e-6 < ida[0]
    assert float(table[0]["reference_agreement"]) < 1e-6
    methods = {r["method"] for r in table}
    assert {"theta 0.5", "theta 1", "scipy LSODA", "scipy BDF", "scipy Radau"} <= methods
    assert (tmp_path / "work_precision_branches.png").exists()
    assert rows(tmp_path / "work_precision_ratios.csv")
