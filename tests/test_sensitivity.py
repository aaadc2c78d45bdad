"""Forward sensitivities (issue 14): the residual's parameter derivatives, the augmented
DAE under IDA against closed forms and finite differences, the contract."""

import numpy as np
import pytest

import daetissue
from daetissue.dae.condensation import CondensedSolver
from daetissue.dae.sensitivity import SensitivityGraph
from daetissue.dae.system import System
from daetissue.model.codegen import CHUNK
from daetissue.solvers.sensitivity import solve_columns
from daetissue.solvers.staggered import STAGGERED_FROM, staggered_applies
from daetissue.errors import DaetissueError

from conftest import POROUS_BAR, POROUS_TISSUE, bar_scene, grid_scene


def residual_fd(system, y, yd, drive, i, rel=1e-6):
    """dF/dp_i by central differences of the system's own residual."""
    p0 = system.params.copy()
    h = rel * abs(p0[i])

    def F(value):
        system.params[i] = value
        for bound in system._evaluators:
            bound.input("p")[:] = system.params
        return system.residual(y, yd, drive)

    fd = (F(p0[i] + h) - F(p0[i] - h)) / (2 * h)
    F(p0[i])
    return fd


@pytest.mark.parametrize("force_control", [False, True])
def test_parameter_columns_are_the_residuals_derivatives(force_control):
    protocol = ({"phase": [{"control": "force", "value": 0.02, "duration": 1.0}]}
                if force_control else {"strain": [[0, 0], [1, 0.05]], "end": 2.0})
    scene = daetissue.scene_from_dict(grid_scene(POROUS_TISSUE, protocol, nx=3, ny=3))
    system = System(scene)
    names = ["law.k", "law.gamma0", "law.c1", "law.c3"]
    graph = SensitivityGraph(system, names)
    rng = np.random.default_rng(0)
    y, yd = 0.01 * rng.normal(size=system.n), 0.01 * rng.normal(size=system.n)
    drive = system.drive_of(scene.protocol.phases[0].start(0.0, 0.0, 2.0)).at(0.5)
    zero = np.zeros((system.n, len(names)))
    Fp = graph.residual(y, yd, drive, zero, zero, np.zeros((3, len(names))))
    for k, name in enumerate(names):
        fd = residual_fd(system, y, yd, drive, graph.index[k])
        # the differences' round-off is eps |F| / h ~ 1e-12 here (|F| ~ 1e-2)
        assert np.abs(Fp[:, k] - fd).max() < 1e-10, name
        assert np.abs(fd).max() > 1e-5, name             # the column is not trivially 0


@pytest.mark.parametrize("force_control", [False, True])
def test_compiled_sensitivity_residual_is_the_directional_derivative_of_the_residual(
        force_control):
    # 8 x 8 cells: bars x parameters >= codegen.CHUNK, the compiled tangent kernel
    protocol = ({"phase": [{"control": "force", "value": 0.02, "duration": 1.0}]}
                if force_control else {"strain": [[0, 0], [1, 0.05]], "end": 2.0})
    scene = daetissue.scene_from_dict(grid_scene(POROUS_TISSUE, protocol, nx=8, ny=8))
    system = System(scene)
    names = ["law.k", "law.c1"]
    graph = SensitivityGraph(system, names)
    assert system.nb * len(names) >= CHUNK
    rng = np.random.default_rng(1)
    n = system.n
    y, yd = 0.01 * rng.normal(size=n), 0.01 * rng.normal(size=n)
    S, Sd = rng.normal(size=(n, 2)), rng.normal(size=(n, 2))
    dd = rng.normal(size=(3, 2))
    drive = system.drive_of(scene.protocol.phases[0].start(0.0, 0.0, 2.0)).at(0.5)
    got = graph.residual(y, yd, drive, S, Sd, dd)
    p0, h = system.params.copy(), 1e-6
    for k in range(2):
        def F(e):       # the system's own (compiled) residual along the direction
            system.params[:] = p0
            system.params[graph.index[k]] += e * h
            for bound in system._evaluators:
                bound.input("p")[:] = system.params
            return system.residual(y + e * h * S[:, k], yd + e * h * Sd[:, k],
                                   drive + e * h * dd[:, k])
        fd = (F(1) - F(-1)) / (2 * h)
        F(0)
        # central differences: h^2 |F'''| / 6 + eps |F| / h, ~1e-9 relative here
        assert np.abs(got[:, k] - fd).max() < 1e-7 * np.abs(fd).max(), names[k]
    # the outputs' d(force)/dp through the compiled tangent kernel, against CasADi's
    # forward derivative of the force's graph (the rates held: Sd does not enter)
    extra = dict(S=S.T.ravel(), Sd=Sd.T.ravel(), dd=dd.T.ravel())
    compiled = system.evaluator(graph.f_force)(y=y, yd=yd, drive=drive, **extra)[0]
    reference = system.evaluator(graph.f_force_graph)(y=y, yd=yd, drive=drive, **extra)[0]
    assert np.abs(compiled - reference).max() < 1e-12 * np.abs(reference).max()


