"""Fig. 5.10: stress relaxation of a multicellular system with the three-branch active
model (5.3.3).

The thesis's tissue comes from an MDCK image (Fig. 5.9), which is not available; here
the 300-cell irregular monolayer of models/fluidisation_monolayer.toml (bottom band
fixed, top band driven along y) and the regular 10 x 10 grid (bottom fixed, top
driven), every bar a generalized active bar with two active branches (Fig. 5.6a):

* p0 = (k_spring, kA, kB, gammaA, gammaB) = (0.27, 0.97, 0.74, 0.98, 0.08), the set the
  thesis says it took from the one-bar test (whose fit, 5.3.2, has kB = 0.73);
* the thesis's tissue fit (0.18, 0.64, 0.49, 0.98, 0.08).

Protocol of 5.1: 30% at 30%/s (a 1 s ramp), held to 151 s.  The tissue's stress is the
reaction on the driven side over the tissue's width (force per unit length, 2D), so that
it can be set against the single bar's (the bar with p0 is run too).

    python studies/fig_5_10.py [--quick] [--out DIR]
        -> fig_5_10.png, .csv (t and the stress of every case), fig_5_10_summary.csv
"""

from pathlib import Path
import tempfile

import numpy as np
from matplotlib.figure import Figure

from daetissue.apps.plot import draw_tissue
from daetissue.results.rundir import load_run
from _figures import cli, decay_rate, out_dir, run, scene, value_at, write_columns, \
    write_summary

NAME = "fig_5_10"
SETS = {"p0": (0.27, 0.97, 0.74, 0.98, 0.08), "fit": (0.18, 0.64, 0.49, 0.98, 0.08)}


def law(p):
    k_spring, kA, kB, gA, gB = p
    return {"type": "generalized", "k_spring": k_spring,
            "branch": [{"type": "active", "k": kA, "gamma": gA},
                       {"type": "active", "k": kB, "gamma": gB}]}


def main(quick=False, out=None):
    out = out_dir(quick, out)
    every, end = (0.25, 31.0) if quick else (0.1, 151.0)
    relax = scene("relaxation_three_branch_active")
    protocol = {"protocol": dict(relax.raw["protocol"], end=end), "output": {"every": every}}
    grid = scene("fluidisation_grid", {"protocol.oscillation": None, **protocol})
    tissues = {"bar": relax.updated(protocol),
               "grid": grid.updated({"geometry.nx": 5, "geometry.ny": 5}) if quick else grid}
    if not quick:
        tissues["monolayer"] = scene("fluidisation_monolayer",
                                     {"protocol.oscillation": None, **protocol})
    tmp = tempfile.TemporaryDirectory()
    curves, summary, cols, pictures = {}, {}, {}, {}
    for name, base in tissues.items():
        width = 1.0 if name == "bar" else float(np.ptp(base.geometry.X[:, 0]))
        summary[f"{name} width"] = width
        for set_name, p in SETS.items():
            s = base.updated({"law": law(p)})
            d = Path(tmp.name) / f"{name}-{set_name}"
            r = run(s, out=d if (name != "bar" and set_name == "p0") else None)
            if name != "bar" and set_name == "p0":
                pictures[name] = load_run(d)
            sig = r.force / width
            curves[name, set_name] = (r.t, sig)
            cols["t"] = r.t
            cols[f"stress_{name}_{set_name}"] = sig
            key = f"{name} {set_name}"
            summary[f"{key} peak stress"] = sig.max()
            for when in (2.0, 5.0, 11.0, 30.0, end):
                summary[f"{key} stress at {when:g} s"] = value_at(r.t, sig, when)
                summary[f"{key} stress / peak at {when:g} s"] = \
                    value_at(r.t, sig, when) / sig.max()
            summary[f"{key} steps"] = r.steps
            summary[f"{key} wall s"] = r.wall_time_s
            summary[f"{key} unknowns"] = r.n_unknowns
            if name == "bar":
                summary[f"{key} sigma_inf = k_spring 0.3"] = p[0] * 0.3
        t, s0 = curves[name, "p0"]
        s1 = curves[name, "fit"][1]
        after = t >= 0.5
        ratio = s1[after] / s0[after]
        summary[f"{name} fit/p0 stress ratio min"] = ratio.min()
        summary[f"{name} fit/p0 stress ratio max"] = ratio.max()
    tb, sb = curves["bar", "p0"]
    for name in tissues:
        if name == "bar":
            continue
        t, s0 = curves[name, "p0"]
        summary[f"{name} p0 peak stress / bar p0 peak stress"] = s0.max() / sb.max()
        summary[f"{name} p0 final stress / bar p0 final stress"] = s0[-1] / sb[-1]
        shape = s0 / s0.max() - np.interp(t, tb, sb) / sb.max()
        summary[f"{name} p0 max |stress/peak - bar stress/peak|"] = np.abs(shape).max()
        # relaxation rates with the plateau taken as the last value (at 151 s the slow
        # branch keeps exp(-0.08 x 150) = 6e-6 of its stress), read at t <= 20 s
        late = (t >= 1.0) & (t <= t[-1] / 2)
        for when in (2.0, 5.0, 20.0):
            if when < t[-1] / 2:
                summary[f"{name} p0 relaxation rate at {when:g} s"] = value_at(
                    t[late], decay_rate(t[late], s0[late], s0[-1]), when)
                summary[f"bar p0 relaxation rate at {when:g} s"] = value_at(
                    tb[late], decay_rate(tb[late], sb[late], sb[-1]), when)
    write_columns(out / f"{NAME}.csv", cols)
    write_summary(out / f"{NAME}_summary.csv", summary)

    fig = Figure(figsize=(13, 8), layout="constrained")
    top, bottom = fig.subfigures(2, 1, height_ratios=(1, 1.2))
    a, b = top.subplots(1, 2)
    styles = {"bar": "-", "grid": "--", "monolayer": ":"}
    for (name, set_name), (t, sig) in curves.items():
        color = "C3" if set_name == "p0" else "k"
        a.plot(t, sig, styles[name], color=color, label=f"{name}, {set_name}")
        b.plot(t, sig / sig.max(), styles[name], color=color, label=f"{name}, {set_name}")
    a.set_title("(a) stress (force over width for the tissues)")
    a.set_xlabel("t (s)")
    a.set_ylabel("stress (units of k)")
    b.set_title("(b) stress over its peak")
    b.set_xlabel("t (s)")
    b.set_xscale("log")
    for ax in (a, b):
        ax.legend(fontsize=8)
    axes = bottom.subplots(1, len(pictures) * 2)
    for i, (name, pr) in enumerate(pictures.items()):
        for j, when in enumerate((1.0, end)):
            ax = axes[2 * i + j]
            k = pr.index_of([when])[0]
            mappable, _ = draw_tissue(ax, pr, k, "tension", "barycentric")
            bottom.colorbar(mappable, ax=ax, shrink=0.7, label="tension")
            ax.set_title(f"{name}, p0, t = {pr.t[k]:g} s", fontsize=9)
            ax.set_axis_off()
    fig.suptitle("Fig. 5.10: three-branch active tissues, 30% at 30%/s then held; red: p0, "
                 "black: the thesis's tissue fit", fontsize=10)
    fig.savefig(out / f"{NAME}.png", dpi=110)
    tmp.cleanup()
    return summary


if __name__ == "__main__":
    cli(main, __doc__)
