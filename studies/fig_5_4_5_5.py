"""Figs. 5.4 and 5.5: stress relaxation of a two-branch bar (5.3.1).

A spring in parallel with one active branch (Fig. 5.3a) or one Maxwell branch
(Fig. 5.3b); the thesis fits neither, and gives no values: the scenes borrow the spring
and the fast branch of the 5.3.2 fits (models/relaxation_two_branch_*.toml):
active (k_spring, kA, gammaA) = (0.27, 0.97, 0.98), Maxwell (k_spring, kA, etaA) =
(0.29, 0.78, 0.76).  Protocol of 5.1: 30% at 30%/s (a 1 s ramp), held to 151 s.  Stress
in the units of k (the thesis's Fig. 5.4 is in kPa, Fig. 5.5 in Pa: experimental units
that its text does not relate to k).

The measure of "one phase or two": the local relaxation rate -d ln(sigma - sigma_inf)/dt,
sigma_inf = k_spring 0.3 (both branches relax fully); a single exponential gives one
constant rate.

    python studies/fig_5_4_5_5.py [--quick] [--out DIR]
        -> fig_5_4_5_5.png, .csv (t, stress and rate per model), fig_5_4_5_5_summary.csv
"""

import numpy as np
from matplotlib.figure import Figure

from _figures import cli, decay_rate, out_dir, run, scene, value_at, write_columns, \
    write_summary

NAME = "fig_5_4_5_5"
MODELS = {"active": "relaxation_two_branch_active", "maxwell": "relaxation_two_branch_maxwell"}
EPS0 = 0.3


def relaxation(models, quick, every_full=0.05):
    """{model: (t, stress, sigma_inf)} of the 5.1 protocol for scenes named in ``models``."""
    every, end = (0.25, 31.0) if quick else (every_full, 151.0)
    out = {}
    for model, name in models.items():
        s = scene(name, {"output.every": every, "protocol.end": end})
        r = run(s, rtol=1e-10, atol=1e-13)
        out[model] = (r.t, r.force, s.raw["law"]["k_spring"] * EPS0)
    return out


def rates_summary(curves, prefix, times):
    """Peak, plateau, values and local relaxation rates at ``times``."""
    summary = {}
    for model, (t, sig, inf) in curves.items():
        key = f"{prefix} {model}"
        summary[f"{key} peak stress (t = 1 s)"] = sig.max()
        summary[f"{key} sigma_inf = k_spring eps0"] = inf
        after = t >= 1.0
        rate = decay_rate(t[after], sig[after], inf)
        ok = sig[after] - inf > 1e-7 * (sig.max() - inf)   # above round-off
        for when in times:
            if when <= t[-1]:
                summary[f"{key} stress at {when:g} s"] = value_at(t, sig, when)
                summary[f"{key} relaxed fraction (sigma - inf)/(peak - inf) at {when:g} s"] \
                    = (value_at(t, sig, when) - inf) / (sig.max() - inf)
                if when <= t[after][ok][-1]:
                    summary[f"{key} relaxation rate at {when:g} s (1/s)"] = \
                        value_at(t[after][ok], rate[ok], when)
    return summary


def write_tables(out, name, curves, summary):
    """<name>.csv (t, stress and relaxation rate per model) and <name>_summary.csv."""
    cols = {"t": curves["active"][0]}
    for model, (tm, sig, inf) in curves.items():
        cols[f"stress_{model}"] = sig
        cols[f"rate_{model}"] = np.where(tm >= 1.0, decay_rate(tm, sig, inf), np.nan)
    write_columns(out / f"{name}.csv", cols)
    write_summary(out / f"{name}_summary.csv", summary)


def main(quick=False, out=None):
    out = out_dir(quick, out)
    curves = relaxation(MODELS, quick)
    summary = rates_summary(curves, "5.4", (2.0, 5.0, 10.0, 20.0, 30.0, 150.0))
    write_tables(out, NAME, curves, summary)

    fig = Figure(figsize=(12, 4), layout="constrained")
    a, b, c = fig.subplots(1, 3)
    for model, (tm, sig, inf) in curves.items():
        a.plot(tm, sig, label=f"spring + {model}")
        first = tm <= 30.0
        b.semilogy(tm[first], sig[first], label=f"spring + {model}")
        late = (tm > 1.2) & (tm <= 30.0) & (sig - inf > 1e-7 * sig.max())
        c.plot(tm[late], decay_rate(tm, sig, inf)[late], label=f"spring + {model}")
    a.set_title("Fig. 5.4: stress relaxation")
    a.set_xlabel("t (s)")
    a.set_ylabel("stress (units of k)")
    b.set_title("Fig. 5.5: log stress, first 30 s")
    b.set_xlabel("t (s)")
    c.set_title("relaxation rate -d ln(sigma - sigma_inf)/dt")
    c.set_xlabel("t (s)")
    c.set_ylabel("1/s")
    c.set_ylim(bottom=0)
    for ax in (a, b, c):
        ax.legend(fontsize=8)
    fig.suptitle("Two-branch bars, 30% at 30%/s then held (5.3.1)", fontsize=10)
    fig.savefig(out / f"{NAME}.png", dpi=110)
    return summary


if __name__ == "__main__":
    cli(main, __doc__)
