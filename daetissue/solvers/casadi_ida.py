"""SUNDIALS IDAS through CasADi's integrator plugin: the residual called from C.

scikit-sundae calls our residual from C through Python at every Newton iteration; on a
small system that call, not the arithmetic, is the cost: 7.3 us of scikit-sundae's own
per callback, against about 0.25 us for the Fig. 4.7 bar's residual
(``python studies/callback_floor.py``, docs/performance.md).  CasADi ships SUNDIALS'
IDAS as an integrator plugin that evaluates CasADi functions -- our residual, and the
Jacobian CasADi derives from it -- without leaving C.  This module runs a segment
through it where the scene needs nothing that only our Python callbacks give:

* the same DAE, written for IDAS in semi-explicit form: the bars' states are the
  differential unknowns, with rates solved from the law's rate residual (linear in the
  rates, with one coefficient per state: every law of daetissue.model.laws is, and
  :func:`semi_explicit` checks it); the free positions (and the driven boundary under
  force control) are the algebraic unknowns, with the force balance (and the
  force-control row) as their equations, out of IDAS's error test; the drive is the
  segment's own formula of t (value0 + rate (t - t0) + amplitude
  sin(omega (t - phase_t0)) in its slot, daetissue.dae.drive);
* one IDAS call per segment over all its output times (IDAS stops at the segment's
  end, as ours does: the next segment may start with a kink);
* no root functions: the engine is taken only for segments whose end is a time, with
  continuous porosity switching and without remodelling or sensitivities; the domain
  is checked at the outputs afterwards, as scikit-sundae's chunked path does
  (daetissue.solvers.ida), and where it fails -- or IDAS fails -- the segment is
  integrated again by scikit-sundae's IDA from its start, which locates the exit or
  the failure and says when and why, exactly as without this engine.

:class:`CompiledIDA` is the IDA integrator with that segment path; everything else
(the contract of daetissue.solvers.base, the fallback, the messages) is IDA's.
:func:`compiled_refusal` says why a run cannot take it, or None.
"""

import contextlib
import io

import casadi as ca
import numpy as np

from ..dae.drive import C_FORCE, F_TARGET, U_APPLIED
from ..dae.system import expanded
from ..errors import DaetissueError
from ..model.codegen import CHUNK
from .base import Advance
from .ida import IDA, needs_callbacks

AUTO_LIMIT = 16             # "auto" takes this engine up to this many unknowns (a bar,
                            # with its branches): the Fig. 4.7 bar (2) in 0.36-0.48x
                            # scikit-sundae's time at the same error; a 3 x 3 grid (30)
                            # even in CPU at twice the error, from 5 x 5 (126) slower
                            # (quiet machine; python studies/callback_floor.py --engines,
                            # docs/performance.md)
SEGMENT_SLOTS = 9           # value0, rate, t0, amplitude, omega, phase_t0 (scaled),
                            # and the drive's slots: [u_applied, F_target, c_force] =
                            # [w_u v(t), w_F v(t), c] with (w_u, w_F, c) (daetissue.dae.drive)


def output_captured():
    """A block whose prints to Python's streams are collected and dropped: CasADi passes
    SUNDIALS' words there where IDAS fails, and the fallback says what happened."""
    words = io.StringIO()
    both = contextlib.ExitStack()
    both.enter_context(contextlib.redirect_stdout(words))
    both.enter_context(contextlib.redirect_stderr(words))
    return both


def compiled_refusal(system, opts, profile=False, sensitivities=None,
                     sensitivity_method=None):
    """Why the run cannot take CasADi's IDAS, in a phrase, or None if it can.

    Parameters
    ----------
    system : daetissue.dae.system.System
    opts : dict
        The resolved [solver] options (daetissue.api.solver_options).
    profile : bool
        Whether the run times our callbacks.
    sensitivities : sequence of str or None
    sensitivity_method : str or None
        The sensitivities' method asked for ("staggered" is scikit-sundae's).
    """
    s = system
    if not ca.has_integrator("idas"):
        return "this CasADi has no IDAS plugin"
    if sensitivities is not None and sensitivity_method == "staggered":
        return "staggered sensitivities follow scikit-sundae's IDA step by step"
    reason = needs_callbacks(s, opts, profile)
    if reason is not None:
        return reason
    if opts["linear_solver"] != "auto":
        return (f"linear_solver {opts['linear_solver']!r} is scikit-sundae's; this "
                "engine factorises with CasADi's own")
    if s.n_x == s.n:
        return ("the bars have no states: the force balance alone is solved by "
                "scikit-sundae's IDA")
    if s.nb >= CHUNK:
        return (f"{s.nb} bars: from {CHUNK} bars on the residual is compiled C without "
                "derivatives for IDAS")
    if semi_explicit(s) is None:
        return "the law's rate residual is not linear in the rates, one per state"
    return None


