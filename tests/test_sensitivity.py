"""Forward sensitivities (issue 14): the residual's parameter derivatives, the augmented
DAE under IDA against closed forms and finite differences, the contract."""

import numpy as np
import pytest

import daetissue
from daetissue.dae.sensitivity import SensitivityGraph
from daetissue.dae.system import System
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
