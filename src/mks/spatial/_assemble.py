"""Numba kernels that turn directed neighbour sets into the symmetric SPG in O(edges).

The union "j in N(i) or i in N(j)" needs, for each directed edge, a membership test in the other row. Rows are
short (about m entries), so a linear scan per edge beats any sort of the whole edge list; that loop cannot be
vectorised, hence numba. ``knn_distances`` fuses the gather, the distance and the sortedness test that numpy would
do in three (Q, k, dim) temporaries.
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
def union_degree(dptr, didx):
    """Degree of each row in the union graph; row p's directed set is ``didx[dptr[p]:dptr[p + 1]]``.

    Rows are numbered in a spatially coherent order, so that the rows a scan visits are close in memory.
    """
    n = dptr.shape[0] - 1
    deg = np.zeros(n, np.int64)
    for p in range(n):
        a = dptr[p]
        b = dptr[p + 1]
        deg[p] += b - a
        for t in range(a, b):
            q = didx[t]
            if not _contains(didx, dptr[q], dptr[q + 1], p):
                deg[q] += 1
    return deg


@njit(cache=True)
def union_fill(dptr, didx, indptr, out):
    """Fill ``out`` (the CSR indices of the union graph, same row numbering)."""
    n = dptr.shape[0] - 1
    cur = indptr[:-1].copy()
    for p in range(n):
        for t in range(dptr[p], dptr[p + 1]):
            q = didx[t]
            out[cur[p]] = q
            cur[p] += 1
            if not _contains(didx, dptr[q], dptr[q + 1], p):
                out[cur[q]] = p
                cur[q] += 1


@njit(cache=True)
def permute_rows(order, pos, indptr_loc, idx_loc, indptr, out):
    """Rows back to input numbering: row i is local row ``pos[i]``, labels mapped by ``order``; rows sorted."""
    n = pos.shape[0]
    for i in range(n):
        p = pos[i]
        a = indptr_loc[p]
        o = indptr[i]
        m = indptr_loc[p + 1] - a
        for t in range(m):
            out[o + t] = order[idx_loc[a + t]]
        for s in range(o + 1, o + m):  # insertion sort: rows are short
            v = out[s]
            t = s - 1
            while t >= o and out[t] > v:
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
