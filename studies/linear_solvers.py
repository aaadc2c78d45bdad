"""Which of IDA's linear-algebra paths wins, by size and by kind of run (issue 8).

Porous grids of n x n cells, two runs: "recovery" (the 10% transient stretch and 150 s
at rest: a few hundred steps, long ones) and "oscillation" (the stretch and a 1%
oscillation at 0.75 Hz to 24 s: thousands of short steps).  For each path -- "dense",
"sparse" (SuperLU_MT on the whole iteration matrix), "condensed" (GMRES preconditioned
by the exact solve through the positions) -- wall time (median of 3 after a warm-up,
1 for the largest), steps, and the force error against a reference (the sparse path
at rtol 1e-9 -- the condensed one for the largest grid).  Run it on a quiet machine: SuperLU_MT's threads suffer most when the
cores are shared.

    python studies/linear_solvers.py [--sizes 10,18,32,56,100] [--out DIR]
"""

import argparse
import csv
from pathlib import Path
import sys

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import daetissue  # noqa: E402
from daetissue.apps import bench  # noqa: E402


def scene(n, kind):
    base = daetissue.load_scene(ROOT / "models" / "fluidisation_grid.toml")
    changes = {"geometry.nx": n, "geometry.ny": n, "output.every": 1.0}
    if kind == "recovery":
        changes.update({"protocol.oscillation": None, "protocol.end": 154.0,
                        "output.every": 7.7})
    else:
        changes.update({"protocol.end": 24.0, "protocol.oscillation.end": 24.0,
                        "protocol.oscillation.amplitude": 0.01, "output.every": 0.25})
    return base.updated(changes)


def main(argv=None):
    parser = argparse.ArgumentParser()
    parser.add_argument("--sizes", default="10,18,32,56,100")
    parser.add_argument("--kinds", default="recovery,oscillation")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    figures = Path(args.out) if args.out else ROOT / "docs" / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    rows = []
    for kind in args.kinds.split(","):
        for n in (int(v) for v in args.sizes.split(",")):
            if kind == "oscillation" and n > 56:
                continue                    # thousands of steps at 78k unknowns: hours
            sc = scene(n, kind)
            ref = daetissue.simulate(sc, rtol=1e-9, atol=1e-12,
                                     linear_solver="sparse" if n < 100 else "condensed")
            scale = np.abs(ref.force).max()
            for solver in ("dense", "sparse", "condensed"):
                if solver == "dense" and ref.n_unknowns > 700:     # 65 s at 2310 unknowns
                    continue
                repeats = 1 if n >= 56 else 3
                short = sc.updated({"protocol.end": 0.5, "protocol.strain": [[0.0, 0.0]],
                                    "protocol.oscillation": None})
                r, wall, _ = bench.timed(
                    lambda: daetissue.simulate(sc, rtol=1e-6, atol=1e-9,
                                               linear_solver=solver), repeats,
                    warmup=lambda: daetissue.simulate(short, linear_solver=solver))
                row = {"kind": kind, "cells": n * n, "unknowns": r.n_unknowns,
                       "linear_solver": solver, "status": r.status,
                       "wall_s": wall, "steps": r.steps,
                       "residual_evals": r.residual_evals,
                       "jacobian_evals": r.jacobian_evals,
                       "force_error": float(np.abs(r.force - ref.force).max() / scale)}
                rows.append(row)
                print(", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                                for k, v in row.items()), flush=True)
    write(figures, rows)


FIELDS = ["kind", "cells", "unknowns", "linear_solver", "status", "wall_s", "steps",
          "residual_evals", "jacobian_evals", "force_error"]


def write(figures, rows):
    """Merge ``rows`` into linear_solvers.csv (rows of sizes not run this time are
    kept) and plot wall time against unknowns, one panel per kind of run."""
    path = figures / "linear_solvers.csv"
    new = {(r["kind"], int(r["cells"]), r["linear_solver"]) for r in rows}
    if path.exists():
        with open(path, newline="") as fh:
            old = [r for r in csv.DictReader(fh)
                   if (r["kind"], int(r["cells"]), r["linear_solver"]) not in new]
        rows = old + rows
    rows.sort(key=lambda r: (r["kind"], int(r["cells"]), r["linear_solver"]))
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=FIELDS)
        writer.writeheader()
        writer.writerows(rows)
    from matplotlib.figure import Figure
    fig = Figure(figsize=(10, 4), layout="constrained")
    for ax, kind in zip(fig.subplots(1, 2), ("recovery", "oscillation")):
        for solver in ("dense", "sparse", "condensed"):
            pts = sorted((int(r["unknowns"]), float(r["wall_s"])) for r in rows
                         if r["kind"] == kind and r["linear_solver"] == solver
                         and r["status"] == "ok")
            if pts:
                ax.loglog(*zip(*pts), "o-", label=solver)
        ax.set_xlabel("unknowns")
        ax.set_ylabel("wall time (s), median")
        ax.set_title({"recovery": "stretch + 150 s recovery",
                      "oscillation": "stretch + 1% oscillation to 24 s"}[kind])
        ax.grid(True, which="both", alpha=0.3)
        if ax.get_lines():
            ax.legend()
    fig.savefig(figures / "linear_solvers.png", dpi=120)


if __name__ == "__main__":
    main()
