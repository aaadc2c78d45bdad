"""Figs. 5.7 and 5.8: stress relaxation of the three-branch bars with the published fits
(5.3.2).

Generalized active (Fig. 5.6a), (k_spring, kA, kB, gammaA, gammaB) = (0.27, 0.97, 0.73,
0.98, 0.08), and generalized Maxwell (Fig. 5.6b), (k_spring, kA, kB, etaA, etaB) =
(0.29, 0.69, 0.78, 6.91, 0.76) (models/relaxation_three_branch_*.toml); 30% at 30%/s,
held to 151 s.  Fig. 5.7 in linear axes, Fig. 5.8 in log-log.  The local relaxation
rate -d ln(sigma - sigma_inf)/dt shows the two phases: it falls from the mixture of the
fast branch (gammaA = 0.98, kB/etaB = 1.03 /s) and the slow one just after the ramp to
the slow branch's rate alone (gammaB = 0.08, kA/etaA = 0.0999 /s) after about 20 s,
where a two-branch bar (Fig. 5.4) keeps one constant rate.

    python studies/fig_5_7_5_8.py [--quick] [--out DIR]
        -> fig_5_7_5_8.png, .csv (t, stress and rate per model), fig_5_7_5_8_summary.csv
"""

import numpy as np
from matplotlib.figure import Figure

from _figures import cli, decay_rate, out_dir, value_at
from fig_5_4_5_5 import rates_summary, relaxation, write_tables

NAME = "fig_5_7_5_8"
MODELS = {"active": "relaxation_three_branch_active",
          "maxwell": "relaxation_three_branch_maxwell"}


def loglog_slope(t, sig, when):
    """d ln sigma / d ln(t - 1) at t - 1 = ``when``: the slope of Fig. 5.8 during the
    hold (the ramp ends at t = 1 s)."""
    hold = t > 1.0
    slope = np.gradient(np.log(sig[hold]), np.log(t[hold] - 1.0))
    return value_at(t[hold] - 1.0, slope, when)


def main(quick=False, out=None):
    out = out_dir(quick, out)
    curves = relaxation(MODELS, quick)
    summary = rates_summary(curves, "5.7", (2.0, 3.0, 5.0, 11.0, 20.0, 30.0, 60.0, 150.0))
    for model, (t, sig, inf) in curves.items():
        for when in (0.5, 2.0, 5.0, 10.0, 30.0, 100.0):
            if when <= t[-1] - 1.0:
                summary[f"5.8 {model} log-log slope at {when:g} s after the ramp"] = \
                    loglog_slope(t, sig, when)
    (t, sa, _), (_, sm, _) = curves["active"], curves["maxwell"]
    summary["5.7 max |active - maxwell| / active peak"] = np.abs(sa - sm).max() / sa.max()
    summary["5.7 t of the largest |active - maxwell| (s)"] = t[np.abs(sa - sm).argmax()]
    write_tables(out, NAME, curves, summary)

    fig = Figure(figsize=(12, 4), layout="constrained")
    a, b, c = fig.subplots(1, 3)
    for model, (tm, sig, inf) in curves.items():
        label = f"generalized {model}, three branches"
        a.plot(tm, sig, label=label)
        hold = tm > 1.0                           # after the ramp, as the experiment
        b.loglog(tm[hold] - 1.0, sig[hold], label=label)
        ok = (tm > 1.2) & (sig - inf > 1e-7 * sig.max())
        c.semilogx(tm[ok], decay_rate(tm, sig, inf)[ok], label=label)
    a.set_title("Fig. 5.7: stress relaxation")
    a.set_xlabel("t (s)")
    a.set_ylabel("stress (units of k)")
    b.set_title("Fig. 5.8: log-log, during the hold")
    b.set_xlabel("t - 1 s (time since the ramp ended)")
    c.set_title("relaxation rate -d ln(sigma - sigma_inf)/dt")
    c.set_xlabel("t (s)")
    c.set_ylabel("1/s")
    c.set_ylim(bottom=0)
    for ax in (a, b, c):
        ax.legend(fontsize=8)
    fig.suptitle("Three-branch bars with the 5.3.2 fits, 30% at 30%/s then held",
                 fontsize=10)
    fig.savefig(out / f"{NAME}.png", dpi=110)
    return summary


if __name__ == "__main__":
    cli(main, __doc__)
