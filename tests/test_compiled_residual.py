"""The assembled System's residual in one C call (daetissue.dae.compiled_residual).

Its values are the numpy path's to the bit (the same float operations in the same
order), with and without force control; a non-finite residual gives IDA's callback the
same one-line message; without the compiled kernels (DAETISSUE_COMPILE=0) the numpy
path stays.
"""

from pathlib import Path

import numpy as np
import pytest

import daetissue
from daetissue.dae import assembled, compiled_residual
from daetissue.dae.system import ASSEMBLED_FROM, System
from daetissue.errors import SolverError
from daetissue.model.codegen import ChunkLoop, chunk_loop
from daetissue.solvers import _sundials
from daetissue.solvers.ida import IDA

MODELS = Path(__file__).resolve().parents[1] / "models"

needs_c = pytest.mark.skipif(chunk_loop() is None or compiled_residual.residual_function()
                             is None, reason="no C compiler")


def porous_grid():
    """The 20 x 20 porous grid (1,121 bars: above ASSEMBLED_FROM)."""
    grid = daetissue.load_scene(MODELS / "fluidisation_grid.toml")
    return grid.updated({"geometry.nx": 20, "geometry.ny": 20})


def elastic_grid():
    """An elastic grid above ASSEMBLED_FROM: no states (nz = 0)."""
    grid = daetissue.load_scene(MODELS / "elastic_grid.toml")
    return grid.updated({"geometry.nx": 20, "geometry.ny": 20})


def monolayer():
    """The irregular 300-cell monolayer (Delaunay bars), assembled."""
    return daetissue.load_scene(MODELS / "fluidisation_monolayer.toml")


SCENES = {"porous grid": porous_grid, "elastic grid": elastic_grid,
          "monolayer": monolayer}


def pair(scene, force_control, monkeypatch):
    """(compiled, numpy) assembled Systems of ``scene``."""
    made = []
    for on in (True, False):
        monkeypatch.setattr(compiled_residual, "COMPILED_RESIDUAL", on)
        made.append(System(scene, force_control=force_control, assembled=True))
    return made


def random_state(system, rng, force_control):
    """y, yd, drive: the rest positions moved by ~1% of a bar, random rates, a drive
    between displacement and force control (c in (0, 1)) under force control."""
    y = 1e-2 * rng.standard_normal(system.n)
    yd = rng.standard_normal(system.n)
    drive = np.array([0.03, 0.2, rng.uniform(0.1, 0.9)]) if force_control else \
        np.array([0.03, 0.0, 0.0])
    return y, yd, drive


@needs_c
@pytest.mark.parametrize("name", sorted(SCENES))
@pytest.mark.parametrize("force_control", [False, True])
def test_compiled_residual_is_the_numpy_path_to_the_bit(name, force_control, monkeypatch):
    scene = SCENES[name]()
    if name != "monolayer":                     # the grids take the assembled path
        assert scene.geometry.n_bars >= ASSEMBLED_FROM
    compiled, numpy_path = pair(scene, force_control, monkeypatch)
    assert hasattr(compiled.residual_eval, "checked")
    assert not hasattr(numpy_path.residual_eval, "checked")
    rng = np.random.default_rng(7)
    for _ in range(3):
        y, yd, drive = random_state(compiled, rng, force_control)
        a = compiled.residual_eval(y=y, yd=yd, drive=drive)[0].copy()
        assert compiled.residual_eval.checked() == compiled_residual.FINITE
        b = numpy_path.residual_eval(y=y, yd=yd, drive=drive)[0].copy()
        assert np.array_equal(a, b)
        # the other evaluators (the numpy path's loads) leave it unchanged
        compiled.events_eval(y=y, yd=yd, drive=drive)
        assert np.array_equal(compiled.residual_eval(y=y, yd=yd, drive=drive)[0], b)


def callback(system, monkeypatch):
    """IDA's residual callback (solvers/ida.py ``resfn``) for ``system``, as
    scikit-sundae gets it, reading the drive of the first protocol segment."""
    caught, real = [], _sundials.make_ida
    monkeypatch.setattr(_sundials, "make_ida",
                        lambda resfn, **options: caught.append(resfn) or real(resfn,
                                                                              **options))
    integrator = IDA(system, recorder=None)
    monkeypatch.setattr(_sundials, "make_ida", real)
    integrator.fill = system.drive_of(system.scene.protocol.segments()[0]).fill
    return caught[-1]


@needs_c
def test_a_non_finite_residual_gives_the_same_message(monkeypatch):
    compiled, numpy_path = pair(porous_grid(), False, monkeypatch)
    y = np.zeros(compiled.n)
    y[compiled.n_x + 7] = np.nan            # a state of bar 3 (two states a bar)
    yp = np.zeros(compiled.n)
    # the first non-finite row of the numpy path's residual, named by the layout
    drive = np.zeros(3)
    numpy_path.drive_of(numpy_path.scene.protocol.segments()[0]).fill(drive, 1.5)
    out = numpy_path.residual_eval(y=y, yd=yp, drive=drive)[0]
    bad = int(np.flatnonzero(~np.isfinite(out))[0])
    expected = (f"non-finite residual at t = 1.5 in {compiled.layout.describe_row(bad)}: "
                "the state left the model's domain")
    for system in (compiled, numpy_path):
        with pytest.raises(SolverError) as caught:
            callback(system, monkeypatch)(1.5, y, yp, np.zeros(system.n))
        assert str(caught.value) == expected
    assert compiled.residual_eval.checked() == bad


@needs_c
def test_the_callback_writes_the_compiled_residual(monkeypatch):
    compiled, numpy_path = pair(porous_grid(), True, monkeypatch)
    rng = np.random.default_rng(3)
    y, yp, _ = random_state(compiled, rng, True)
    y.flags.writeable = yp.flags.writeable = False      # as scikit-sundae passes them
    res = {}
    for name, system in (("compiled", compiled), ("numpy", numpy_path)):
        res[name] = np.full(system.n, np.nan)
        callback(system, monkeypatch)(2.5, y, yp, res[name])
    assert np.isfinite(res["numpy"]).all()
    assert np.array_equal(res["compiled"], res["numpy"])


def test_without_compiled_kernels_the_numpy_path_stays(monkeypatch):
    # kernels of its own (not the ChunkLoops other tests built for this capacity)
    monkeypatch.setattr(assembled, "_KERNELS", {})
    monkeypatch.setenv("DAETISSUE_COMPILE", "0")
    system = System(porous_grid(), assembled=True)
    assert not isinstance(system.assembly.kernels.get("residual"), ChunkLoop)
    assert not hasattr(system.residual_eval, "checked")
    # the numpy path through IDA's callback: every row set, finite
    rng = np.random.default_rng(5)
    y, yp, _ = random_state(system, rng, False)
    res = np.full(system.n, np.nan)
    callback(system, monkeypatch)(2.5, y, yp, res)
    assert np.isfinite(res).all()
