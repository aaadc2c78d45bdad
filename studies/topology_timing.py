"""What the remodelling rule and its root functions cost (daetissue/dae/topology.py).

On synthetic monolayers (``make_tissue``, random packing, seed 1): the median wall time
of ``triangulate`` from scratch, of ``triangulate`` with the previous topology (as at a
change), and of one evaluation of ``Topology.roots`` (called by the integrator at every
step), with the number of root functions.

    python studies/topology_timing.py [--cells 500 2000 10000] [--repeats 7]
        -> docs/figures/topology_timing.csv
"""

import argparse
from pathlib import Path
import statistics
import time

from _figures import write_rows
from daetissue.dae.topology import triangulate
from daetissue.scene.synthetic import make_tissue

ROOT = Path(__file__).resolve().parents[1]
TOL = 0.2


def median_time(fn, repeats):
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cells", type=int, nargs="+", default=[500, 2000, 10000])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--out", default=str(ROOT / "docs" / "figures"))
    args = parser.parse_args(argv)
    rows = []
    for cells in args.cells:
        x = make_tissue(cells, seed=1)
        topo = triangulate(x, TOL)
        rows.append({
            "cells": cells, "bars": len(topo.bars), "roots": topo.n_roots,
            "triangulate_ms": round(1e3 * median_time(lambda: triangulate(x, TOL),
                                                      args.repeats), 2),
            "triangulate_previous_ms": round(1e3 * median_time(
                lambda: triangulate(x, TOL, previous=topo), args.repeats), 2),
            "roots_ms": round(1e3 * median_time(lambda: topo.roots(x),
                                                10 * args.repeats), 3)})
        print(rows[-1], flush=True)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_rows(out / "topology_timing.csv", rows)


if __name__ == "__main__":
    main()
