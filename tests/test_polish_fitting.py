"""The pieces of ``fit`` on their own: the finite-difference Jacobian against exact
derivatives, the uncertainty against the closed form of a straight-line fit, the
moduli options, and the fit picture read back from its artists."""

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

import daetissue
from daetissue.apps.fitting import (FitError, fd_jacobian, fit_figure, moduli_options,
                                    uncertainty)

from conftest import bar_scene

ROOT = Path(__file__).resolve().parents[1]


def f(x):
    return np.array([x[0] ** 2, np.sin(x[1]), x[0] * x[1]])


def exact(x):
    return np.array([[2 * x[0], 0.0], [0.0, np.cos(x[1])], [x[1], x[0]]])


def test_fd_jacobian_matches_the_derivatives_to_the_order_of_the_scheme():
    x = np.array([0.7, 0.3])
    for h in (1e-3, 1e-4):
        steps = np.full(2, h)
        forward, failed = fd_jacobian(f, x, f(x), steps)
        central, _ = fd_jacobian(f, x, f(x), steps, central=True)
        assert failed == []
        # forward: error h f''/2 (f'' <= 2 here); central: h^2 f'''/6 (|f'''| <= 1)
        assert np.abs(forward - exact(x)).max() <= 1.0 * h * (1 + 1e-6)
        assert np.abs(central - exact(x)).max() <= h**2 / 6 * (1 + 1e-3)


def test_fd_jacobian_steps_inside_the_bounds_and_around_failures():
    x = np.array([1.0, 0.5])
    calls = []

    def recording(z):
        calls.append(z.copy())
        return f(z)

    J, _ = fd_jacobian(recording, x, f(x), np.full(2, 1e-6), lo=np.zeros(2),
                       hi=np.array([1.0, 10.0]))
    assert calls[0][0] == pytest.approx(1.0 - 1e-6)     # at the upper bound: a step down
    assert all(np.all(c <= [1.0, 10.0]) for c in calls)
    assert np.allclose(J, exact(x), atol=1e-5)
    # runs up from x fail: the step goes down; both sides failing is reported
    up_fails = lambda z: None if np.any(z > x) else f(z)
    J, failed = fd_jacobian(up_fails, x, f(x), np.full(2, 1e-6))
    assert failed == [] and np.allclose(J, exact(x), atol=1e-5)
    J, failed = fd_jacobian(lambda z: None if z[1] != x[1] else f(z), x, f(x),
                            np.full(2, 1e-6))
    assert failed == [1] and np.all(np.isnan(J[:, 1])) and np.all(np.isfinite(J[:, 0]))


def test_uncertainty_of_a_straight_line_is_the_textbook_one():
    t = np.arange(10.0)
    y = 2.0 + 0.5 * t + np.array([0.1, -0.2, 0.05, 0.0, 0.15, -0.1, 0.2, -0.05, 0.0, -0.1])
    J = np.column_stack([np.ones_like(t), t])
    beta = np.linalg.lstsq(J, y, rcond=None)[0]
    r = J @ beta - y
    cov, stderr, half, notes = uncertainty(J, r)
    s2 = (r @ r) / (10 - 2)
    assert np.allclose(cov, s2 * np.linalg.inv(J.T @ J), rtol=1e-12)
    # slope standard error s / sqrt(sum (t - mean)^2); Student's t(0.975, 8) = 2.306004
    assert stderr[1] == pytest.approx(np.sqrt(s2 / np.sum((t - t.mean()) ** 2)), rel=1e-12)
    assert half / stderr == pytest.approx(2.306004, rel=1e-6)
    assert notes == []
    cov, stderr, half, notes = uncertainty(np.column_stack([t, 2 * t]), r)
    assert np.all(np.isinf(cov))
    assert notes == ["the Jacobian has rank 1 < 2: the parameters are not all "
                     "identifiable from these data; no confidence intervals"]


def test_moduli_options_defaults_and_refusals():
    scene = daetissue.load_scene(ROOT / "models" / "fluidisation_single_bar.toml")
    freq, opts = moduli_options(scene)
    assert freq == 0.75
    assert opts == {"window_cycles": 4.0, "step_cycles": 1.0, "start": 4.0, "end": 1004.0,
                    "drift": 2}
    assert moduli_options(scene, {"drift": 1.0})[1]["drift"] == 1
    for bad, message in (({"width": 2}, "moduli option 'width': unknown (allowed: "
                                        "window_cycles, step_cycles, start, end, drift)"),
                         ({"drift": 1.5}, "moduli option drift = 1.5: must be an integer "
                                          ">= 0"),
                         ({"window_cycles": 0}, "moduli option window_cycles = 0: must be "
                                                "> 0")):
        with pytest.raises(FitError) as err:
            moduli_options(scene, bad)
        assert str(err.value) == message
    plain = daetissue.scene_from_dict(bar_scene({"type": "elastic", "k": 1.0},
                                                {"strain": [[0.0, 0.0], [1.0, 0.1]]}))
    with pytest.raises(FitError, match="moduli data need an oscillation"):
        moduli_options(plain)


def test_fit_figure_draws_data_fit_and_residuals():
    t = np.linspace(0, 1, 5)
    data, model = np.array([0.0, 1.0, 2.0, 2.5, 3.0]), np.array([0.1, 0.9, 2.0, 2.6, 2.9])
    curve = {"t": t, "force": {"data": data, "model": model, "residual": model - data}}
    result = SimpleNamespace(curves=[curve], names=("k",), parameters={"k": 1.5})
    fig = fit_figure(result)
    top, bottom = fig.axes
    lines = {l.get_label(): l for l in top.lines}
    assert np.array_equal(lines["data"].get_ydata(), data)
    assert np.array_equal(lines["fit"].get_ydata(), model)
    assert np.array_equal(bottom.lines[0].get_ydata(), model - data)
    assert fig._suptitle.get_text() == "k = 1.5"


def test_no_pyplot_state_in_the_package():
    for path in (ROOT / "daetissue").rglob("*.py"):
        text = path.read_text()
        assert "matplotlib.use(" not in text and "import matplotlib.pyplot" not in text, path
