"""Per-bar values of new bars from nodal active-length tensors (daetissue/dae/transfer.py,
thesis (3.26)-(3.28))."""

import numpy as np
import pytest

from daetissue.dae.topology import triangulate
from daetissue.dae.transfer import (nodal_tensors, rest_lengths, state_rule, transfer,
                                    transfer_states)
from daetissue.scene.synthetic import make_tissue

M = np.array([[1.3, 0.4], [0.4, 0.7]])


def along(x, bars, T=M):
    """n . T n of every bar (independent of the code under test)."""
    d = x[bars[:, 1]] - x[bars[:, 0]]
    n = d / np.linalg.norm(d, axis=1)[:, None]
    return np.einsum("bi,ij,bj->b", n, T, n)


def test_a_uniform_tensor_is_transferred_exactly():
    P = make_tissue(150, seed=1)
    old = triangulate(P, 0.2).bars
    x = P + 0.6 * np.column_stack([P[:, 1], np.zeros(len(P))])       # a strong shear
    new = triangulate(x, 0.2).bars
    key = lambda b: set(map(tuple, b.tolist()))
    born = np.array(sorted(key(new) - key(old)))
    assert len(born) > 30
    _, _, fitted = nodal_tensors(x, old, along(x, old))
    assert fitted[born].all()                   # every end of a new bar has a tensor fit
    values = np.column_stack([along(x, old), 2 * along(x, old) + 1])
    out = transfer(x, old, values, new)
    np.testing.assert_allclose(out[:, 0], along(x, new), rtol=0, atol=1e-12)
    np.testing.assert_allclose(out[:, 1], 2 * along(x, new) + 1, rtol=0, atol=1e-12)


def test_bars_in_both_lists_keep_their_values_exactly():
    x = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]])
    old = np.array([[0, 1], [0, 2], [1, 2], [1, 3], [2, 3]])
    values = np.array([0.1, 0.2, 0.3, 0.4, 0.5])
    out = transfer(x, old, values, np.array([[3, 1], [0, 3], [1, 0], [2, 3]]))
    assert out[0] == 0.4 and out[2] == 0.1 and out[3] == 0.5 and out.shape == (4,)


def test_fallbacks_one_bar_and_collinear_bars():
    # node 0: bars to 1 and 2, both along x (collinear: no tensor fit) -> the mean of its
    # bars; node 3: bars in three directions, fitted exactly to M
    x = np.array([[0.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [0.3, 1.0], [1.3, 1.0],
                  [0.3, 2.0], [1.3, 2.2], [5.0, 5.0], [6.0, 5.5]])
    old = np.array([[0, 1], [0, 2], [3, 4], [3, 5], [3, 6], [7, 8]])
    values = along(x, old)
    values[:2] = [0.8, 1.1]                         # node 0's bars
    tensors, mean, fitted = nodal_tensors(x, old, values)
    assert fitted.tolist() == [False, False, False, True, False, False, False, False,
                               False]
    assert mean[0, 0] == pytest.approx(0.95) and mean[7, 0] == values[5]
    new = np.array([[0, 3], [7, 3], [0, 7]])
    out = transfer(x, old, values, new)
    n_along = along(x, new)
    assert out[0] == pytest.approx(0.5 * (0.95 + n_along[0]), abs=1e-12)
    assert out[1] == pytest.approx(0.5 * (values[5] + n_along[1]), abs=1e-12)  # one bar
    assert out[2] == pytest.approx(0.5 * (0.95 + values[5]), abs=1e-12)
    # a node that had no bar gives nothing: the other end alone
    out = transfer(x, old[:5], values[:5], np.array([[3, 8]]))
    assert out[0] == pytest.approx(along(x, np.array([[3, 8]]))[0], abs=1e-12)
    with pytest.raises(ValueError, match="new bar 7-8: neither node had a bar before"):
        transfer(x, old[:5], values[:5], np.array([[7, 8]]))


def test_states_lengths_by_tensor_the_others_by_mean():
    assert [state_rule(s) for s in ("L", "P", "ev", "0_L", "1_ev")] == \
        ["tensor", "mean", "mean", "tensor", "mean"]
    P = make_tissue(100, seed=5)
    old = triangulate(P, 0.2).bars
    x = P * np.array([1.0, 1.4])
    new = triangulate(x, 0.2).bars
    rng = np.random.default_rng(0)
    porosity = rng.uniform(0.5, 1.5, len(old))
    Z = np.column_stack([along(x, old), porosity])
    out = transfer_states(x, old, Z, ("L", "P"), new)
    np.testing.assert_allclose(out[:, 0], transfer(x, old, Z[:, 0], new), rtol=0, atol=0)
    np.testing.assert_allclose(out[:, 1], transfer(x, old, porosity, new, "mean"), atol=0)
    assert out[:, 1].min() >= 0.5 and out[:, 1].max() <= 1.5      # within the neighbours'
    X = np.array([[0.0, 0.0], [3.0, 4.0]])
    assert rest_lengths(X, np.array([[1, 0]]))[0] == 5.0
