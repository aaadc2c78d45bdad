"""The rheology set of the thesis (Ch. 3 and 5), each law against its closed form.

One bar of unit length with both ends prescribed unless said otherwise: the force is
the stress.  Maxwell (3.1)-(3.23), generalized models (5.4)-(5.7), contractility (5.8)
and quadratic elasticity (5.9), the theta-update (3.3), the two-element bar with an
internal node (3.4)-(3.22), and the active/Maxwell comparison of 3.5.3.
"""

from functools import lru_cache
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.special import erfinv

import daetissue
from daetissue import SceneError
from daetissue.analysis.moduli import harmonic_moduli

import reference
from conftest import bar_scene, toml_text

MODELS = Path(__file__).resolve().parent.parent / "models"
ACTIVE_FIT = (0.27, 0.97, 0.73, 0.98, 0.08)     # (k_spring, kA, kB, gammaA, gammaB) 5.3.2
MAXWELL_FIT = (0.29, 0.69, 0.78, 6.91, 0.76)    # (k_spring, kA, kB, etaA, etaB)    5.3.2


def run(law, protocol, every, method="ida", length=1.0, solver=None, **options):
    scene = daetissue.scene_from_dict(bar_scene(law, protocol, {"every": every},
                                                solver=solver, length=length))
    if method == "ida":
        options = {"rtol": 1e-10, "atol": 1e-13, **options}
    result = daetissue.simulate(scene, method=method, **options)
    assert result.success, result.message
    return result


def generalized(k_spring, *branches):
    return {"type": "generalized", "k_spring": k_spring, "branch": list(branches)}


def active_fit():
    k_spring, kA, kB, gA, gB = ACTIVE_FIT
    return generalized(k_spring, {"type": "active", "k": kA, "gamma": gA},
                       {"type": "active", "k": kB, "gamma": gB})


def maxwell_fit():
    k_spring, kA, kB, etaA, etaB = MAXWELL_FIT
    return generalized(k_spring, {"type": "maxwell", "k": kA, "eta": etaA},
                       {"type": "maxwell", "k": kB, "eta": etaB})


# -- closed forms (stress; L0 = 1 unless said) -------------------------------------------

def maxwell_hold(k, eta, eps0, t):
    """(3.38), (5.3): a Maxwell bar after a step strain eps0 at t = 0."""
    return eps0 * k * np.exp(-k / eta * t)


def active_hold(k, gamma, eps0, t):
    """(3.37), (5.2): an active bar after a step to l = L1 = 1 + eps0 at t = 0."""
    decay = eps0 * np.exp(-gamma * t)           # (L1 - L0) exp(-gamma t), L0 = 1
    return k * decay / (1 + eps0 - decay)


def branch_hold(branch, eps0, t):
    if branch["type"] == "maxwell":
        return maxwell_hold(branch["k"], branch["eta"], eps0, t)
    return active_hold(branch["k"], branch["gamma"], eps0, t)


def maxwell_incremental(k, eta, a, t):
    """(5.6): a Maxwell bar under the strain a t (from rest)."""
    return a * eta * (1 - np.exp(-k / eta * t))


def active_incremental(k, gamma, a, t):
    """(5.7) with l = L0 (1 + a t): the stress does not depend on L0 (l0 -> 1, a -> a)."""
    l = 1 + a * t
    return k * (l / (l + a / gamma * (np.exp(-gamma * t) - 1)) - 1)


# -- Maxwell: hold (3.38) and moduli (Table 3.1) --------------------------------------------

