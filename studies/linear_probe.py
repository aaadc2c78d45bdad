"""Where the linearised moduli are valid, and what they save (issue 7).

The Fig. 4.7 single porous bar, 1004 s, at oscillation amplitudes 1e-4 .. 1e-1: the
moduli from the force signal (windows of 3 cycles) against the linearised moduli of
the stretch-and-recovery run without the oscillation (probe = "linear"); the porosity
"ratchet" -- how much higher P ends with the oscillation than without, since each
cycle that makes s change sign raises P at c2_plus and lowers it at c2_minus < c2_plus;
and the wall times of the two runs.

    python studies/linear_probe.py [--quick]   -> docs/figures/linear_probe.{csv,png}
"""

import argparse
import csv
from pathlib import Path
import sys
import time

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import daetissue  # noqa: E402


def main(argv=None):
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", default=None, help="directory for the tables and figures "
                                                    "(default: docs/figures)")
    parser.add_argument("--quick", action="store_true", help="204 s instead of 1004 s")
    args = parser.parse_args(argv)
    figures = Path(args.out) if args.out else ROOT / "docs" / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    end = 204.0 if args.quick else 1004.0
    base = daetissue.load_scene(ROOT / "models" / "fluidisation_single_bar.toml").updated(
        {"protocol.end": end, "protocol.oscillation.end": end, "output.every": 1 / 30,
         "output.moduli_cycles": 3})
    start = time.perf_counter()
    linear = daetissue.simulate(base.updated({"protocol.probe": "linear",
                                              "output.every": 1.0}), rtol=1e-8, atol=1e-11)
    linear_wall = time.perf_counter() - start
    lin = linear.moduli
    rows, curves = [], {}
    for amplitude in (1e-4, 1e-3, 1e-2, 3e-2, 1e-1):
        scene = base.updated({"protocol.oscillation.amplitude": amplitude})
        start = time.perf_counter()
        signal = daetissue.simulate(scene, rtol=1e-8, atol=1e-11)
        wall = time.perf_counter() - start
        m = signal.moduli
        late = m["t"] > 20.0
        G1 = np.interp(m["t"][late], lin["t"], lin["G_storage"])
        delta = np.interp(m["t"][late], lin["t"], lin["delta"])
        row = {"amplitude": amplitude, "status": signal.status,
               "G_storage_max_rel_diff": float(np.abs(m["G_storage"][late] / G1 - 1).max()),
               "delta_max_rel_diff": float(np.abs(m["delta"][late] / delta - 1).max()),
               "P_end_with_oscillation": float(signal.states["P"][-1, 0]),
               "P_end_without": float(linear.states["P"][-1, 0]),
               "ratchet": float(signal.states["P"][-1, 0] - linear.states["P"][-1, 0]),
               "switches": len([e for e in signal.events if e[1] == "switch"]),
               "signal_wall_s": wall, "signal_steps": signal.steps,
               "linear_wall_s": linear_wall, "linear_steps": linear.steps,
               "speedup": wall / linear_wall}
        rows.append(row)
        curves[amplitude] = (m["t"][late], m["G_storage_n"][late], m["delta"][late])
        print(", ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                        for k, v in row.items()), flush=True)
    out = figures
    name = "linear_probe_quick" if args.quick else "linear_probe"
    with open(out / f"{name}.csv", "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    from matplotlib.figure import Figure
    fig = Figure(figsize=(8, 6), layout="constrained")
    top, bottom = fig.subplots(2, 1, sharex=True)
    for amplitude, (t, Gn, d) in curves.items():
        top.semilogx(t, Gn, lw=1, label=f"signal, amplitude {amplitude:g}")
        bottom.semilogx(t, d, lw=1)
    shown = lin["t"] > 20.0            # the first windows after the stretch are not moduli
    top.semilogx(lin["t"][shown], lin["G_storage_n"][shown], "k--", lw=1.5,
                 label="linearised")
    bottom.semilogx(lin["t"][shown], lin["delta"][shown], "k--", lw=1.5)
    top.set_ylabel("G'_n")
    top.legend(fontsize=7)
    bottom.set_ylabel("delta (rad)")
    bottom.set_xlabel("t (s)")
    top.set_title("Fig. 4.7 single bar: moduli from the signal and from the linearised DAE")
    fig.savefig(out / f"{name}.png", dpi=120)
    print(f"wrote {out / name}.csv/.png")


if __name__ == "__main__":
    main()
