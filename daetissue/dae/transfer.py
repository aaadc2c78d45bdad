"""Per-bar states for a new list of bars: nodal active-length tensors (thesis 3.3.2).

A bar created by remodelling has no history.  Each node i gets a symmetric tensor
L^i fitted to its old bars j, and a new bar takes the value its tensors give along its
direction n, (3.26) ``L_ij = n . L^i n``.

The fit is the least-squares solution of (3.26) itself over the node's old bars,
``min sum_j (n_j . L^i n_j - L_ij)^2`` (three unknowns L_xx, L_xy, L_yy in 2D).  The
thesis writes the error as ``1/2 sum_j |L^i n_j - L_ij n_j|^2`` (3.27), which also
penalises the shear part ``t_j . L^i n_j`` that (3.26) does not constrain: with it the
fit does not return a tensor M from the values n_j . M n_j (it returns the M whose
eigenvectors are the bar directions), so a uniform tensor field would not be
transferred exactly.  The scalar fit does (``tests/test_transfer.py``).

It needs three distinct bar directions (the rows ``(n_x^2, 2 n_x n_y, n_y^2)`` spanning
R^3).  A node with fewer -- one bar, collinear bars, or two directions -- falls back to
the mean of its old bars' values (the isotropic tensor).  A new bar i-j takes the mean
of its two ends' values along n: the two cells contribute alike, and the result does not
depend on which end is called i.  A node with no old bar contributes nothing (the bar
takes its other end's value); a bar with neither end having old bars is a ValueError.

Bars present in both lists keep their values exactly.
"""

import numpy as np

#: smallest eigenvalue of a node's normal matrix (rows (n_x^2, 2 n_x n_y, n_y^2) of unit
#: vectors, trace = number of bars) per bar, below which its directions are too nearly
#: parallel for a tensor fit
WELL_POSED = 1e-6
LENGTHS = ("L",)        # state names (after a branch prefix "0_") that are lengths


def _directions(x, bars):
    """Unit vectors of bars (x_j - x_i)/|x_j - x_i|, and the rows (n_x^2, 2 n_x n_y,
    n_y^2) with n . M n = row . (M_xx, M_xy, M_yy)."""
    d = x[bars[:, 1]] - x[bars[:, 0]]
    n = d / np.maximum(np.linalg.norm(d, axis=1), 1e-300)[:, None]
    return n, np.column_stack([n[:, 0] ** 2, 2 * n[:, 0] * n[:, 1], n[:, 1] ** 2])


def nodal_tensors(x: np.ndarray, bars: np.ndarray, values: np.ndarray, nodes=None):
    """Every node's least-squares tensors of the per-bar ``values`` (nb, k), or those
    of ``nodes`` only (their rows in that order: the same numbers, each node's bars
    summed in the same order).

    Returns
    -------
    tensors : (nodes, 3, k) array
        (M_xx, M_xy, M_yy) of each node and column; NaN where not well posed.
    mean : (nodes, k) array
        The mean of each node's bars' values (NaN for a node without bars).
    fitted : (nodes,) bool
        Whether the node's bar directions give a well-posed fit (3.28).
    """
    x = np.asarray(x, float)
    bars = np.asarray(bars, np.int64).reshape(-1, 2)
    V = np.asarray(values, float)
    V = V.reshape(len(bars), V.shape[1] if V.ndim == 2 else 1)      # also for no bar
    nn, k = len(x), V.shape[1]
    _, rows = _directions(x, bars)
    ends = bars.T.ravel()                                      # each bar at both ends
    R, W = np.concatenate([rows, rows]), np.concatenate([V, V])
    if nodes is not None:
        slot = np.full(nn, -1)
        slot[nodes] = np.arange(len(nodes))
        mine = slot[ends] >= 0
        ends, R, W, nn = slot[ends][mine], R[mine], W[mine], len(nodes)
    A = np.zeros((nn, 3, 3))
    b = np.zeros((nn, 3, k))
    np.add.at(A, ends, R[:, :, None] * R[:, None, :])
    np.add.at(b, ends, R[:, :, None] * W[:, None, :])
    count = np.bincount(ends, minlength=nn)
    total = np.zeros((nn, k))
    np.add.at(total, ends, W)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = total / count[:, None]
    fitted = np.linalg.eigvalsh(A)[:, 0] > WELL_POSED * np.maximum(count, 1)
    tensors = np.full((nn, 3, k), np.nan)
    if fitted.any():
        tensors[fitted] = np.linalg.solve(A[fitted], b[fitted])
    return tensors, mean, fitted