def test_linear_maxwell_hold_matches_3_38():
    k, eta, eps0 = 1.3, 2.1, 0.3
    r = run({"type": "maxwell", "k": k, "eta": eta}, {"strain": [[0.0, eps0]], "end": 10.0},
            0.05)
    # IDA at rtol 1e-10: measured 4.7e-10 k eps0
    assert np.abs(r.force - maxwell_hold(k, eta, eps0, r.t)).max() < 2e-9 * k * eps0
    # the viscous strain takes what the spring gives up: ev = eps0 (1 - exp(-k t/eta))
    ev = eps0 * (1 - np.exp(-k / eta * r.t))
    assert np.abs(r.states["ev"][:, 0] - ev).max() < 2e-9 * eps0
    assert np.allclose(r.fields["viscous_strain"][:, 0], r.states["ev"][:, 0], rtol=0,
                       atol=1e-15)
    assert np.allclose(r.fields["effective_stiffness"], k, rtol=1e-14)
    assert np.allclose(r.fields["effective_viscosity"], eta, rtol=1e-14)


def test_maxwell_moduli_from_a_small_oscillation_are_table_3_1():
    k, eta, f, eps0 = 1.0, 0.2, 0.75, 0.01
    omega = 2 * math.pi * f
    r = run({"type": "maxwell", "k": k, "eta": eta},
            {"strain": [[0.0, 0.0]], "end": 12.0,
             "oscillation": {"amplitude": eps0, "frequency": f, "start": 0.0, "end": 12.0}},
            0.01)
    # the transient exp(-k t/eta) = exp(-5 t) is below 1e-8 after 4 s: 6 whole cycles
    G1, G2, delta, amp = harmonic_moduli(r.t, r.strain, r.force, f, 4.0, 12.0, t0=0.0)
    den = k**2 + eta**2 * omega**2
    assert amp == pytest.approx(eps0, rel=1e-15)
    assert G1 == pytest.approx(k * eta**2 * omega**2 / den, rel=5e-10)
    assert G2 == pytest.approx(k**2 * eta * omega / den, rel=5e-9)
    assert math.tan(delta) == pytest.approx(k / (eta * omega), rel=5e-9)


# -- the theta-scheme on linear Maxwell is the update (3.3) ---------------------------------

def update_3_3(strain, h, k, eta, theta):
    """sigma_{n+1} = (1 + k theta h/eta)^-1 (k d eps + (1 + k h (theta - 1)/eta) sigma_n)."""
    sigma = np.zeros(len(strain))
    for n in range(len(strain) - 1):
        sigma[n + 1] = ((k * (strain[n + 1] - strain[n])
                         + (1 + k * h[n] * (theta - 1) / eta) * sigma[n])
                        / (1 + k * theta * h[n] / eta))
    return sigma


@pytest.mark.parametrize("theta", [0.0, 0.5, 1.0])
def test_theta_scheme_on_linear_maxwell_is_the_update_3_3(theta):
    k, eta, dt = 1.0, 0.5, 0.05
    protocol = {"strain": [[0.0, 0.0], [1.0, 0.02], [3.0, 0.02], [4.0, -0.01]], "end": 6.0,
                "oscillation": {"amplitude": 0.004, "frequency": 0.75, "start": 0.0,
                                "end": 6.0}}
    r = run({"type": "maxwell", "k": k, "eta": eta}, protocol, dt, method="theta", dt=dt,
            theta=theta)
    h = np.diff(r.t)                      # output at every step: these are the steps
    assert r.steps == len(h) and np.allclose(h, dt, rtol=1e-9)
    sigma = update_3_3(r.strain, h, k, eta, theta)
    scale = np.abs(sigma).max()
    assert np.abs(r.force - sigma).max() < 5e-14 * scale
    # the comparison discriminates: another theta gives another sequence
    other = update_3_3(r.strain, h, k, eta, 1.0 - theta if theta != 0.5 else 1.0)
    assert np.abs(other - sigma).max() > 1e-3 * scale


# -- generalized models: step (5.4)-(5.5), branch by branch ----------------------------------

STEP_MODELS = {
    "two-branch active (Fig. 5.3a)": generalized(
        0.27, {"type": "active", "k": 0.97, "gamma": 0.98}),
    "two-branch Maxwell (Fig. 5.3b)": generalized(
        0.29, {"type": "maxwell", "k": 0.78, "eta": 0.76}),
    "three-branch active (Fig. 5.6a)": active_fit(),
    "three-branch Maxwell (Fig. 5.6b)": maxwell_fit(),
    "active and Maxwell branches": generalized(
        0.1, {"type": "maxwell", "k": 0.69, "eta": 6.91},
        {"type": "active", "k": 0.73, "gamma": 0.08},
        {"type": "maxwell", "k": 0.5, "eta": 2.0}),
}