def test_multi_column_condensed_solve_is_the_columnwise_solve():
    scene = daetissue.scene_from_dict(grid_scene(
        POROUS_TISSUE, {"phase": [{"control": "force", "value": 0.02, "duration": 1.0}]},
        nx=3, ny=3))
    system = System(scene)
    rng = np.random.default_rng(2)
    y, yd = 0.01 * rng.normal(size=system.n), 0.01 * rng.normal(size=system.n)
    drive = system.drive_of(scene.protocol.phases[0].start(0.0, 0.0, 2.0)).at(0.5)
    solver = CondensedSolver(system)
    solver.setup(y, yd, drive, 3.0)
    R = rng.normal(size=(system.n, 4))
    X = solve_columns(solver, R)
    np.testing.assert_allclose(system.jacobian(y, yd, drive, 3.0) @ X, R, rtol=0,
                               atol=1e-12 * np.abs(R).max())
    np.testing.assert_allclose(X, np.column_stack([solver.solve(r) for r in R.T]),
                               rtol=0, atol=1e-14 * np.abs(X).max())


# -- closed forms ---------------------------------------------------------------------

def sensitivity_run(law, protocol, names, every=0.05, **options):
    scene = daetissue.scene_from_dict(bar_scene(law, protocol, {"every": every}))
    result = daetissue.simulate(scene, rtol=1e-10, atol=1e-13, sensitivities=names,
                                **options)
    assert result.success, result.message
    return result


def complex_step(f, params, name, h=1e-30):
    """df/d(params[name]) to machine precision: Im f(p + i h) / h."""
    return np.imag(f({**params, name: params[name] + 1j * h})) / h


def relative_error(computed, exact):
    """max |computed - exact| over max |exact| (the derivatives cross zero)."""
    return np.abs(computed - exact).max() / np.abs(exact).max()


def test_active_ramp_and_hold_sensitivities_are_the_derivatives_of_3_36_3_37():
    from test_closed_forms import active_ramp_hold
    c, t_ramp = 0.3, 1.0
    law = {"type": "active", "k": 1.3, "gamma": 0.7}
    r = sensitivity_run(law, {"strain": [[0.0, 0.0], [t_ramp, c * t_ramp]], "end": 6.0},
                        ["law.k", "law.gamma"])
    exact = lambda p: active_ramp_hold(p["k"], p["gamma"], c, t_ramp, r.t)
    for key in ("k", "gamma"):
        d = complex_step(exact, law, key)
        assert relative_error(r.sensitivities[f"law.{key}"]["force"], d) < 1e-6, key
    # dL/dgamma of (3.36) on the ramp: the mean state's sensitivity
    ramp = r.t <= t_ramp
    L = lambda p: 1 + c * r.t - c / p["gamma"] * (1 - np.exp(-p["gamma"] * r.t))
    d = complex_step(L, law, "gamma")[ramp]
    assert relative_error(r.sensitivities["law.gamma"]["mean_L"][ramp], d) < 1e-6


