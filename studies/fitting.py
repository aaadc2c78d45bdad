"""Parameter fitting demonstrations (issue 7, point 5; thesis 4.5.2, 5.2, 5.3.2).

Synthetic data are the model's own curves from a run two decades tighter (rtol 1e-11)
than the fits' (rtol 1e-9), plus independent Gaussian noise of standard deviation
``level`` x max|force| (force data) or ``level`` x the RMS of each series (moduli data).

1. Jacobian: forward differences of the force of the three-branch active bar against
   central differences at rtol 1e-12, per step and rtol   -> fitting_jacobian.csv
2. (a) recovery with noise 0, 1%, 5%: one active bar (k, gamma) under the 3.5.3 ramp
   and hold, and the three-branch active bar          -> fitting_synthetic.csv/.png
   Monte-Carlo coverage of the 95% intervals over 20 noisy datasets
                                                         -> fitting_coverage.csv
3. (b) the three-branch fits of 5.3.2 (active and Maxwell) from starts perturbed by
   -40% .. +50%, noise-free and with 1% noise         -> fitting_three_branch.csv/.png
4. (c) cost per fit: runs and seconds, median of repeats -> fitting_cost.csv
5. porous single-bar moduli fits (Fig. 4.9 style, fit values of 4.5.2, the Fig. 4.7
   scene shortened to 204 s): the 10% curve alone for (k, gamma0, c1); the 5% and 10%
   curves together for all six parameters, as 4.5.2 does -> fitting_porous.csv/.png;
   the 10% curve after 40 s of baseline oscillation  -> fitting_porous_baseline.csv

    python studies/fitting.py [--quick] [--only jacobian,synthetic,...] [--out DIR]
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
import daetissue  # noqa: E402
from daetissue.apps.fitting import fit as fit_with, scene_key  # noqa: E402
from daetissue.analysis.moduli import moduli_series  # noqa: E402

FIG = ROOT / "docs" / "figures"
ACTIVE3 = ("k_spring", "0.k", "1.k", "0.gamma", "1.gamma")
MAXWELL3 = ("k_spring", "0.k", "1.k", "0.eta", "1.eta")
PERTURB = (1.3, 0.7, 1.4, 0.6, 1.5)          # start = truth x these factors


def fit(*args, **kwargs):
    """fit() on finite differences: the runs and seconds of docs/fitting.md are theirs
    (the fits on sensitivities are studies/fit_sensitivity.py's)."""
    return fit_with(*args, jacobian="finite-difference", **kwargs)


def scene(name, **changes):
    s = daetissue.load_scene(ROOT / "models" / f"{name}.toml")
    return s.updated(changes) if changes else s


def truth_run(s):
    r = daetissue.simulate(s, rtol=1e-11, atol=1e-14)
    assert r.success, r.message
    return r


def noisy_force(r, level, rng):
    return {"t": r.t, "force": r.force + level * np.abs(r.force).max()
            * rng.standard_normal(r.t.size)}


def write_csv(name, rows):
    path = FIG / name
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        for row in rows:
            w.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v)
                        for k, v in row.items()})
    print(f"-> {path}", flush=True)


def rows_of(case, level, res, truth, x0):
    out = []
    for n in res.names:
        lo, hi = res.ci95[n]
        out.append({"case": case, "noise": level, "parameter": n, "truth": truth[n],
                    "x0": x0[n], "estimate": res.parameters[n], "stderr": res.stderr[n],
                    "ci_lo": lo, "ci_hi": hi, "inside": int(lo <= truth[n] <= hi),
                    "rel_error": res.parameters[n] / truth[n] - 1,
                    "runs": res.n_runs, "wall_s": res.wall_time_s,
                    "residual_rms": res.residual_rms})
    return out


# -- 1. the finite-difference Jacobian -----------------------------------------------

