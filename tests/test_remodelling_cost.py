"""The cost of a topology change cut without changing its answers (issue 13, 24 Dec).

* ``csc_assembler`` (dae/assembly.py) finds the iteration matrix's pattern by a stable
  sort of its keys and builds the scatter map row-wise: the pattern and the map are,
  bit for bit, those of the reference below (NumPy's ``unique`` and SciPy's COO
  conversion, the code before).
* IDA's first preconditioner setup after a change may take the change's equilibrium
  factor of the positions' stiffness (``CondensedSolver.setup``, ``offered``): only on
  Kc's pattern and within REFACTOR_TOL of Kc, the test a factor of Kc's own passes.
"""

import numpy as np
import scipy.sparse as sp

from daetissue.dae import condensation as C
from daetissue.dae.assembly import csc_assembler
from daetissue.dae.consistent import _Kept
from daetissue.dae.system import System
from daetissue.scene import scene_from_dict

from conftest import POROUS_TISSUE, grid_scene

STRETCH = {"strain": [[0.0, 0.0], [2.0, 0.1]], "end": 2.0}


def reference_assembler(rows, cols, src, sign, n, n_src):
    """The pattern and scatter map by np.unique and a COO conversion."""
    diag = np.arange(n)
    keys = np.concatenate([cols * n + rows, diag * n + diag])
    unique, inverse = np.unique(keys, return_inverse=True)
    inverse = inverse[:rows.size]
    pattern_rows = (unique % n).astype(np.int32)
    pattern_cols = (unique // n).astype(np.int32)
    indptr = np.searchsorted(pattern_cols, np.arange(n + 1)).astype(np.int32)
    A = sp.csc_matrix((sign.astype(float), (inverse, src)), shape=(unique.size, n_src))
    return pattern_rows, pattern_cols, indptr, A


def assert_same_assembler(args):
    got, want = csc_assembler(*args), reference_assembler(*args)
    for a, b in zip(got[:3], want[:3]):
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)
    A, B = got[3], want[3]
    assert A.format == B.format == "csc" and A.shape == B.shape
    for name in ("indptr", "indices", "data"):
        np.testing.assert_array_equal(getattr(A, name), getattr(B, name), err_msg=name)


def test_the_assembler_is_the_reference_bit_for_bit():
    system = System(scene_from_dict(grid_scene(POROUS_TISSUE, STRETCH, 7, 6)))
    L = system.layout
    m = system.bar.block_size
    rows, cols, src, sign = L.block_triplets(m, system.block_offsets(),
                                             system.bar.block_mask)
    assert_same_assembler((rows, cols, src, sign, L.n, L.nb * m))
    # shuffled, with many repeated entries: each pattern entry's sources arrive out of
    # order, as they do from different bars' blocks
    order = np.random.default_rng(2).permutation(rows.size)
    assert_same_assembler((rows[order], cols[order], src[order], sign[order], L.n,
                           L.nb * m))
    rng = np.random.default_rng(3)
    k = 500
    assert_same_assembler((rng.integers(0, 9, k), rng.integers(0, 9, k),
                           rng.permutation(k), rng.choice([-1, 1], k), 9, k))


def _solver_and_state():
    system = System(scene_from_dict(grid_scene(POROUS_TISSUE, STRETCH, 7, 6)))
    rng = np.random.default_rng(3)
    y, yd = 0.01 * rng.standard_normal(system.n), 0.01 * rng.standard_normal(system.n)
    return system, y, yd, np.array([0.2, 0.0, 0.0])


def _offered(solver, Kc_data, scale):
    """The kept factor of the matrix ``scale`` Kc on Kc's pattern."""
    return _Kept(solver.condensation.matrix(scale * Kc_data))


def test_an_offered_factor_within_refactor_tol_is_the_first_factor():
    system, y, yd, drive = _solver_and_state()
    cj = 20.0
    fresh = C.CondensedSolver(system)
    fresh.setup(y, yd, drive, cj)
    assert (fresh.factorisations, fresh.adopted) == (1, 0)
    Kc_data = fresh.condensed(y, yd, drive, cj)[0]
    r = np.random.default_rng(6).standard_normal(system.n)
    want = fresh.solve(r.copy())
    # Kc itself: taken, no factorisation; the solve is the fresh factor's to rounding
    solver = C.CondensedSolver(system)
    offer = solver.offered = _offered(solver, Kc_data, 1.0)
    solver.setup(y, yd, drive, cj)
    assert (solver.factorisations, solver.adopted, solver.offered) == (0, 1, None)
    assert solver.lu is offer.lu
    assert np.abs(solver.solve(r.copy()) - want).max() <= 1e-12 * np.abs(want).max()
    # REFACTOR_TOL / 2 away: taken; 2 REFACTOR_TOL away: Kc is factorised instead
    for scale, taken in ((1 + 0.5 * C.REFACTOR_TOL, True), (1 + 2 * C.REFACTOR_TOL, False)):
        solver = C.CondensedSolver(system)
        solver.offered = _offered(solver, Kc_data, scale)
        solver.setup(y, yd, drive, cj)
        assert (solver.adopted, solver.factorisations) == ((1, 0) if taken else (0, 1))
        # the next setup compares Kc with the matrix of the factor in use
        solver.setup(y, yd, drive, cj)
        assert solver.factorisations == (0 if taken else 1)