@pytest.mark.parametrize("name", list(STEP_MODELS))
def test_generalized_step_is_the_sum_of_5_4_and_5_5(name):
    law, eps0 = STEP_MODELS[name], 0.3
    r = run(law, {"strain": [[0.0, eps0]], "end": 150.0}, 0.5)
    # the system holds exactly the states of the branches present
    assert list(r.states) == [f"{i}_{'ev' if b['type'] == 'maxwell' else 'L'}"
                              for i, b in enumerate(law["branch"])]
    total = law["k_spring"] * eps0
    for i, branch in enumerate(law["branch"]):
        exact = branch_hold(branch, eps0, r.t)
        # IDA at rtol 1e-10: measured <= 2.2e-10 k (branch) and 3.4e-10 (total)
        assert np.abs(r.fields[f"{i}_tension"][:, 0] - exact).max() < 2e-9 * branch["k"]
        total = total + exact
    assert np.abs(r.force - total).max() < 2e-9 * total[0]
    assert r.force[-1] < 0.5 * r.force[0]          # and it did relax
    # the bar's tangent L0 dN/dl: k of a Maxwell branch, k L0/L of an active one
    stiffness = law["k_spring"] + sum(
        b["k"] if b["type"] == "maxwell" else b["k"] / r.states[f"{i}_L"][:, 0]
        for i, b in enumerate(law["branch"]))
    assert np.abs(r.fields["effective_stiffness"][:, 0] - stiffness).max() < 2e-15


def maxwell_ramp_hold(k, eta, c, t_ramp, t):
    """Strain c t up to t_ramp, then held: (5.6) on the ramp, (3.38) from its end."""
    tau = eta / k
    on_ramp = maxwell_incremental(k, eta, c, np.minimum(t, t_ramp))
    return on_ramp * np.exp(-np.maximum(t - t_ramp, 0) / tau)


def active_ramp_hold(k, gamma, c, t_ramp, t):
    """l = 1 + c t up to t_ramp, then held: (3.36), then (3.37) from the L it left."""
    s = np.minimum(t, t_ramp)
    L = 1 + c * s - c / gamma * (1 - np.exp(-gamma * s))
    l = 1 + c * s
    L = l - (l - L) * np.exp(-gamma * np.maximum(t - t_ramp, 0))
    return k * (l - L) / L


@pytest.mark.parametrize("scene_file", ["relaxation_three_branch_active.toml",
                                        "relaxation_three_branch_maxwell.toml"])
def test_relaxation_scenes_of_5_3_2_follow_the_closed_forms(scene_file):
    """The model files: 30% at 30%/s, hold 150 s; each branch by its closed form."""
    scene = daetissue.load_scene(MODELS / scene_file)
    r = daetissue.simulate(scene, rtol=1e-10, atol=1e-13)
    assert r.success, r.message
    law = scene.raw["law"]
    c, t_ramp = 0.3, 1.0
    assert np.allclose(r.strain, 0.3 * np.minimum(r.t, 1.0), rtol=0, atol=1e-15)
    total = law["k_spring"] * r.strain
    for b in law["branch"]:
        if b["type"] == "maxwell":
            total = total + maxwell_ramp_hold(b["k"], b["eta"], c, t_ramp, r.t)
        else:
            total = total + active_ramp_hold(b["k"], b["gamma"], c, t_ramp, r.t)
    assert r.t[-1] == 151.0
    assert np.abs(r.force - total).max() < 1e-9 * total.max()


# -- incremental strain (5.6)-(5.7), contractility (5.8), quadratic elasticity (5.9) -------