def jacobian_study(quick):
    s = scene("relaxation_three_branch_active")
    names = ACTIVE3
    x0 = np.array([s.law.params[n] for n in names])

    def force(x, rtol):
        r = daetissue.simulate(s.updated({scene_key(n): float(v) for n, v in
                                          zip(names, x)}), rtol=rtol, atol=rtol * 1e-3)
        assert r.success, r.message
        return r.force

    def jac(rtol, h, central=False):
        f0 = None if central else force(x0, rtol)
        cols = []
        for i in range(len(x0)):
            d = h * abs(x0[i])
            xp, xm = x0.copy(), x0.copy()
            xp[i] += d
            xm[i] -= d
            cols.append((force(xp, rtol) - force(xm, rtol)) / (2 * d) if central
                        else (force(xp, rtol) - f0) / d)
        return np.array(cols).T

    ref = jac(1e-12, 1e-3, central=True)
    check = jac(1e-12, 3e-4, central=True)
    scale = np.abs(ref).max(axis=0)

    def err(J):                       # worst column, relative to the column's size
        return float((np.abs(J - ref).max(axis=0) / scale).max())

    rows = [{"rtol": 1e-12, "step": "central 3e-4 vs 1e-3", "max_rel_error": err(check)}]
    for rtol in ((1e-8, 1e-9) if quick else (1e-7, 1e-8, 1e-9, 1e-10)):
        for h in (1e-3, 1e-4, 1e-5, 1e-6, 1e-7):
            rows.append({"rtol": rtol, "step": f"forward {h:g}", "max_rel_error":
                         err(jac(rtol, h))})
        rows.append({"rtol": rtol, "step": "central 1e-4", "max_rel_error":
                     err(jac(rtol, 1e-4, central=True))})
    for row in rows:
        print(row, flush=True)
    write_csv("fitting_jacobian.csv", rows)


# -- 2. (a) synthetic data with noise ----------------------------------------------

def synthetic_study(quick):
    rows, shown = [], {}
    ramp = scene("active_ramp_hold")
    cases = [("active bar (k, gamma)", ramp, ("k", "gamma"), (1.6, 0.5))]
    if not quick:
        cases.append(("three-branch active", scene("relaxation_three_branch_active"),
                      ACTIVE3, PERTURB))
    for case, s, names, factors in cases:
        r = truth_run(s)
        truth = {n: s.law.params[n] for n in names}
        x0 = {n: truth[n] * f for n, f in zip(names, factors)}
        for level in (0.0, 0.01, 0.05):
            rng = np.random.default_rng(11)
            res = fit(s, noisy_force(r, level, rng), names, x0=x0)
            rows += rows_of(case, level, res, truth, x0)
            print(f"{case}, noise {level:.0%}: {res.n_runs} runs, {res.wall_time_s:.2f} s"
                  f"\n{res.table()}", flush=True)
            shown[(case, level)] = res
    write_csv("fitting_synthetic.csv", rows)
    plot_synthetic(shown)

    # coverage of the 95% intervals: 20 datasets, fresh noise each
    rows = []
    n_sets = 8 if quick else 20
    for case, s, names, factors, level in (
            [("active bar (k, gamma)", ramp, ("k", "gamma"), (1.6, 0.5), 0.05)]
            + ([] if quick else [("three-branch active",
                                  scene("relaxation_three_branch_active"), ACTIVE3,
                                  PERTURB, 0.01)])):
        r = truth_run(s)
        truth = {n: s.law.params[n] for n in names}
        x0 = {n: truth[n] * f for n, f in zip(names, factors)}
        z = {n: [] for n in names}
        inside = {n: 0 for n in names}
        walls, runs = [], []
        for k in range(n_sets):
            res = fit(s, noisy_force(r, level, np.random.default_rng(1000 + k)), names,
                      x0=x0)
            walls.append(res.wall_time_s)
            runs.append(res.n_runs)
            for n in names:
                lo, hi = res.ci95[n]
                inside[n] += lo <= truth[n] <= hi
                z[n].append((res.parameters[n] - truth[n]) / res.stderr[n])
        all_inside = sum(inside.values())
        for n in names:
            rows.append({"case": case, "noise": level, "parameter": n, "datasets": n_sets,
                         "inside": inside[n], "coverage": inside[n] / n_sets,
                         "z_mean": float(np.mean(z[n])), "z_sd": float(np.std(z[n], ddof=1)),
                         "all_inside": all_inside, "all_intervals": n_sets * len(names),
                         "median_runs": statistics.median(runs),
                         "median_wall_s": statistics.median(walls)})
        print(f"{case}: {all_inside} of {n_sets * len(names)} intervals hold the truth",
              flush=True)
    write_csv("fitting_coverage.csv", rows)