def test_active_oscillation_sensitivities_and_the_derivatives_of_3_39():
    from daetissue.analysis.moduli import harmonic_moduli
    law, f, eps0 = {"type": "active", "k": 1.0, "gamma": 2.0}, 0.75, 1e-3
    w = 2 * np.pi * f
    r = sensitivity_run(law, {"strain": [[0.0, 0.0]], "end": 12.0, "oscillation": {
        "amplitude": eps0, "frequency": f, "start": 0.0, "end": 12.0}},
        ["law.k", "law.gamma"], every=0.01)

    def exact(p):     # l = 1 + eps0 sin(w t), L' = gamma (l - L), L(0) = 1: sigma (3.35)
        g = p["gamma"]
        L = 1 + eps0 * g * (g * np.sin(w * r.t) - w * np.cos(w * r.t)
                            + w * np.exp(-g * r.t)) / (g**2 + w**2)
        return p["k"] * (1 + eps0 * np.sin(w * r.t) - L) / L

    moduli = lambda p: np.array([p["k"] * w**2, p["k"] * p["gamma"] * w]) / (
        w**2 + p["gamma"]**2)                                              # (3.39)
    for key in ("k", "gamma"):
        s = r.sensitivities[f"law.{key}"]["force"]
        assert relative_error(s, complex_step(exact, law, key)) < 1e-6, key
        # the moduli are linear in the force: fitted to d(force)/dp they give dG*/dp,
        # equal to d(3.39)/dp up to the amplitude's nonlinearity (eps0 = 1e-3)
        dG1, dG2, _, _ = harmonic_moduli(r.t, r.strain, s, f, 4.0, 12.0, t0=0.0)
        dG = complex_step(moduli, law, key)
        assert dG1 == pytest.approx(dG[0], rel=5e-3, abs=5e-3 * np.abs(dG).max())
        assert dG2 == pytest.approx(dG[1], rel=5e-3, abs=5e-3 * np.abs(dG).max())


@pytest.mark.parametrize("error_test", [False, True])     # out of / in the error test
def test_maxwell_hold_sensitivities_are_the_derivatives_of_3_38(error_test):
    k, eta, eps0 = 1.3, 2.1, 0.3
    r = sensitivity_run({"type": "maxwell", "k": k, "eta": eta},
                        {"strain": [[0.0, eps0]], "end": 10.0}, ["law.k", "law.eta"],
                        sensitivity_error_test=error_test)
    assert r.stats["sensitivity_error_test"] is error_test
    decay = np.exp(-k / eta * r.t)
    d_k = eps0 * decay * (1 - k * r.t / eta)                  # d/dk of eps0 k exp(-k t/eta)
    d_eta = eps0 * k * decay * k * r.t / eta**2
    assert relative_error(r.sensitivities["law.k"]["force"], d_k) < 1e-6
    assert relative_error(r.sensitivities["law.eta"]["force"], d_eta) < 1e-6
    # ev = eps0 (1 - exp(-k t / eta))
    d_ev = eps0 * decay * r.t / eta
    assert relative_error(r.sensitivities["law.k"]["mean_ev"], d_ev) < 1e-6


@pytest.mark.parametrize("kind", ["active", "maxwell"])
def test_three_branch_relaxation_sensitivities_to_every_branch_constant(kind):
    from test_rheology import active_fit, branch_hold, maxwell_fit
    law, eps0 = (active_fit() if kind == "active" else maxwell_fit()), 0.3
    rate = "gamma" if kind == "active" else "eta"
    names = ["law.k_spring"] + [f"law.branch[{i}].{key}" for i in range(2)
                                for key in ("k", rate)]
    r = sensitivity_run(law, {"strain": [[0.0, eps0]], "end": 150.0}, names, every=0.5)
    flat = {"k_spring": law["k_spring"], **{f"{i}.{key}": b[key] for i, b in
                                            enumerate(law["branch"]) for key in ("k", rate)}}

    def total(p):       # (5.4)-(5.5): the spring and the branches' relaxations
        return p["k_spring"] * eps0 + sum(
            branch_hold({"type": kind, "k": p[f"{i}.k"], rate: p[f"{i}.{rate}"]}, eps0, r.t)
            for i in range(2))

    for name, key in zip(names, flat):
        d = complex_step(total, flat, key)
        assert relative_error(r.sensitivities[name]["force"], d) < 1e-6, name


