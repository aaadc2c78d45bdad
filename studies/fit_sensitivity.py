"""Fits on forward sensitivities (issue 14, point 5): what they cost against finite
differences, a tissue fit, and the sensitivities' error test.

1. porous: the six-parameter porous bar fit of studies/fitting.py (the Fig. 4.7 bar
   shortened to 204 s, G' and delta of the 5% and the 10% stretch fitted together, all
   six parameters of 4.5.2, start x1.2, 0.8, 1.25, 0.8, 0.9, 1.1), noise 0 and 1%,
   with jacobian="sensitivity" and "finite-difference" (forward): wall time, runs,
   runs-equivalent, the optimum of each, and the time each fit took to first reach
   the larger of the two final misfits (the history of every point evaluated:
   fit_sensitivity_porous_history.csv)                  -> fit_sensitivity_porous.csv
1b. porous-force: the same six parameters, the same starts, fitted to the force curves
   of the two stretches (every 0.25 s to 104 s, from runs at rtol 1e-11), noise 0 and
   1% of max |force|                          -> fit_sensitivity_porous_force.csv
2. monolayer: k and gamma0 of the 300-cell monolayer (models/fluidisation_monolayer.toml)
   on a shortened protocol (the 10% stretch 0 -> 2 -> 4 s, then the 0.1% oscillation to
   ``--end`` s, default 24), fitted to its force curve (every 0.25 s) with 1% noise
   (data from a run at rtol 1e-8, the fits at the scene's 1e-6 with the optimiser's
   tolerances at 1e-6 too), from x1.2, x0.8: wall time, the 95% intervals (Wald and,
   profile: the same fit with its profile-likelihood intervals (finite differences)
                                                         -> fit_sensitivity_monolayer.csv,
                                       fit_sensitivity_profile.csv, fit_sensitivity_profile.png
3. errortest: a 10 x 10 porous grid (models/fluidisation_grid.toml, 24 s, rtol 1e-6),
   sensitivities of law.k and law.gamma0 out of IDA's error test (staggered, the
   default, and the augmented DAE) and in it (IDAS errconS): steps, wall and CPU time,
   and their error against a reference (in the error test at rtol 1e-9)
                                                         -> fit_sensitivity_errortest.csv

    python studies/fit_sensitivity.py [--only porous,porous-force,monolayer,profile,errortest]
                                      [--quick] [--end 24] [--noise 0,0.01] [--out DIR]
"""

import argparse
import csv
from pathlib import Path
import sys
import time

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "studies"))
import daetissue  # noqa: E402
from daetissue.apps.fitting import fit  # noqa: E402
from daetissue.apps.identifiability import profile_figure  # noqa: E402
from fitting import noisy_force, porous_data, truth_run  # noqa: E402  (studies/fitting.py)

FIG = ROOT / "docs" / "figures"
SIX = ("k", "gamma0", "c1", "c2_plus", "c2_minus", "c3")
FACTORS = (1.2, 0.8, 1.25, 0.8, 0.9, 1.1)
METHODS = ("sensitivity", "finite-difference")


def write_csv(out, name, rows):
    path = out / name
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    print(f"-> {path}", flush=True)


def fit_row(case, level, method, res, truth, wall, cpu=float("nan")):
    row = {"case": case, "noise": level, "jacobian": res.jacobian_method, "wall_s": wall,
           "cpu_s": cpu,
           "runs": res.cost["runs"], "sensitivity_runs": res.cost["sensitivity_runs"],
           "runs_equivalent": res.cost["runs_equivalent"],
           "one_run_s": res.cost["run_wall_s"], "nfev": res.nfev, "njev": res.njev,
           "success": res.success, "residual_rms": res.residual_rms}
    for n in res.names:
        lo, hi = res.ci95[n]
        row.update({n: res.parameters[n], f"{n}_stderr": res.stderr[n],
                    f"{n}_truth_in_ci": bool(lo <= truth[n] <= hi)})
    print(row, flush=True)
    print(res.table() + "\n" + res.summary(), flush=True)
    return row


def porous_scenes(end, every=None):
    """The Fig. 4.7 bar to ``end``, stretched 5% and 10% (the thesis's pair, 4.5.2)."""
    base = daetissue.load_scene(ROOT / "models" / "fluidisation_single_bar.toml").updated(
        {"protocol.end": end, "protocol.oscillation.end": end,
         **({"output.every": every} if every else {})})
    return base, [base.updated({"protocol.strain": [[0.0, 0.0], [2.0, a], [4.0, 0.0]]})
                  for a in (0.05, 0.1)]


