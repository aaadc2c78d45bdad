"""Accuracy and cost of the three porosity-switch treatments (issue 4).

"continuous" steps over the kink of c2(s) s under error control; "recorded" locates and
logs every crossing (one root function per bar) without restarting; "exact" restarts
IDA at every crossing with each bar's c2 fixed to its side.  For each scene and
tolerance: the error of the force and of the mean porosity against a reference run
(continuous, rtol 1e-11 for the bar, 1e-10 for tissues), wall time, steps, switches.

Scenes: the Fig. 4.7 single bar (1004 s) at the scene's 0.1% oscillation and at 1%
(which switches every cycle); a 20 x 20 porous grid under the Fig. 4.7 protocol with a
1% oscillation, shortened to 24 s (the stretch and 15 cycles: thousands of switches); a
strip of 100 x 3 nodes stretched across its height, whose hundreds of nearly identical
bars switch together (198 at the same instant).  (A tall 3 x 30 column was tried
first: on the release it buckles in compression, and IDA stops with a nearly singular
equilibrium Jacobian -- which the run reports as such.)

    python studies/switching.py [--quick]     -> docs/figures/switching.csv
"""

import argparse
import collections
import csv
from pathlib import Path
import sys
import time

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import daetissue  # noqa: E402

TISSUE = {"type": "porous", "k": 0.97, "gamma0": 1.17, "c1": 2.13, "c2_plus": 0.012,
          "c2_minus": 0.0012, "c3": 4.0, "P0": 1.0}


def scenes(quick):
    bar = daetissue.load_scene(ROOT / "models" / "fluidisation_single_bar.toml")
    end = 104.0 if quick else 1004.0
    bar = bar.updated({"protocol.end": end, "protocol.oscillation.end": end})
    yield "bar, 0.1% oscillation", bar, 1e-11
    yield "bar, 1% oscillation", bar.updated({"protocol.oscillation.amplitude": 0.01}), 1e-11
    grid = daetissue.load_scene(ROOT / "models" / "fluidisation_grid.toml")
    end = 14.0 if quick else 24.0
    grid = grid.updated({"geometry.nx": 20, "geometry.ny": 20, "protocol.end": end,
                         "protocol.oscillation.end": end,
                         "protocol.oscillation.amplitude": 0.01, "output.every": 0.5})
    yield "20 x 20 grid, 1% oscillation", grid, 1e-10
    strip = grid.updated({"geometry.nx": 100, "geometry.ny": 3})
    yield "100 x 3 strip, 1% oscillation", strip, 1e-10


def run(scene, **options):
    # the treatments on one engine: "recorded" and "exact" need scikit-sundae's root
    # functions, so "continuous" is measured there too (CasADi's IDAS, the default for
    # the bar since 24 Dec, steps otherwise: docs/integrators.md)
    start = time.perf_counter()
    result = daetissue.simulate(scene, engine="scikit-sundae", **options)
    return result, time.perf_counter() - start


def main(argv=None):
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", default=None, help="directory for the tables and figures "
                                                    "(default: docs/figures)")
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--only", default=None, help="a word of the scenes to run")
    args = parser.parse_args(argv)
    figures = Path(args.out) if args.out else ROOT / "docs" / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    rows = []
    for name, scene, ref_rtol in scenes(args.quick):
        if args.only and args.only not in name:
            continue
        ref, _ = run(scene, rtol=ref_rtol, atol=ref_rtol * 1e-3)
        scale = np.abs(ref.force).max()
        mean_P = ref.states["P"].mean(axis=1)
        for rtol in (1e-6, 1e-8):
            for switching in ("continuous", "recorded", "exact"):
                r, wall = run(scene, rtol=rtol, atol=rtol * 1e-3, switching=switching)
                row = {"scene": name, "bars": scene.geometry.n_bars, "rtol": rtol,
                       "switching": switching, "status": r.status,
                       "force_error": (np.abs(r.force - ref.force).max() / scale
                                       if r.success else np.nan),
                       "mean_P_error": (np.abs(r.states["P"].mean(axis=1) - mean_P).max()
                                        if r.success else np.nan),
                       "wall_s": wall, "steps": r.steps,
                       "switches": r.stats.get("switches", 0),
                       "most_at_once": max(collections.Counter(
                           round(e[0], 6) for e in r.events if e[1] == "switch").values(),
                           default=0),
                       "restarts": r.stats.get("restarts", 0)}
                rows.append(row)
                print(", ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}"
                                for k, v in row.items()), flush=True)
    out = figures / ("switching_quick.csv" if args.quick else
                                       f"switching{'_' + args.only if args.only else ''}.csv")
    with open(out, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
