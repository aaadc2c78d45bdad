"""Assembly by constant scatter maps: per-bar values into global vectors and matrices.

Every global quantity of the DAE (residual, iteration matrix, condensed stiffness,
reaction forces) is a signed sum of per-bar kernel outputs.  Where each output goes is
computed once, as a sparse matrix A with ``global_data = A @ per_bar_values``; inside
a CasADi graph that product is one sparse multiplication (``dm(A)``).
"""

import casadi as ca
import numpy as np
import scipy.sparse as sp


def dm(a):
    """A CasADi DM; a sparse matrix through its CSC arrays as lists (6x faster than
    DM(scipy))."""
    if sp.issparse(a):
        a = sp.csc_matrix(a)
        a.sum_duplicates()
        # lists convert to CasADi's vectors several times faster than numpy arrays
        return ca.DM(ca.Sparsity(a.shape[0], a.shape[1], a.indptr.tolist(),
                                 a.indices.tolist()), a.data.tolist())
    # a contiguous array converts ~20x faster than a strided view (a transpose)
    return ca.DM(np.ascontiguousarray(a, float))


def csc_assembler(rows, cols, src, sign, n, n_src):
    """CSC pattern of an n x n matrix whose entries are signed sums of source values.

    Parameters
    ----------
    rows, cols, src, sign : int arrays of equal length
        Entry ``k`` adds ``sign[k] * source[src[k]]`` at (rows[k], cols[k]).
    n, n_src : int
        Matrix size and number of source values.

    Returns
    -------
    pattern_rows, pattern_cols, indptr : int32 arrays
        The CSC pattern (diagonal included, so that a shift never changes it).
    A : scipy.sparse.csc_matrix
        ``data = A @ sources`` gives the CSC data in that pattern.
    """
    diag = np.arange(n)
    keys = np.concatenate([cols * n + rows, diag * n + diag])
    # a stable sort by (key, source): the triplets come in runs of ascending keys
    # (Layout.block_triplets), which a merge sort takes as they are (at 2000 cells,
    # 143,302 entries in 23 runs, 0.4x np.unique's quicksort), and the sources of one
    # pattern entry ascending make A's rows sorted as they are built
    wide = n * n * max(n_src, 1) < 2 ** 62
    order = np.argsort(keys * n_src + np.concatenate([src, np.zeros(n, src.dtype)])
                       if wide else keys, kind="stable")
    ordered = keys[order]
    first = np.empty(ordered.size, bool)
    first[:1] = True
    np.not_equal(ordered[1:], ordered[:-1], out=first[1:])
    unique = ordered[first]
    inverse = np.empty(keys.size, np.int64)
    inverse[order] = np.cumsum(first) - 1
    inverse = inverse[:rows.size]
    pattern_rows = (unique % n).astype(np.int32)
    pattern_cols = (unique // n).astype(np.int32)
    indptr = np.searchsorted(pattern_cols, np.arange(n + 1)).astype(np.int32)
    # A's rows are the pattern's entries, built row-wise from the order above and
    # transposed to CSC by counting: the matrix of SciPy's COO conversion, unsorted
    at = order[order < rows.size]
    counts = np.bincount(inverse, minlength=unique.size)
    A = sp.csr_matrix((sign[at].astype(float), src[at],
                       np.concatenate([[0], np.cumsum(counts)])),
                      shape=(unique.size, n_src))
    if not A.has_sorted_indices:
        A.sort_indices()
    return pattern_rows, pattern_cols, indptr, A.tocsc()