def test_hold_until_half_end_time_and_force_after_it():
    # (3.37): the force halves at t_half = ln((L1 + 1)/L1)/gamma, whatever k
    law, strain = {"type": "active", "k": 1.3, "gamma": 0.7}, 0.3
    protocol = {"phase": [{"value": strain, "until": {"force_below": 0.5, "relative": True}},
                          {"value": 0.1, "rate": -0.02, "duration": 2.0},
                          {"rate": 0.05, "duration": 10.0}], "end": 6.0}
    r = sensitivity_run(law, protocol, ["law.k", "law.gamma"], every=0.25)
    end = r.stats["sensitivity_phase_ends"][0]
    t_half = np.log((2 + strain) / (1 + strain)) / law["gamma"]
    assert end["phase"] == 0 and end["t"] == pytest.approx(t_half, rel=1e-9)
    assert end["d(t)/d(law.gamma)"] == pytest.approx(-t_half / law["gamma"], rel=1e-7)
    assert abs(end["d(t)/d(law.k)"]) < 1e-9 * t_half
    # the force after the event against central differences (two steps: their error)
    times = [1.0, 2.0, 2.5, 3.0, 4.0, 6.0]

    def force(key, value):
        scene = daetissue.scene_from_dict(bar_scene({**law, key: value}, protocol,
                                                    {"times": times}))
        run = daetissue.simulate(scene, rtol=1e-11, atol=1e-14)
        return np.array([run.force[np.flatnonzero(run.t == t)[0]] for t in times])

    at = np.isin(r.t, times)
    for key in ("k", "gamma"):
        fd = [(force(key, law[key] * (1 + h)) - force(key, law[key] * (1 - h)))
              / (2 * h * law[key]) for h in (1e-4, 2e-4)]
        own = np.abs(fd[0] - fd[1]).max()
        err = np.abs(r.sensitivities[f"law.{key}"]["force"][at] - fd[0]).max()
        assert err < max(2 * own, 1e-7 * np.abs(fd[0]).max()), key


def test_table_amplitude_of_a_linear_law_has_the_force_as_its_sensitivity():
    # the Maxwell law is linear in the strain: d(force)/d(amplitude) = force exactly
    r = sensitivity_run({"type": "maxwell", "k": 1.3, "eta": 2.1},
                        {"strain": [[0.0, 0.0], [1.0, 0.1], [3.0, -0.05]], "end": 5.0},
                        ["protocol.amplitude", "law.k"])
    s = r.sensitivities["protocol.amplitude"]
    assert relative_error(s["force"], r.force) < 1e-8
    assert relative_error(s["mean_ev"], r.states["ev"][:, 0]) < 1e-8


def test_force_controlled_creep_sensitivity_of_the_viscous_strain():
    # a Maxwell bar under a constant force F: ev = F t / eta, whatever k
    F, eta = 0.2, 2.1
    r = sensitivity_run({"type": "maxwell", "k": 1.3, "eta": eta},
                        {"phase": [{"control": "force", "value": F, "duration": 4.0}],
                         "end": 4.0}, ["law.k", "law.eta"])
    s = r.sensitivities
    assert np.abs(s["law.eta"]["mean_ev"] + F * r.t / eta**2).max() < 1e-8 * F
    assert np.abs(s["law.k"]["mean_ev"]).max() < 1e-10
    assert np.abs(s["law.eta"]["force"]).max() < 1e-12        # the force is prescribed


# -- finite differences -----------------------------------------------------------------

def check_against_differences(scene_of, base, names, result, rel=(1e-3, 2e-3)):
    """Each sensitivity of the force against central differences of runs at tight
    tolerances, within the differences' own error (from two step sizes) or 1e-6 of
    the sensitivity's scale (the integration's)."""
    for name in names:
        key = name.split(".", 1)[1]
        fd = []
        for h in rel:
            runs = [daetissue.simulate(scene_of({**base, key: base[key] * (1 + e * h)}),
                                       rtol=1e-11, atol=1e-14, linear_solver="dense").force
                    for e in (1, -1)]
            fd.append((runs[0] - runs[1]) / (2 * h * base[key]))
        own = np.abs(fd[0] - fd[1]).max()
        err = np.abs(result.sensitivities[name]["force"] - fd[0]).max()
        assert err < max(2 * own, 1e-6 * np.abs(fd[0]).max()), (name, err, own)


def test_porous_bar_against_finite_differences():
    from conftest import FIG_4_7
    protocol = dict(FIG_4_7, end=8.0, oscillation=dict(FIG_4_7["oscillation"], end=8.0,
                                                        amplitude=0.01))
    scene_of = lambda law: daetissue.scene_from_dict(bar_scene(law, protocol,
                                                               {"every": 0.05}))
    names = ["law.k", "law.gamma0", "law.c1", "law.c2_plus", "law.c2_minus", "law.c3"]
    # in the error test (IDAS's errconS): out of it (the default) the sensitivities'
    # own error is not controlled -- 2e-5 relative on c2_plus here (docs/sensitivities.md)
    r = daetissue.simulate(scene_of(POROUS_BAR), rtol=1e-9, atol=1e-12, sensitivities=names,
                           sensitivity_error_test=True)
    assert r.success, r.message
    check_against_differences(scene_of, POROUS_BAR, names, r)


