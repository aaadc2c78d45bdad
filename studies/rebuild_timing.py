"""What rebuilding the System for another list of bars costs (issue 13, remodelling).

A remodelling run rebuilds its System at every change of the bars:
``System(scene, layout=layout.rebuilt(X, bars, L0, z))``.  This times that call on
synthetic monolayers (``make_tissue``, random packing, the porous law of
``models/fluidisation_monolayer.toml``) in two trees -- the code before this branch
(``--old``, a checkout of main) and after (``--new``) -- each in its own subprocess with
``PYTHONPATH=<tree>``, alternately, so that a drift of the shared machine favours
neither.  Per run: the first System of the process (CasADi kernels built, compiled
kernels loaded) and the median of ``--rebuilds`` rebuilds with the same bars, in wall
and CPU time; and, in a tree that has it, the rebuild of the assembled System a
remodelling run uses (``System(..., assembled=True)`` and its condensed preconditioner,
daetissue.dae.assembled: no graph over the bars).

    python studies/rebuild_timing.py [--old /work/main] [--new .] [--cells 2000 10000]
        [--repeats 3] [--rebuilds 5] [--out FOLDER]  -> FOLDER/rebuild_timing.csv
        (default docs/figures)

``assembled_cpu_old_s`` / ``assembled_cpu_new_s``: the assembled System and its
preconditioner by either tree (the pattern's sort, block_triplets and csc_assembler,
24 Dec: ``--old <this branch's parent checkout> --cells 2000 --repeats 4 --rebuilds 7
--out docs/figures/rebuild_timing_1224``).
"""

import argparse
import json
import os
from pathlib import Path
import statistics
import subprocess
import sys

from _figures import write_rows

ROOT = Path(__file__).resolve().parents[1]

WORKER = r"""
import json, sys, tempfile, time
from pathlib import Path
import numpy as np
import daetissue
tree = Path(sys.argv[1]).resolve()
if tree not in Path(daetissue.__file__).resolve().parents:
    sys.exit(f"imported {daetissue.__file__}, not the tree {tree}")
from daetissue.dae.system import System
from daetissue.scene.points import write_points
from daetissue.scene.reading import load_scene, scene_from_dict
from daetissue.scene.synthetic import make_tissue
cells, rebuilds, models = int(sys.argv[2]), int(sys.argv[3]), Path(sys.argv[4])
folder = Path(tempfile.mkdtemp())
write_points(folder / "cells.csv", make_tissue(cells, seed=1))
data = load_scene(models / "fluidisation_monolayer.toml").raw
data["geometry"]["file"] = str(folder / "cells.csv")
scene = scene_from_dict(data, "monolayer.toml")
t = time.perf_counter()
system = System(scene)
first = time.perf_counter() - t
L = system.layout
def timed(**options):
    wall, cpu = [], []
    for _ in range(rebuilds):
        t, c = time.perf_counter(), time.process_time()
        s = System(scene, layout=L.rebuilt(L.X_flat.reshape(-1, 2), L.bars_all,
                                           L.L0_all, L.z_rest), **options)
        if options:
            s.condensed_solver()
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return float(np.median(wall)), float(np.median(cpu))
row = {"bars": int(L.n_bars_total), "first": first}
row["rebuild"], row["rebuild_cpu"] = timed()
try:
    row["assembled"], row["assembled_cpu"] = timed(assembled=True)
except TypeError:                       # a tree without the assembled System
    row["assembled"] = row["assembled_cpu"] = None
print(json.dumps(row))
"""


def run(tree, cells, rebuilds):
    env = dict(os.environ, PYTHONPATH=str(tree))
    out = subprocess.run([sys.executable, "-c", WORKER, str(tree), str(cells),
                          str(rebuilds), str(ROOT / "models")], env=env, cwd=tree,
                         capture_output=True, text=True)       # cwd: "" on sys.path
    if out.returncode:
        sys.exit(f"{tree}: {out.stderr.strip().splitlines()[-1]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--old", default="/work/main", help="the tree before")
    parser.add_argument("--new", default=str(ROOT), help="the tree after")
    parser.add_argument("--cells", type=int, nargs="+", default=[2000, 10000])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--rebuilds", type=int, default=5)
    parser.add_argument("--out", default=str(ROOT / "docs" / "figures"))
    args = parser.parse_args(argv)
    rows = []
    for cells in args.cells:
        got = {"old": [], "new": []}
        for k in range(args.repeats):
            order = ("old", "new") if k % 2 == 0 else ("new", "old")
            for which in order:
                got[which].append(run(getattr(args, which), cells, args.rebuilds))
        med = {w: {key: (statistics.median(r[key] for r in got[w])
                         if got[w][0].get(key) is not None else None)
                   for key in ("first", "rebuild", "rebuild_cpu", "assembled",
                               "assembled_cpu")} for w in got}
        row = {"cells": cells, "bars": got["new"][0]["bars"],
               "first_old_s": round(med["old"]["first"], 4),
               "first_new_s": round(med["new"]["first"], 4),
               "rebuild_old_s": round(med["old"]["rebuild"], 4),
               "rebuild_new_s": round(med["new"]["rebuild"], 4),
               "rebuild_ratio_old_over_new": round(med["old"]["rebuild"]
                                                   / med["new"]["rebuild"], 2),
               "rebuild_cpu_new_s": round(med["new"]["rebuild_cpu"], 4),
               "assembled_cpu_old_s": med["old"]["assembled_cpu"] and round(
                   med["old"]["assembled_cpu"], 4),
               "assembled_new_s": med["new"]["assembled"] and round(
                   med["new"]["assembled"], 4),
               "assembled_cpu_new_s": med["new"]["assembled_cpu"] and round(
                   med["new"]["assembled_cpu"], 4)}
        rows.append(row)
        print(row, flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_rows(out / "rebuild_timing.csv", rows)


if __name__ == "__main__":
    main()