def semi_explicit(system):
    """The system's DAE for IDAS, or None where it is not of the form this engine takes.

    Returns a dict of SX symbols and expressions: ``x`` the bars' states (IDAS's
    differential unknowns), ``z`` the free positions (its algebraic unknowns), ``t``,
    ``p`` = [the segment's six drive constants, the law's parameters], ``ode`` the
    states' rates, ``alg`` the force balance (model.md 3), and ``n_x`` (the layout's
    unknowns are the positions, then the states).  Kept on the system.
    """
    cached = system.__dict__.get("_semi_explicit", False)
    if cached is not False:
        return cached
    system._semi_explicit = out = _semi_explicit(system)
    return out


def _semi_explicit(system):
    parts = drive_free_form(system)
    if parts is None:
        return None
    t, segment = ca.SX.sym("t"), ca.SX.sym("segment", SEGMENT_SLOTS)
    drive = parts["drive"]
    at = segment_drive(t, segment)
    return {"x": parts["x"], "z": parts["z"], "t": t,
            "p": ca.vertcat(segment, parts["params"]),
            "ode": ca.substitute(parts["ode"], drive, at),
            "alg": ca.substitute(parts["alg"], drive, at), "n_x": system.n_x}


def segment_drive(t, segment):
    """The drive vector [u_applied, F_target, c_force] at t of a segment given by its
    SEGMENT_SLOTS constants (value0 + rate (t - t0) + amplitude sin(omega (t -
    phase_t0)), scaled, in the slot its weights w_u, w_F choose; daetissue.dae.drive)."""
    v0, rate, t0, amplitude, omega, phase_t0, w_u, w_F, c = ca.vertsplit(segment)
    value = v0 + rate * (t - t0) + amplitude * ca.sin(omega * (t - phase_t0))
    drive = ca.SX.zeros(3)
    drive[U_APPLIED], drive[F_TARGET], drive[C_FORCE] = w_u * value, w_F * value, c
    return drive


def drive_free_form(system):
    """The semi-explicit form with the drive a symbol of its own: a dict of SX
    ``x`` (states), ``z`` (free positions), ``drive`` (3), ``params`` (the law's),
    ``ode`` (the states' rates) and ``alg`` (the force balance), or None where the
    law's rate residual is not linear in the rates with one coefficient per state."""
    F = expanded(system.f_residual)
    if not F.is_a("SXFunction"):
        return None
    n, n_x = system.n, system.n_x
    y, yd = ca.SX.sym("y", n), ca.SX.sym("yd", n)
    drive = ca.SX.sym("drive", 3)
    params = ca.SX.sym("p", system.params.size)
    res = F(y, yd, drive, ca.DM(system.modes), params)
    balance, rates = res[:n_x], res[n_x:]
    positions, states = y[:n_x], y[n_x:]
    coefficient = ca.jacobian(rates, yd[n_x:])
    # the form taken: no rate in the force balance, no position rate in the rate
    # residual, each state's rate with a coefficient of its own (a diagonal pattern)
    # that does not depend on the rates
    if (ca.jacobian(balance, yd).nnz() or ca.jacobian(rates, yd[:n_x]).nnz()
            or ca.depends_on(coefficient, yd)
            or not coefficient.sparsity().is_subset(ca.Sparsity.diag(n - n_x))
            or coefficient.nnz() != n - n_x):
        return None
    at_rest = ca.substitute(rates, yd, ca.SX.zeros(n))
    return {"x": states, "z": positions, "drive": drive, "params": params,
            "ode": -at_rest / ca.diag(coefficient),
            "alg": ca.substitute(balance, yd, ca.SX.zeros(n))}


