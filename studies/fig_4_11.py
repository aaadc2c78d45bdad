"""Fig. 4.11: the multicellular system through the Fig. 4.7 protocol (4.5.3).

Porous bars with the tissue values of 4.5.3, (k, gamma0, c1, c2+, c2-, c3) = (0.97,
1.17, 2.13, 0.012, 0.0012, 4.00), P0 = 1; bottom side fixed, top side driven along y:
strain 0 -> eps_max at 2 s -> 0 at 4 s, then the 0.75 Hz oscillation to 1004 s.  The
moduli G', delta are those of the whole tissue (reaction force on the top side against
the applied strain), G'_n = G'/G'_rest with G'_rest the tissue's modulus at t = 0.

Tissues (all with probe = "linear": the small-amplitude moduli from the linearised DAE):

* ``grid``: models/fluidisation_grid.toml, a regular 10 x 10 lattice, from rest;
* ``grid prestressed``: the thesis's mesh was "obtained by prestressing a regular mesh";
  the thesis gives neither the prestress nor how long it acted.  Here: the same grid
  stretched by 5% along y in 2 s and held to t = 6000 s, until it is steady (the
  resting lengths adapt in about 1/gamma0 = 0.9 s, the porosities rise towards
  (L/L0)^c3 on 1/c2+ = 83 s or fall on 1/c2- = 833 s), then the Fig. 4.7 protocol from
  that state (``initial = fields.npz`` of the prestress run; strains counted from
  there), and a control without the transient stretch (0%);
* ``monolayer``: models/fluidisation_monolayer.toml, 300 irregular cells, from rest;
* ``bar``: one bar with the same (tissue) values, for the network's effect.

One time-domain check: the grid, 10%, with the 1e-3 oscillation integrated and the
moduli from the signals (full study only).

    python studies/fig_4_11.py [--quick] [--out DIR]
        -> fig_4_11.png, fig_4_11.csv (tissue, stretch, t, G_storage, G_storage_n, delta),
           fig_4_11_summary.csv
"""

from pathlib import Path
import tempfile

import numpy as np
from matplotlib.colors import Normalize
from matplotlib.figure import Figure

from daetissue.apps.plot import draw_tissue
from daetissue.results.rundir import load_run
from _figures import cli, out_dir, run, scene, value_at, write_rows, write_summary

NAME = "fig_4_11"
STRETCH = lambda eps: [[0.0, 0.0], [2.0, eps], [4.0, 0.0]]  # noqa: E731


def fig_4_7(base, eps, end, every, probe=True):
    """``base`` through the Fig. 4.7 protocol with a stretch eps (probe: linearised
    moduli at every output time from t = 0)."""
    changes = {"protocol.strain": STRETCH(eps), "protocol.end": end,
               "protocol.oscillation": {"amplitude": 1e-3, "frequency": 0.75,
                                        "start": 0.0 if probe else 4.0, "end": end},
               "output.every": every, "output.moduli_cycles": 3}
    if probe:
        changes["protocol.probe"] = "linear"
    return base.updated(changes)


def orientation(run_dir):
    """'vertical' / 'horizontal' / 'diagonal' for each bar of a grid (reference X)."""
    r = load_run(run_dir)
    d = r.X[r.bars[:, 1]] - r.X[r.bars[:, 0]]
    return np.where(np.abs(d[:, 0]) < 1e-9, "vertical",
                    np.where(np.abs(d[:, 1]) < 1e-9, "horizontal", "diagonal")), r


