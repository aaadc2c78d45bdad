"""IDA and the theta-scheme on the same scene: each answers for the other.

:func:`compare` runs both integrators and reports the maximum and RMS differences of
the force and of every state over the run (at the common output times), and draws the
two force curves and their difference.  On a remodelling scene the two runs may end
with different bars: the states are compared through their mean over the bars alive
at each output, and the report lists the topology events of both (``topology``).
"""

import json
from pathlib import Path

import numpy as np

from ..api import simulate


def differences(a, b):
    """Max and RMS of (b - a) for the force and each state (with remodelling: each
    state's mean over the alive bars), and the force's scale."""
    out = {"force": _stats(a.force, b.force)}
    remodelled = a.remodelled or b.remodelled
    for name in a.states:
        if remodelled:
            out[f"mean_{name}"] = _stats(np.nanmean(a.states[name], axis=1),
                                         np.nanmean(b.states[name], axis=1))
        else:
            out[name] = _stats(a.states[name], b.states[name])
    out["force_scale"] = float(np.abs(a.force).max())
    return out


def _stats(a, b):
    d = np.asarray(b) - np.asarray(a)
    return {"max": float(np.abs(d).max()), "rms": float(np.sqrt(np.mean(d**2)))}


def compare(scene, dt=None, theta=None, rtol=None, atol=None, out=None, progress=False):
    """Run IDA and the theta-scheme on ``scene``; returns (ida, theta, differences).

    With ``out``, each run writes its directory (``out/ida``, ``out/theta``) and the
    comparison writes ``out/compare.json`` and ``out/compare.png``.
    """
    out = Path(out) if out is not None else None
    ida = simulate(scene, "ida", rtol=rtol, atol=atol, progress=progress,
                   out=out / "ida" if out else None)
    fixed = simulate(scene, "theta", dt=dt, theta=theta, progress=progress,
                     out=out / "theta" if out else None)
    n = min(len(ida.t), len(fixed.t))
    if n == 0 or not np.allclose(ida.t[:n], fixed.t[:n]):
        raise ValueError("the two runs do not share output times")
    trim = lambda r: _Trimmed(r, n)
    diff = differences(trim(ida), trim(fixed))
    diff["ida"] = {k: ida.summary()[k] for k in ("status", "message", "wall_time_s",
                                                  "steps", "options")}
    diff["theta"] = {k: fixed.summary()[k] for k in ("status", "message", "wall_time_s",
                                                      "steps", "options")}
    if ida.alive is not None or fixed.alive is not None:
        diff["topology"] = {"ida": topology_events(ida), "theta": topology_events(fixed)}
    if out is not None:
        (out / "compare.json").write_text(json.dumps(diff, indent=2) + "\n")
        plot(ida, fixed, out / "compare.png", scene.name)
    return ida, fixed, diff


def topology_events(result):
    """The changes of the bars of a remodelling run: counts, and the times and bars
    (``i-j``) removed and added."""
    changes = {}
    for t, kind, _, detail in result.events:
        if kind in ("bar_removed", "bar_added"):
            entry = changes.setdefault(t, {"t": t, "removed": [], "added": []})
            entry["removed" if kind == "bar_removed" else "added"].append(detail)
    return {"topology_changes": len(changes),
            "bars_removed": sum(len(c["removed"]) for c in changes.values()),
            "bars_added": sum(len(c["added"]) for c in changes.values()),
            "changes": [changes[t] for t in sorted(changes)]}


class _Trimmed:
    def __init__(self, result, n):
        self.force = result.force[:n]
        self.remodelled = result.alive is not None
        # with remodelling the fields are over fields_t; compared at the common outputs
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