def plot_synthetic(shown):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cases = sorted({c for c, _ in shown}, key=lambda c: c.startswith("three"))
    fig, axes = plt.subplots(2, len(cases), figsize=(5.5 * len(cases), 5.5),
                             squeeze=False, sharex="col",
                             gridspec_kw={"height_ratios": [3, 1.3]})
    for c, case in enumerate(cases):
        for level, colour in ((0.05, "0.55"), (0.01, "C0")):
            res = shown.get((case, level))
            if res is None:
                continue
            t, v = res.curve["t"], res.curve["force"]
            on = t > 0 if case.startswith("three") else t >= 0     # log axis: no t = 0
            axes[0, c].plot(t[on], v["data"][on], ".", ms=2.5, color=colour,
                            label=f"data, {level:.0%} noise")
            axes[0, c].plot(t[on], v["model"][on], "-", lw=1.2,
                            color="C3" if level == 0.05 else "k",
                            label=f"fit to the {level:.0%} data")
            axes[1, c].plot(t[on], v["residual"][on], ".", ms=2, color=colour)
        axes[0, c].set_title(case, fontsize=10)
        axes[0, c].set_ylabel("force")
        axes[0, c].legend(frameon=False, fontsize=8)
        axes[1, c].set_ylabel("fit - data")
        axes[1, c].set_xlabel("t (s)")
        if case.startswith("three"):
            axes[0, c].set_xscale("log")
    fig.tight_layout()
    fig.savefig(FIG / "fitting_synthetic.png", dpi=120)
    plt.close(fig)
    print(f"-> {FIG / 'fitting_synthetic.png'}", flush=True)


# -- 3. (b) the three-branch fits of 5.3.2 ----------------------------------------

def three_branch_study(quick):
    rows, shown = [], {}
    for model, names in (("active", ACTIVE3), ("maxwell", MAXWELL3)):
        s = scene(f"relaxation_three_branch_{model}")
        r = truth_run(s)
        truth = {n: s.law.params[n] for n in names}
        x0 = {n: truth[n] * f for n, f in zip(names, PERTURB)}
        for level in ((0.0,) if quick else (0.0, 0.01)):
            res = fit(s, noisy_force(r, level, np.random.default_rng(21)), names, x0=x0)
            rows += rows_of(f"three-branch {model}", level, res, truth, x0)
            print(f"{model}, noise {level:.0%}: {res.n_runs} runs, "
                  f"{res.wall_time_s:.2f} s, {res.message}\n{res.table()}", flush=True)
            print("correlation:\n" + np.array2string(res.correlation, precision=2),
                  flush=True)
            shown[(model, level)] = res
    write_csv("fitting_three_branch.csv", rows)

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, model in zip(axes, ("active", "maxwell")):
        res = shown.get((model, 0.01)) or shown[(model, 0.0)]
        t, v = res.curve["t"], res.curve["force"]
        keep = t > 0
        ax.loglog(t[keep], np.abs(v["data"][keep]), ".", ms=3, color="0.5",
                  label="synthetic data (published fit + noise)")
        ax.loglog(t[keep], v["model"][keep], "-", color="C3", label="fit")
        text = "\n".join(f"{n} = {res.parameters[n]:.3f} ± {res.stderr[n]:.3f}"
                         for n in res.names)
        ax.text(0.03, 0.04, text, transform=ax.transAxes, fontsize=8, family="monospace")
        ax.set_title(f"three-branch {model} (5.3.2)", fontsize=10)
        ax.set_xlabel("t (s)")
        ax.set_ylabel("force")
        ax.legend(frameon=False, fontsize=8, loc="upper right")
    fig.tight_layout()
    fig.savefig(FIG / "fitting_three_branch.png", dpi=120)
    plt.close(fig)
    print(f"-> {FIG / 'fitting_three_branch.png'}", flush=True)


# -- 4. (c) cost per fit ----------------------------------------------------------

