"""Each workaround of daetissue.solvers._sundials against the scikit-sundae behaviour it
answers: without it, these tests fail."""

import subprocess
import sys
import textwrap

import numpy as np
import pytest

import daetissue
from daetissue.solvers import _sundials

from conftest import POROUS_BAR, POROUS_TISSUE, bar_scene, grid_scene


def _decay_ida(**options):
    """ydot = -y from y = 1, with a terminal root at y = 0.5 (t = ln 2)."""
    def resfn(t, y, yp, res):
        res[0] = yp[0] + y[0]

    def eventsfn(t, y, yp, ev):
        ev[0] = y[0] - 0.5
    eventsfn.terminal = [True]
    eventsfn.direction = [0]
    solver = _sundials.make_ida(resfn, rtol=1e-10, atol=1e-12, eventsfn=eventsfn,
                                num_events=1, **options)
    return solver, eventsfn


def test_event_history_reset_lets_a_solver_go_past_an_old_terminal_event():
    solver, eventsfn = _decay_ida()
    times = np.linspace(0.0, 1.0, 11)
    first = solver.solve(times, np.array([1.0]), np.array([-1.0]))
    assert first.status == _sundials.ROOT_RETURN
    assert first.t[-1] == pytest.approx(np.log(2.0), rel=1e-8)
    # restart after the root, below it: no root ahead any more
    later = np.linspace(1.0, 2.0, 11)
    y1 = np.array([np.exp(-1.0)])
    _sundials.reset_events(eventsfn)
    second = solver.solve(later, y1, -y1)
    assert second.success and second.t[-1] == pytest.approx(2.0)
    assert not eventsfn._i                       # nothing recorded after the reset


def test_without_the_reset_an_old_event_is_reported_again():
    # the behaviour the reset answers: scikit-sundae keeps the history on the function,
    # so a later call on [1, 2] (no root there) still reports the root at ln 2
    solver, eventsfn = _decay_ida()
    solver.solve(np.linspace(0.0, 1.0, 11), np.array([1.0]), np.array([-1.0]))
    y1 = np.array([np.exp(-1.0)])
    second = solver.solve(np.linspace(1.0, 2.0, 11), y1, -y1)
    assert second.t[-1] == pytest.approx(2.0)
    assert np.atleast_1d(second.t_events)[0] == pytest.approx(np.log(2.0), rel=1e-8)
    assert list(_sundials.events_found(eventsfn)) == [True]


def test_events_found_reports_and_forgets():
    solver, eventsfn = _decay_ida()
    solver.solve(np.linspace(0.0, 1.0, 11), np.array([1.0]), np.array([-1.0]))
    assert list(_sundials.events_found(eventsfn)) == [True]
    assert list(_sundials.events_found(eventsfn)) == [False]


def test_sparse_solver_that_never_factorised_is_kept_alive(tmp_path):
    # a callback that raises on its first call leaves a sparse IDA object that was
    # never factorised; freeing it crashes the interpreter.  A failed run must leave
    # a process that exits cleanly, with the object kept.
    script = textwrap.dedent(f"""
        import gc, sys
        sys.path.insert(0, {str(tmp_path.parent)!r})
        import numpy as np
        import daetissue
        from daetissue.dae.system import System
        from daetissue.solvers import _sundials
        sys.path.insert(0, {str(__file__.rsplit('/', 1)[0])!r})
        from conftest import POROUS_TISSUE, grid_scene
        scene = daetissue.scene_from_dict(grid_scene(POROUS_TISSUE,
            {{"strain": [[0.0, 0.0], [2.0, 0.1]]}}, 4, 4))
        original = System.__init__
        def poisoned(self, *a, **k):
            original(self, *a, **k)
            bound = self.residual_eval
            calls = [0]
            real = bound.trigger
            def trigger():
                real()
                calls[0] += 1
                if calls[0] > 40:            # after the consistent start: inside IDA
                    bound.outputs[0][0] = np.nan
            bound.trigger = trigger
        System.__init__ = poisoned
        result = daetissue.simulate(scene, linear_solver="sparse")
        assert not result.success, result.message
        assert len(_sundials._KEEP_ALIVE) >= 1
        gc.collect()
        print("survived")
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "survived" in done.stdout


def test_exact_switching_on_superlu_mt_is_refused():
    scene = daetissue.scene_from_dict(grid_scene(POROUS_TISSUE, {
        "strain": [[0.0, 0.0], [2.0, 0.1]]}, 4, 4))
    with pytest.raises(daetissue.DaetissueError, match="^linear_solver 'sparse' cannot "
                       "be combined with switching 'exact': SuperLU_MT leaks memory"):
        daetissue.simulate(scene, linear_solver="sparse", switching="exact")


def test_sundials_messages_are_captured_into_the_failure_message(capsys):
    scene = daetissue.scene_from_dict(bar_scene(POROUS_BAR, {
        "strain": [[0.0, 0.0]], "end": 100.0,
        "oscillation": {"amplitude": 0.05, "frequency": 2.0, "start": 0.0, "end": 100.0}},
        {"every": 50.0}))
    result = daetissue.simulate(scene, max_steps=200)
    out = capsys.readouterr().out
    assert not result.success and "IDA failed at t = " in result.message
    assert "max_steps" in result.message
    assert out == ""                           # nothing of SUNDIALS' on stdout


def test_last_step_size_reads_sundials_wording():
    text = ("\n[IDA ERROR]  IDASolve\n  At t = 1.5 and h = 2.5e-08, the corrector "
            "convergence failed repeatedly or with |h| = hmin.\n")
    assert _sundials.last_step_size(text) == "2.5e-08"
    assert _sundials.last_step_size("no step here") == ""
