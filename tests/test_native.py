"""IDA stepped from C (daetissue.solvers.native): the same IDA with callbacks doing the
same operations as scikit-sundae's path, so the same bits; the same failures, said by
scikit-sundae's path; a refusal in one line where it cannot run."""

import ctypes

import numpy as np
import pytest

import daetissue
from daetissue.errors import DaetissueError
from daetissue.solvers import ida, native

from conftest import POROUS_BAR, POROUS_TISSUE, bar_scene, grid_scene

# 20 x 20: 1,080 bars, an assembled System (ASSEMBLED_FROM = 1000), its residual
# one C call
N = 20
STRETCH = {"strain": [[0.0, 0.0], [2.0, 0.1], [4.0, 0.0]], "end": 7.0,
           "oscillation": {"amplitude": 0.001, "frequency": 0.75, "start": 4.0,
                           "end": 7.0}}
FORCE = {"force": [[0.0, 0.0], [1.0, 0.3], [3.0, 0.3]], "end": 3.0}

needs_native = pytest.mark.skipif(native.library() is None or
                                  isinstance(native.sundials(), str),
                                  reason="no C compiler, or scikit-sundae's SUNDIALS "
                                         "libraries are not where its wheel puts them")


def _grid(protocol, law=POROUS_TISSUE, every=0.25):
    return daetissue.scene_from_dict(grid_scene(law, protocol, N, N,
                                                output={"every": every}))


@needs_native
def test_the_struct_is_laid_out_as_ctypes_reads_it():
    # the one declaration in SOURCE, parsed for ctypes: every field, the same size
    assert native.library().native_size() == ctypes.sizeof(native._Native)
    names = [name for name, _ in native._Native._fields_]
    assert len(names) == len(set(names))
    assert {"residual", "memo_r", "cj_setup", "suppress_algebraic"} <= set(names)


@needs_native
@pytest.mark.parametrize("protocol", [STRETCH, FORCE], ids=["strain", "force"])
@pytest.mark.parametrize("linear, product", [("sparse", "difference"),
                                             ("condensed", "difference"),
                                             ("condensed", "scaled"),
                                             ("condensed", "divided")])
def test_native_steps_are_scikit_sundaes_to_the_bit(protocol, linear, product,
                                                    monkeypatch):
    # with scikit-sundae's options on every segment (native.OSCILLATION off)
    monkeypatch.setattr(ida, "JV_PRODUCT", product)
    monkeypatch.setattr(native, "OSCILLATION", None)
    scene = _grid(protocol)
    ours = daetissue.simulate(scene, linear_solver=linear, keep_state=True)
    theirs = daetissue.simulate(scene, linear_solver=linear, keep_state=True,
                                engine="scikit-sundae")
    assert ours.success and theirs.success, (ours.message, theirs.message)
    assert ours.stats["engine"] == "native" and ours.stats["engine_fallbacks"] == 0
    assert theirs.stats["engine"] == "scikit-sundae"
    assert np.array_equal(ours.t, theirs.t)
    assert np.array_equal(ours.force, theirs.force)
    assert np.array_equal(ours.strain, theirs.strain)
    assert np.array_equal(ours.x, theirs.x)
    assert all(np.array_equal(ours.states[k], theirs.states[k]) for k in theirs.states)
    assert np.array_equal(ours.final_state[0], theirs.final_state[0])
    assert ours.residual_evals == theirs.residual_evals
    if linear == "condensed":
        for key in ("preconditioner_setups", "preconditioner_solves",
                    "preconditioner_factorisations"):
            assert ours.stats[key] == theirs.stats[key], key


