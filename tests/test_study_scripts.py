"""The measurement studies (core timing, integrator table, switching, linear probe,
scaling, linear solvers, cycle cost, work-precision) run in a quick form, and what they measure is consistent."""

import csv
import importlib
from pathlib import Path
import sys

import numpy as np
import pytest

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


def test_scaling(tmp_path):
    run("scaling", tmp_path, "--sizes", "10", "--kinds", "grid", "--solvers", "condensed")
    (row,) = rows(tmp_path / "scaling.csv")
    assert row["status"] == "ok" and row["cells"] == "100" and row["bars"] == "261"
    assert row["linear_solver"] == "condensed" and float(row["peak_rss_mb"]) > 0
    assert (tmp_path / "scaling.png").exists()


def test_linear_solvers(tmp_path):
    run("linear_solvers", tmp_path, "--sizes", "3", "--kinds", "recovery")
    table = rows(tmp_path / "linear_solvers.csv")
    assert {r["linear_solver"] for r in table} == {"dense", "sparse", "condensed"}
    for r in table:                 # every path solves the same problem
        assert r["status"] == "ok" and float(r["force_error"]) < 1e-4
    assert (tmp_path / "linear_solvers.png").exists()


def test_cycle_cost(tmp_path):
    run("cycle_cost", tmp_path, "--sizes", "3", "--cycles", "2")
    (row,) = rows(tmp_path / "cycle_cost.csv")
    assert row["status"] == "ok" and row["cells"] == "9"
    # the step is set by the oscillation: tens of steps per cycle
    assert 10 < float(row["steps_per_cycle"]) < 200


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


def test_time_at_error_interpolates_and_extrapolates_log_log():
    from daetissue.apps.bench import Point, time_at_error

    # a method on the line wall = 1e-3 error^(-1/2): exact in log-log
    pts = [Point("m", "", 0.0, "ok", e, wall_s=1e-3 * e ** -0.5) for e in (1e-2, 1e-4)]
    pts.append(Point("m", "", 0.0, "failed", float("nan")))       # failures are skipped
    wall, extrapolated = time_at_error(pts, 1e-3)
    assert wall == pytest.approx(1e-3 * 1e-3 ** -0.5) and not extrapolated
    wall, extrapolated = time_at_error(pts, 5e-5)                   # 2x beyond the end
    assert wall == pytest.approx(1e-3 * 5e-5 ** -0.5) and extrapolated
    assert time_at_error(pts, 1e-5) == (None, False)                # 10x beyond: no


def test_refactor_check_machinery(tmp_path):
    # the repository against itself: tests the comparison, not the refactor
    root = str(STUDIES.parent)
    assert importlib.import_module("refactor_check").main(
        ["--quick", "--old", root, "--new", root, "--out", str(tmp_path)]) == 0
    table = rows(tmp_path / "refactor_check_quick.csv")
    runs = {(r["scene"], r["method"]) for r in table}
    assert runs == {("maxwell_exponential_fig3_5", "ida"), ("maxwell_exponential_fig3_5",
                                                            "theta"), ("elastic_grid", "ida")}
    for run_ in runs:
        columns = {r["column"] for r in table if (r["scene"], r["method"]) == run_}
        assert {"t", "strain", "force", "force_fixed"} <= columns
    assert all(float(r["max_rel_diff"]) == 0.0 and r["passed"] == "True" for r in table)
    assert all(r["old_steps"] == r["new_steps"] != "0" for r in table)
    timing = {r["scene"]: r for r in rows(tmp_path / "refactor_timing_quick.csv")}
    assert set(timing) == {"fluidisation_single_bar", "fluidisation_grid"}
    for r in timing.values():
        ratio = float(r["new_median_s"]) / float(r["old_median_s"])
        assert float(r["ratio_new_old"]) == pytest.approx(ratio)
        assert float(r["ratio_min_new_old"]) == pytest.approx(
            float(r["min_new_s"]) / float(r["min_old_s"]))


