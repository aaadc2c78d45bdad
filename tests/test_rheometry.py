"""Oscillatory rheometry: moduli from the signals and from the linearised DAE."""

import math

import numpy as np
import pytest

import daetissue
from daetissue.dae.system import System
from daetissue.apps.cli import main
from daetissue.analysis.moduli import moduli_series
from daetissue.analysis.linear_probe import LinearProbe, rest_modulus
from daetissue.apps.frequency_sweep import frequency_sweep

from conftest import bar_scene

K, GAMMA, ETA = 1.3, 0.7, 4.0


def active_moduli(f, k=K, gamma=GAMMA):
    w = 2 * math.pi * f
    return k * w**2 / (w**2 + gamma**2), k * gamma * w / (w**2 + gamma**2)     # (3.39)


def maxwell_moduli(f, k=K, eta=ETA):
    w = 2 * math.pi * f
    d = k**2 + eta**2 * w**2
    return k * eta**2 * w**2 / d, k**2 * eta * w / d                          # Table 3.1


def test_time_domain_moduli_of_an_active_bar_match_3_39():
    f = 0.75
    scene = daetissue.scene_from_dict(bar_scene(
        {"type": "active", "k": K, "gamma": GAMMA},
        {"strain": [[0.0, 0.0]], "end": 20.0,
         "oscillation": {"amplitude": 1e-3, "frequency": f, "start": 0.0, "end": 20.0}},
        {"every": 0.01, "moduli_cycles": 3}))
    result = daetissue.simulate(scene, rtol=1e-10, atol=1e-13)
    m = result.moduli
    late = m["t"] > 10.0                       # the transient exp(-gamma t) has died out
    G1, G2 = active_moduli(f)
    assert np.abs(m["G_storage"][late] / G1 - 1).max() < 5e-5
    assert np.abs(m["G_loss"][late] / G2 - 1).max() < 5e-5
    assert np.abs(m["delta"][late] / math.atan(GAMMA / (2 * math.pi * f)) - 1).max() < 5e-5
    # G'_n is normalised by the modulus at rest, which for a linear law is the same
    assert np.abs(m["G_storage_n"][late] - 1).max() < 5e-5


@pytest.mark.parametrize("law, exact", [
    ({"type": "active", "k": K, "gamma": GAMMA}, active_moduli),
    ({"type": "maxwell", "k": K, "eta": ETA}, maxwell_moduli)])
def test_linearised_moduli_match_3_39_and_table_3_1(law, exact):
    scene = daetissue.scene_from_dict(bar_scene(law, {"strain": [[0.0, 0.0]], "end": 1.0}))
    frequencies = np.geomspace(0.01, 100, 9)
    G1, G2, delta = frequency_sweep(scene, frequencies)
    E1, E2 = exact(frequencies)
    assert np.abs(G1 / E1 - 1).max() < 5e-14
    assert np.abs(G2 / E2 - 1).max() < 5e-15
    assert np.abs(delta - np.arctan2(E2, E1)).max() < 5e-15


def test_linearised_and_time_domain_moduli_agree_on_the_porous_grid():
    f, amplitude = 0.75, 1e-3
    scene = daetissue.load_scene("models/fluidisation_grid.toml").updated({
        "protocol.end": 44.0, "protocol.oscillation.end": 44.0,
        "protocol.oscillation.amplitude": amplitude, "output.every": 1 / 60,
        "output.moduli_cycles": 3})
    signal = daetissue.simulate(scene, rtol=1e-9, atol=1e-12)
    linear = daetissue.simulate(scene.updated({"protocol.probe": "linear",
                                               "output.every": 0.5}), rtol=1e-9, atol=1e-12)
    assert signal.success and linear.success
    m, lin = signal.moduli, linear.moduli
    late = m["t"] > 14.0
    G1 = np.interp(m["t"][late], lin["t"], lin["G_storage"])
    d = np.interp(m["t"][late], lin["t"], lin["delta"])
    assert np.abs(m["G_storage"][late] / G1 - 1).max() < 2e-4
    assert np.abs(m["delta"][late] / d - 1).max() < 1e-4
    # the linear probe did not integrate the oscillation: many fewer steps
    assert linear.steps < signal.steps / 5


def test_linear_probe_at_rest_of_a_tissue_is_its_small_strain_stiffness():
    scene = daetissue.load_scene("models/elastic_grid.toml")
    system = System(scene)
    G = rest_modulus(system, 0.75)
    assert abs(G.imag) < 1e-12 * abs(G.real)               # elastic: no loss
    # the same stiffness from a static 1e-6 stretch
    result = daetissue.simulate(scene.updated({"protocol.strain": [[0.0, 1e-6]],
                                               "protocol.end": 1.0}))
    assert G.real == pytest.approx(result.force[-1] / 1e-6, rel=1e-6)


def test_sweep_command_writes_its_table(write_scene, tmp_path, capsys):
    scene = write_scene(bar_scene({"type": "maxwell", "k": K, "eta": ETA},
                                  {"strain": [[0.0, 0.0]], "end": 1.0}))
    assert main(["sweep-frequency", str(scene), "--fmin", "0.1", "--fmax", "10",
                 "--points", "5", "--out", str(tmp_path)]) == 0
    table = np.loadtxt(tmp_path / "sweep.csv", delimiter=",", skiprows=1)
    assert table.shape == (5, 4)
    E1, E2 = maxwell_moduli(table[:, 0])
    assert np.allclose(table[:, 1], E1, rtol=1e-10) and np.allclose(table[:, 2], E2,
                                                                    rtol=1e-10)
    assert (tmp_path / "sweep.png").exists()
    assert main(["sweep-frequency", str(scene), "--fmin", "5", "--fmax", "1"]) == 2
    assert "need 0 < --fmin < --fmax" in capsys.readouterr().err
