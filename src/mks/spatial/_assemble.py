"""Numba kernels that turn directed neighbour sets into the symmetric SPG in O(edges).

The union "j in N(i) or i in N(j)" needs, for each directed edge, a membership test in the other row. Rows are
short (about m entries), so a linear scan per edge beats any sort of the whole edge list; that loop cannot be
vectorised, hence numba.
"""
from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _contains(didx, a, b, value):
    for u in range(a, b):
        if didx[u] == value:
            return True
    return False


@njit(cache=True)
def union_degree(pos, dptr, didx):
    """Degree of each row in the union graph. Row i's directed set is ``didx[dptr[pos[i]]:dptr[pos[i] + 1]]``."""
    n = pos.shape[0]
    deg = np.zeros(n, np.int64)
    for i in range(n):
        a = dptr[pos[i]]
        b = dptr[pos[i] + 1]
        deg[i] += b - a
        for t in range(a, b):
            j = didx[t]
            if not _contains(didx, dptr[pos[j]], dptr[pos[j] + 1], i):
                deg[j] += 1
    return deg


@njit(cache=True)
def union_fill(pos, dptr, didx, indptr, out):
    """Fill ``out`` (the CSR indices of the union graph) and sort every row ascending."""
    n = pos.shape[0]
    cur = indptr[:-1].copy()
    for i in range(n):
        a = dptr[pos[i]]
        b = dptr[pos[i] + 1]
        for t in range(a, b):
            j = didx[t]
            out[cur[i]] = j
            cur[i] += 1
            if not _contains(didx, dptr[pos[j]], dptr[pos[j] + 1], i):
                out[cur[j]] = i
                cur[j] += 1
    for i in range(n):
        lo = indptr[i]
        hi = indptr[i + 1]
        for s in range(lo + 1, hi):  # insertion sort: rows are short
            v = out[s]
            t = s - 1
            while t >= lo and out[t] > v:
                out[t + 1] = out[t]
                t -= 1
            out[t + 1] = v


@njit(cache=True)
def row_distances(X, indptr, indices, out):
    """``out[e] = ||X[i] - X[indices[e]]||`` for each entry e of row i, summing squares left to right.

    The summation order equals numpy's for fewer than 8 columns, so these values are bit-identical to
    :func:`mks.spatial.kdtree.pair_distances` there; callers use numpy for wider rows.
    """
    n = indptr.shape[0] - 1
    k = X.shape[1]
    for i in range(n):
        for e in range(indptr[i], indptr[i + 1]):
            j = indices[e]
            s = 0.0
            for c in range(k):
                diff = X[j, c] - X[i, c]
                s += diff * diff
            out[e] = np.sqrt(s)


@njit(cache=True)
def knn_distances(points, queries, idx, out):
    """``out[q, c] = ||points[idx[q, c]] - queries[q]||`` (inf where idx < 0), summing squares left to right.

    Returns a bool array: rows whose distances are not strictly increasing (ties or tree rounding), which the
    caller must sort by (distance, index). Bit-identical to numpy for fewer than 8 columns.
    """
    nq, kc = idx.shape
    dim = points.shape[1]
    unsorted = np.zeros(nq, np.bool_)
    for q in range(nq):
        prev = -1.0
        for c in range(kc):
            j = idx[q, c]
            if j < 0:
                out[q, c] = np.inf
                continue
            s = 0.0
            for t in range(dim):
                diff = points[j, t] - queries[q, t]
                s += diff * diff
            d = np.sqrt(s)
            out[q, c] = d
            if d <= prev:
                unsorted[q] = True
            prev = d
    return unsorted
