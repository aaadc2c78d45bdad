"""Figs. 4.8 and 4.9: one porous bar through the Fig. 4.7 protocol (4.5.1-4.5.2).

The fit values of 4.5.2, (k, gamma0, c1, c2+, c2-, c3) = (1.13, 1.119, 2.02, 0.012,
0.0012, 4.75), P0 = 1 (models/fluidisation_single_bar.toml): strain 0 -> eps_max at
2 s -> 0 at 4 s, then an oscillation at 0.75 Hz from 4 s to 1004 s.  The thesis gives
no oscillation amplitude.

* Fig. 4.8: resting length L and porosity P (unscaled and log time), 10% stretch,
  amplitude 1e-3 (the oscillation integrated).
* Fig. 4.9: phase angle delta and G'_n = G'/G'_rest after a 5% and a 10% stretch, and a
  0% control (the experiment's open circles of Fig. 4.2a):
  - "linear": probe = "linear" (the linearised DAE at every output time, the
    small-amplitude limit; the oscillation is not integrated), run to 3004 s to see
    the recovery;
  - amplitudes 1e-3, 1e-2, 3e-2: the oscillation integrated and the moduli taken from
    the force and strain signals (4.23) over windows of 3 cycles, as the experiment
    does.  The probe is valid where it agrees with these (docs/rheometry.md).

    python studies/fig_4_8_4_9.py [--quick] [--out DIR]
        -> fig_4_8.png/.csv (t, strain, L, P, force), fig_4_9.png/.csv (stretch, case, t,
           G_storage, G_storage_n, delta), fig_4_8_4_9_summary.csv
"""

import numpy as np
from matplotlib.figure import Figure

from _figures import cli, out_dir, run, scene, value_at, write_columns, write_rows, \
    write_summary

NAME = "fig_4_8_4_9"
AMPLITUDES = (1e-3, 1e-2, 3e-2)
STRETCHES = (0.05, 0.10, 0.0)


def protocol(eps_max, end, amplitude=1e-3, probe=False):
    """The Fig. 4.7 scene with a stretch eps_max (0: no stretch, the oscillation alone)."""
    strain = [[0.0, 0.0], [2.0, eps_max], [4.0, 0.0]] if eps_max else [[0.0, 0.0]]
    changes = {"protocol.strain": strain, "protocol.end": end,
               "protocol.oscillation": {"amplitude": amplitude, "frequency": 0.75,
                                        "start": 0.0 if probe else 4.0, "end": end},
               "output.moduli_cycles": 3}
    if probe:
        changes.update({"protocol.probe": "linear", "output.every": 0.5})
    else:
        changes["output.every"] = 1 / 30           # 40 samples per cycle
    return scene("fluidisation_single_bar", changes)


def recovery(t, Gn, after=8.0):
    """(smallest G'_n after ``after``, its time, and the times at which half and 90% of
    that drop have been recovered; NaN when not within the run)."""
    late = t >= after
    t, Gn = t[late], Gn[late]
    i = Gn.argmin()
    drop = 1.0 - Gn[i]
    times = []
    for frac in (0.5, 0.9):
        ok = np.nonzero(Gn[i:] >= Gn[i] + frac * drop)[0]
        times.append(float(t[i + ok[0]]) if ok.size else float("nan"))
    return float(Gn[i]), float(t[i]), times[0], times[1]


