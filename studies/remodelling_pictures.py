"""Pictures, VTK frames and nodal stress of a remodelling run (issue 13 point 5): what
docs/pictures.md shows under "Looking at a remodelling run".

A random monolayer of ``--cells`` centres (active law k = 1, gamma = 0.5 1/s) is
sheared: the bottom row held, the top row moved along x by ``--shear`` times the height
over 2 s, then held to 3 s, with ``[remodelling]`` (the connectivity follows the
filtered Delaunay triangulation of the centres).  Written into ``--out`` (default
``docs/figures/pictures/remodelling``): the tissue coloured by tension at t = 1 and 3 s
with the bars created since the previous picture (the first: since t = 0) marked and
those removed dashed (``daetissue plot RUN --times 1 3 --removed``), the mean nodal
stress at the end,
and ``remodelling_pictures.csv``: per output time the number of alive bars, of bars
created and removed since the previous output, of VTK cells in that frame, of nodes
with a nodal stress, and the force.

    python studies/remodelling_pictures.py [--cells 60] [--shear 1.0] [--out DIR]
"""

import argparse
import csv
from pathlib import Path
import shutil
import sys


ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import daetissue  # noqa: E402
from daetissue.analysis import fields  # noqa: E402
from daetissue.apps.plot import plot_run  # noqa: E402
from daetissue.apps.vtk import export_vtk  # noqa: E402
from daetissue.results.rundir import load_run  # noqa: E402
from daetissue.scene.points import write_points  # noqa: E402
from daetissue.scene.synthetic import make_tissue  # noqa: E402

LAW = {"type": "active", "k": 1.0, "gamma": 0.5}


def scene(base, cells, shear, seed=4):
    """The sheared monolayer with ``[remodelling]`` (the defaults)."""
    write_points(base / "cells.csv", make_tissue(cells, "rect", "random", seed=seed))
    data = {"geometry": {"type": "points", "file": "cells.csv"}, "law": dict(LAW),
            "boundary": {"fixed": "bottom", "driven": "top", "direction": "x"},
            "protocol": {"strain": [[0.0, 0.0], [2.0, shear]], "end": 3.0},
            "output": {"every": 0.1}, "remodelling": {}}
    return daetissue.scene_from_dict(data, "shear.toml", base)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cells", type=int, default=60)
    ap.add_argument("--shear", type=float, default=1.0)
    ap.add_argument("--out", type=Path, default=ROOT / "docs/figures/pictures/remodelling")
    args = ap.parse_args(argv)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    work = out / "work"
    work.mkdir(exist_ok=True)
    result = daetissue.simulate(scene(work, args.cells, args.shear), out=work / "run")
    if not result.success:
        raise SystemExit(result.message)
    run = load_run(work / "run")
    plot_run(run.path, times=[1.0, 3.0], out=out, removed=True)
    plot_run(run.path, times=[3.0], field="stress_mean", out=out)
    _, frames = export_vtk(run.path, work / "vtk")
    rows = []
    for k in range(len(run.t)):
        new, gone = fields.changes(run, k, max(k - 1, 0))
        _, bad = fields.stress(run, k)
        rows.append({"t": f"{run.t[k]:.4g}", "alive_bars": int(run.alive[k].sum()),
                     "created": int(new.sum()), "removed": int(gone.sum()),
                     "vtk_cells": int(run.alive[k].sum()), "nodes_with_stress":
                     int((~bad).sum()), "force": f"{run.series['force'][k]:.6g}"})
    with open(out / "remodelling_pictures.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    for name in ("force.png",):
        (out / name).unlink(missing_ok=True)
    shutil.rmtree(work)
    print(f"{len(run.bars)} bars ever, {result.stats['topology_changes']} changes "
          f"({result.stats['bars_added']} added, {result.stats['bars_removed']} removed), "
          f"{frames} VTK frames -> {out}")


if __name__ == "__main__":
    main()