def test_incremental_strain_of_one_maxwell_and_one_active_bar_is_5_6_and_5_7():
    a, T = 0.1, 10.0                                   # to 100% strain at 10%/s
    protocol = {"strain": [[0.0, 0.0], [T, a * T]], "end": T}
    m = run({"type": "maxwell", "k": 0.78, "eta": 0.76}, protocol, 0.1)
    assert np.abs(m.force - maxwell_incremental(0.78, 0.76, a, m.t)).max() < 5e-10
    # an active bar of length 1.5: l = L0 (1 + a t), the stress is (5.7) with l0 -> 1
    s = run({"type": "active", "k": 0.97, "gamma": 0.98}, protocol, 0.1, length=1.5)
    assert np.abs(s.fields["length"][:, 0] - 1.5 * (1 + a * s.t)).max() < 2e-15
    assert np.abs(s.force - active_incremental(0.97, 0.98, a, s.t)).max() < 5e-10


@pytest.mark.parametrize("fit", ["active", "maxwell"])
def test_incremental_strain_of_the_three_branch_fits_is_the_sum_of_5_6_5_7(fit):
    a, T = 0.1, 10.0
    law = active_fit() if fit == "active" else maxwell_fit()
    r = run(law, {"strain": [[0.0, 0.0], [T, a * T]], "end": T}, 0.1)
    total = law["k_spring"] * a * r.t
    for b in law["branch"]:
        total = total + (maxwell_incremental(b["k"], b["eta"], a, r.t)
                         if b["type"] == "maxwell" else
                         active_incremental(b["k"], b["gamma"], a, r.t))
    assert np.abs(r.force - total).max() < 1e-9 * total.max()


def contractile_resting_length(gamma, ec, a, t):
    """L(t), L0 = 1, of Ldot = gamma L (ee - ec) = gamma (l - (1 + ec) L), l = 1 + a t.

    A linear ODE with rate b = gamma (1 + ec); at ec = 0 it is (3.36), hence (5.7)."""
    b = gamma * (1 + ec)
    decay = np.exp(-b * t)
    return decay + gamma / b * (1 - decay) + gamma * a * (t / b - (1 - decay) / b**2)


@pytest.mark.parametrize("a", [0.1, -0.03], ids=["stretch", "compression"])
@pytest.mark.parametrize("elasticity", ["linear", "quadratic"])
@pytest.mark.parametrize("ec", [0.0, 0.1, -0.05])
def test_contractility_and_quadratic_elasticity_under_incremental_strain(ec, elasticity, a):
    """Strain a t for 10 s: to 100%, or to -30% (a quadratic bar pushes when ee < 0)."""
    k, gamma, T = 0.97, 0.98, 10.0
    r = run({"type": "active", "k": k, "gamma": gamma, "ec": ec, "elasticity": elasticity},
            {"strain": [[0.0, 0.0], [T, a * T]], "end": T}, 0.1)
    L = contractile_resting_length(gamma, ec, a, r.t)
    ee = (1 + a * r.t - L) / L
    sigma = k * ee * (np.abs(ee) if elasticity == "quadratic" else 1.0)
    assert np.abs(r.states["L"][:, 0] - L).max() < 1e-9           # measured 1.1e-10
    assert np.abs(r.force - sigma).max() < 5e-10
    if ec == 0.0 and elasticity == "linear":
        assert np.abs(sigma - active_incremental(k, gamma, a, r.t)).max() < 2e-15
    stiffness = k * (2 * np.abs(ee) if elasticity == "quadratic" else 1.0)
    assert np.abs(r.fields["effective_stiffness"][:, 0] - stiffness).max() < 1e-9
    if a < 0 and ec <= 0:
        assert r.force[-1] < -1e-3 * k              # compressed, it pushes


