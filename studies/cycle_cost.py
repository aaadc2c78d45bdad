"""The cost of an oscillation cycle against tissue size (issue 8).

The Fig. 4.7 protocol's 750 cycles at 0.75 Hz set the step of a time-domain run
(tens of steps per cycle whatever the size), so a full run costs about 750 times a
cycle.  Porous grids of n x n cells run the protocol shortened to ``--cycles`` cycles
after the transient stretch; the cost of a cycle is (wall to 4 s + cycles/0.75) minus
(wall to 4 s), divided by the cycles, each wall the median of a few runs with IDA's
automatic linear solver at rtol 1e-6.  Writes docs/figures/cycle_cost.csv and prints
the extrapolated time of the full 1004 s protocol.

    python studies/cycle_cost.py [--sizes 10,18,32,56,100] [--cycles 15] [--out DIR]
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


def timed(scene, repeats, warmup=None):
    """(median wall, result) of IDA at rtol 1e-6 on ``scene``."""
    result, wall, _ = bench.timed(lambda: daetissue.simulate(scene, rtol=1e-6, atol=1e-9),
                                  repeats, warmup)
    return wall, result


def main(argv=None):
    parser = argparse.ArgumentParser()
    parser.add_argument("--sizes", default="10,18,32,56,100")
    parser.add_argument("--cycles", type=int, default=15)
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    figures = Path(args.out) if args.out else ROOT / "docs" / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    base = daetissue.load_scene(ROOT / "models" / "fluidisation_grid.toml")
    end = 4.0 + args.cycles / 0.75
    rows = []
    for n in (int(v) for v in args.sizes.split(",")):
        grid = base.updated({"geometry.nx": n, "geometry.ny": n, "output.every": 0.5})
        stretch = grid.updated({"protocol.end": 4.0, "protocol.oscillation": None})
        cycles = grid.updated({"protocol.end": end, "protocol.oscillation.end": end})
        repeats = 3 if n < 56 else 1
        w0, r0 = timed(stretch, repeats)       # its warm-up compiles the kernels
        w1, r = timed(cycles, repeats, warmup=lambda: None)
        per_cycle = (w1 - w0) / args.cycles
        row = {"cells": n * n, "bars": grid.geometry.n_bars, "unknowns": r.n_unknowns,
               "linear_solver": r.stats["linear_solver"], "status": r.status,
               "wall_stretch_s": w0, "wall_with_cycles_s": w1, "cycles": args.cycles,
               "steps": r.steps, "steps_per_cycle": (r.steps - r0.steps) / args.cycles,
               "s_per_cycle": per_cycle,
               "full_protocol_estimate_s": w0 + 750 * per_cycle}
        rows.append(row)
        print(", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                        for k, v in row.items()), flush=True)
    with open(figures / "cycle_cost.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    if len(rows) >= 3:
        b = np.log([r["bars"] for r in rows])
        slope = np.polyfit(b, np.log([r["s_per_cycle"] for r in rows]), 1)[0]
        print(f"time per cycle ~ bars^{slope:.2f}")


if __name__ == "__main__":
    main()
