"""A finished (or stopped) run as plain data, in the spirit of SciPy's OdeResult."""

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Result:
    """The solution at the output times, and what it cost.

    Arrays are over output times: ``t`` (s), ``strain``, ``force`` (the reaction on the
    driven boundary along the stretch direction, positive in traction; for one bar of
    unit length, the stress), ``force_fixed`` (the same on the fixed side), ``x``
    (times, nodes, dim), ``states`` and ``fields`` (name -> (times, bars)) -- over
    ``fields_t``, which is ``t`` unless ``[output] fields_every`` thinned them.  ``moduli``
    holds t, G_storage, G_loss, delta, G_storage_n of an oscillating protocol (None
    without one).  ``success`` is False for a failed or interrupted run, whose arrays
    hold everything computed before ``t_failed``.
    """

    t: np.ndarray
    strain: np.ndarray
    force: np.ndarray
    force_fixed: np.ndarray
    x: np.ndarray                      # (times, nodes, dim)
    states: dict                       # name -> (times, bars)
    fields: dict                       # name -> (times, bars): length, tension, law fields
    bars: np.ndarray
    success: bool
    status: str                        # "ok" | "failed" | "interrupted"
    message: str
    method: str
    steps: int = 0
    residual_evals: int = 0
    jacobian_evals: int = 0
    events: list = field(default_factory=list)
    wall_time_s: float = 0.0
    n_nodes: int = 0
    n_bars: int = 0
    n_unknowns: int = 0
    t_failed: float | None = None
    timing: dict = field(default_factory=dict)
    options: dict = field(default_factory=dict)
    stats: dict = field(default_factory=dict)    # restarts, switches, linear_solver, ...
    final_state: tuple | None = None   # (y, ydot, drive) at the last output (keep_state)
    moduli: dict | None = None
    fields_t: np.ndarray | None = None   # the times of x, states, fields (default: t)
    units: dict | None = None          # [units] of the scene (names; None: not stated)
    #: forward sensitivities (simulate(sensitivities=[...])): name -> {"force": array,
    #: "mean_<state>": array} over ``t``; None without them
    sensitivities: dict | None = None
    #: (S, Sd, dd) at the end of a sensitivity run: d(y)/dp, d(ydot)/dp (n x P; Sd None
    #: for the theta-scheme) and d(drive)/dp (3 x P), with keep_state (the linear
    #: probe's dG*/dp along a run, daetissue.analysis.linear_probe)
    final_sensitivities: tuple | None = None

    def __post_init__(self):
        if self.fields_t is None:
            self.fields_t = self.t

    def to_xarray(self, scene=None):
        """The run as an xarray Dataset (daetissue.results.dataset.to_xarray): force,
        strain and mean states over time, fields over (time, node/bar, dim), moduli."""
        from .dataset import to_xarray
        return to_xarray(self, scene)

    def summary(self):
        """The counts and status of ``summary.json``."""
        out = {"method": self.method, "status": self.status, "message": self.message,
               "wall_time_s": round(self.wall_time_s, 6), "steps": self.steps,
               "residual_evals": self.residual_evals, "jacobian_evals": self.jacobian_evals,
               "events": len(self.events), "n_nodes": self.n_nodes, "n_bars": self.n_bars,
               "n_unknowns": self.n_unknowns,
               "t_end": float(self.t[-1]) if len(self.t) else None,
               "t_failed": self.t_failed, "options": self.options, **self.stats}
        if self.units and any(v is not None for v in self.units.values()):
            out["units"] = self.units
        if self.timing:
            out["timing_s"] = self.timing
        return out