def cost_study(quick):
    repeats = 2 if quick else 5
    cases = [("active bar (k, gamma), 1%", scene("active_ramp_hold"), ("k", "gamma"),
              (1.6, 0.5), 0.01)]
    for model, names in (("active", ACTIVE3), ("maxwell", MAXWELL3)):
        cases.append((f"three-branch {model}, 1%", scene(f"relaxation_three_branch_{model}"),
                      names, PERTURB, 0.01))
    rows = []
    for case, s, names, factors, level in cases:
        r = truth_run(s)
        truth = {n: s.law.params[n] for n in names}
        x0 = {n: truth[n] * f for n, f in zip(names, factors)}
        data = noisy_force(r, level, np.random.default_rng(5))
        for jac in ("forward", "central"):
            results = [fit(s, data, names, x0=x0, jac=jac) for _ in range(repeats)]
            walls = [x.wall_time_s for x in results]
            res = results[0]
            one = [daetissue.simulate(s, rtol=1e-9, atol=1e-12) for _ in range(repeats)]
            rows.append({"case": case, "jac": jac, "parameters": len(names),
                         "points": r.t.size, "runs": res.n_runs, "nfev": res.nfev,
                         "njev": res.njev, "median_wall_s": statistics.median(walls),
                         "min_wall_s": min(walls), "max_wall_s": max(walls),
                         "median_run_s": statistics.median(o.wall_time_s for o in one),
                         "repeats": repeats})
            print(rows[-1], flush=True)
    write_csv("fitting_cost.csv", rows)


# -- 5. porous single bar, moduli (Fig. 4.9 style) -------------------------------

def porous_data(s, end, level, rng):
    """Moduli of a run (4-cycle windows every 3 cycles, 4 s) from the window that starts
    8 s after the stretch ends (earlier windows still hold the relaxing mean, see
    observables.py), with noise ``level`` x the RMS of each series."""
    r = truth_run(s)
    m = moduli_series(r.t, r.strain, r.force, 0.75, 4.0, end, 4, 3)
    keep = m["t"] >= 14.0
    out = {"t": m["t"][keep]}
    for k in ("G_storage", "delta"):
        v = m[k][keep]
        out[k] = v + level * np.sqrt(np.mean(v**2)) * rng.standard_normal(v.size)
    return out


def porous_study(quick):
    end = 104.0 if quick else 204.0
    base = scene("fluidisation_single_bar", **{"protocol.end": end,
                                               "protocol.oscillation.end": end})
    stretch = {a: base.updated({"protocol.strain": [[0.0, 0.0], [2.0, a], [4.0, 0.0]]})
               for a in (0.05, 0.1)}
    factors = dict(zip(("k", "gamma0", "c1", "c2_plus", "c2_minus", "c3"),
                       (1.2, 0.8, 1.25, 0.8, 0.9, 1.1)))
    cases = [("10% stretch, (k, gamma0, c1)", (0.1,), ("k", "gamma0", "c1"))]
    if not quick:
        cases.append(("5% and 10% together, all six", (0.05, 0.1), tuple(factors)))
    rows, shown = [], {}
    for case, amplitudes, names in cases:
        truth = {n: base.law.params[n] for n in names}
        x0 = {n: truth[n] * factors[n] for n in names}
        for level in (0.0, 0.01):
            rng = np.random.default_rng(31)
            scenes = [stretch[a] for a in amplitudes]
            data = [porous_data(s, end, level, rng) for s in scenes]
            res = fit(scenes, data, names, x0=x0)
            rows += rows_of(case, level, res, truth, x0)
            print(f"{case}, noise {level:.0%}: {res.n_runs} runs, {res.wall_time_s:.1f} s,"
                  f" {res.message} {res.notes}\n{res.table()}\nresidual RMS "
                  f"{res.residual_rms_by_series}", flush=True)
            print("correlation:\n" + np.array2string(res.correlation, precision=3),
                  flush=True)
            shown[(case, level)] = res
    write_csv("fitting_porous.csv", rows)

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    res = shown[(cases[-1][0], 0.01)]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for j, (curve, a) in enumerate(zip(res.curves, cases[-1][1])):
        for ax, key, label in zip(axes, ("G_storage", "delta"), ("G'", "delta (rad)")):
            v = curve[key]
            ax.plot(curve["t"], v["data"], "o", ms=3, color=f"C{j}", alpha=0.6,
                    label=f"data, {a:.0%} stretch (1% noise)")
            ax.plot(curve["t"], v["model"], "-", color=f"C{j}", label="fit")
            ax.set_xlabel("t (s)")
            ax.set_ylabel(label)
            ax.legend(frameon=False, fontsize=8)
    fig.suptitle(cases[-1][0] + ": " + ", ".join(
        f"{n} = {res.parameters[n]:.4g} ± {res.stderr[n]:.2g}" for n in res.names),
        fontsize=8)
    fig.tight_layout()
    fig.savefig(FIG / "fitting_porous.png", dpi=120)
    plt.close(fig)
    print(f"-> {FIG / 'fitting_porous.png'}", flush=True)