def main(quick=False, out=None):
    out = out_dir(quick, out)
    end, every = (54.0, 1.0) if quick else (1004.0, 0.5)
    hold = 60.0 if quick else 6000.0
    grid = scene("fluidisation_grid")
    if quick:
        grid = grid.updated({"geometry.nx": 5, "geometry.ny": 5})
    tissues = {"grid": grid, "bar": scene("fluidisation_single_bar").updated(
        {f"law.{k}": v for k, v in grid.raw["law"].items() if k != "type"})}
    if not quick:
        tissues["monolayer"] = scene("fluidisation_monolayer")
    tmp = tempfile.TemporaryDirectory()
    work = Path(tmp.name)
    # the prestress run: 5% along y in 2 s, held to t = hold
    pre = grid.updated({"protocol.strain": [[0.0, 0.0], [2.0, 0.05]], "protocol.end": hold,
                        "protocol.oscillation": None, "output.every": hold / 10})
    pre_run = run(pre, out=work / "prestress")
    tissues["grid prestressed"] = grid.updated(
        {"initial": str(work / "prestress" / "fields.npz")})

    summary, moduli = {}, {}
    summary["prestress: largest |tension| at its end"] = np.abs(
        pre_run.fields["tension"][-1]).max()
    summary["prestress: largest P at its end"] = pre_run.states["P"][-1].max()
    summary["prestress: force at its end"] = pre_run.force[-1]
    for name, base in tissues.items():
        for eps in (0.05, 0.10) + ((0.0,) if name == "grid prestressed" else ()):
            r = run(fig_4_7(base, eps, end, every))
            m = moduli[name, eps] = r.moduli
            key = f"{name} {eps:g}"
            summary[f"{key} G'_rest"] = m["G_storage"][0]
            summary[f"{key} delta_rest"] = m["delta"][0]
            summary[f"{key} G'_n(0) (G'(0)/linearised rest G')"] = m["G_storage_n"][0]
            after = m["t"] >= 8.0
            Gn = m["G_storage"] / m["G_storage"][0]
            summary[f"{key} G'/G'(0) at 4 s"] = value_at(m["t"], Gn, 4.0)
            summary[f"{key} min G'/G'(0) after 8 s"] = Gn[after].min()
            summary[f"{key} max delta after 8 s"] = m["delta"][after].max()
            for when in (10.0, 100.0, end):
                summary[f"{key} G'/G'(0) at {when:g} s"] = value_at(m["t"], Gn, when)
                summary[f"{key} delta at {when:g} s"] = value_at(m["t"], m["delta"], when)
            summary[f"{key} max P"] = r.states["P"].max()
            summary[f"{key} max P at the end"] = r.states["P"][-1].max()
            summary[f"{key} steps"] = r.steps
            summary[f"{key} wall s"] = r.wall_time_s
    if not quick:                               # the probe against the signals
        r = run(fig_4_7(grid, 0.10, end, 1 / 30, probe=False))
        m, lin = r.moduli, moduli["grid", 0.10]
        moduli["grid signal 1e-3", 0.10] = m
        c = m["t"] >= 20.0
        summary["grid 0.1 signal 1e-3: max |G'/G'_linear - 1| after 20 s"] = np.abs(
            m["G_storage"][c] / np.interp(m["t"][c], lin["t"], lin["G_storage"]) - 1).max()
        summary["grid 0.1 signal 1e-3: max |delta/delta_linear - 1| after 20 s"] = np.abs(
            m["delta"][c] / np.interp(m["t"][c], lin["t"], lin["delta"]) - 1).max()
        summary["grid 0.1 signal 1e-3: wall s"] = r.wall_time_s

    # the porosity by bar orientation, 10% on the grid from rest, at a few times
    times = [0.0, 2.0, 4.0, 10.0, end]
    pic = fig_4_7(grid, 0.10, end, every).updated(
        {"protocol.oscillation": None, "protocol.probe": None, "output.every": None,
         "output.times": times})
    run(pic, out=work / "picture")
    kind, pic_run = orientation(work / "picture")
    for when in (2.0, 4.0, 10.0, end):
        k = pic_run.index_of([when])[0]
        for o in ("vertical", "horizontal", "diagonal"):
            summary[f"grid 0.1 mean P - 1 of {o} bars at {when:g} s"] = \
                pic_run.arrays["P"][k, kind == o].mean() - 1
            summary[f"grid 0.1 mean L/L0 - 1 of {o} bars at {when:g} s"] = \
                (pic_run.arrays["L"][k, kind == o] / pic_run.L0[kind == o]).mean() - 1

    rows = []
    for (name, eps), m in moduli.items():
        # the linearised moduli every output to 20 s, then every 2 s; every signal window
        keep = np.ones(m["t"].size, bool) if name.startswith("grid signal") else \
            (m["t"] <= 20.0) | (np.abs(m["t"] / 2 - np.round(m["t"] / 2)) < 1e-6)
        rows += [{"tissue": name, "stretch": eps, "t": t, "G_storage": g, "G_storage_n": gn,
                  "delta": d} for t, g, gn, d in zip(m["t"][keep], m["G_storage"][keep],
                                                   m["G_storage_n"][keep], m["delta"][keep])]
    write_rows(out / f"{NAME}.csv", rows)
    write_summary(out / f"{NAME}_summary.csv", summary)

    fig = Figure(figsize=(13, 8), layout="constrained")
    top, bottom = fig.subfigures(2, 1, height_ratios=(1, 1.1))
    d_ax, g_ax = top.subplots(1, 2)
    styles = {"grid": "-", "grid prestressed": "--", "monolayer": ":", "bar": "-."}
    colors = {0.0: "0.5", 0.05: "C0", 0.10: "C3"}
    shown = []
    for (name, eps), m in moduli.items():
        if name.startswith("grid signal"):
            c = m["t"] >= 14.0                    # clean windows only
            ref = moduli["grid", eps]
            d_ax.plot(m["t"][c], m["delta"][c] - ref["delta"][0], ".", ms=1.5, color="k")
            g_ax.plot(m["t"][c], m["G_storage"][c] / ref["G_storage"][0], ".", ms=1.5,
                      color="k", label="grid 10%, signal, amplitude 1e-3")
            continue
        c = m["t"] >= 4.0
        lw = 0.9 if name == "bar" else 1.3
        Gn = m["G_storage"] / m["G_storage"][0]
        d_ax.plot(m["t"][c], m["delta"][c] - m["delta"][0], styles[name], color=colors[eps],
                  lw=lw)
        g_ax.plot(m["t"][c], Gn[c], styles[name], color=colors[eps], lw=lw,
                  label=f"{name}, {eps:.0%}")
        shown.append((Gn[m["t"] >= 8.0], (m["delta"] - m["delta"][0])[m["t"] >= 8.0]))
    for ax, i in ((g_ax, 0), (d_ax, 1)):           # the range after the stretch
        values = np.concatenate([v[i] for v in shown])
        pad = 0.05 * np.ptp(values)
        ax.set_ylim(values.min() - pad, values.max() + pad)
    d_ax.set_title("(a) phase angle, delta - delta(t = 0)")
    d_ax.set_ylabel("delta - delta(0) (rad)")
    g_ax.set_title("(b) G'/G'(t = 0)")
    g_ax.set_ylabel("G'_n")
    for ax in (d_ax, g_ax):
        ax.set_xlabel("t (s)")
    g_ax.legend(fontsize=7, ncol=2)
    axes = bottom.subplots(1, 3)
    norm = Normalize(1.0, float(pic_run.arrays["P"].max()))
    for ax, when in zip(axes, (2.0, 4.0, 10.0)):
        k = pic_run.index_of([when])[0]
        mappable, _ = draw_tissue(ax, pic_run, k, "P", "barycentric", norm)
        ax.set_title(f"porosity P, grid, 10% stretch, t = {when:g} s", fontsize=9)
        ax.set_axis_off()
    bottom.colorbar(mappable, ax=axes, shrink=0.8, label="P")
    fig.suptitle("Fig. 4.11: tissue values of 4.5.3, Fig. 4.7 protocol, linearised moduli "
                 "(probe = \"linear\")", fontsize=10)
    fig.savefig(out / f"{NAME}.png", dpi=110)
    tmp.cleanup()
    return summary


if __name__ == "__main__":
    cli(main, __doc__)
