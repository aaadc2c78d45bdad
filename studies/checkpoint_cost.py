"""What checkpoints cost (issue 19): the same run with checkpoints every 60 s (the
default), every 5 s, and without, side by side.  On a shared machine the wall times of
whole runs scatter more than the cost looked for, so the time spent inside the
checkpoints themselves (``summary.json``'s ``checkpoint_s``) is reported too, as a
fraction of the run's wall time.  The fields are streamed, as ``daetissue run`` does.

The run is the 2000-cell synthetic monolayer of docs/tissues.md through the Fig. 4.7
stretch and 100 s of the oscillation (the full protocol takes minutes: the cost per
checkpoint, not the protocol, is what is measured), written to disk as `daetissue run`
does.  Runs alternate between the settings; medians of the repeats are reported.

    python studies/checkpoint_cost.py [--quick] [--out DIR]   -> DIR/checkpoint_cost.csv
"""

import argparse
from pathlib import Path
import statistics
import sys
import tempfile
import time

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import daetissue  # noqa: E402
from daetissue.scene.points import write_points  # noqa: E402
from daetissue.scene.synthetic import make_tissue  # noqa: E402

from _figures import write_rows  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def scene_of(cells, end, folder):
    """The monolayer scene of docs/tissues.md with ``cells`` synthetic cells."""
    P = make_tissue(cells, "rect", "random", seed=1)
    write_points(folder / "cells.csv", P)
    base = daetissue.load_scene(ROOT / "models" / "fluidisation_monolayer.toml")
    data = dict(base.raw)
    data["geometry"] = {"type": "points", "file": str(folder / "cells.csv")}
    scene = daetissue.scene_from_dict(data, str(folder / "scene.toml"), folder)
    return scene.updated({"protocol.end": end, "protocol.oscillation.end": end})


def main(argv=None):
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true", help="300 cells, 20 s, 1 repeat")
    parser.add_argument("--repeats", type=int, default=3, help="runs per setting (default 3)")
    parser.add_argument("--out", default=None, help="directory for the table "
                                                    "(default: docs/figures)")
    args = parser.parse_args(argv)
    figures = Path(args.out) if args.out else ROOT / "docs" / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    cells, end, repeats = (300, 20.0, 1) if args.quick else (2000, 104.0, args.repeats)
    settings = (0.0, 60.0, 5.0)
    walls = {s: [] for s in settings}
    counts = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        base = scene_of(cells, end, tmp)
        daetissue.simulate(base.updated({"protocol.end": 5.0,
                                         "protocol.oscillation.end": 5.0}))   # warm-up
        forces = {}
        for r in range(repeats):
            for every in settings:
                scene = base.updated({"output.checkpoint_every": every})
                out = tmp / f"run_{every:g}"
                start = time.perf_counter()
                result = daetissue.simulate(scene, out=out, keep_fields=False)  # as `run`
                walls[every].append(time.perf_counter() - start)
                forces[every] = result.force
                counts[every] = (result.steps, len(result.t), result.stats.get("checkpoints", 0),
                                 result.stats.get("checkpoint_s", 0.0) / result.wall_time_s)
    rows = []
    plain = statistics.median(walls[0.0])
    for every in settings:
        wall = statistics.median(walls[every])
        rows.append({"cells": cells, "protocol_s": end, "checkpoint_every_s": every,
                     "wall_s": round(wall, 3), "overhead": round(wall / plain - 1, 4),
                     "steps": counts[every][0], "outputs": counts[every][1],
                     "checkpoints": counts[every][2],
                     "time_in_checkpoints": round(counts[every][3], 5),
                     "max_force_difference": float(np.abs(forces[every]
                                                          - forces[0.0]).max())})
        print(rows[-1], flush=True)
    name = "checkpoint_cost_quick.csv" if args.quick else "checkpoint_cost.csv"
    write_rows(figures / name, rows)
    return rows


if __name__ == "__main__":
    main()
