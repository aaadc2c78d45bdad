"""Scaling to thousands of cells (issue 8): wall time, steps, Jacobians, peak memory.

Porous grids and irregular synthetic monolayers from about 100 to 10,000 cells under
the transient stretch (0 -> 10% at 2 s -> 0 at 4 s) followed by 150 s of recovery, at
rtol 1e-6 (atol 1e-9), with each of IDA's linear-algebra paths: "sparse" (SuperLU_MT
on the whole iteration matrix) and "condensed" (GMRES preconditioned by the exact
solve through the positions only).  Each run is its own process, so that its peak
resident memory is its own.  Fits the exponent of wall time in the number of bars.

    python studies/scaling.py [--quick] [--sizes 10,18,32,56,100]
"""

import argparse
import csv
import json
from pathlib import Path
import subprocess
import sys

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

WORKER = r"""
import json, resource, sys, time, tempfile
sys.path.insert(0, {root!r})
import numpy as np
import daetissue
kind, n, solver = sys.argv[1], int(sys.argv[2]), sys.argv[3]
grid = daetissue.load_scene({root!r} + "/models/fluidisation_grid.toml")
changes = {{"protocol.oscillation": None, "protocol.end": 154.0, "output.every": 7.7}}
if kind == "grid":
    scene = grid.updated(dict(changes, **{{"geometry.nx": n, "geometry.ny": n}}))
else:
    from daetissue.scene.synthetic import make_tissue
    from daetissue.scene.points import write_points
    path = tempfile.mktemp(suffix=".csv")
    write_points(path, make_tissue(n * n, "rect", "random", 1, 0.3))
    raw = dict(grid.raw)
    raw["geometry"] = {{"type": "points", "file": path}}
    scene = daetissue.scene_from_dict(raw, "tissue.toml").updated(changes)
daetissue.simulate(scene.updated({{"protocol.end": 0.2, "protocol.strain": [[0.0, 0.0]]}}),
                   linear_solver=solver)                    # compile the kernels first
start = time.perf_counter()
r = daetissue.simulate(scene, rtol=1e-6, atol=1e-9, linear_solver=solver, profile=True)
wall = time.perf_counter() - start
print(json.dumps({{"kind": kind, "n": n, "cells": scene.geometry.n_nodes,
                  "bars": scene.geometry.n_bars, "unknowns": r.n_unknowns,
                  "linear_solver": r.options["linear_solver"], "status": r.status,
                  "wall_s": wall, "steps": r.steps, "residual_evals": r.residual_evals,
                  "jacobian_evals": r.jacobian_evals, "timing": r.timing,
                  "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}}))
"""


def main(argv=None):
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", default=None, help="directory for the tables and figures "
                                                    "(default: docs/figures)")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--sizes", default=None)
    parser.add_argument("--kinds", default="grid,tissue")
    parser.add_argument("--solvers", default="sparse,condensed")
    args = parser.parse_args(argv)
    figures = Path(args.out) if args.out else ROOT / "docs" / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    sizes = [int(s) for s in (args.sizes or ("10,18,32" if args.quick
                                              else "10,18,32,56,100")).split(",")]
    code = WORKER.format(root=str(ROOT))
    rows = []
    for kind in args.kinds.split(","):
        for n in sizes:
            for solver in args.solvers.split(","):
                done = subprocess.run([sys.executable, "-c", code, kind, str(n), solver],
                                      capture_output=True, text=True, timeout=7200)
                if done.returncode != 0:
                    print(f"{kind} {n} {solver}: failed: {done.stderr[-500:]}", flush=True)
                    continue
                row = json.loads(done.stdout.strip().splitlines()[-1])
                rows.append(row)
                t = row["timing"]
                print(f"{kind:6s} cells {row['cells']:6d} bars {row['bars']:6d} unknowns "
                      f"{row['unknowns']:6d} {row['linear_solver']:9s} {row['status']:6s} "
                      f"wall {row['wall_s']:7.2f} s steps {row['steps']:5d} jac "
                      f"{row['jacobian_evals']:4d} res {t['residual']:.2f} jacobian "
                      f"{t['jacobian']:.2f} solve {t['solve']:.2f} rss "
                      f"{row['peak_rss_mb']:.0f} MB", flush=True)
    out = figures / ("scaling_quick.csv" if args.quick else "scaling.csv")
    with open(out, "w", newline="") as fh:
        keys = [k for k in rows[0] if k != "timing"] + ["residual_s", "jacobian_s",
                                                          "solve_s"]
        writer = csv.DictWriter(fh, fieldnames=keys)
        writer.writeheader()
        for r in rows:
            t = r.pop("timing")
            writer.writerow(dict(r, residual_s=t["residual"], jacobian_s=t["jacobian"],
                                 solve_s=t["solve"]))
    for kind in args.kinds.split(","):
        for solver in args.solvers.split(","):
            pts = [(r["bars"], r["wall_s"]) for r in rows
                   if r["kind"] == kind and r["linear_solver"] == solver and r["status"] == "ok"]
            if len(pts) >= 3:
                slope = np.polyfit(np.log([p[0] for p in pts]), np.log([p[1] for p in pts]), 1)[0]
                print(f"{kind} {solver}: wall time ~ bars^{slope:.2f}")
    plot(out, out.with_suffix(".png"))
    print(f"wrote {out}")


def plot(table, png):
    """Wall time against bars, per kind and linear solver, with the fitted exponents."""
    with open(table, newline="") as fh:
        rows = [r for r in csv.DictReader(fh) if r["status"] == "ok"]
    from matplotlib.figure import Figure
    fig = Figure(figsize=(6.5, 4.5), layout="constrained")
    ax = fig.subplots()
    for kind in dict.fromkeys(r["kind"] for r in rows):
        for solver in dict.fromkeys(r["linear_solver"] for r in rows):
            pts = sorted((int(r["bars"]), float(r["wall_s"])) for r in rows
                         if r["kind"] == kind and r["linear_solver"] == solver)
            if len(pts) < 2:
                continue
            slope = np.polyfit(*np.log(np.array(pts)).T, 1)[0]
            ax.loglog(*zip(*pts), "o-" if kind == "grid" else "s--",
                      label=f"{kind}, {solver}: ~ bars^{slope:.2f}")
    ax.set_xlabel("bars")
    ax.set_ylabel("wall time (s)")
    ax.set_title("transient stretch + 150 s recovery, rtol 1e-6")
    ax.grid(True, which="both", alpha=0.3)
    if ax.get_lines():
        ax.legend(fontsize=8)
    fig.savefig(png, dpi=120)


if __name__ == "__main__":
    main()