@pytest.mark.parametrize("method", [None, "staggered"])
def test_irregular_porous_tissue_against_finite_differences(tmp_path, method):
    from daetissue.scene.synthetic import make_tissue
    np.savetxt(tmp_path / "cells.csv", make_tissue(12, "rect", "random", seed=3),
               delimiter=",", header="x,y", comments="")
    protocol = {"strain": [[0.0, 0.0], [1.0, 0.05], [2.0, 0.0]], "end": 4.0}

    def scene_of(law):
        return daetissue.scene_from_dict(
            {"geometry": {"type": "points", "file": "cells.csv"}, "law": law,
             "boundary": {"fixed": "bottom", "driven": "top", "direction": "y"},
             "protocol": protocol, "output": {"every": 0.1}},
            str(tmp_path / "scene.toml"), tmp_path)

    names = ["law.k", "law.gamma0", "law.c2_plus"]
    r = daetissue.simulate(scene_of(POROUS_TISSUE), rtol=1e-9, atol=1e-12,
                           sensitivities=names, sensitivity_method=method)
    assert r.success, r.message
    assert r.n_bars > 12
    # out of the error test without root functions, below STAGGERED_FROM unknowns the
    # default is the augmented DAE; staggered on IDA's steps when asked for
    assert r.n_unknowns < STAGGERED_FROM
    assert r.stats["sensitivity_method"] == (method or "augmented")
    check_against_differences(scene_of, POROUS_TISSUE, names, r)


def test_the_default_method_is_staggered_from_its_size_on():
    """staggered_applies: out of the error test without roots, by the system's size."""
    names = ["law.k"]
    protocol = {"strain": [[0.0, 0.0], [1.0, 0.05]], "end": 1.0}
    below, above = (System(daetissue.scene_from_dict(
        grid_scene(POROUS_TISSUE, protocol, nx=n, ny=n), "grid.toml")) for n in (7, 8))
    assert below.n < STAGGERED_FROM <= above.n
    assert not staggered_applies(below, names)
    assert staggered_applies(above, names)
    assert not staggered_applies(above, names, error_test=True)
    assert staggered_applies(below, names, small=True)      # asked for: it applies


@pytest.mark.parametrize("kind", ["active", "maxwell"])
def test_staggered_sensitivities_of_a_bar_are_the_closed_forms(kind):
    """The staggered BDF on IDA's steps (asked for on a bar) against (3.36)-(3.37) and
    (3.38): the same 1e-6 as the augmented DAE."""
    staggered = {"sensitivity_method": "staggered"}
    k, eps0 = 1.3, 0.3
    if kind == "maxwell":
        eta = 2.1
        r = sensitivity_run({"type": "maxwell", "k": k, "eta": eta},
                            {"strain": [[0.0, eps0]], "end": 10.0}, ["law.k", "law.eta"],
                            **staggered)
        decay = np.exp(-k / eta * r.t)
        exact = {"law.k": eps0 * decay * (1 - k * r.t / eta),
                 "law.eta": eps0 * k * decay * k * r.t / eta**2}
    else:           # a ramp, then a hold: two segments, the second from the first's end
        from test_closed_forms import active_ramp_hold
        c, t_ramp, law = 0.3, 1.0, {"type": "active", "k": k, "gamma": 0.7}
        r = sensitivity_run(law, {"strain": [[0.0, 0.0], [t_ramp, c * t_ramp]],
                                  "end": 6.0}, ["law.k", "law.gamma"], **staggered)
        exact = {f"law.{key}": complex_step(
            lambda p: active_ramp_hold(p["k"], p["gamma"], c, t_ramp, r.t), law, key)
            for key in ("k", "gamma")}
    assert r.stats["sensitivity_method"] == "staggered"
    for name, d in exact.items():
        assert relative_error(r.sensitivities[name]["force"], d) < 1e-6, name


