"""dG*/dp of the linear probe (issue 14, point 4): the complex solve differentiated,
against the derivatives of (3.39) and against central differences of the probe along
a run (the state's own sensitivity from a sensitivity run)."""

import numpy as np

import daetissue
from daetissue.apps.frequency_sweep import frequency_sweep, frequency_sweep_sensitivities

from conftest import POROUS_TISSUE, bar_scene, grid_scene

FREQUENCIES = np.array([0.1, 0.75, 3.0])


def test_active_bar_at_rest_gives_the_derivatives_of_3_39():
    k, gamma = 1.3, 2.0
    scene = daetissue.scene_from_dict(bar_scene({"type": "active", "k": k, "gamma": gamma},
                                                {"strain": [[0, 0]], "end": 1.0}))
    G1, G2, dG1, dG2 = frequency_sweep_sensitivities(scene, FREQUENCIES,
                                                     ["law.k", "law.gamma"])
    iw = 2j * np.pi * FREQUENCIES
    exact = k * iw / (iw + gamma)                      # G' + i G'' of (3.39)
    d_exact = [iw / (iw + gamma), -k * iw / (iw + gamma) ** 2]
    np.testing.assert_allclose(G1 + 1j * G2, exact, rtol=1e-12)
    for j in range(2):
        np.testing.assert_allclose(dG1[j] + 1j * dG2[j], d_exact[j], rtol=1e-10)


def test_porous_tissue_along_a_run_against_central_differences_of_the_probe():
    scene = daetissue.scene_from_dict(grid_scene(
        POROUS_TISSUE, {"strain": [[0, 0], [1, 0.05]], "end": 2.0}, nx=3, ny=3))
    names, t = ["law.k", "law.gamma0", "law.c2_plus"], 1.5
    _, _, dG1, dG2 = frequency_sweep_sensitivities(scene, FREQUENCIES, names, t=t,
                                                   rtol=1e-10)
    for i, name in enumerate(names):
        value = POROUS_TISSUE[name.split(".")[1]]
        fd = []
        for h in (1e-4, 2e-4):      # two steps: the differences' own error
            up, down = (np.array(frequency_sweep(scene.updated({name: value * (1 + e * h)}),
                                                 FREQUENCIES, t=t, rtol=1e-11)[:2])
                        for e in (1, -1))
            fd.append((up - down) / (2 * h * value))
        own = np.abs(fd[0] - fd[1]).max()
        err = np.abs(np.array([dG1[i], dG2[i]]) - fd[0]).max()
        assert np.abs(fd[0]).max() > 1e-2, name          # not trivially zero
        assert err < max(2 * own, 1e-6 * np.abs(fd[0]).max()), (name, err, own)