def test_contractile_bar_held_at_rest_reaches_the_homeostatic_tension():
    """(5.8) at l = L0: L -> L0/(1 + ec) at the rate gamma (1 + ec); N -> k ec."""
    k, gamma, ec = 0.97, 0.98, 0.1
    r = run({"type": "active", "k": k, "gamma": gamma, "ec": ec},
            {"strain": [[0.0, 0.0]], "end": 20.0}, 0.1)
    L = contractile_resting_length(gamma, ec, 0.0, r.t)
    assert np.abs(r.force - k * (1 - L) / L).max() < 5e-10
    assert r.force[-1] == pytest.approx(k * ec, rel=2e-9)   # exp(-21.6) = 4e-10 left


# -- the exponential Maxwell bar of 3.5.1 -----------------------------------------------

FIG_3_5 = {"strain": [[0.0, 0.0], [1.0, 0.1], [2.0, 0.0]], "end": 6.0}


@lru_cache(maxsize=None)       # (4, 30) serves Fig. 3.5b and Fig. 3.6: one run, one check
def exponential_maxwell(eta0, alpha, beta=None):
    law = {"type": "maxwell", "k": 1.0, "eta": eta0, "alpha": alpha}
    if beta is not None:
        law["beta"] = beta
    r = run(law, FIG_3_5, 0.01)
    # the viscous strain against the independent solution of (3.19)-(3.23),
    # eta0 exp(-beta ev^2) evdot = k0 ee exp(-alpha ee^2), ee = eps(t) - ev (Radau)
    strain, breaks = reference.piecewise_linear(FIG_3_5["strain"])
    bar = reference.Network([[0.0, 0.0], [1.0, 0.0]], [[0, 1]], [0], [1], [1.0, 0.0], 1.0,
                            reference.law(law), strain)
    force, states = bar.solve(r.t, breaks)
    assert np.abs(r.states["ev"][:, 0] - states[:, 0, 0]).max() < 5e-9 * states.max()
    assert np.abs(r.force - force).max() < 5e-9 * np.abs(force).max()   # measured 1.8e-9
    return r


def test_exponential_elasticity_softens_more_as_alpha_grows():
    """(3.19), Fig. 3.5b: min over time of k0 exp(-alpha ee^2)(1 - 2 alpha ee^2)."""
    lowest = []
    for alpha in (1.0, 10.0, 20.0, 30.0):
        r = exponential_maxwell(4.0, alpha)
        ee = r.fields["elastic_strain"][:, 0]
        stiffness = r.fields["effective_stiffness"][:, 0]
        assert np.abs(stiffness - np.exp(-alpha * ee**2) * (1 - 2 * alpha * ee**2)).max() \
            < 2e-15
        assert np.abs(r.force - ee * np.exp(-alpha * ee**2)).max() < 1e-16
        lowest.append(stiffness.min())
    # Fig. 3.5b: the deeper the softening, the larger alpha (the dynamics are checked
    # against the reference above; this is the figure's statement)
    assert np.all(np.diff(lowest) < 0), lowest


def test_exponential_viscosity_of_fig_3_6():
    """(3.23), Fig. 3.6 (alpha = 30): beta = 100 against beta = 0.

    With the stated eta0 = 4 the viscous strain stays small during the 2 s stretch:
    evdot = sigma/(eta0 exp(-beta ev^2)) with sigma <= sigma_max = k0/sqrt(2 e alpha), the
    peak of (3.19), so int_0^ev exp(-beta e^2) de <= (2 s) sigma_max/eta0 bounds ev, and
    the viscosity cannot fall by 50%.  With eta0/k0 = 1/4 (the relaxation within about one
    time unit that the text describes) it falls by more than 50% while the effective
    stiffness moves by less than 5%: the thesis's statements.
    """
    alpha, beta = 30.0, 100.0
    for eta0 in (4.0, 0.25):
        plain, soft = exponential_maxwell(eta0, alpha), exponential_maxwell(eta0, alpha, beta)
        viscosity = soft.fields["effective_viscosity"][:, 0]
        ev = soft.states["ev"][:, 0]
        assert np.abs(viscosity - eta0 * np.exp(-beta * ev**2)).max() < 1e-15 * eta0
        assert np.all(plain.fields["effective_viscosity"] == eta0)
        drop = viscosity.min() / eta0
        change = np.abs(soft.fields["effective_stiffness"]
                        - plain.fields["effective_stiffness"]).max()     # k0 = 1
        if eta0 == 4.0:
            integral = 2.0 / math.sqrt(2 * math.e * alpha) / eta0
            ev_bound = erfinv(integral * 2 * math.sqrt(beta / math.pi)) / math.sqrt(beta)
            assert ev.max() < ev_bound                              # 0.018 < 0.041
            assert drop > math.exp(-beta * ev_bound**2) > 0.5       # 0.967 > 0.842
        else:
            assert drop < 0.5                                       # measured 0.445
            assert change < 0.05                                    # measured 0.032


