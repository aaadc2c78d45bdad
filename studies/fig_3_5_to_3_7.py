"""Figs. 3.5b, 3.6 and 3.7b: one nonlinear Maxwell bar under a transient stretch (3.5.1).

Exponential elasticity N = k0 ee exp(-alpha ee^2) (3.19), viscosity
eta0 exp(-beta ev^2) (3.23), k0 = 1, eta0 = 4 (the thesis's values; time in the
thesis's time units).  The stretch (Fig. 3.5a is not given in numbers): strain
0 -> u_max at t = 1 -> 0 at t = 2, then held at 0 (models/maxwell_exponential_*.toml).

* Fig. 3.5b: effective stiffness k = k0 exp(-alpha ee^2)(1 - 2 alpha ee^2) for
  alpha = 1, 10, 20, 30, beta = 0, u_max = 10%;
* Fig. 3.6: effective stiffness and viscosity, alpha = 30, beta = 0 and 100;
* Fig. 3.7b: the thesis's phase angle delta = atan(k/eta) for alpha = 10, beta = 400
  and u_max = 5, 10, 15, 20%.

Each is also run with eta0 = 1/4 (eta0/k0 = 1/4 instead of 4), the value under which
the thesis's statements about Figs. 3.5 and 3.6 hold (docs/laws.md, 3.5.1).

    python studies/fig_3_5_to_3_7.py [--quick] [--out DIR]
        -> fig_3_5_to_3_7.png, .csv (t, case, stress, ee, ev, k_eff, eta_eff, delta),
           fig_3_5_to_3_7_summary.csv
"""

import numpy as np
from matplotlib.figure import Figure

from _figures import cli, out_dir, run, scene, write_rows, write_summary

NAME = "fig_3_5_to_3_7"
STRETCH = lambda u: [[0.0, 0.0], [1.0, u], [2.0, 0.0]]  # noqa: E731


def maxwell_bar(alpha, beta, u_max, eta0, end, every):
    """One run; returns (t, stress, ee, ev, k_eff, eta_eff)."""
    s = scene("maxwell_exponential_fig3_5", {
        "law.alpha": alpha, "law.beta": beta if beta else None, "law.eta": eta0,
        "protocol.strain": STRETCH(u_max), "protocol.end": end, "output.every": every})
    r = run(s, rtol=1e-9, atol=1e-12)
    f = r.fields
    return (r.t, r.force, f["elastic_strain"][:, 0], f["viscous_strain"][:, 0],
            f["effective_stiffness"][:, 0], f["effective_viscosity"][:, 0])


def recovery_time(t, y, rest, after=2.0, fraction=0.05):
    """Time after ``after`` from which |y - rest| stays below ``fraction`` of its
    largest departure from rest after ``after``; NaN if it never does in the run."""
    late = t >= after
    dev = np.abs(y[late] - rest)
    above = np.nonzero(dev > fraction * dev.max())[0]
    if above.size == 0:
        return 0.0
    if above[-1] == dev.size - 1:
        return float("nan")
    return float(t[late][above[-1] + 1] - after)


