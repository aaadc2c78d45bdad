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
    frequencies = np.asarray(frequencies, float)
    base = scene.updated({"protocol.oscillation": None}) if \
        "oscillation" in scene.raw.get("protocol", {}) else scene
    system = System(base)
    probe = LinearProbe(system)
    if t > 0:
        run = base.updated({"protocol.end": t, "output.times": [t], "output.every": None})
        result = simulate(run, rtol=rtol, atol=rtol * 1e-3, keep_state=True)
        if not result.success:
            raise RuntimeError(result.message)
        y, yd, drive = result.final_state
    else:
        segment = base.protocol.phases[0].start(0.0, 0.0, base.protocol.end)
        seg_drive = system.drive_of(segment)
        y, yd = at_segment_start(system, system.layout.initial_y(), seg_drive, 0.0)
        drive = seg_drive.at(0.0)
    G = probe.modulus(y, yd, drive, frequencies)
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
    frequencies = np.asarray(frequencies, float)
    base = scene.updated({"protocol.oscillation": None}) if \
        "oscillation" in scene.raw.get("protocol", {}) else scene
    system = System(base)
    probe = LinearProbe(system)
    S = Sd = dd = None
    if t > 0:
        run = base.updated({"protocol.end": t, "output.times": [t], "output.every": None})
        result = simulate(run, rtol=rtol, atol=rtol * 1e-3, keep_state=True,
                          sensitivities=names)
        if not result.success:
            raise RuntimeError(result.message)
        y, yd, drive = result.final_state
        S, Sd, dd = result.final_sensitivities
    else:
        segment = base.protocol.phases[0].start(0.0, 0.0, base.protocol.end)
        seg_drive = system.drive_of(segment)
        y, yd = at_segment_start(system, system.layout.initial_y(), seg_drive, 0.0)
        drive = seg_drive.at(0.0)
    G, dG = probe.modulus_sensitivities(y, yd, drive, frequencies, names, S, Sd, dd)
    return G.real, G.imag, dG.real, dG.imag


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
