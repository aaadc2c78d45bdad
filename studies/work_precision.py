"""Work-precision diagrams: IDA, the theta-scheme and SciPy on the same problems (issue 8).

For each scene: a reference run (IDA at tight tolerance), trusted because an
independent method agrees with it (stated per scene); then every method over its
range of tolerance or step, each point the median of several timed runs after a
warm-up, with its solver counts, failures kept as failures.  Writes
docs/figures/work_precision_<scene>.{csv,png} and a table of speed ratios at matched
error, docs/figures/work_precision_ratios.csv.

    python studies/work_precision.py [--quick] [--scenes bar,branches,grid,tissue]
                                     [--methods ida,theta,scipy] [--ratios-only]
"""

import argparse
import csv
import math
from pathlib import Path
import sys
import time

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import daetissue  # noqa: E402
from daetissue.apps import bench  # noqa: E402


def scene_bar(quick):
    s = daetissue.load_scene(ROOT / "models" / "fluidisation_single_bar.toml")
    end = 104.0 if quick else 1004.0
    return s.updated({"protocol.end": end, "protocol.oscillation.end": end})


def scene_branches(quick):
    s = daetissue.load_scene(ROOT / "models" / "relaxation_three_branch_active.toml")
    # quick: the 1 s ramp and 15 s of the hold (past the slow branch's 1/gamma = 12.5 s)
    # instead of 150 s; the theta runs, which dominate, cost in proportion to the end
    return s.updated({"protocol.end": 16.0}) if quick else s


def scene_grid(quick):
    s = daetissue.load_scene(ROOT / "models" / "fluidisation_grid.toml")
    end = 24.0 if quick else 100.0
    return s.updated({"geometry.nx": 20, "geometry.ny": 20, "protocol.end": end,
                      "protocol.oscillation.end": end, "output.every": 0.5})


def scene_tissue(quick):
    s = daetissue.load_scene(ROOT / "models" / "fluidisation_monolayer.toml")
    end = 24.0 if quick else 100.0
    return s.updated({"protocol.end": end, "protocol.oscillation.end": end,
                      "output.every": 0.5})


SCENES = {"bar": scene_bar, "branches": scene_branches, "grid": scene_grid,
          "tissue": scene_tissue}


def reference(name, scene, check=True):
    """The reference run and how far an independent method is from it (nan when not
    checked)."""
    ref = daetissue.simulate(scene, rtol=1e-11, atol=1e-14)
    if not ref.success:
        raise RuntimeError(f"{name}: the reference failed: {ref.message}")
    if not check:
        return ref, math.nan
    # independent check: the theta-scheme at two steps, Richardson-extrapolated
    dt = {"bar": 0.0025, "branches": 0.005, "grid": 0.005, "tissue": 0.005}[name]
    a = daetissue.simulate(scene, "theta", dt=dt)
    b = daetissue.simulate(scene, "theta", dt=dt / 2)
    extrapolated = b.force + (b.force - a.force) / 3
    agreement = float(np.abs(extrapolated - ref.force).max() / np.abs(ref.force).max())
    return ref, agreement


def family(method):
    """"ida", "theta" or "scipy": the groups that --methods selects."""
    return method.split()[0].rstrip(",")


def points(name, scene, ref, quick, methods=("ida", "theta", "scipy")):
    repeats = 1 if quick else 3
    out = []
    if "ida" not in methods:
        rtols = ()
    else:
        rtols = (1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10)
    for rtol in rtols:
        out.append(bench.daetissue_point(scene, ref, "ida", repeats, rtol=rtol,
                                         atol=rtol * 1e-3))
    if name in ("bar", "branches"):      # the other engine beside the default, CasADi's
        for rtol in rtols[2:]:
            p = bench.daetissue_point(scene, ref, "ida", repeats, rtol=rtol,
                                      atol=rtol * 1e-3, engine="scikit-sundae")
            p.method = "ida, scikit-sundae"
            out.append(p)
    if scene.law.n_switch and rtols:     # the same with every switch located
        for rtol in rtols[2::2]:
            p = bench.daetissue_point(scene, ref, "ida", repeats, rtol=rtol,
                                      atol=rtol * 1e-3, switching="recorded")
            p.method = "ida, switches recorded"
            out.append(p)
    steps = {"bar": (0.04, 0.02, 0.01, 0.005), "branches": (0.1, 0.05, 0.02, 0.01),
             "grid": (0.04, 0.02, 0.01), "tissue": (0.04, 0.02, 0.01)}[name]
    for theta in ((0.5, 1.0) if "theta" in methods else ()):
        for dt in steps:
            out.append(bench.daetissue_point(scene, ref, "theta", 1, dt=dt, theta=theta))
    # on tissues every SciPy right-hand side solves the force balance and every
    # Jacobian takes one right-hand side per state: a run is given a budget, and a run
    # that exceeds it is recorded as such (a lower bound on its time)
    tissue = name in ("grid", "tissue")
    budget = 120.0 if quick else (200.0 if tissue else 900.0)
    for method in (("LSODA", "BDF", "Radau") if "scipy" in methods else ()):
        over = None
        for rtol in ((1e-4, 1e-6) if tissue else (1e-4, 1e-6, 1e-8)):
            if over is not None:            # a tighter tolerance only takes longer
                out.append(bench.Point(f"scipy {method}", f"rtol {rtol:g}", rtol,
                                       f"not run: rtol {over:g} was over budget",
                                       math.nan))
                continue
            p = bench.scipy_point(scene, ref, method, rtol, 1 if tissue else repeats,
                                  budget=budget)
            if p.status.startswith("over"):
                over = rtol
            out.append(p)
    return out