class CompiledIDA(IDA):
    """IDA whose smooth segments run through CasADi's IDAS (the module docstring);
    the parameters are IDA's."""

    def __init__(self, system, recorder, **options):
        self.deferred = True        # scikit-sundae's IDA is made where a segment falls back
        super().__init__(system, recorder, **options)
        self.deferred = False
        self.dae = semi_explicit(system)
        self._rates = None
        self.stats.update(engine="casadi", engine_fallbacks=0)

    def whole_segment(self, t, y, yd, targets, recorded):
        """A segment without root functions: one IDAS call over all its outputs;
        scikit-sundae's IDA from the segment start where IDAS fails or the domain is
        left at an output."""
        found = self._integrate(t, y, targets)
        if found is None:
            return self.fall_back(t, y, yd, targets, recorded)
        ts, Y, YD = found
        if not self.record_admissible(ts, Y, YD, targets, recorded):
            return self.fall_back(t, y, yd, targets, recorded)
        return Advance(float(ts[-1]), Y[-1].copy(), YD[-1].copy())

    def _make_solver(self, rtol, atol, roots, first_step=0.0):
        """scikit-sundae's IDA (IDA's), not at the start: only a segment that falls
        back needs it (its set-up, the augmented DAE's dense Jacobian function among
        it, took ~8 ms of a 176 ms sensitivity run of the bar: a profile of 24 Dec)."""
        if self.deferred:
            return None
        return super()._make_solver(rtol, atol, roots, first_step)

    def fall_back(self, t, y, yd, targets, recorded):
        """The segment again from its start by scikit-sundae's IDA, one ``step`` per
        output: it records every output before a failure and locates it."""
        self.stats["engine_fallbacks"] += 1
        return self.step_loop(t, y, yd, targets, recorded)

    def finish(self):
        if not self.stats["engine_fallbacks"]:
            # CasADi's sparse QR, IDAS's default; scikit-sundae's solver was never made
            self.linear_solver = "qr"
        super().finish()

    def _integrate(self, t, y, targets):
        """(times, Y, YD) at ``targets`` (rows in the system's layout) from (t, y), or
        None where IDAS fails."""
        n_x = self.system.n_x
        p = np.concatenate([self._segment_constants(), self.system.params])
        found = self.idas(self.dae, t, targets, y[n_x:], y[:n_x], p, self.tolerances[1])
        if found is None:
            return None
        X, Z = found
        ts = np.asarray(targets, float)
        return ts, np.vstack([Z, X]).T, self._rates_at(ts, Z, X, p)

    def idas(self, dae, t, targets, x0, z0, p, abstol):
        """(X, Z), the differential and the algebraic unknowns of ``dae`` (columns: the
        ``targets``) from (x0, z0) at t by one IDAS call, or None where IDAS fails or
        gives a non-finite value; ``abstol`` a number or one per unknown (x, then z)."""
        rtol = self.tolerances[0]
        options = {"reltol": rtol, "max_num_steps": int(self.max_steps),
                   "disable_internal_warnings": True,
                   # the positions are algebraic (index 1: their error follows the
                   # states'), out of the error test as IDASetSuppressAlg; in it, IDAS
                   # failed at the start of a force ramp from rest, where its algebraic
                   # rates start at zero (CasADi gives IDAS no initial ones)
                   "suppress_algebraic": True}
        if np.ndim(abstol):
            options["abstolv"] = list(map(float, abstol))
        else:
            options["abstol"] = float(abstol)
        try:
            integrate = ca.integrator("segment", "idas",
                                      {k: dae[k] for k in ("x", "z", "t", "p", "ode",
                                                           "alg")},
                                      t, list(targets), options)
            with output_captured():        # SUNDIALS' words where it fails: the
                out = integrate(x0=x0, z0=z0, p=p)   # fallback says its own
        except RuntimeError:
            return None
        counts = integrate.stats()
        self.counter.steps += int(counts["nsteps"])
        self.stats["residual_evals"] += int(counts["nfevals"])
        self.stats["jacobian_evals"] += int(counts["nlinsetups"])
        self.stats["steps"] = self.recorder.steps = self.counter.steps
        X = np.asarray(out["xf"]).reshape(-1, len(targets))
        Z = np.asarray(out["zf"]).reshape(-1, len(targets))
        if not (np.isfinite(X).all() and np.isfinite(Z).all()):
            return None
        return X, Z

    def _segment_constants(self):
        """The running segment's drive constants, scaled (SegmentDrive.constants), and
        which slot of the drive they fill: the applied displacement, or the target
        force with the force-control row on."""
        drive = self.drive
        slot = drive.constants[6]
        return np.array([*drive.constants[:6], slot == U_APPLIED, slot == F_TARGET,
                         float(drive.force)])

    def _rates_at(self, ts, Z, X, p):
        """d/dt of the unknowns at the outputs (rows), in the layout's order: the
        states' rates from the ODE; the positions' from the time derivative of the
        force balance g = 0 (in IDAS's names, positions z and states x):
        dg/dz zdot = -(dg/dx xdot + dg/dt), by one mapped CasADi call."""
        if self._rates is None:
            self._rates = self._rates_function()
        return np.asarray(self._rates.map(ts.size)(ts[None, :], Z, X, p)).T

    def _rates_function(self):
        dae = self.dae
        x, z, t, p, ode, alg = (dae[k] for k in ("x", "z", "t", "p", "ode", "alg"))
        if dae["n_x"] == 0:
            return ca.Function("rates", [t, z, x, p], [ode])
        parts = ca.Function("balance_rates", [t, z, x, p],
                            [ca.jacobian(alg, z),
                             ca.mtimes(ca.jacobian(alg, x), ode) + ca.jacobian(alg, t),
                             ode])
        ts, zs, xs, ps = (ca.MX.sym(k, v.shape[0]) for k, v in
                          (("t", t), ("z", z), ("x", x), ("p", p)))
        G_z, rhs, xdot = parts(ts, zs, xs, ps)
        zdot = -ca.solve(G_z, rhs, "csparse")
        return ca.Function("rates", [ts, zs, xs, ps], [ca.vertcat(zdot, xdot)])


