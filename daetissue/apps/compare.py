"""IDA and the theta-scheme on the same scene: each answers for the other.

:func:`compare` runs both integrators and reports the maximum and RMS differences of
the force and of every state over the run (at the common output times), and draws the
two force curves and their difference.
"""

import json
from pathlib import Path

import numpy as np

from ..api import simulate


def differences(a, b):
    """Max and RMS of (b - a) for the force and each state, and the force's scale."""
    out = {"force": _stats(a.force, b.force)}
    for name in a.states:
        out[name] = _stats(a.states[name], b.states[name])
    out["force_scale"] = float(np.abs(a.force).max())
    return out


def _stats(a, b):
    d = np.asarray(b) - np.asarray(a)
    return {"max": float(np.abs(d).max()), "rms": float(np.sqrt(np.mean(d**2)))}


def compare(scene, dt=None, theta=None, rtol=None, atol=None, out=None, progress=False,
            sensitivities=None):
    """Run IDA and the theta-scheme on ``scene``; returns (ida, theta, differences).

    With ``out``, each run writes its directory (``out/ida``, ``out/theta``) and the
    comparison writes ``out/compare.json`` and ``out/compare.png``.  With
    ``sensitivities`` (names, as for simulate), both runs integrate them and
    ``differences["sensitivities"][name]`` compares their d(force)/d(name).
    """
    out = Path(out) if out is not None else None
    ida = simulate(scene, "ida", rtol=rtol, atol=atol, progress=progress,
                   out=out / "ida" if out else None, sensitivities=sensitivities)
    fixed = simulate(scene, "theta", dt=dt, theta=theta, progress=progress,
                     out=out / "theta" if out else None, sensitivities=sensitivities)
    n = min(len(ida.t), len(fixed.t))
    if n == 0 or not np.allclose(ida.t[:n], fixed.t[:n]):
        raise ValueError("the two runs do not share output times")
    trim = lambda r: _Trimmed(r, n)
    diff = differences(trim(ida), trim(fixed))
    if sensitivities:
        diff["sensitivities"] = sensitivity_differences(ida, fixed, sensitivities, n)
    diff["ida"] = {k: ida.summary()[k] for k in ("status", "message", "wall_time_s",
                                                  "steps", "options")}
    diff["theta"] = {k: fixed.summary()[k] for k in ("status", "message", "wall_time_s",
                                                      "steps", "options")}
    if out is not None:
        (out / "compare.json").write_text(json.dumps(diff, indent=2) + "\n")
        plot(ida, fixed, out / "compare.png", scene.name)
    return ida, fixed, diff


def sensitivity_differences(a, b, names, n):
    """Max and RMS of (b - a) of d(force)/d(name) over the first n outputs, and its
    scale max |a|, for every name."""
    out = {}
    for name in names:
        fa, fb = a.sensitivities[name]["force"][:n], b.sensitivities[name]["force"][:n]
        out[name] = {**_stats(fa, fb), "scale": float(np.abs(fa).max())}
    return out


class _Trimmed:
    def __init__(self, result, n):
        self.force = result.force[:n]
        self.states = {k: v[:n] for k, v in result.states.items()}


def plot(ida, fixed, path, title=""):
    """Both force curves, and theta minus IDA, against time."""
    from matplotlib.figure import Figure

    n = min(len(ida.t), len(fixed.t))
    fig = Figure(figsize=(8, 6), layout="constrained")
    top, bottom = fig.subplots(2, 1, sharex=True)
    top.plot(ida.t, ida.force, label=f"IDA ({_label(ida)})", lw=1.2)
    top.plot(fixed.t, fixed.force, "--", label=f"theta ({_label(fixed)})", lw=1.2)
    top.set_ylabel("force")
    top.legend(loc="best")
    top.set_title(title)
    bottom.plot(ida.t[:n], fixed.force[:n] - ida.force[:n], lw=1.0, color="C3")
    bottom.set_ylabel("theta - IDA")
    bottom.set_xlabel("t (s)")
    fig.savefig(path, dpi=120)


def _label(result):
    o = result.options
    if result.method == "ida":
        return f"rtol {o.get('rtol'):g}"
    return f"dt {o.get('dt'):g}, theta {o.get('theta'):g}"