def write(name, scene, agreement, pts, figures, methods):
    """Write the scene's table and diagram; rows of method families not rerun (not in
    ``methods``) are kept from the existing table.  Returns the table's points."""
    keys = ["method", "setting", "status", "error", "wall_s", "steps", "residual_evals",
            "jacobian_evals"]
    header = keys + ["state_errors", "walls", "reference_agreement"]
    path = figures / f"work_precision_{name}.csv"
    kept = []
    if path.exists() and set(methods) != {"ida", "theta", "scipy"}:
        with open(path, newline="") as fh:
            kept = [r for r in csv.DictReader(fh) if family(r["method"]) not in methods]
        if math.isnan(agreement) and kept:
            agreement = float(kept[0]["reference_agreement"])
    rows = [dict(zip(header, [getattr(p, k) for k in keys] + [
        ";".join(f"{k}={v:.3g}" for k, v in p.state_errors.items()),
        ";".join(f"{w:.4g}" for w in p.walls), f"{agreement:.3g}"])) for p in pts]
    order = {"ida": 0, "theta": 1, "scipy": 2}
    rows = sorted(rows + kept, key=lambda r: order[family(r["method"])])
    for r in rows:
        r["reference_agreement"] = f"{agreement:.3g}"
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=header)
        writer.writeheader()
        writer.writerows(rows)
    table = points_of(rows)
    from matplotlib.figure import Figure
    fig = Figure(figsize=(7, 5), layout="constrained")
    ax = fig.subplots()
    for method in dict.fromkeys(p.method for p in table):
        good = [p for p in table if p.method == method and p.status == "ok"
                and math.isfinite(p.error) and p.error > 0]
        if good:
            good.sort(key=lambda p: p.error)
            ax.loglog([p.wall_s for p in good], [p.error for p in good], "o-", label=method)
    ax.set_xlabel("wall time (s), median")
    ax.set_ylabel("max relative force error")
    ax.set_title(f"{name}: {scene.geometry.n_bars} bars, t_end = {scene.protocol.end:g} s")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.savefig(figures / f"work_precision_{name}.png", dpi=120)
    return table


def speed_ratios(name, pts):
    """Each method's wall time at errors 1e-4 and 1e-6 and IDA's speed-up over it."""
    out = []
    for target in (1e-4, 1e-6):
        by = {m: bench.time_at_error([p for p in pts if p.method == m], target)
              for m in dict.fromkeys(p.method for p in pts)}
        ida = by["ida"][0]
        for m, (w, extrapolated) in by.items():
            out.append({"scene": name, "error": target, "method": m, "wall_s": w,
                        "ida_speedup": (w / ida if (w and ida) else None),
                        "extrapolated": extrapolated or by["ida"][1]})
    return out


def points_of(rows):
    """Points (method, setting, status, error, wall) of rows of a scene's table."""
    return [bench.Point(r["method"], r["setting"], math.nan, r["status"],
                        float(r["error"]), wall_s=float(r["wall_s"])) for r in rows]


def from_table(path):
    """The points of a written work_precision_<scene>.csv."""
    with open(path, newline="") as fh:
        return points_of(csv.DictReader(fh))


def main(argv=None):
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", default=None, help="directory for the tables and figures "
                                                    "(default: docs/figures)")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--scenes", default="bar,branches,grid,tissue")
    parser.add_argument("--methods", default="ida,theta,scipy",
                        help="the method families to (re)run; the others' rows are kept")
    parser.add_argument("--ratios-only", action="store_true",
                        help="recompute the ratios table from the scenes' tables")
    args = parser.parse_args(argv)
    figures = Path(args.out) if args.out else ROOT / "docs" / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    ratios = []
    for name in args.scenes.split(","):
        if args.ratios_only:
            table = figures / f"work_precision_{name}.csv"
            if table.exists():
                ratios += speed_ratios(name, from_table(table))
            continue
        scene = SCENES[name](args.quick)
        start = time.perf_counter()
        methods = tuple(args.methods.split(","))
        full = set(methods) == {"ida", "theta", "scipy"}
        ref, agreement = reference(name, scene, check=full)
        print(f"{name}: reference (IDA rtol 1e-11) and extrapolated theta differ by "
              f"{agreement:.2e}", flush=True)
        pts = points(name, scene, ref, args.quick, methods)
        for p in pts:
            print(f"  {p.method:24s} {p.setting:22s} {p.status:10s} error {p.error:9.2e} "
                  f"wall {p.wall_s:8.3f} s steps {p.steps}", flush=True)
        ratios += speed_ratios(name, write(name, scene, agreement, pts, figures, methods))
        print(f"{name}: {time.perf_counter() - start:.0f} s", flush=True)
    # the ratios of scenes not run this time are kept
    path = figures / "work_precision_ratios.csv"
    done = {r["scene"] for r in ratios}
    if path.exists():
        with open(path, newline="") as fh:
            ratios = [r for r in csv.DictReader(fh) if r["scene"] not in done] + ratios
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=["scene", "error", "method", "wall_s",
                                                "ida_speedup", "extrapolated"],
                                restval="")
        writer.writeheader()
        writer.writerows(ratios)


if __name__ == "__main__":
    main()