# -- the two-element bar with an internal node (3.4)-(3.22) --------------------------------

def two_element_bar(t, strain, k, eta, theta, alpha=0.0, beta=0.0, lam0=0.5):
    """Stress and viscous strain of the thesis's two-element Maxwell bar, theta-scheme.

    Nodes x1 fixed, x2 prescribed, x3 = x1 + lambda (x2 - x1) (3.4), on an oblique axis;
    elastic element 1-3, viscous element 3-2, strains (3.5) on L0.  Each step solves the
    lambda equation (x2 - x1).(g3e + g3v) = 0 by Newton: g3e from (3.17)/(3.19) at n+1,
    g3v at n+1 from (3.22) with g^{v,n+theta} of (3.21)/(3.23).  (3.22) divides by theta:
    the equation is used multiplied by theta, and at theta = 0 the viscous force at n+1
    is the one that balances node 3.
    """
    L0 = 1.0
    n = np.array([math.cos(0.7), math.sin(0.7)])
    x1 = np.array([0.3, -0.2])
    L0e, L0v = lam0 * L0, (1 - lam0) * L0
    sigma_e = lambda ee: k * ee * math.exp(-alpha * ee**2)
    viscosity = lambda ev: eta * math.exp(-beta * ev**2)

    def parts(lam, x2):
        x3 = x1 + lam * (x2 - x1)
        le, lv = np.linalg.norm(x3 - x1), np.linalg.norm(x2 - x3)
        return x3, (le - L0e) / L0, (lv - L0v) / L0, (x3 - x1) / le, (x3 - x2) / lv

    lam, x2 = lam0, x1 + L0 * (1 + strain[0]) * n
    _, ee, ev, _, e3v = parts(lam, x2)
    g3v = np.zeros(2)                        # at rest
    stress, viscous = [sigma_e(ee)], [ev]
    for step in range(len(t) - 1):
        h = t[step + 1] - t[step]
        x2_new = x1 + L0 * (1 + strain[step + 1]) * n
        ev_n, e3v_n = ev, e3v

        def residual(lam):
            _, ee, ev, e3e, e3v = parts(lam, x2_new)
            g3e = sigma_e(ee) * e3e
            ev_theta = (1 - theta) * ev_n + theta * ev
            g_theta = (viscosity(ev_theta) * (ev - ev_n) / h
                       * ((1 - theta) * e3v_n + theta * e3v))           # (3.21), (3.23)
            theta_g3v = (theta - 1) * g3v + g_theta                       # theta x (3.22)
            return (x2_new - x1) @ (theta * g3e + theta_g3v), g3e, theta_g3v

        for _ in range(30):
            f = residual(lam)[0]
            d = 1e-7
            slope = (residual(lam + d)[0] - residual(lam - d)[0]) / (2 * d)
            step_lam = -f / slope
            lam += step_lam
            if abs(step_lam) < 1e-15:
                break
        _, g3e, theta_g3v = residual(lam)
        g3v = theta_g3v / theta if theta > 0 else -g3e
        x2 = x2_new
        _, ee, ev, _, e3v = parts(lam, x2)
        stress.append(sigma_e(ee))
        viscous.append(ev)
    return np.array(stress), np.array(viscous)


