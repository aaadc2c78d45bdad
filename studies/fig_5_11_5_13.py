"""Figs. 5.11 and 5.13: incremental strain (5.4).

* Fig. 5.11: one bar with the three-branch fits of 5.3.2 (generalized active and
  Maxwell, models/incremental_three_branch_*.toml) under a constant strain rate up to
  100%.  The thesis gives no rate: 10%/s (the scenes' choice), and 1%/s and 100%/s to
  see whether any rate hardens.
* Fig. 5.13: the two-branch active bar (spring + one active branch) with contractility
  (5.8) and quadratic elasticity (5.9), on one bar and on a 10 x 10 grid (bottom fixed,
  top driven).  The thesis gives no values: the scenes borrow the spring and the slow
  branch of the 5.3.2 active fit (k_spring = 0.27, kA = 0.73, gammaA = 0.08),
  ec = 0.1, 60 s at rest (the contractile bar reaches its homeostatic tension), then
  10%/s to 100% (models/incremental_two_branch_*.toml).  All four combinations of
  {linear, quadratic} x {ec = 0, ec = 0.1} are run, for the thesis's claim that the
  early hardening needs both.

Hardening is read from the slope dsigma/deps along the stretch: a slope that rises with
strain.  Grid stresses are the reaction over the width (9).

    python studies/fig_5_11_5_13.py [--quick] [--out DIR]
        -> fig_5_11_5_13.png, .csv (figure, case, t, strain, stress, slope),
           fig_5_11_5_13_summary.csv
"""

import numpy as np
from matplotlib.figure import Figure

from _figures import cli, out_dir, run, scene, write_rows, write_summary

NAME = "fig_5_11_5_13"
COMBOS = {"linear, ec = 0": ("linear", 0.0), "linear, ec = 0.1": ("linear", 0.1),
          "quadratic, ec = 0": ("quadratic", 0.0), "quadratic, ec = 0.1": ("quadratic", 0.1)}
GRID = {"geometry": {"type": "grid", "nx": 10, "ny": 10, "spacing": 1.0, "diagonals": "one"},
        "boundary": {"fixed": "bottom", "driven": "top", "direction": "y"}}


def stretch_curve(r, t0, width=1.0):
    """(strain, stress, slope dsigma/deps) along the stretch that starts at t0."""
    on = r.t >= t0 - 1e-9
    eps, sig = r.strain[on], r.force[on] / width
    return eps, sig, np.gradient(sig, eps, edge_order=2)


def slopes(prefix, eps, slope, at=(0.0, 0.1, 0.25, 0.5, 1.0)):
    return {f"{prefix} slope at {e:.0%}": float(np.interp(e, eps, slope)) for e in at}


def main(quick=False, out=None):
    out = out_dir(quick, out)
    every = 0.2 if quick else 0.005       # s at 10%/s: 50 or 2000 outputs per stretch
    curves, summary = {}, {}
    # Fig. 5.11
    rates = (0.1,) if quick else (0.01, 0.1, 1.0)
    for model in ("active", "maxwell"):
        for a in rates:
            s = scene(f"incremental_three_branch_{model}", {
                "protocol.strain": [[0.0, 0.0], [1.0 / a, 1.0]], "protocol.end": 1.0 / a,
                "output.every": None,
                "output.times": list(np.linspace(0.0, 1.0 / a, int(round(1 / every)) + 1))})
            r = run(s, rtol=1e-10, atol=1e-13)
            eps, sig, sl = curves["5.11", f"{model}, {a:.0%}/s"] = stretch_curve(r, 0.0)
            key = f"5.11 {model} {a:.0%}/s"
            summary.update(slopes(key, eps, sl))
            summary[f"{key} stress at 100%"] = sig[-1]
            summary[f"{key} max stress"] = sig.max()
            summary[f"{key} strain of max stress"] = eps[sig.argmax()]
            # hardening: the largest rise of the slope over any earlier slope
            summary[f"{key} largest slope rise"] = float(
                np.max(sl - np.minimum.accumulate(sl)))
            summary[f"{key} strain of the smallest slope"] = eps[sl.argmin()]
    for a in rates:
        ea, sa, _ = curves["5.11", f"active, {a:.0%}/s"]
        em, sm, _ = curves["5.11", f"maxwell, {a:.0%}/s"]
        summary[f"5.11 {a:.0%}/s max |active - maxwell| / maxwell max"] = \
            np.abs(sa - np.interp(ea, em, sm)).max() / sm.max()
    # Fig. 5.13
    geometries = {"bar": ({}, 1.0)}
    if not quick:
        geometries["grid"] = (GRID, 9.0)
    for geo, (changes, width) in geometries.items():
        for case, (elasticity, ec) in COMBOS.items():
            s = scene("incremental_two_branch_linear", {
                **changes, "law.branch[0].elasticity": elasticity, "law.branch[0].ec": ec,
                "output.every": None, "output.times": list(np.arange(0.0, 60.0, 5.0))
                + list(np.linspace(60.0, 70.0, int(round(10 / every)) + 1))})
            r = run(s, rtol=1e-10, atol=1e-13)
            eps, sig, sl = curves["5.13", f"{geo}, {case}"] = stretch_curve(r, 60.0, width)
            key = f"5.13 {geo} {case}"
            summary[f"{key} stress at the start of the stretch"] = sig[0]
            summary[f"{key} stress at 100%"] = sig[-1]
            summary.update(slopes(key, eps, sl))
            early = eps <= 0.5
            summary[f"{key} strain of the largest slope (first 50%)"] = \
                eps[early][sl[early].argmax()]
            summary[f"{key} largest slope rise (first 50%)"] = float(
                np.max(sl[early] - np.minimum.accumulate(sl[early])))
    rows = [{"figure": fig_name, "case": case, "strain": e, "stress": s_, "slope": d}
            for (fig_name, case), (eps, sig, sl) in curves.items()
            for e, s_, d in list(zip(eps, sig, sl))[::1 if quick else 4]]
    write_rows(out / f"{NAME}.csv", rows)
    write_summary(out / f"{NAME}_summary.csv", summary)

    fig = Figure(figsize=(12, 8), layout="constrained")
    (a, b), (c, d) = fig.subplots(2, 2)
    for (fig_name, case), (eps, sig, sl) in curves.items():
        if fig_name == "5.11":
            color = "C0" if case.startswith("active") else "C3"
            a.plot(eps, sig, color=color, lw=1.6 if "10%" in case else 0.8,
                   ls="-" if "10%" in case else ("--" if "100%" in case else ":"),
                   label=case)
        else:
            i = list(COMBOS).index(case.split(", ", 1)[1])
            ax = b if case.startswith("bar") else c
            ax.plot(eps, sig, color=f"C{i}", label=case.split(", ", 1)[1])
            d.plot(eps, sl / sl[0], color=f"C{i}", ls="-" if case.startswith("bar") else "--",
                   label=case)
    a.set_title("Fig. 5.11: three-branch fits, constant strain rate")
    b.set_title("Fig. 5.13: two-branch bar (spring + active)")
    c.set_title("Fig. 5.13: 10 x 10 grid, reaction / width")
    d.set_title("slope dsigma/deps over its value at the stretch start")
    for ax in (a, b, c, d):
        ax.set_xlabel("strain")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7)
    for ax in (a, b, c):
        ax.set_ylabel("stress (units of k)")
    fig.suptitle("Incremental strain (5.4)", fontsize=10)
    fig.savefig(out / f"{NAME}.png", dpi=110)
    return summary


if __name__ == "__main__":
    cli(main, __doc__)