def test_refactor_check_sees_a_difference(tmp_path):
    from refactor_check import compare_series

    def series(name, force, header="t,strain,force"):
        path = tmp_path / name
        path.write_text(header + "\n" + "".join(f"{t},0.0,{f}\n" for t, f in
                                                zip((0.0, 1.0, 2.0), force)))
        return path

    old = series("old.csv", (0.0, 2.0, -4.0))
    out = compare_series(old, series("new.csv", (0.0, 2.0, -4.0 + 4e-9)))
    assert out["t"] == (0.0, 2.0, 0.0) and out["strain"] == (0.0, 0.0, 0.0)
    assert out["force"][2] == pytest.approx(1e-9, rel=1e-6)   # scaled by max |force| = 4
    assert compare_series(old, series("nan.csv", (0.0, float("nan"), -4.0)))["force"][2] \
        == float("inf")
    assert compare_series(old, series("cols.csv", (0.0, 2.0, -4.0), "t,strain,F")) == (
        "columns differ: old ['t', 'strain', 'force'], new ['t', 'strain', 'F']")
    short = tmp_path / "short.csv"
    short.write_text("t,strain,force\n0.0,0.0,0.0\n")
    assert compare_series(old, short) == "rows differ: old 3, new 1"


def test_factorisation_levers(tmp_path):
    run("factorisation_levers", tmp_path, "--sizes", "10", "--repeats", "1", "--run-max",
        "10", "--eig-max", "10")
    table = rows(tmp_path / "factorisation_levers.csv")
    by = {(r["state"], r["method"]): r for r in table}
    assert {s for s, _ in by} == {"stretched", "compressed_eq", "compressed", "softened"}
    assert {m for _, m in by} == {"superlu_mmd_sym", "superlu_diag_pivot", "cholespy"} | {
        f"amg_{k}_{a}" for k in ("rigid", "scalar") for a in ("cg", "gmres")}
    for (state, method), r in by.items():
        assert float(r["asymmetry"]) < 1e-14                   # symmetric to round-off
        definite = state in ("stretched", "compressed_eq")
        # CHOLMOD's verdict agrees with ARPACK's smallest eigenvalue
        assert r["positive_definite"] == str(definite)
        assert (float(r["lambda_min"]) > 0) == definite
        if method.startswith("superlu") or (method == "cholespy" and definite):
            assert float(r["residual"]) < 1e-10
        if method == "cholespy" and not definite:
            assert r["note"] == "cholespy refuses: Matrix is not positive definite!"
        if method.endswith("_cg") and definite:                 # CG to 1e-8 converges
            assert r["note"] == "" and float(r["residual"]) <= 1.01e-8
        assert int(r["ida_solves"]) >= int(r["ida_setups"]) > 0


def test_condensed_stiffness_is_the_schur_complement():
    import scipy.sparse.linalg as spla
    from factorisation_levers import System, affine, condensed_stiffness, grid_scene

    system = System(grid_scene(6))
    y, drive = affine(system, 0.05)
    K, J, reduce = condensed_stiffness(system, y, drive)
    r = np.random.default_rng(1).standard_normal(system.n)
    whole = spla.spsolve(J.tocsc(), r)[:system.n_x]            # the whole iteration matrix
    assert np.abs(spla.spsolve(K, reduce(r)) - whole).max() < 1e-10 * np.abs(whole).max()
    # the affine state: every free node moved by 5% of its height above the fixed side
    X = system.layout.X_flat.reshape(-1, 2)
    free = system.layout.dof[:, 1] >= 0
    assert np.allclose(y[system.layout.dof[free, 1]], 0.05 * (X[free, 1] - X[:, 1].min()))


def test_grid_levers(tmp_path):
    # the quick grid: the condensed path's compiled loops change no bit of the run
    # (the same steps and force error as numpy's); the scaled product makes one
    # preconditioner solve per Newton iteration
    run("grid_levers", tmp_path, "--quick", "--only",
        "condensed, numpy loops;condensed;condensed, scaled")
    table = {r["configuration"]: r for r in rows(tmp_path / "grid_levers_quick.csv")}
    numpy_loops, compiled = table["condensed, numpy loops"], table["condensed"]
    for key in ("steps", "residual_evals", "preconditioner_solves", "error"):
        assert numpy_loops[key] == compiled[key]
    scaled = table["condensed, scaled"]
    assert 0 < int(scaled["preconditioner_solves"]) <= int(scaled["residual_evals"])
    assert all(float(r["error"]) < 1e-5 for r in table.values())
