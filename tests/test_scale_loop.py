"""The compiled kernels run over all bar slots by one C loop (model/codegen.py,
ChunkLoop): the values of CasADi's map of the same compiled chunk, to the bit, on one
thread or two, for every evaluator of an assembled System and its condensed kernel."""

import numpy as np
import pytest

from daetissue.dae import assembled
from daetissue.dae.system import System
from daetissue.model import codegen
from daetissue.model.codegen import BufferedFunction, ChunkLoop
from daetissue.scene import scene_from_dict

from conftest import POROUS_TISSUE, grid_scene

STRETCH = {"strain": [[0.0, 0.0], [2.0, 0.1], [4.0, 0.0]], "end": 8.0}
FORCE = {"force": [[0.0, 0.0], [1.0, 0.3]], "end": 2.0}
EVALUATORS = ("residual_eval", "jacobian_eval", "observe_eval", "monitor_eval",
              "events_eval", "drive_eval", "blocks_eval")


def _outputs(protocol, monkeypatch, **constants):
    """Every evaluator's output and the condensed kernel's of a 12 x 11 grid (363
    bars: 3 chunks of slots, the last partly padding) at one random state, with the
    kernels built afresh under ``constants`` of codegen; and the residual's kernel."""
    monkeypatch.setattr(assembled, "_KERNELS", {})
    for name, value in constants.items():
        monkeypatch.setattr(codegen, name, value)
    system = System(scene_from_dict(grid_scene(POROUS_TISSUE, protocol, 12, 11)),
                    assembled=True)
    rng = np.random.default_rng(6)
    y, yd = 1e-2 * rng.standard_normal(system.n), 1e-2 * rng.standard_normal(system.n)
    drive = np.array([0.05, 0.01, 0.7 if system.force_control else 0.0])
    out = {}
    for name in EVALUATORS:
        f = getattr(system, name)
        values = dict(y=y, yd=yd, drive=drive, **({"cj": 3.0} if "cj" in f.inputs else {}))
        out[name] = np.array(f(**values)[0])
    data, blocks = system.condensed_solver().condensed(y, yd, drive, 3.0)
    out["condensed"] = np.concatenate([data, blocks.ravel()])
    return out, system.assembly.kernels.get("residual")


@pytest.mark.parametrize("protocol", [STRETCH, FORCE], ids=["displacement", "force"])
def test_slot_loop_gives_casadis_map_to_the_bit(protocol, monkeypatch):
    looped, kernel = _outputs(protocol, monkeypatch)
    assert isinstance(kernel, ChunkLoop) and kernel.n_chunks == 3
    mapped, kernel = _outputs(protocol, monkeypatch, SLOT_LOOP=False)
    assert isinstance(kernel, BufferedFunction)
    for name, value in looped.items():
        assert np.array_equal(value, mapped[name]), name


def test_two_threads_give_the_bits_of_one(monkeypatch):
    one, kernel = _outputs(STRETCH, monkeypatch)
    assert kernel.threads == 1                       # THREADS, and below THREADS_FROM
    monkeypatch.setattr(codegen.os, "cpu_count", lambda: 2)
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)     # a worker's cap: not here
    two, kernel = _outputs(STRETCH, monkeypatch, THREADS=2, THREADS_FROM=1)
    assert kernel.threads == 2                       # 3 chunks: 1 and 2 per thread
    for name, value in one.items():
        assert np.array_equal(value, two[name]), name


def test_threads_by_size_machine_and_workers(monkeypatch):
    monkeypatch.setattr(codegen, "THREADS", 4)
    monkeypatch.setattr(codegen, "THREADS_FROM", 1000)
    monkeypatch.setattr(codegen.os, "cpu_count", lambda: 3)
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    assert codegen.threads_for(999) == 1                     # small: one
    assert codegen.threads_for(1000) == 3                    # the machine's CPUs
    monkeypatch.setenv("OMP_NUM_THREADS", "1")               # a sweep's worker
    assert codegen.threads_for(10 ** 6) == 1
    monkeypatch.setenv("OMP_NUM_THREADS", "2")
    assert codegen.threads_for(10 ** 6) == 2
    monkeypatch.setenv("OMP_NUM_THREADS", "many")            # not a count: ignored
    assert codegen.threads_for(10 ** 6) == 3
