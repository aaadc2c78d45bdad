"""Where the time goes in an IDA run (issue 2): the two porous scenes of models/.

For each scene and tolerance: wall time, steps, residual and Jacobian evaluations, and
the split of the wall time into the residual, Jacobian and event callbacks (timed
inside them), the rest of IDA's solve (its own bookkeeping, the linear algebra and the
wrapper), and our own loop (consistent restarts, recording).  The factorisation share
is estimated with SciPy's SuperLU on the same iteration matrices, since SuperLU_MT is
not reachable from Python.

    python studies/core_timing.py [--quick]      -> docs/figures/core_timing.csv
"""

import argparse
import csv
from pathlib import Path
import sys
import time

import numpy as np
import scipy.sparse.linalg as spla

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import daetissue  # noqa: E402
from daetissue.dae.consistent import equilibrate  # noqa: E402
from daetissue.dae.system import System  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def factorisation_cost(scene):
    """Median time of one sparse LU of the iteration matrix, and of one solve (s)."""
    system = System(scene)
    y = equilibrate(system, system.layout.initial_y(), np.array([0.05 * system.H, 0, 0]))
    J = system.jacobian(y, np.zeros(system.n), np.array([0.05 * system.H, 0, 0]), 50.0)
    lu_times, solve_times = [], []
    for _ in range(7):
        start = time.perf_counter()
        lu = spla.splu(J.tocsc())
        lu_times.append(time.perf_counter() - start)
        rhs = np.ones(system.n)
        start = time.perf_counter()
        lu.solve(rhs)
        solve_times.append(time.perf_counter() - start)
    return float(np.median(lu_times)), float(np.median(solve_times)), system.n, J.nnz


def main(argv=None):
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", default=None, help="directory for the tables and figures "
                                                    "(default: docs/figures)")
    parser.add_argument("--quick", action="store_true", help="shorten the protocols")
    args = parser.parse_args(argv)
    figures = Path(args.out) if args.out else ROOT / "docs" / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    rows = []
    for name in ("fluidisation_single_bar", "fluidisation_grid"):
        scene = daetissue.load_scene(ROOT / "models" / f"{name}.toml")
        if args.quick:
            scene = scene.updated({"protocol.end": 24.0, "protocol.oscillation.end": 24.0})
        lu, solve, n, nnz = factorisation_cost(scene)
        for rtol in (1e-6, 1e-8):
            daetissue.simulate(scene.updated({"protocol.end": 5.0,
                                              "protocol.oscillation.end": 5.0}), rtol=rtol)
            start = time.perf_counter()
            r = daetissue.simulate(scene, rtol=rtol, atol=1e-9, profile=True)
            wall = time.perf_counter() - start
            t = r.timing
            callbacks = t["residual"] + t["jacobian"] + t["events"]
            row = {"scene": name, "rtol": rtol, "n_unknowns": n, "jacobian_nnz": nnz,
                   "status": r.status, "wall_s": wall, "steps": r.steps,
                   "residual_evals": r.residual_evals, "jacobian_evals": r.jacobian_evals,
                   "residual_s": t["residual"], "jacobian_s": t["jacobian"],
                   "events_s": t["events"],
                   "ida_and_linear_algebra_s": t.get("solve", np.nan) - callbacks,
                   "our_loop_s": wall - t.get("solve", np.nan),
                   "est_factorisations_s": lu * r.jacobian_evals,
                   "est_solves_s": solve * r.residual_evals}
            rows.append(row)
            print(", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                            for k, v in row.items()), flush=True)
    out = figures / "core_timing.csv"
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