def main(quick=False, out=None):
    out = out_dir(quick, out)
    every, end = (0.05, 6.0) if quick else (0.01, 30.0)
    curves, summary = {}, {}
    for eta0 in (4.0, 0.25):
        tag = f"eta0={eta0:g}"
        for alpha in (1.0, 10.0, 20.0, 30.0):                       # Fig. 3.5b
            c = curves[f"3.5 alpha={alpha:g} {tag}"] = maxwell_bar(alpha, 0, 0.1, eta0,
                                                                    end, every)
            t, sig, ee, ev, k, eta = c
            summary[f"3.5 {tag} alpha={alpha:g} min k_eff"] = k.min()
            summary[f"3.5 {tag} alpha={alpha:g} stress at t=2"] = np.interp(2.0, t, sig)
            summary[f"3.5 {tag} alpha={alpha:g} stress recovery time (5%)"] = \
                recovery_time(t, sig, 0.0)
        for beta in (0.0, 100.0):                                   # Fig. 3.6
            curves[f"3.6 beta={beta:g} {tag}"] = maxwell_bar(30.0, beta, 0.1, eta0,
                                                             end, every)
        k0, k1 = curves[f"3.6 beta=0 {tag}"][4], curves[f"3.6 beta=100 {tag}"][4]
        eta1 = curves[f"3.6 beta=100 {tag}"][5]
        summary[f"3.6 {tag} min eta/eta0 with beta=100"] = eta1.min() / eta0
        summary[f"3.6 {tag} max ev with beta=100"] = curves[f"3.6 beta=100 {tag}"][3].max()
        summary[f"3.6 {tag} max |k_eff(beta=100) - k_eff(beta=0)|"] = np.abs(k1 - k0).max()
        for u in (0.05, 0.10, 0.15, 0.20):                          # Fig. 3.7b
            c = curves[f"3.7 u_max={u:g} {tag}"] = maxwell_bar(10.0, 400.0, u, eta0,
                                                               end, every)
            t, k, eta = c[0], c[4], c[5]
            delta = np.arctan(k / eta)
            rest = np.arctan(1.0 / eta0)
            late = t >= 2.0
            summary[f"3.7 {tag} u_max={u:g} delta at rest"] = rest
            summary[f"3.7 {tag} u_max={u:g} max delta"] = delta.max()
            summary[f"3.7 {tag} u_max={u:g} max delta after t=2"] = delta[late].max()
            summary[f"3.7 {tag} u_max={u:g} delta recovery time (5%)"] = \
                recovery_time(t, delta, rest)
    rows = []
    for case, (t, sig, ee, ev, k, eta) in curves.items():
        for i in range(0, t.size, 1 if quick else 5):          # every 0.05 time units
            rows.append({"case": case, "t": t[i], "stress": sig[i], "ee": ee[i],
                         "ev": ev[i], "k_eff": k[i], "eta_eff": eta[i],
                         "delta": np.arctan(k[i] / eta[i])})
    write_rows(out / f"{NAME}.csv", rows)
    write_summary(out / f"{NAME}_summary.csv", summary)

    fig = Figure(figsize=(11, 8), layout="constrained")
    (a, b), (c, d) = fig.subplots(2, 2)
    for alpha in (1, 10, 20, 30):
        t, *_, k, _ = curves[f"3.5 alpha={alpha:g} eta0=4"]
        a.plot(t, k, label=f"alpha = {alpha}")
    a.set_title("Fig. 3.5b: effective stiffness, beta = 0")
    for beta, ls in ((0, "-"), (100, "--")):
        for eta0, color in ((4.0, "C0"), (0.25, "C3")):
            t, *_, k, eta = curves[f"3.6 beta={beta:g} eta0={eta0:g}"]
            b.plot(t, k, ls=ls, color=color, label=f"beta = {beta}, eta0 = {eta0:g}")
            c.plot(t, eta / eta0, ls=ls, color=color,
                   label=f"beta = {beta}, eta0 = {eta0:g}")
    b.set_title("Fig. 3.6a: effective stiffness, alpha = 30")
    c.set_title("Fig. 3.6b: effective viscosity / eta0, alpha = 30")
    for i, u in enumerate((0.05, 0.10, 0.15, 0.20)):
        t, *_, k, eta = curves[f"3.7 u_max={u:g} eta0=4"]
        d.plot(t, np.arctan(k / eta), color=f"C{i}", label=f"u_max = {u:g}")
    d.set_title("Fig. 3.7b: delta = atan(k/eta), alpha = 10, beta = 400")
    d.set_ylabel("delta (rad)")
    for ax in (a, b, c, d):
        ax.set_xlabel("t (time units)")
        ax.axvline(2.0, color="0.7", lw=0.8)
        ax.legend(fontsize=7)
    a.set_ylabel("k_eff / k0")
    b.set_ylabel("k_eff / k0")
    c.set_ylabel("eta / eta0")
    fig.suptitle("Nonlinear Maxwell bar, k0 = 1, eta0 = 4 (Fig. 3.6: also eta0 = 1/4, red); "
                 "stretch 0 -> u_max (10% but in 3.7b) at t = 1 -> 0 at t = 2", fontsize=10)
    fig.savefig(out / f"{NAME}.png", dpi=110)
    return summary


if __name__ == "__main__":
    cli(main, __doc__)