def transfer(x: np.ndarray, bars_old: np.ndarray, values_old: np.ndarray,
             bars_new: np.ndarray, rule: str = "tensor") -> np.ndarray:
    """Per-bar values for ``bars_new`` by the nodal tensors (3.26)-(3.28).

    Parameters
    ----------
    x : (nodes, 2) array
        Positions at the change (the directions n are taken there).
    bars_old : (nb_old, 2) int array
        The bars before.
    values_old : (nb_old, k) or (nb_old,) array
        Their values (resting lengths L, or any per-bar quantity).
    bars_new : (nb_new, 2) int array
        The bars after.
    rule : {"tensor", "mean"}
        "tensor": the nodal tensors (lengths); "mean": every node the mean of its old
        bars' values (the fallback, for states that are not lengths).

    Returns
    -------
    (nb_new, k) or (nb_new,) array
        A bar present before (either node order) keeps its value exactly; a new bar i-j
        gets the mean of ``n . L^i n`` and ``n . L^j n``, each node's tensor fitted to
        its old bars, with the fallbacks of the module doc.
    """
    x = np.asarray(x, float)
    old = np.sort(np.asarray(bars_old, np.int64).reshape(-1, 2), axis=1)
    new = np.sort(np.asarray(bars_new, np.int64).reshape(-1, 2), axis=1)
    V = np.asarray(values_old, float)
    flat = V.ndim == 1
    V = V.reshape(len(old), -1)
    nn = len(x)
    key_old, key_new = old[:, 0] * nn + old[:, 1], new[:, 0] * nn + new[:, 1]
    order = np.argsort(key_old)
    pos = np.searchsorted(key_old[order], key_new)
    pos = np.minimum(pos, max(len(old) - 1, 0))
    kept = (key_old[order][pos] == key_new) if len(old) else np.zeros(len(new), bool)
    out = np.empty((len(new), V.shape[1]))
    out[kept] = V[order[pos[kept]]]
    born = np.flatnonzero(~kept)
    if born.size:
        # the tensors of the new bars' end nodes only, from the old bars at them
        nodes, ends = np.unique(new[born], return_inverse=True)
        ends = ends.reshape(-1, 2)
        at = np.zeros(nn, bool)
        at[nodes] = True
        near = at[old[:, 0]] | at[old[:, 1]]
        tensors, mean, fitted = nodal_tensors(x, old[near], V[near], nodes)
        _, rows = _directions(x, new[born])
        if rule == "mean":
            fitted = np.zeros_like(fitted)
        elif rule != "tensor":
            raise ValueError(f"rule = {rule!r}: must be 'tensor' or 'mean'")
        guess = [np.where(fitted[e][:, None],
                          np.einsum("bm,bmk->bk", rows, np.nan_to_num(tensors[e])),
                          mean[e]) for e in ends.T]
        alone = ~np.isfinite(guess[0]) & ~np.isfinite(guess[1])
        if alone.any():
            i, j = new[born][np.flatnonzero(alone.any(axis=1))[0]]
            raise ValueError(f"new bar {i}-{j}: neither node had a bar before, nothing "
                             f"to transfer from")
        with np.errstate(invalid="ignore"):
            out[born] = np.nanmean(np.stack(guess), axis=0)
    return out[:, 0] if flat else out


def state_rule(name: str) -> str:
    """How a law state is transferred: "tensor" for resting lengths (``L``, a branch's
    ``0_L``), "mean" for the others (porosity ``P``, viscous strain ``ev``): they are
    not lengths along a direction, and a mean stays within their neighbours' range (an
    admissible porosity stays admissible), which a tensor extrapolation need not."""
    return "tensor" if name.rpartition("_")[2] in LENGTHS else "mean"


def transfer_states(x: np.ndarray, bars_old: np.ndarray, states_old: np.ndarray,
                    names, bars_new: np.ndarray) -> np.ndarray:
    """Every law state (columns of ``states_old``, named ``names`` = ``law.states``) for
    ``bars_new``, each by its :func:`state_rule`; shape (nb_new, len(names))."""
    Z = np.asarray(states_old, float).reshape(len(bars_old), len(names))
    out = np.empty((len(bars_new), len(names)))
    for rule in ("tensor", "mean"):
        cols = [k for k, name in enumerate(names) if state_rule(name) == rule]
        if cols:
            out[:, cols] = transfer(x, bars_old, Z[:, cols], bars_new, rule)
    return out


def rest_lengths(X: np.ndarray, bars: np.ndarray) -> np.ndarray:
    """Stress-free lengths L0 of bars: their length in the reference configuration X,
    |X_j - X_i| (the thesis's L_0,ij = l_0,ij, also for a bar created by remodelling)."""
    bars = np.asarray(bars, np.int64).reshape(-1, 2)
    return np.linalg.norm(X[bars[:, 1]] - X[bars[:, 0]], axis=1)