def test_an_offered_factor_off_the_pattern_or_after_the_first_setup_is_not_taken():
    system, y, yd, drive = _solver_and_state()
    solver = C.CondensedSolver(system)
    Kc_data = solver.condensed(y, yd, drive, 20.0)[0]
    K = solver.condensation.matrix(Kc_data).tolil()
    K[0, system.n_x - 1] = K[system.n_x - 1, 0] = 1e-30      # one entry more
    solver.offered = _Kept(K.tocsc())
    solver.setup(y, yd, drive, 20.0)
    assert (solver.adopted, solver.factorisations) == (0, 1)
    # a factor in use already: an offer does not replace it
    solver.offered = _offered(solver, Kc_data, 1.0)
    solver.setup(y, yd, drive, 20.0)
    assert (solver.adopted, solver.factorisations, solver.offered) == (0, 1, None)


def test_the_recorder_ids_after_each_rebuild_are_the_dict_lookups(tmp_path, monkeypatch):
    """Recorder.rebuilt matches the new layout's bars against the old one's: at every
    rebuild of an 80-cell stretch its ids are those of a look-up of every bar in the
    map of bars to ids, and the bars outside the system those of a set difference."""
    import daetissue
    from daetissue.results.recorder import Recorder
    from daetissue.scene.synthetic import make_tissue
    from test_remodelling import points_data, remodelling_scene

    original, checked = Recorder.rebuilt, []

    def rebuilt(self, system, removed, added, t):
        original(self, system, removed, added, t)
        L = system.layout
        want = [self._id_of[b] for b in map(tuple, L.bars_all.tolist())]
        np.testing.assert_array_equal(self.ids, want)
        np.testing.assert_array_equal(
            self._rigid, np.setdiff1d(np.arange(L.n_bars_total), L.bar_ids))
        checked.append(len(added))

    monkeypatch.setattr(Recorder, "rebuilt", rebuilt)
    P = make_tissue(80, packing="random", seed=3, jitter=0.1)
    scene = remodelling_scene(points_data(
        tmp_path, P, protocol={"strain": [[0.0, 0.0], [2.0, 0.4]], "end": 2.0},
        output={"every": 0.5}))
    result = daetissue.simulate(scene, "ida")
    assert len(checked) >= 3 and sum(checked) == result.stats["bars_added"]


def test_retired_systems_are_collected_every_collect_every_rebuilds(tmp_path, monkeypatch):
    """Remodeller.tell runs the cyclic collector every COLLECT_EVERY rebuilds: just
    after it, at most the systems of the stop (before, during a cascade, after) are
    alive; without it they pile up until Python's own thresholds collect them."""
    import gc
    import weakref

    import daetissue
    from daetissue.dae.system import System
    from daetissue.scene.synthetic import make_tissue
    from daetissue.solvers.driver import Remodeller
    from test_remodelling import points_data, remodelling_scene

    live, after_collection = weakref.WeakSet(), []
    original_init, original_tell = System.__init__, Remodeller.tell

    def init(self, *args, **kwargs):
        original_init(self, *args, **kwargs)
        live.add(self)

    def tell(self, *args):
        original_tell(self, *args)
        if self.rebuilds % self.COLLECT_EVERY == 0:
            after_collection.append(len(live))

    monkeypatch.setattr(System, "__init__", init)
    monkeypatch.setattr(Remodeller, "tell", tell)
    monkeypatch.setattr(Remodeller, "COLLECT_EVERY", 2)
    gc.disable()                # only the Remodeller's collections free the Systems
    try:
        P = make_tissue(80, packing="random", seed=3, jitter=0.1)
        scene = remodelling_scene(points_data(
            tmp_path, P, protocol={"strain": [[0.0, 0.0], [2.0, 0.4]], "end": 2.0},
            output={"every": 0.5}))
        daetissue.simulate(scene, "ida")
    finally:
        gc.enable()
    assert len(after_collection) >= 2
    assert max(after_collection) <= 3