def test_the_method_is_chosen_or_asked_for_and_refused_where_it_does_not_apply():
    k, eta = 1.3, 2.1
    law = {"type": "maxwell", "k": k, "eta": eta}
    hold = {"strain": [[0.0, 0.3]], "end": 2.0}
    bar = sensitivity_run(law, hold, ["law.k"])
    assert bar.stats["sensitivity_method"] == "augmented"        # a bar: the dense LU
    asked = sensitivity_run(law, hold, ["law.k"], sensitivity_method="staggered")
    assert asked.stats["sensitivity_method"] == "staggered"
    # the two methods, each to 1e-6 of (3.38), agree with each other
    assert relative_error(asked.sensitivities["law.k"]["force"],
                          bar.sensitivities["law.k"]["force"]) < 2e-6
    scene = daetissue.scene_from_dict(bar_scene(law, hold, {"every": 0.1}))
    with pytest.raises(DaetissueError, match="^sensitivity_method 'staggered' needs the "
                       "sensitivities out of the error test"):
        daetissue.simulate(scene, sensitivities=["law.k"], sensitivity_error_test=True,
                           sensitivity_method="staggered")
    with pytest.raises(DaetissueError, match="^sensitivity_method 'exact': one of "
                       "'staggered', 'augmented'$"):
        daetissue.simulate(scene, sensitivities=["law.k"], sensitivity_method="exact")
    with pytest.raises(DaetissueError, match="^sensitivity_method applies to method "
                       "'ida' only"):
        daetissue.simulate(scene, method="theta", sensitivities=["law.k"],
                           sensitivity_method="augmented")


def test_the_staggered_formula_differentiates_and_interpolates_polynomials_exactly():
    from daetissue.solvers.staggered import derivative_weights, slope_weights, value_weights
    nodes = np.array([1.0, 0.7, 0.55, 0.2, 0.1, 0.03])       # uneven, the new one first
    for degree in range(nodes.size):
        assert derivative_weights(nodes) @ nodes**degree == pytest.approx(
            degree * 1.0**max(degree - 1, 0) if degree else 0.0, abs=1e-12)
        t = 0.83
        assert value_weights(nodes, t) @ nodes**degree == pytest.approx(t**degree, abs=1e-12)
        assert slope_weights(nodes, t) @ nodes**degree == pytest.approx(
            degree * t**max(degree - 1, 0) if degree else 0.0, abs=1e-12)
    assert value_weights(nodes, 0.55) == pytest.approx([0, 0, 1, 0, 0, 0], abs=1e-15)


# -- the contract -----------------------------------------------------------------------

def test_a_name_that_is_not_a_parameter_is_refused_listing_the_allowed():
    scene = daetissue.scene_from_dict(bar_scene({"type": "maxwell", "k": 1.0, "eta": 1.0},
                                                {"strain": [[0.0, 0.1]], "end": 1.0}))
    with pytest.raises(DaetissueError) as info:
        daetissue.simulate(scene, sensitivities=["law.gamma"])
    assert str(info.value) == (f"sensitivity 'law.gamma': not a parameter of the maxwell "
                               f"law of {scene.source} (allowed: law.k, law.eta, "
                               f"protocol.amplitude)")
    with pytest.raises(DaetissueError, match="applies to method 'ida' only"):
        daetissue.simulate(scene, method="theta", sensitivities=["law.k"],
                           sensitivity_error_test=True)
    with pytest.raises(DaetissueError, match="'law.k' is given twice"):
        daetissue.simulate(scene, sensitivities=["law.k", "law.k"])
    porous = daetissue.scene_from_dict(bar_scene(POROUS_BAR, {"strain": [[0.0, 0.1]],
                                                              "end": 1.0}))
    with pytest.raises(DaetissueError) as info:       # P = P0 at rest
        daetissue.simulate(porous, sensitivities=["law.k", "law.P0"])
    assert str(info.value) == ("sensitivity 'law.P0': the porous law's rest state "
                               "depends on it (the unknowns are offsets from that "
                               "state), not supported yet")