def main(quick=False, out=None):
    out = out_dir(quick, out)
    end, end_probe = (104.0, 204.0) if quick else (1004.0, 3004.0)
    amplitudes = (1e-2,) if quick else AMPLITUDES
    stretches = (0.05, 0.10) if quick else STRETCHES
    summary, moduli, rows = {}, {}, []

    # Fig. 4.8: the 10% bar with the oscillation of amplitude 1e-3 integrated; the
    # porosity switches recorded (the first tells when P stops rising)
    r48 = run(protocol(0.10, end), switching="recorded")
    L, P = r48.states["L"][:, 0], r48.states["P"][:, 0]
    keep = (r48.t <= 20.0) | (np.abs(r48.t - np.round(r48.t)) < 1e-6)   # then 1 per s
    write_columns(out / "fig_4_8.csv", {"t": r48.t[keep], "strain": r48.strain[keep],
                                        "L": L[keep], "P": P[keep], "force": r48.force[keep]})
    switches = [e for e in r48.events if e[1] == "switch"]
    summary["4.8 max L"] = L.max()
    summary["4.8 t of max L (s)"] = r48.t[L.argmax()]
    summary["4.8 L at t=4 s"] = value_at(r48.t, L, 4.0)
    summary["4.8 max P"] = P.max()
    summary["4.8 t of max P (s)"] = r48.t[P.argmax()]
    summary["4.8 first switch to c2- (P stops rising) (s)"] = next(
        (e[0] for e in switches if "minus" in e[3] or "-" in e[3]), float("nan"))
    summary["4.8 switches in the run"] = len(switches)
    summary["4.8 P at the end"] = P[-1]
    late = r48.t > 0.5 * end
    summary["4.8 late decay rate -dln(P - 1)/dt (1/s)"] = -np.polyfit(
        r48.t[late], np.log(P[late] - 1.0), 1)[0]

    for eps in stretches:
        tag = f"{eps:g}"
        if eps:
            lin = run(protocol(eps, end_probe, probe=True))
            m = lin.moduli
            moduli[eps, "linear"] = m
            Gmin, tmin, t50, t90 = recovery(m["t"], m["G_storage_n"])
            summary[f"4.9 {tag} linear G'_rest"] = m["G_storage"][0]
            summary[f"4.9 {tag} linear delta_rest"] = m["delta"][0]
            summary[f"4.9 {tag} linear min G'_n during the stretch"] = \
                m["G_storage_n"][m["t"] <= 4.0].min()
            summary[f"4.9 {tag} linear G'_n at 4 s"] = value_at(m["t"], m["G_storage_n"], 4.0)
            summary[f"4.9 {tag} linear min G'_n after 8 s"] = Gmin
            summary[f"4.9 {tag} linear t of min G'_n (s)"] = tmin
            summary[f"4.9 {tag} linear delta at 4 s"] = value_at(m["t"], m["delta"], 4.0)
            summary[f"4.9 {tag} linear max delta after 8 s"] = m["delta"][m["t"] >= 8].max()
            for when in (10.0, 100.0, 600.0, 1000.0, 1200.0):
                summary[f"4.9 {tag} linear G'_n at {when:g} s"] = \
                    value_at(m["t"], m["G_storage_n"], when)
                summary[f"4.9 {tag} linear delta at {when:g} s"] = \
                    value_at(m["t"], m["delta"], when)
            summary[f"4.9 {tag} linear half of the G' drop recovered at (s)"] = t50
            summary[f"4.9 {tag} linear 90% of the G' drop recovered at (s)"] = t90
            summary[f"4.9 {tag} linear P at {end:g} s (the end of the signal runs)"] = \
                value_at(lin.t, lin.states["P"][:, 0], end)
        for a in amplitudes:
            r = r48 if (eps == 0.10 and a == 1e-3) else run(protocol(eps, end, a))
            m = moduli[eps, a] = r.moduli
            # the windows up to ~14 s still hold the relaxing mean force of the stretch
            # (at amplitude 1e-3 they differ from the linearised moduli by > 0.1%)
            clean = m["t"] >= 14.0
            key = f"4.9 {tag} amplitude {a:g}"
            summary[f"{key} G'_n at 14 s"] = value_at(m["t"], m["G_storage_n"], 14.0)
            summary[f"{key} min G'_n after 14 s"] = m["G_storage_n"][clean].min()
            summary[f"{key} max delta after 14 s"] = m["delta"][clean].max()
            summary[f"{key} G'_n at the end"] = m["G_storage_n"][-1]
            summary[f"{key} delta at the end"] = m["delta"][-1]
            summary[f"{key} P at the end"] = r.states["P"][-1, 0]
            if eps:
                lin_m = moduli[eps, "linear"]
                c = m["t"] >= 20.0
                summary[f"{key} max |G' / G'_linear - 1| after 20 s"] = np.abs(
                    m["G_storage"][c] / np.interp(m["t"][c], lin_m["t"], lin_m["G_storage"])
                    - 1).max()
                summary[f"{key} max |delta / delta_linear - 1| after 20 s"] = np.abs(
                    m["delta"][c] / np.interp(m["t"][c], lin_m["t"], lin_m["delta"])
                    - 1).max()
    for (eps, case), m in moduli.items():
        # every window of the signals; the linearised moduli every 0.5 s to 20 s, then 2 s
        keep = (m["t"] <= 20.0) | (np.abs(m["t"] / 2 - np.round(m["t"] / 2)) < 1e-6) \
            if case == "linear" else np.ones(m["t"].size, bool)
        rows += [{"stretch": eps, "case": case, "t": t, "G_storage": g, "G_storage_n": gn,
                  "delta": d} for t, g, gn, d in
                 zip(m["t"][keep], m["G_storage"][keep], m["G_storage_n"][keep],
                     m["delta"][keep])]
    write_rows(out / "fig_4_9.csv", rows)
    write_summary(out / f"{NAME}_summary.csv", summary)

    fig = Figure(figsize=(12, 3.8), layout="constrained")
    a, b, c = fig.subplots(1, 3)
    near = r48.t <= 20.0
    a.plot(r48.t[near], L[near], label="resting length L / L0")
    a.plot(r48.t[near], 1 + r48.strain[near], "--", lw=0.8, label="applied l / L0")
    a.set_xlabel("t (s)")
    a.set_title("(a) resting length, 10% stretch")
    a.legend(fontsize=8)
    b.plot(r48.t, P)
    b.set_xlabel("t (s)")
    b.set_title("(b) porosity P")
    pos = r48.t > 0
    c.semilogx(r48.t[pos], P[pos])
    c.set_xlabel("t (s), log scale")
    c.set_title("(c) porosity P, log time")
    fig.suptitle("Fig. 4.8: one porous bar, fit values of 4.5.2, oscillation amplitude 1e-3",
                 fontsize=10)
    fig.savefig(out / "fig_4_8.png", dpi=110)

    fig = Figure(figsize=(12, 7.5), layout="constrained")
    axes = fig.subplots(2, 2)
    for col, eps in enumerate((0.05, 0.10)):
        d_ax, g_ax = axes[0, col], axes[1, col]
        lo = {"d": [], "g": []}
        for i, a in enumerate(amplitudes):
            m = moduli[eps, a]
            c = m["t"] >= 14.0                    # clean windows only
            d_ax.plot(m["t"][c], m["delta"][c], ".", ms=2, color=f"C{i + 1}",
                      label=f"signal, amplitude {a:g}")
            g_ax.plot(m["t"][c], m["G_storage_n"][c], ".", ms=2, color=f"C{i + 1}")
            if (0.0, a) in moduli:
                m0 = moduli[0.0, a]
                c0 = m0["t"] >= 14.0
                g_ax.plot(m0["t"][c0], m0["G_storage_n"][c0], ":", color=f"C{i + 1}", lw=1,
                          label=f"no stretch, amplitude {a:g}")
        m = moduli[eps, "linear"]
        shown = m["t"] <= end
        after = shown & (m["t"] >= 4.0)
        d_ax.plot(m["t"][after], m["delta"][after], "k-", lw=1.2,
                  label="linearised (amplitude -> 0)")
        g_ax.plot(m["t"][after], m["G_storage_n"][after], "k-", lw=1.2,
                  label="linearised (amplitude -> 0)")
        d_ax.axhline(m["delta"][0], color="0.6", lw=0.8, ls="--")
        g_ax.axhline(1.0, color="0.6", lw=0.8, ls="--")
        d_ax.set_title(f"(a) phase angle delta, {eps:.0%} stretch (dashed: at rest)")
        g_ax.set_title(f"(b) G'_n = G'/G'_rest, {eps:.0%} stretch")
        d_ax.set_ylabel("delta (rad)")
        g_ax.set_ylabel("G'_n")
        g_ax.set_xlabel("t (s)")
        d_ax.legend(fontsize=7)
        g_ax.legend(fontsize=7)
    fig.suptitle("Fig. 4.9: one porous bar, fit values of 4.5.2 (stretch 0-4 s, "
                 "oscillation at 0.75 Hz)", fontsize=10)
    fig.savefig(out / "fig_4_9.png", dpi=110)
    return summary


if __name__ == "__main__":
    cli(main, __doc__)
