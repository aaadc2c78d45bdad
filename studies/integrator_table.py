"""Error against step or tolerance, with wall time, for both integrators (issue 3).

Scene: the Fig. 4.7 single porous bar of models/ (1004 s, 750 oscillation cycles).
Reference: IDA at rtol 1e-11, trusted because an independent integration of the same
two ODEs (the bar's ends are prescribed, so only L and P evolve) by SciPy's DOP853 at
rtol 1e-12 agrees with it.  Error: max |F - F_ref| / max |F_ref| over the output
times (every 0.1 s).

    python studies/integrator_table.py [--quick]  -> docs/figures/integrator_table.csv
"""

import argparse
import csv
import math
from pathlib import Path
import sys
import time

import numpy as np
from scipy.integrate import solve_ivp

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
import daetissue  # noqa: E402


def independent_reference(scene):
    """The bar's force by DOP853 on dL/dt, dP/dt with l(t) from the protocol."""
    p = scene.law.params
    k, g0, c1, c2p, c2m, c3, P0 = (p[n] for n in ("k", "gamma0", "c1", "c2_plus",
                                                   "c2_minus", "c3", "P0"))
    segments = scene.protocol.segments()
    times = scene.output_times

    def rhs(t, z, seg):
        L, P = z
        l = 1 + seg.value(t)
        s = P0 - P * (1 / L) ** c3
        return [g0 * P * (l - L), (c2p if s > 0 else c2m) * s]

    def force(t, z, seg):
        L, P = z
        return k * (1 - c1 * (P - P0) / P0) * (1 + seg.value(t) - L) / L

    z = np.array([1.0, P0])
    out = [force(0.0, z, segments[0])]
    for seg in segments:
        inside = times[(times > seg.t0) & (times <= seg.t1 + 1e-12)]
        sol = solve_ivp(rhs, (seg.t0, seg.t1), z, method="DOP853", rtol=1e-12, atol=1e-14,
                        t_eval=inside, args=(seg,), max_step=0.05)
        out += [force(t, zz, seg) for t, zz in zip(sol.t, sol.y.T)]
        z = sol.y[:, -1] if inside.size and inside[-1] >= seg.t1 - 1e-12 else \
            solve_ivp(rhs, (seg.t0, seg.t1), z, method="DOP853", rtol=1e-12,
                      atol=1e-14, args=(seg,), max_step=0.05).y[:, -1]
    return np.array(out)


def timed(scene, **options):
    start = time.perf_counter()
    result = daetissue.simulate(scene, **options)
    return result, time.perf_counter() - start


def main(argv=None):
    parser = argparse.ArgumentParser()
    parser.add_argument("--out", default=None, help="directory for the tables and figures "
                                                    "(default: docs/figures)")
    parser.add_argument("--quick", action="store_true", help="24 s instead of 1004 s")
    args = parser.parse_args(argv)
    figures = Path(args.out) if args.out else ROOT / "docs" / "figures"
    figures.mkdir(parents=True, exist_ok=True)
    scene = daetissue.load_scene(ROOT / "models" / "fluidisation_single_bar.toml")
    if args.quick:
        # the stretch and 15 oscillation cycles: every method's largest error is in the
        # stretch (4 s), so the errors are those of the former 104 s form (the same to
        # every digit printed), at a quarter of the cost
        scene = scene.updated({"protocol.end": 24.0, "protocol.oscillation.end": 24.0})
    reference, _ = timed(scene, rtol=1e-11, atol=1e-14)
    F_ref = reference.force
    scale = np.abs(F_ref).max()
    check = independent_reference(scene)
    agreement = np.abs(check - F_ref).max() / scale
    print(f"reference: IDA rtol 1e-11 vs DOP853 rtol 1e-12 differ by {agreement:.2e} "
          f"of max |F|", flush=True)
    rows = []
    runs = [("ida", {"rtol": r, "atol": r * 1e-3}) for r in
            (1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10)]
    runs += [("theta", {"dt": dt, "theta": 0.5}) for dt in (0.04, 0.02, 0.01, 0.005)]
    runs += [("theta", {"dt": dt, "theta": 1.0}) for dt in (0.02, 0.01, 0.005)]
    for method, opts in runs:
        result, wall = timed(scene, method=method, **opts)
        error = (np.abs(result.force - F_ref).max() / scale if result.success
                 else math.nan)
        row = {"method": method, **{k: opts.get(k, "") for k in ("rtol", "atol", "dt",
                                                                   "theta")},
               "error": error, "wall_s": wall, "steps": result.steps,
               "residual_evals": result.residual_evals, "status": result.status,
               "reference_agreement": agreement}
        rows.append(row)
        print(", ".join(f"{k}={v:.3g}" if isinstance(v, float) else f"{k}={v}"
                        for k, v in row.items()), flush=True)
    out = figures / ("integrator_table_quick.csv" if args.quick
                                       else "integrator_table.csv")
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
