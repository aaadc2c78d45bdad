"""What the consistent start's kept factor buys by size (dae/consistent.py, LARGE_POSITIONS).

For random monolayers of 150 to 2000 cells (studies/remodelling.py's tissues, Maxwell
bars), the equilibrium at a 5% stretch from slightly perturbed positions, by the old
path (a fresh COLAMD LU per Newton iteration) and by the kept factor (minimum degree on
K^T + K, kept while Newton contracts), alternated in one process: CPU medians of 7
repeats of 3 solves each, and the largest difference of the two equilibria.

    python studies/consistent_cost.py [--cells 150,300,1000,2000]
        -> docs/figures/consistent_cost.csv
"""

import argparse
import csv
from pathlib import Path
import statistics
import sys
import time

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "studies"))
import daetissue.dae.consistent as consistent  # noqa: E402
from daetissue.dae.system import System  # noqa: E402
from remodelling import scene_of  # noqa: E402

PATHS = {"fresh LU per iteration": 10**9, "kept factor": 0}   # LARGE_POSITIONS for each


def rows(cells, repeats=7, solves=3):
    out = []
    for n in cells:
        system = System(scene_of(n, {"strain": [[0.0, 0.0], [5.0, 0.5]], "end": 105.0},
                                 remodel=False))
        rng = np.random.default_rng(1)
        start = system.layout.initial_y()
        drive = np.array([0.05 * system.H, 0.0, 0.0])
        cpu = {path: [] for path in PATHS}
        last = {}
        for _ in range(repeats):
            y = start.copy()
            y[:system.layout.n_x] += 1e-4 * rng.standard_normal(system.layout.n_x)
            for path, limit in PATHS.items():
                consistent.LARGE_POSITIONS = limit
                begin = time.process_time()
                for _ in range(solves):
                    last[path] = consistent.equilibrate(system, y.copy(), drive)
                cpu[path].append((time.process_time() - begin) / solves)
        fresh, kept = (statistics.median(cpu[p]) for p in PATHS)
        out.append({"cells": n, "positions": system.layout.n_x, "fresh_ms": fresh * 1e3,
                    "kept_ms": kept * 1e3, "ratio": kept / fresh,
                    "max_difference": float(np.abs(last["kept factor"]
                                                   - last["fresh LU per iteration"]).max())})
        print(out[-1], flush=True)
    return out


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cells", default="150,300,1000,2000")
    parser.add_argument("--out", default=str(ROOT / "docs" / "figures"))
    args = parser.parse_args(argv)
    table = rows([int(c) for c in args.cells.split(",")])
    path = Path(args.out) / "consistent_cost.csv"
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, list(table[0]))
        writer.writeheader()
        writer.writerows(table)
    print(f"-> {path}")


if __name__ == "__main__":
    main()