TWO_ELEMENT = {"strain": [[0.0, 0.0], [1.0, 0.1], [3.0, 0.1], [4.0, 0.0]], "end": 6.0}


@pytest.mark.parametrize("theta", [0.0, 0.5, 1.0])
@pytest.mark.parametrize("law", [{}, {"beta": 100.0}, {"alpha": 30.0}],
                         ids=["linear", "exponential viscosity", "exponential elasticity"])
def test_two_element_bar_gives_the_stresses_of_the_ev_state(theta, law):
    # Newton to round-off: at the default newton_tol 1e-10 the nonlinear laws differ by
    # up to 5e-11 of the stress, the Newton stop, not the formulation
    k, eta, dt, solver = 1.0, 0.25, 0.05, {"newton_tol": 1e-14}
    r = run({"type": "maxwell", "k": k, "eta": eta, **law}, TWO_ELEMENT, dt,
            method="theta", solver=solver, dt=dt, theta=theta)
    stress, ev = two_element_bar(r.t, r.strain, k, eta, theta, lam0=0.3, **law)
    scale = np.abs(stress).max()
    if "alpha" in law and theta == 0.5:
        # the two-element scheme averages the elastic stresses, (1-theta) sigma_e(ee_n) +
        # theta sigma_e(ee_n+1); the ev law evaluates sigma_e at (1-theta) ee_n +
        # theta ee_n+1.  Equal for linear sigma_e or theta in {0, 1}; otherwise they
        # differ by O(dt^2): halving dt divides the difference by 4.
        error = np.abs(r.force - stress).max() / scale
        half = run({"type": "maxwell", "k": k, "eta": eta, **law}, TWO_ELEMENT, dt / 2,
                   method="theta", solver=solver, dt=dt / 2, theta=theta)
        stress_half, _ = two_element_bar(half.t, half.strain, k, eta, theta, lam0=0.3,
                                         **law)
        error_half = np.abs(half.force - stress_half).max() / scale
        assert error < 1e-3 and 3.8 < error / error_half < 4.2
        return
    assert np.abs(r.force - stress).max() < 1e-13 * scale
    assert np.abs(r.states["ev"][:, 0] - ev).max() < 5e-14 * np.abs(ev).max()
    # lambda_0, the initial split of the bar, does not matter (thesis 3.2.3)
    assert np.abs(two_element_bar(r.t, r.strain, k, eta, theta, lam0=0.5, **law)[0]
                  - stress).max() < 1e-13 * scale


# -- active against Maxwell with gamma = k/eta (3.5.3) ------------------------------------

def test_active_and_maxwell_relaxations_differ_by_the_analytic_difference():
    """(3.37) - (3.38) with gamma = k/eta: k eps0 x [1 - 1/(1 + eps0 (1 - x))], x = e^-gt,
    at most k eps0^2/4: the two relaxations approach each other as eps0 -> 0."""
    k, eta = 1.3, 2.6
    gamma = k / eta
    largest = {}
    for eps0 in (0.01, 0.3):
        protocol = {"strain": [[0.0, eps0]], "end": 12.0}
        maxwell = run({"type": "maxwell", "k": k, "eta": eta}, protocol, 0.05)
        active = run({"type": "active", "k": k, "gamma": gamma}, protocol, 0.05)
        x = np.exp(-gamma * maxwell.t)
        difference = k * eps0 * x * (1 - 1 / (1 + eps0 * (1 - x)))
        simulated = maxwell.force - active.force
        assert np.abs(simulated - difference).max() < 2e-9 * k * eps0   # measured 4.4e-10
        assert difference.max() > 0.2 * k * eps0**2      # about k eps0^2/4
        largest[eps0] = simulated.max() / (k * eps0)
    assert largest[0.01] < 0.01 / 4 < largest[0.3] / 10


# -- refusals ----------------------------------------------------------------------------

PROTOCOL = {"strain": [[0.0, 0.0], [1.0, 0.3]], "end": 5.0}