def compare_fits(case, scenes, datas, names, truth, x0, level):
    """Both Jacobians on one fit, one after the other: a row each, with the time each
    took to first reach the larger of the two final misfits along its own path (where
    the fits end apart, as in a valley that is not identifiable), and the history."""
    rows, history, fits = [], [], {}
    for method in METHODS:
        started, cpu = time.perf_counter(), time.process_time()
        res = fits[method] = fit(scenes, datas, names, x0=x0, jacobian=method)
        rows.append(fit_row(case, level, method, res, truth, time.perf_counter() - started,
                            time.process_time() - cpu))
        history += [{"case": case, "noise": level, "jacobian": method, "point": i,
                     "wall_s": w, "cpu_s": c, "residual_rms": e}
                    for i, (w, c, e) in enumerate(res.history)]
    worst = max(f.residual_rms for f in fits.values())
    for row, f in zip(rows, fits.values()):
        first = int(np.argmax(f.history[:, 2] <= worst * (1 + 1e-12)))
        row["wall_s_to_common_rms"], row["cpu_s_to_common_rms"] = f.history[first, :2]
        row["common_rms"] = worst
        print(f"{row['jacobian']}: RMS {worst:.3g} first reached after "
              f"{f.history[first, 0]:.1f} s wall, {f.history[first, 1]:.1f} s CPU "
              f"(point {first} of {len(f.history)})", flush=True)
    return rows, history


def porous_study(out, quick, levels=(0.0, 0.01)):
    end = 104.0 if quick else 204.0
    names = SIX[:3] if quick else SIX
    base, scenes = porous_scenes(end)
    truth = {n: base.law.params[n] for n in names}
    x0 = {n: truth[n] * f for n, f in zip(names, FACTORS)}
    rows, history = [], []
    for level in (0.0,) if quick else levels:
        rng = np.random.default_rng(31)            # the noise of studies/fitting.py
        data = [porous_data(s, end, level, rng) for s in scenes]
        got = compare_fits("porous bar, 5% and 10%", scenes, data, names, truth, x0, level)
        rows += got[0]
        history += got[1]
    tag = ("_quick" if quick else "") + ("" if len(levels) > 1 else f"_{levels[0]:g}")
    write_csv(out, f"fit_sensitivity_porous{tag}.csv", rows)
    write_csv(out, f"fit_sensitivity_porous_history{tag}.csv", history)


def porous_force_study(out, quick, levels=(0.0, 0.01)):
    """The same six parameters fitted to the force curves of the two stretches (every
    0.25 s to 104 s) instead of their moduli: the transient determines what the
    moduli after it leave in a valley."""
    end = 24.0 if quick else 104.0
    names = SIX[:3] if quick else SIX
    base, scenes = porous_scenes(end, every=0.25)
    truth = {n: base.law.params[n] for n in names}
    x0 = {n: truth[n] * f for n, f in zip(names, FACTORS)}
    rows, history = [], []
    for level in (0.0,) if quick else levels:
        rng = np.random.default_rng(31)
        data = [noisy_force(truth_run(s), level, rng) for s in scenes]
        got = compare_fits("porous bar force, 5% and 10%", scenes, data, names, truth,
                           x0, level)
        rows += got[0]
        history += got[1]
    tag = ("_quick" if quick else "") + ("" if len(levels) > 1 else f"_{levels[0]:g}")
    write_csv(out, f"fit_sensitivity_porous_force{tag}.csv", rows)
    write_csv(out, f"fit_sensitivity_porous_force_history{tag}.csv", history)


def monolayer_scene(end):
    s = daetissue.load_scene(ROOT / "models" / "fluidisation_monolayer.toml")
    return s.updated({"protocol.end": end, "protocol.oscillation.end": end,
                      "output.every": 0.25, "output.fields_every": None})


def monolayer_fit(end, quick):
    """The monolayer scene, its noisy force curve, the truth and the start."""
    s = monolayer_scene(8.0 if quick else end)
    names = ("k", "gamma0")
    truth = {n: s.law.params[n] for n in names}
    x0 = {"k": 1.2 * truth["k"], "gamma0": 0.8 * truth["gamma0"]}
    r = daetissue.simulate(s, rtol=1e-8, atol=1e-11, keep_fields=False)
    assert r.success, r.message
    rng = np.random.default_rng(17)
    data = {"t": r.t, "force": r.force + 0.01 * np.abs(r.force).max()
            * rng.standard_normal(r.t.size)}
    return s, data, names, truth, x0


def monolayer_once(s, data, names, x0, method, profile=False):
    # optimiser tolerances at the integration's: below rtol the cost is IDA's
    # noise, on which the trust region would only shrink (measured on a 5 x 5
    # grid: 18 evaluations instead of 5 at 1e-10, for the same optimum to 4e-8)
    return fit(s, data, names, x0=x0, jacobian=method, rtol=1e-6, atol=1e-9,
               ftol=1e-6, xtol=1e-6, gtol=1e-6, profile=profile)