@needs_native
def test_the_levers_and_the_default_policy_change_the_steps_not_the_answer(monkeypatch):
    # against a tight reference, each within ten times rtol of the force's scale, as
    # scikit-sundae's path: SuperLU_MT's other ordering, the positions out of the
    # error test, and the default under this engine (the condensed path, with the
    # scaled product and the positions out of the error test while it oscillates)
    scene = _grid(STRETCH)
    reference = daetissue.simulate(scene, rtol=1e-10, atol=1e-13, engine="scikit-sundae")
    bound = 10 * 1e-6 * np.abs(reference.force).max()
    plain = daetissue.simulate(scene, rtol=1e-6, atol=1e-9, engine="scikit-sundae")
    assert np.abs(plain.force - reference.force).max() < bound
    runs = {"default": daetissue.simulate(scene, rtol=1e-6, atol=1e-9)}
    for name, value in (("SUPERLU_ORDERING", 2), ("SUPPRESS_ALGEBRAIC", True)):
        with monkeypatch.context() as m:
            m.setattr(native, name, value)
            runs[name] = daetissue.simulate(scene, rtol=1e-6, atol=1e-9,
                                            linear_solver="sparse")
    assert runs["default"].stats["linear_solver"] == "condensed"
    for name, run in runs.items():
        assert run.success and run.stats["engine"] == "native", name
        assert run.steps != plain.steps or not np.array_equal(run.force, plain.force)
        assert np.abs(run.force - reference.force).max() < bound, name


@needs_native
def test_a_force_controlled_oscillation_keeps_its_strain_within_tolerance():
    # under force control the driven boundary's displacement is a position: out of the
    # error test on the oscillation, its strain still within ten times rtol of its
    # scale against a tight reference, as scikit-sundae's path (which keeps it in)
    protocol = {"force": [[0.0, 0.0], [2.0, 0.2], [4.0, 0.2]], "end": 7.0,
                "oscillation": {"amplitude": 0.01, "frequency": 0.75, "start": 4.0,
                                "end": 7.0}}
    scene = _grid(protocol, every=0.1)
    reference = daetissue.simulate(scene, rtol=1e-10, atol=1e-13, engine="scikit-sundae")
    bound = 10 * 1e-6 * np.abs(reference.strain).max()
    for engine in ("native", "scikit-sundae"):
        run = daetissue.simulate(scene, rtol=1e-6, atol=1e-9, engine=engine)
        assert run.success and run.stats["engine"] == engine
        assert np.abs(run.strain - reference.strain).max() < bound, engine


def test_the_segments_options_follow_the_oscillation(monkeypatch):
    from daetissue.dae.drive import SegmentDrive
    from daetissue.scene.protocol import Segment

    def drive(amplitude):
        return SegmentDrive(Segment(t0=0.0, t1=1.0, value0=0.0, rate=0.1,
                                    amplitude=amplitude, omega=4.7), 1.0, 1.0)

    assert native.segment_options(drive(0.001), "condensed") == native.OSCILLATION
    assert native.segment_options(drive(0.0), "condensed") == (ida.JV_PRODUCT, False)
    assert native.segment_options(drive(0.001), "sparse") == (ida.JV_PRODUCT, False)
    monkeypatch.setattr(native, "OSCILLATION", None)
    monkeypatch.setattr(native, "SUPPRESS_ALGEBRAIC", True)
    assert native.segment_options(drive(0.001), "condensed") == (ida.JV_PRODUCT, True)


@needs_native
def test_a_failure_is_said_by_scikit_sundaes_path_with_what_was_reached():
    scene = _grid(STRETCH, every=0.5)
    a = daetissue.simulate(scene, max_steps=40, linear_solver="sparse")
    b = daetissue.simulate(scene, max_steps=40, linear_solver="sparse",
                           engine="scikit-sundae")
    assert not a.success and not b.success
    assert a.stats["engine"] == "native" and a.stats["engine_fallbacks"] == 1
    assert "more than max_steps = 40 steps between two output times" in a.message
    # the failing output interval is integrated again from the last output reached
    assert a.t_failed == b.t_failed and a.message == b.message
    assert np.array_equal(a.t, b.t)
    assert np.array_equal(a.force, b.force)


