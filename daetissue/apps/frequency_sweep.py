"""Frequency sweeps of the linearised DAE: G'(f), G''(f) of a scene at a time of its
protocol (thesis 4.23, model.md 6), and their table and picture."""

from pathlib import Path

from matplotlib.figure import Figure
import numpy as np

from ..analysis.linear_probe import LinearProbe
from ..api import simulate
from ..dae.consistent import at_segment_start
from ..dae.system import System


def frequency_sweep(scene, frequencies, t=0.0, rtol=1e-8):
    """G'(f), G''(f) of ``scene`` at time ``t`` of its protocol (the oscillation, if
    any, left out up to there).

    Parameters
    ----------
    scene : daetissue.scene.Scene
    frequencies : array of float
        Hz.
    t : float
        The time of the protocol at which the tissue is probed (s).
    rtol : float
        IDA's tolerance for the run up to ``t``.

    Returns
    -------
    (G_storage, G_loss, delta) arrays (force per strain, force per strain, rad)
    """
    probe, (y, yd, drive), _ = probed_state(scene, t, rtol)
    G = probe.modulus(y, yd, drive, np.asarray(frequencies, float))
    return G.real, G.imag, np.arctan2(G.imag, G.real)


def frequency_sweep_sensitivities(scene, frequencies, names, t=0.0, rtol=1e-8):
    """dG'/dp and dG''/dp of the linearised tissue at time ``t`` of its protocol, for a
    moduli fit with exact gradients (:meth:`LinearProbe.modulus_sensitivities`: the
    complex solve differentiated, with the state's own sensitivity from a sensitivity
    run up to ``t``; at t = 0 the rest state).

    Parameters
    ----------
    scene, frequencies, t, rtol
        As :func:`frequency_sweep`.
    names : sequence of str
        Dotted scene keys (``law.k``, ``law.gamma0``, ...).

    Returns
    -------
    (G_storage, G_loss, dG_storage, dG_loss): arrays (nf,), (nf,), (P, nf), (P, nf)
    """
    probe, (y, yd, drive), (S, Sd, dd) = probed_state(scene, t, rtol, names)
    G, dG = probe.modulus_sensitivities(y, yd, drive, np.asarray(frequencies, float),
                                        names, S, Sd, dd)
    return G.real, G.imag, dG.real, dG.imag


def probed_state(scene, t, rtol, names=None):
    """The linear probe of ``scene`` (its oscillation, if any, left out) and the state
    it is taken at: the consistent rest state at t = 0, else the end of a run up to
    ``t`` at ``rtol``; with ``names``, also that run's (S, Sd, dd) sensitivities
    ((None, None, None) at the rest state).

    Returns
    -------
    (probe, (y, ydot, drive), (S, Sd, dd))
    """
    base = scene.updated({"protocol.oscillation": None}) if \
        "oscillation" in scene.raw.get("protocol", {}) else scene
    system = System(base)
    probe = LinearProbe(system)
    if t > 0:
        run = base.updated({"protocol.end": t, "output.times": [t], "output.every": None})
        result = simulate(run, rtol=rtol, atol=rtol * 1e-3, keep_state=True,
                          sensitivities=names)
        if not result.success:
            raise RuntimeError(result.message)
        return probe, result.final_state, (result.final_sensitivities if names
                                           else (None, None, None))
    segment = base.protocol.phases[0].start(0.0, 0.0, base.protocol.end)
    drive = system.drive_of(segment)
    y, yd = at_segment_start(system, system.layout.initial_y(), drive, 0.0)
    return probe, (y, yd, drive.at(0.0)), (None, None, None)


def write_sweep(out, frequencies, G_storage, G_loss, delta, title=""):
    """sweep.csv and sweep.png (moduli and phase angle against frequency) in ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    np.savetxt(out / "sweep.csv", np.column_stack([frequencies, G_storage, G_loss, delta]),
               delimiter=",", header="frequency,G_storage,G_loss,delta", comments="",
               fmt="%.12g")
    fig = Figure(figsize=(7, 5), layout="constrained")
    top, bottom = fig.subplots(2, 1, sharex=True)
    top.loglog(frequencies, G_storage, label="G'")
    top.loglog(frequencies, G_loss, label="G''")
    top.set_ylabel("modulus")
    top.legend()
    top.set_title(title)
    bottom.semilogx(frequencies, delta)
    bottom.set_ylabel("delta (rad)")
    bottom.set_xlabel("frequency (Hz)")
    fig.savefig(out / "sweep.png", dpi=120)