def refuse(write_scene, data, expected, branches=()):
    """The scene is refused with exactly 'path: expected'."""
    text = toml_text(data)
    for b in branches:
        text += "\n[[law.branch]]\n" + toml_text(b)
    path = write_scene(text)
    with pytest.raises(SceneError) as info:
        daetissue.load_scene(path)
    assert str(info.value) == f"{path}: {expected}"


def test_branch_of_unknown_type(write_scene):
    data = bar_scene({"type": "generalized", "k_spring": 0.3}, PROTOCOL)
    refuse(write_scene, data, "law.branch[1].type: = 'kelvin': a branch must be one of "
                              "active, maxwell, porous, elastic",
           [{"type": "active", "k": 1.0, "gamma": 1.0}, {"type": "kelvin", "k": 1.0}])
    refuse(write_scene, data, "law.branch[0].type: = 'generalized': a branch must be one "
                              "of active, maxwell, porous, elastic",
           [{"type": "generalized", "k_spring": 1.0}])
    refuse(write_scene, data, "law.branch[0].type: missing (one of active, maxwell, "
                              "porous, elastic)", [{"k": 1.0, "eta": 1.0}])


def test_generalized_law_with_no_branch_and_no_spring(write_scene):
    expected = ("law: a generalized law needs a spring (k_spring > 0) or at least one "
                "[[law.branch]]")
    refuse(write_scene, bar_scene({"type": "generalized"}, PROTOCOL), expected)
    refuse(write_scene, bar_scene({"type": "generalized", "k_spring": 0.0}, PROTOCOL),
           expected)


@pytest.mark.parametrize("key, value, problem", [
    ("alpha", -1.0, "= -1: must be >= 0 (negative rates and parameters are not physical)"),
    ("beta", -100.0, "= -100: must be >= 0 (negative rates and parameters are not "
                     "physical)"),
    ("eta", -4.0, "= -4: must be > 0"),
    ("eta", 0.0, "= 0: must be > 0"),
])
def test_negative_maxwell_parameters(write_scene, key, value, problem):
    law = {"type": "maxwell", "k": 1.0, "eta": 4.0, key: value}
    refuse(write_scene, bar_scene(law, PROTOCOL), f"law.{key}: {problem}")
    # the same rule inside a branch, named by its branch
    refuse(write_scene, bar_scene({"type": "generalized", "k_spring": 0.3}, PROTOCOL),
           f"law.branch[0].{key}: {problem}", [law])


def test_parameters_of_another_law(write_scene):
    refuse(write_scene, bar_scene({"type": "maxwell", "k": 1.0, "eta": 4.0, "gamma": 1.0},
                                  PROTOCOL),
           "law.gamma: not a parameter of the maxwell law (it belongs to the active law)")
    refuse(write_scene, bar_scene({"type": "active", "k": 1.0, "gamma": 1.0, "alpha": 3.0},
                                  PROTOCOL),
           "law.alpha: not a parameter of the active law (it belongs to the maxwell law)")
    refuse(write_scene, bar_scene({"type": "maxwell", "k": 1.0, "eta": 4.0, "ec": 0.1},
                                  PROTOCOL),
           "law.ec: not a parameter of the maxwell law (it belongs to the active law)")
    refuse(write_scene, bar_scene({"type": "generalized", "k_spring": 0.3}, PROTOCOL),
           "law.branch[0].eta: not a parameter of the active law (it belongs to the "
           "maxwell law)", [{"type": "active", "k": 1.0, "gamma": 1.0, "eta": 2.0}])
    refuse(write_scene, bar_scene({"type": "generalized", "k_spring": 0.3, "k": 1.0},
                                  PROTOCOL),
           "law.k: not a parameter of the generalized law (it takes k_spring and "
           "[[law.branch]] tables: put k in a branch)")
    refuse(write_scene, bar_scene({"type": "active", "k": 1.0, "gamma": 1.0,
                                   "elasticity": "cubic"}, PROTOCOL),
           "law.elasticity: = 'cubic': must be one of 'linear', 'quadratic'")