def monolayer_study(out, quick, end=24.0):
    s, data, names, truth, x0 = monolayer_fit(end, quick)
    rows = []
    for method in METHODS:
        started, cpu = time.perf_counter(), time.process_time()
        res = monolayer_once(s, data, names, x0, method)
        rows.append(fit_row(f"monolayer 300 cells, {s.protocol.end:g} s", 0.01, method,
                            res, truth, time.perf_counter() - started,
                            time.process_time() - cpu))
    write_csv(out, "fit_sensitivity_monolayer" + ("_quick" if quick else "") + ".csv", rows)


def profile_study(out, quick, end=24.0):
    """The monolayer fit with its profiles (on finite differences: on this tissue a
    sensitivity run of two parameters costs about five plain runs, a forward-difference
    Jacobian two)."""
    s, data, names, truth, x0 = monolayer_fit(end, quick)
    started = time.perf_counter()
    res = monolayer_once(s, data, names, x0, "finite-difference", profile=True)
    row = fit_row(f"monolayer 300 cells, {s.protocol.end:g} s, profile", 0.01,
                  "finite-difference", res, truth, time.perf_counter() - started)
    for n in names:
        lo, hi = res.profile[n]["interval"]
        row.update({f"{n}_wald_lo": res.ci95[n][0], f"{n}_wald_hi": res.ci95[n][1],
                    f"{n}_profile_lo": lo, f"{n}_profile_hi": hi,
                    f"{n}_truth_in_profile": bool(lo <= truth[n] <= hi)})
    row["profile_runs"] = res.profile["cost"]["runs"]
    row["profile_runs_equivalent"] = res.profile["cost"]["runs_equivalent"]
    print(row, flush=True)
    tag = "_quick" if quick else ""
    write_csv(out, f"fit_sensitivity_profile{tag}.csv", [row])
    fig = profile_figure(res.profile, res.names, res.parameters)
    fig.savefig(out / f"fit_sensitivity_profile{tag}.png", dpi=120)
    print(f"-> {out / f'fit_sensitivity_profile{tag}.png'}", flush=True)


def errortest_study(out, quick):
    n, end = (5, 8.0) if quick else (10, 24.0)
    s = daetissue.load_scene(ROOT / "models" / "fluidisation_grid.toml").updated(
        {"geometry.nx": n, "geometry.ny": n, "protocol.end": end,
         "protocol.oscillation.end": end, "output.every": 0.25})
    names = ["law.k", "law.gamma0"]
    ref = daetissue.simulate(s, rtol=1e-9, atol=1e-12, sensitivities=names,
                             sensitivity_error_test=True)
    assert ref.success, ref.message
    reference = np.array([ref.sensitivities[k]["force"] for k in names])
    rows = []
    # out of the error test staggered and augmented (the default at this size), in it;
    # twice each, interleaved
    settings = [(False, "staggered"), (False, "augmented"), (True, "augmented")]
    for error_test, method in settings * 2:
        started, cpu = time.perf_counter(), time.process_time()
        r = daetissue.simulate(s, sensitivities=names, sensitivity_error_test=error_test,
                               sensitivity_method=method)
        wall, cpu = time.perf_counter() - started, time.process_time() - cpu
        got = np.array([r.sensitivities[k]["force"] for k in names])
        errors = np.abs(got - reference).max(axis=1) / np.abs(reference).max(axis=1)
        rows.append({"scene": f"{n}x{n} porous grid, {end:g} s", "rtol": s.solver["rtol"],
                     "error_test": error_test, "method": method, "wall_s": wall,
                     "cpu_s": cpu, "steps": r.steps,
                     "residual_evals": r.residual_evals,
                     **{f"error_{k}": float(e) for k, e in zip(names, errors)},
                     "force_error": float(np.abs(r.force - ref.force).max()
                                          / np.abs(ref.force).max())})
        print(rows[-1], flush=True)
    write_csv(out, "fit_sensitivity_errortest" + ("_quick" if quick else "") + ".csv", rows)


STUDIES = {"porous": porous_study, "porous-force": porous_force_study,
           "monolayer": monolayer_study,
           "profile": profile_study, "errortest": errortest_study}


def main(argv=None):
    parser = argparse.ArgumentParser()
    parser.add_argument("--only", default=",".join(STUDIES))
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--end", type=float, default=24.0,
                        help="end of the monolayer's shortened protocol (s)")
    parser.add_argument("--noise", default="0,0.01",
                        help="noise levels of the porous fits")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    out = Path(args.out) if args.out else FIG
    out.mkdir(parents=True, exist_ok=True)
    for name in args.only.split(","):
        if name in ("monolayer", "profile"):
            STUDIES[name](out, args.quick, args.end)
        elif name in ("porous", "porous-force"):
            STUDIES[name](out, args.quick, [float(v) for v in args.noise.split(",")])
        else:
            STUDIES[name](out, args.quick)


if __name__ == "__main__":
    main()