def test_cli_run_writes_sensitivities_csv(tmp_path, write_scene):
    from daetissue.apps.cli import main
    path = write_scene(bar_scene({"type": "maxwell", "k": 1.3, "eta": 2.1},
                                 {"strain": [[0.0, 0.3]], "end": 2.0}, {"every": 0.5}))
    out = tmp_path / "run"
    assert main(["run", str(path), "--out", str(out), "--quiet", "--sensitivity", "law.k",
                 "--sensitivity", "law.eta", "--rtol", "1e-10", "--atol", "1e-13"]) == 0
    lines = (out / "sensitivities.csv").read_text().splitlines()
    assert lines[0] == "t,d(force)/d(law.k),d(force)/d(law.eta)"
    table = np.loadtxt(out / "sensitivities.csv", delimiter=",", skiprows=1)
    t = table[:, 0]
    assert np.allclose(t, [0.0, 0.5, 1.0, 1.5, 2.0])
    decay = np.exp(-1.3 / 2.1 * t)
    assert np.allclose(table[:, 1], 0.3 * decay * (1 - 1.3 * t / 2.1), rtol=1e-7, atol=0)
    assert main(["run", str(path), "--out", str(out), "--quiet",
                 "--sensitivity", "law.c1"]) == 2


def test_tissue_sensitivities_out_of_the_error_test_are_idas_in_it():
    """The augmented DAE's block Newton corrector out of the error test (24 Dec,
    docs/sensitivities.md): a 4 x 4 porous grid, Fig. 4.7's stretch and 20 s of its
    oscillation, six parameters, through scikit-sundae's IDA.  Before the fix their
    corrections were whatever GMRES, whose norm sees y only, left: d(force)/d(c2_minus)
    2.7 and d(force)/dk 0.27 relative off, the run reporting success.  Reference:
    CasADi's IDAS with the sensitivities in its error test (exact Newton matrix, direct
    solve) at rtol 1e-9; the bound, 100 rtol, is the accuracy out of the error test
    (where their own error is not controlled), ten times what they reach here."""
    from conftest import FIG_4_7
    protocol = dict(FIG_4_7, end=24.0, oscillation=dict(FIG_4_7["oscillation"], end=24.0))
    scene = daetissue.scene_from_dict(grid_scene(POROUS_TISSUE, protocol,
                                                 output={"every": 0.125}))
    names = ["law.k", "law.gamma0", "law.c1", "law.c2_plus", "law.c2_minus", "law.c3"]
    rtol = 1e-6
    ref = daetissue.simulate(scene, sensitivities=names, engine="casadi",
                             sensitivity_error_test=True, rtol=1e-9, atol=1e-12,
                             keep_fields=False)
    r = daetissue.simulate(scene, sensitivities=names, engine="scikit-sundae",
                           rtol=rtol, atol=1e-9, keep_fields=False)
    assert r.success, r.message
    assert r.stats["sensitivity_method"] == "augmented"
    for name in names:
        got, want = r.sensitivities[name]["force"], ref.sensitivities[name]["force"]
        assert np.abs(got - want).max() < 100 * rtol * np.abs(want).max(), name


def test_a_discarded_sensitivity_correction_that_matters_is_refused():
    """GMRES returns zero where y's part of the correction is below its tolerance; the
    sentinel keeps it from doing so where the sensitivities' correction is above
    NEWTON_TOL, and should it happen all the same the run fails in one line."""
    from types import SimpleNamespace
    from daetissue.errors import SolverError
    from daetissue.solvers.sensitivity import NEWTON_TOL, SensitivityIDA
    fine = SimpleNamespace(_pending=(0.9 * NEWTON_TOL, 2.5))
    SensitivityIDA.check_discarded(fine, 3.0)
    assert fine._pending is None
    with pytest.raises(SolverError) as caught:
        SensitivityIDA.check_discarded(SimpleNamespace(_pending=(95.7, 3.905540003)), 4.0)
    assert str(caught.value).startswith(
        "the sensitivities' correction at t = 3.905540003 (IDAS's weighted norm 95.7) was "
        "discarded by GMRES, y being converged: use sensitivity_method 'staggered' or the "
        "error test")


def test_the_exact_newton_matrix_through_gmres_out_of_the_error_test_is_refused():
    from daetissue.solvers.sensitivity import SensitivityIDA
    protocol = {"strain": [[0.0, 0.0], [1.0, 0.05]], "end": 1.0}
    system = System(daetissue.scene_from_dict(grid_scene(POROUS_TISSUE, protocol, 3, 3)))
    with pytest.raises(DaetissueError) as caught:
        SensitivityIDA(system, None, ["law.k"], newton="exact")   # refused before IDA
    assert str(caught.value) == (
        "newton 'exact' out of the error test needs IDA's dense LU (n (P + 1) <= 16): "
        "GMRES's norm does not see the sensitivities; use newton 'block' or the error test")