def choose_engine(system, opts, profile=False, sensitivities=None,
                  sensitivity_method=None):
    """"casadi", "native" or "scikit-sundae" for a run with the resolved [solver]
    ``opts``.

    "auto" takes CasADi's IDAS for systems of at most AUTO_LIMIT unknowns that it can
    integrate (:func:`compiled_refusal`), with or without sensitivities, and IDA
    stepped from C (daetissue.solvers.native) for larger ones it can take
    (:func:`daetissue.solvers.native.refusal`); "casadi" or "native" asked for where
    it cannot run is refused in one line saying why (DaetissueError)."""
    choice = opts.get("engine", "auto")
    if choice == "scikit-sundae":
        return choice
    if choice == "native" or (choice == "auto" and system.n > AUTO_LIMIT):
        from . import native
        reason = native.refusal(system, opts, profile, sensitivities)
        if reason is None:
            return "native"
        if choice == "native":
            raise DaetissueError(f"engine 'native': {reason}; use engine 'auto' or "
                                 "'scikit-sundae'")
    if choice == "auto" and system.n > AUTO_LIMIT:
        # with sensitivities too: from a 3 x 3 grid (30 unknowns) on, the positions'
        # sensitivities, algebraic and out of IDAS's error test, are interpolated to the
        # outputs less accurately than scikit-sundae's path gives them (d(force)/dc2_minus
        # 3e-4 against 8e-6 at the scene's tolerances, though IDAS is 1.1-3x cheaper
        # there; python studies/sensitivity_engines.py, docs/sensitivities.md)
        return "scikit-sundae"
    reason = compiled_refusal(system, opts, profile, sensitivities, sensitivity_method)
    if reason is None:
        return "casadi"
    if choice == "casadi":
        raise DaetissueError(f"engine 'casadi': {reason}; use engine 'auto' or "
                             "'scikit-sundae'")
    return "scikit-sundae"
