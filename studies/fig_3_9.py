"""Fig. 3.9: the active bar (3.24) against the linear Maxwell bar with gamma = k/eta (3.5.3).

One bar, L0 = 1, k = 1, eta = 4 (the 3.5.1 values), gamma = k/eta = 0.25 (1/time unit).

(a) Creep: a constant force sigma0 from t = 0 (force control, ``force = [[0, sigma0]]``),
    sigma0 = 0.02 and 0.2; the apparent length l(t) against (3.32) (active,
    exponential) and (3.34) (Maxwell, linear).
(b) Stress relaxation: a step eps0 at t = 0 held, eps0 = 0.01 and 1.0 (the thesis plots
    eps0 = 1.0); stress over k eps0 against (3.37) and (3.38).

    python studies/fig_3_9.py [--quick] [--out DIR]
        -> fig_3_9.png, fig_3_9.csv (test, level, t, model, l or stress, closed form),
           fig_3_9_summary.csv
"""

import numpy as np
from matplotlib.figure import Figure

import daetissue
from _figures import cli, out_dir, run, write_rows, write_summary

NAME = "fig_3_9"
K, ETA = 1.0, 4.0
GAMMA = K / ETA
LAWS = {"active": {"type": "active", "k": K, "gamma": GAMMA},
        "maxwell": {"type": "maxwell", "k": K, "eta": ETA}}


def bar(law, protocol, every):
    return daetissue.scene_from_dict({"geometry": {"type": "bar", "length": 1.0},
                                      "law": law, "protocol": protocol,
                                      "output": {"every": every}})


def creep_closed_form(model, sigma0, t):
    """l(t) of (3.32) (active) or (3.34) (Maxwell), L0 = 1."""
    if model == "active":
        return (sigma0 / K + 1) * np.exp(sigma0 * GAMMA * t / K)
    return 1 + sigma0 / K * (1 + t * K / ETA)


def relaxation_closed_form(model, eps0, t):
    """sigma(t) of (3.37) (active, L1 = 1 + eps0) or (3.38) (Maxwell), L0 = 1."""
    if model == "active":
        x = eps0 * np.exp(-GAMMA * t)
        return K * x / (1 + eps0 - x)
    return eps0 * K * np.exp(-K * t / ETA)


def main(quick=False, out=None):
    out = out_dir(quick, out)
    every = 0.2 if quick else 0.02
    t_creep, t_relax = (4.0, 8.0) if quick else (8.0, 20.0)
    rows, summary, creep, relax = [], {}, {}, {}
    for sigma0 in (0.02, 0.2):
        for model, law in LAWS.items():
            r = run(bar(law, {"force": [[0.0, sigma0]], "end": t_creep}, every),
                    rtol=1e-10, atol=1e-13)
            l = 1.0 + r.strain                      # L0 = 1: strain = displacement
            exact = creep_closed_form(model, sigma0, r.t)
            creep[model, sigma0] = (r.t, l, exact)
            summary[f"creep sigma0={sigma0:g} {model} max |l - closed form|"] = \
                np.abs(l - exact).max()
            rows += [{"test": "creep", "level": sigma0, "model": model, "t": t, "l": v,
                      "closed_form": e} for t, v, e in zip(r.t, l, exact)]
        (t, la, _), (_, lm, _) = creep["active", sigma0], creep["maxwell", sigma0]
        # the apparent strains l - 1 compared: the same at t = 0 (sigma0/k), the initial
        # rates differ by the factor 1 + sigma0/k
        for when in (0.25 / GAMMA, 1 / GAMMA, t_creep):
            summary[f"creep sigma0={sigma0:g} (l_active - l_maxwell)/(l_maxwell - 1) "
                    f"at t={when:g}"] = np.interp(when, t, (la - lm) / (lm - 1))
    for eps0 in (0.01, 1.0):
        for model, law in LAWS.items():
            r = run(bar(law, {"strain": [[0.0, eps0]], "end": t_relax}, every),
                    rtol=1e-10, atol=1e-13)
            exact = relaxation_closed_form(model, eps0, r.t)
            relax[model, eps0] = (r.t, r.force, exact)
            summary[f"relaxation eps0={eps0:g} {model} max |stress - closed form|/(k eps0)"] \
                = np.abs(r.force - exact).max() / (K * eps0)
            rows += [{"test": "relaxation", "level": eps0, "model": model, "t": t,
                      "stress": v, "closed_form": e}
                     for t, v, e in zip(r.t, r.force, exact)]
        t, sa, _ = relax["active", eps0]
        diff = (relax["maxwell", eps0][1] - sa) / (K * eps0)
        summary[f"relaxation eps0={eps0:g} max (maxwell - active)/(k eps0)"] = diff.max()
        summary[f"relaxation eps0={eps0:g} t of the largest difference"] = t[diff.argmax()]
    write_rows(out / f"{NAME}.csv", rows)
    write_summary(out / f"{NAME}_summary.csv", summary)

    fig = Figure(figsize=(11, 4.5), layout="constrained")
    a, b = fig.subplots(1, 2)
    for i, sigma0 in enumerate((0.02, 0.2)):
        for model, ls in (("active", "-"), ("maxwell", "--")):
            t, l, exact = creep[model, sigma0]
            a.plot(t, (l - 1) / (sigma0 / K), ls=ls, color=f"C{i}",
                   label=f"{model}, sigma0/k = {sigma0:g}")
    a.set_xlabel("t (time units)")
    a.set_ylabel("(l - L0) / (L0 sigma0/k)")
    a.set_title(f"(a) creep: apparent length (k = {K:g}, eta = {ETA:g}, gamma = k/eta)")
    a.legend(fontsize=8)
    for i, eps0 in enumerate((0.01, 1.0)):
        for model, ls in (("active", "-"), ("maxwell", "--")):
            t, s, _ = relax[model, eps0]
            b.plot(t, s / (K * eps0), ls=ls, color=f"C{i}", label=f"{model}, eps0 = {eps0:g}")
    b.set_xlabel("t (time units)")
    b.set_ylabel("stress / (k eps0)")
    b.set_title("(b) stress relaxation after a step eps0")
    b.legend(fontsize=8)
    fig.suptitle("Fig. 3.9: active (solid) and Maxwell (dashed) bars, gamma = k/eta",
                 fontsize=10)
    fig.savefig(out / f"{NAME}.png", dpi=110)
    return summary


if __name__ == "__main__":
    cli(main, __doc__)