def porous_baseline_study(quick):
    """The 10% curve with 40 s of oscillation before the stretch: the baseline G' fixes
    k, and the drop after the stretch then measures c1 (without it, only the product
    k (1 - c1 (P - P0)/P0) is seen: correlation 0.998)."""
    end, lead = (104.0, 20.0) if quick else (244.0, 40.0)
    s = scene("fluidisation_single_bar", **{
        "protocol.strain": [[0.0, 0.0], [lead, 0.0], [lead + 2, 0.1], [lead + 4, 0.0]],
        "protocol.end": end, "protocol.oscillation": {"amplitude": 0.001,
                                                      "frequency": 0.75, "start": 0.0,
                                                      "end": end}})
    r = truth_run(s)
    m = moduli_series(r.t, r.strain, r.force, 0.75, 0.0, end, 4, 3)
    half = 2.0 / 0.75                  # half a window of 4 cycles
    # baseline windows from 4 s (the start-up transient has died) to the stretch, and
    # windows starting 8 s after it ends (as in porous_data)
    keep = (((m["t"] - half >= 4.0) & (m["t"] + half <= lead))
            | (m["t"] - half >= lead + 4.0 + 8.0))
    names = ("k", "gamma0", "c1")
    truth = {n: s.law.params[n] for n in names}
    x0 = {"k": truth["k"] * 1.2, "gamma0": truth["gamma0"] * 0.8, "c1": truth["c1"] * 1.25}
    rows = []
    for level in (0.0, 0.01):
        rng = np.random.default_rng(31)
        data = {"t": m["t"][keep]}
        for k in ("G_storage", "delta"):
            v = m[k][keep]
            data[k] = v + level * np.sqrt(np.mean(v**2)) * rng.standard_normal(v.size)
        res = fit(s, data, names, x0=x0, moduli={"start": 0.0})
        case = f"10% stretch after {lead:g} s of baseline, (k, gamma0, c1)"
        rows += rows_of(case, level, res, truth, x0)
        print(f"{case}, noise {level:.0%}: {data['t'].size} windows, {res.n_runs} runs, "
              f"{res.wall_time_s:.1f} s, {res.message} {res.notes}\n{res.table()}\n"
              f"residual RMS {res.residual_rms_by_series}", flush=True)
        print("correlation:\n" + np.array2string(res.correlation, precision=3), flush=True)
    write_csv("fitting_porous_baseline.csv", rows)


STUDIES = {"jacobian": jacobian_study, "synthetic": synthetic_study,
           "three_branch": three_branch_study, "cost": cost_study, "porous": porous_study,
           "porous_baseline": porous_baseline_study}


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--quick", action="store_true", help="fewer cases and repeats")
    parser.add_argument("--only", help="comma-separated: " + ",".join(STUDIES))
    parser.add_argument("--out", help="directory for the CSVs and PNGs (default "
                                      "docs/figures; give another for --quick runs)")
    args = parser.parse_args()
    global FIG
    FIG = Path(args.out) if args.out else FIG
    FIG.mkdir(parents=True, exist_ok=True)
    chosen = args.only.split(",") if args.only else list(STUDIES)
    unknown = [c for c in chosen if c not in STUDIES]
    if unknown:
        parser.error(f"--only {unknown[0]!r}: one of {', '.join(STUDIES)}")
    for name in chosen:
        start = time.perf_counter()
        STUDIES[name](args.quick)
        print(f"[{name}: {time.perf_counter() - start:.0f} s]", flush=True)


if __name__ == "__main__":
    main()
