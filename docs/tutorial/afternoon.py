"""A researcher's afternoon (docs/tutorial.md): segmentation -> scene -> run -> G'(t),
delta(t) -> fit -> uncertainty, on the data of studies/make_tutorial_data.py.

    python docs/tutorial/afternoon.py [--out runs/tutorial] [--quick]

``--quick`` runs the oscillation to 20 s instead of the scene's 60 s (the tests run it).
Prints a summary (the numbers docs/tutorial.md quotes) and writes, in ``--out``: the
scene made by segment-to-scene, the run directory ``run/``, ``moduli.png`` (G' and the
tissue's storage modulus E' in stress units, delta, against time, the stretch marked)
and ``fit.json``.
"""

import argparse
import json
from pathlib import Path
import sys

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent.parent))

import daetissue  # noqa: E402
from daetissue.apps.fit_data import covariance, read_measured, sigma_weights  # noqa: E402
from daetissue.apps.fitting import fit  # noqa: E402
from daetissue.apps.segment import segment_to_scene  # noqa: E402

QUICK_END = 20.0
TRUTH = {"k": 0.97, "gamma0": 1.17}          # what force_measured.csv was made with
X0 = {"k": 0.7, "gamma0": 0.8}               # where the fit starts


def moduli_figure(moduli, scene, trace):
    """G'(t) (with E' = G' x stress_scale on the right axis) and delta(t) in degrees,
    the time of the measured stretch shaded; a matplotlib Figure."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7.0, 5.0), layout="constrained")
    ax, bx = fig.subplots(2, 1, sharex=True)
    force, stress = scene.units["force"], scene.units["stress"]
    ax.plot(moduli["t"], moduli["G_storage"], "C0")
    ax.set_ylabel(f"G' ({force} per unit strain)")
    right = ax.secondary_yaxis("right", functions=(lambda g: g * scene.stress_scale,
                                                   lambda e: e / scene.stress_scale))
    right.set_ylabel(f"E' ({stress})")
    bx.plot(moduli["t"], np.degrees(moduli["delta"]), "C1")
    bx.set_ylabel("delta (deg)")
    bx.set_xlabel(f"t ({scene.units['time']})")
    on = trace[0][trace[1] > 0.05 * trace[1].max()]        # the stretch, marked
    for a in (ax, bx):
        a.axvspan(on.min(), on.max(), color="0.9", zorder=0)
    ax.text(on.mean(), ax.get_ylim()[1], f"{trace[1].max():.0f}% stretch", ha="center",
            va="top", color="0.4")
    return fig


def afternoon(out, quick=False):
    """Every step of the tutorial; returns the numbers of its summary."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    numbers = {}
    # 1. segmentation -> cell centres and a scene to edit
    made, cells, seg = segment_to_scene(HERE / "monolayer_labels.tif", 0.65,
                                        out / "segmented.toml", min_area=20)
    numbers["cells"], numbers["bars"] = seg.geometry.n_nodes, seg.geometry.n_bars
    # 2. the edited scene: labels read directly, the measured trace, units
    scene = daetissue.load_scene(HERE / "monolayer_stretch.toml")
    if quick:
        scene = scene.updated({"protocol.end": QUICK_END,
                               "protocol.oscillation.end": QUICK_END})
    numbers["breakpoints"] = len(scene.protocol.phases)
    numbers["stress_scale"] = scene.stress_scale
    # 3. run
    result = daetissue.simulate(scene, out=out / "run")
    if not result.success:
        raise SystemExit(f"the run failed: {result.message}")
    m = result.moduli
    numbers["G_first"], numbers["G_last"] = m["G_storage"][0], m["G_storage"][-1]
    numbers["delta_first"] = np.degrees(m["delta"][0])
    numbers["delta_last"] = np.degrees(m["delta"][-1])
    numbers["E_last"] = m["G_storage"][-1] * scene.stress_scale
    # 4. pictures
    t, pct = np.loadtxt(HERE / "stretch_trace.csv", delimiter=",", skiprows=1).T
    moduli_figure(m, scene, (t, pct)).savefig(out / "moduli.png", dpi=120)
    # 5. fit k and gamma0 to the measured force, with its standard deviations
    data = read_measured(HERE / "force_measured.csv",
                         {"t": "time_s", "force": "force_nN", "sigma": "sd_nN"})
    stretch = scene.updated({"protocol.end": 10.0, "protocol.oscillation": None})
    # finite differences (the runs the page quotes; jacobian="sensitivity", the
    # default, gives the same estimates from fewer, costlier runs: docs/fitting.md)
    fitted = fit(stretch, data, ["k", "gamma0"], x0=X0, weights=sigma_weights(data),
                 rtol=1e-7, atol=1e-10, diff_step=1e-4, jacobian="finite-difference")
    # 6. uncertainty: the sigmas are the data's errors (absolute), or only their ratios
    r = fitted.curve["force"]["residual"] / data.sigma["force"]
    report = {"sigma": "absolute", "chi2": float(r @ r), "dof": fitted.dof,
              "runs": fitted.n_runs}
    for how in ("absolute", "rescaled"):
        cov, factor = covariance(fitted.jacobian, r, absolute=how == "absolute")
        err = np.sqrt(np.diag(cov))
        report[how] = {n: {"value": fitted.parameters[n], "stderr": float(err[i]),
                           "ci95": [fitted.parameters[n] - factor * err[i],
                                    fitted.parameters[n] + factor * err[i]]}
                       for i, n in enumerate(fitted.names)}
    (out / "fit.json").write_text(json.dumps(report, indent=2))
    numbers["fit"] = report
    return numbers


def summary(n):
    """The summary block that docs/tutorial.md quotes."""
    a = n["fit"]["absolute"]
    lines = [f"cells {n['cells']}, bars {n['bars']}, protocol phases {n['breakpoints']}",
             f"stress scale {n['stress_scale']:.4g} per um^2",
             f"G' {n['G_first']:.3g} -> {n['G_last']:.3g} nN, "
             f"delta {n['delta_first']:.3g} -> {n['delta_last']:.3g} deg, "
             f"E' at the end {n['E_last']:.3g} kPa",
             f"fit from k = {X0['k']}, gamma0 = {X0['gamma0']}: {n['fit']['runs']} runs, "
             f"chi2 {n['fit']['chi2']:.3g} on {n['fit']['dof']} degrees of freedom"]
    for name, v in a.items():
        rescaled = n["fit"]["rescaled"][name]
        lines.append(f"{name} = {v['value']:.4f} +- {v['stderr']:.4f} (absolute sigma), "
                     f"+- {rescaled['stderr']:.4f} (rescaled); 95% CI "
                     f"[{v['ci95'][0]:.4f}, {v['ci95'][1]:.4f}]")
    return "\n".join(lines)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="runs/tutorial")
    parser.add_argument("--quick", action="store_true", help=f"oscillate to "
                                                             f"{QUICK_END:g} s only")
    args = parser.parse_args(argv)
    print(summary(afternoon(args.out, args.quick)))


if __name__ == "__main__":
    main()