@needs_native
def test_a_callback_that_raises_makes_the_segment_fall_back(monkeypatch):
    # the Jacobian's Python part raising inside IDA: ctypes would print and drop it;
    # the segment's rest goes to scikit-sundae's IDA and the run completes
    scene = _grid(STRETCH)
    expected = daetissue.simulate(scene, linear_solver="sparse", engine="scikit-sundae")
    real = native._Segment._bind_jacobian
    calls = [0]

    def failing_once(self):
        real(self)
        inner = self.jacobian

        def jacobian(t, cj, y, yd):
            calls[0] += 1
            return 1 if calls[0] == 3 else inner(t, cj, y, yd)

        self.jacobian = native.JACOBIAN(jacobian)
        self.struct.jacobian = ctypes.cast(self.jacobian, ctypes.c_void_p).value

    monkeypatch.setattr(native._Segment, "_bind_jacobian", failing_once)
    got = daetissue.simulate(scene, linear_solver="sparse")
    assert got.success, got.message
    assert got.stats["engine_fallbacks"] >= 1
    assert np.array_equal(got.t, expected.t)
    assert np.abs(got.force - expected.force).max() < 1e-5 * np.abs(expected.force).max()


@needs_native
def test_an_interrupt_inside_a_callback_interrupts_the_run(tmp_path, monkeypatch):
    # Ctrl-C while IDA is in C reaches Python in a callback (the positions factor's
    # solve): the run stops there as interrupted, with what it recorded, and no fallback
    scene = _grid(STRETCH)
    real = native._Segment._bind_condensed
    calls = [0]

    def interrupted(self):
        real(self)
        inner = self.factor_solve

        def factor_solve():
            calls[0] += 1
            if calls[0] == 200:
                self.callback_error = KeyboardInterrupt()
                return 1
            return inner()

        self.factor_solve = native.FACTOR_SOLVE(factor_solve)
        self.struct.factor_solve = ctypes.cast(self.factor_solve, ctypes.c_void_p).value

    monkeypatch.setattr(native._Segment, "_bind_condensed", interrupted)
    with pytest.raises(KeyboardInterrupt):
        daetissue.simulate(scene, out=tmp_path / "run")
    summary = (tmp_path / "run" / "summary.json").read_text()
    assert '"status": "interrupted"' in summary
    assert '"engine_fallbacks": 0' in summary


@pytest.mark.parametrize("scene, options, reason", [
    ("bar", {}, "engine 'native': 1 bar: the residual is one C call only for an "
                "assembled system (from 1,000 bars, with a C compiler); use engine "
                "'auto' or 'scikit-sundae'"),
    ("grid", {"linear_solver": "dense"},
     "engine 'native': linear_solver 'dense' is scikit-sundae's only; use engine "
     "'auto' or 'scikit-sundae'"),
    ("grid", {"switching": "recorded"},
     "engine 'native': switching 'recorded' needs root functions (scikit-sundae's "
     "IDA); use engine 'auto' or 'scikit-sundae'"),
    ("grid", {"profile": True},
     "engine 'native': profile times the Python callbacks, which this engine does not "
     "call; use engine 'auto' or 'scikit-sundae'"),
])
def test_native_where_it_cannot_run_is_refused_in_one_line(scene, options, reason):
    scene = (daetissue.scene_from_dict(bar_scene(POROUS_BAR, STRETCH)) if scene == "bar"
             else _grid(STRETCH))
    with pytest.raises(DaetissueError) as info:
        daetissue.simulate(scene, engine="native", **options)
    assert str(info.value) == reason


@needs_native
def test_auto_takes_native_for_an_assembled_grid_and_not_for_a_small_one():
    big = daetissue.simulate(_grid({"strain": [[0.0, 0.0], [1.0, 0.05]], "end": 1.0}))
    small = daetissue.simulate(daetissue.scene_from_dict(grid_scene(
        POROUS_TISSUE, {"strain": [[0.0, 0.0], [1.0, 0.05]], "end": 1.0}, 6, 6)))
    assert big.stats["engine"] == "native" and big.stats["linear_solver"] == "condensed"
    assert small.stats["engine"] == "scikit-sundae"
