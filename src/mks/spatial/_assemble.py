"""Numba kernels that turn directed neighbour sets into the symmetric SPG in O(edges).

The union "j in N(i) or i in N(j)": one scatter pass gives the reversed sets R(p) = {q : p in N(q)} (each
ascending), then every row is the merge of its sorted N(p) and R(p), in parallel. Rows are short (about m
entries), so this is O(edges) with no sort of the whole edge list; the loops cannot be vectorised, hence numba.
``knn_distances`` fuses the gather, the distance and the sortedness test that numpy would do in three (Q, k, dim)
temporaries. Kernels whose work is per row run with ``parallel=True``.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(parallel=True, cache=True)
def permute_rows(order, pos, indptr_loc, idx_loc, indptr, out):
    """Rows back to input numbering: row i is local row ``pos[i]``, labels mapped by ``order``; rows sorted."""
    n = pos.shape[0]
    for i in prange(n):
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


@njit(parallel=True, cache=True)
def row_distances(X, indptr, indices, out):
    """``out[e] = ||X[i] - X[indices[e]]||`` for each entry e of row i, summing squares left to right.

    The summation order equals numpy's for fewer than 8 columns, so these values are bit-identical to
    :func:`mks.spatial.kdtree.pair_distances` there; callers use numpy for wider rows.
    """
    n = indptr.shape[0] - 1
    k = X.shape[1]
    for i in prange(n):
        for e in range(indptr[i], indptr[i + 1]):
            j = indices[e]
            s = 0.0
            for c in range(k):
                diff = X[j, c] - X[i, c]
                s += diff * diff
            out[e] = np.sqrt(s)


@njit(parallel=True, cache=True)
def knn_distances(points, queries, idx, out):
    """``out[q, c] = ||points[idx[q, c]] - queries[q]||`` (inf where idx < 0), summing squares left to right.

    Returns a bool array: rows whose distances are not strictly increasing (ties or tree rounding), which the
    caller must sort by (distance, index). Bit-identical to numpy for fewer than 8 columns.
    """
    nq, kc = idx.shape
    dim = points.shape[1]
    unsorted = np.zeros(nq, np.bool_)
    for q in prange(nq):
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


@njit(cache=True)
def _mix(z):
    # splitmix64 finaliser: float bit patterns of grid values differ only in their high bits.
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return z ^ (z >> np.uint64(31))


@njit(cache=True)
def group_rows(bits):
    """Group equal rows in one pass (open-addressing hash of the rows' bit patterns).

    ``bits`` is the (n, k) uint64 view of float64 rows with negative zeros already made positive (then bit
    equality is value equality for finite values). Returns ``(group, first)``: the group of each row, numbered
    in order of first occurrence, and the first row of each group.
    """
    n, k = bits.shape
    size = 1
    while size < 2 * n:
        size <<= 1
    mask = np.uint64(size - 1)
    table = np.full(size, -1, np.int64)
    slot_group = np.empty(size, np.int64)
    group = np.empty(n, np.int64)
    first = np.empty(n, np.int64)
    ng = 0
    for i in range(n):
        h = np.uint64(0x9E3779B97F4A7C15)
        for c in range(k):
            h = _mix(h ^ _mix(bits[i, c] + np.uint64(0x9E3779B97F4A7C15)))
        s = np.int64(h & mask)
        while True:
            r = table[s]
            if r < 0:
                table[s] = i
                slot_group[s] = ng
                first[ng] = i
                group[i] = ng
                ng += 1
                break
            same = True
            for c in range(k):
                if bits[r, c] != bits[i, c]:
                    same = False
                    break
            if same:
                group[i] = slot_group[s]
                break
            s = (s + 1) & (size - 1)
    return group, first[:ng].copy()


@njit(cache=True)
def expand_degrees(group, mult, hptr, hidx):
    """Row degrees of the row graph of a location graph: a row joins every other row of its own location and
    every row of each adjacent location."""
    ng = mult.shape[0]
    size = np.empty(ng, np.int64)
    for g in range(ng):
        s = mult[g]
        for t in range(hptr[g], hptr[g + 1]):
            s += mult[hidx[t]]
        size[g] = s
    n = group.shape[0]
    deg = np.empty(n, np.int64)
    for i in range(n):
        deg[i] = size[group[i]] - 1
    return deg


@njit(cache=True)
def expand_fill(mptr, members, hptr, hidx, indptr, out):
    """Fill the sorted CSR indices of the row graph; ``members[mptr[g]:mptr[g + 1]]`` are location g's rows
    (ascending). Each location's neighbour list is built and sorted once, then copied to its rows."""
    ng = mptr.shape[0] - 1
    for g in range(ng):
        size = mptr[g + 1] - mptr[g]
        for t in range(hptr[g], hptr[g + 1]):
            v = hidx[t]
            size += mptr[v + 1] - mptr[v]
        buf = np.empty(size, members.dtype)
        o = 0
        for u in range(mptr[g], mptr[g + 1]):
            buf[o] = members[u]
            o += 1
        for t in range(hptr[g], hptr[g + 1]):
            v = hidx[t]
            for u in range(mptr[v], mptr[v + 1]):
                buf[o] = members[u]
                o += 1
        buf.sort()
        for u in range(mptr[g], mptr[g + 1]):
            i = members[u]
            o = indptr[i]
            for t in range(size):
                if buf[t] != i:
                    out[o] = buf[t]
                    o += 1


@njit(parallel=True, cache=True)
def relabel(values, table):
    """``values[t] = table[values[t]]`` in place."""
    for t in prange(values.shape[0]):
        values[t] = table[values[t]]


@njit(cache=True)
def transpose_sets(dptr, didx):
    """The reversed sets ``R(q) = {p : q in O(p)}`` as ``(rptr, ridx)``, each set ascending (one scatter pass)."""
    n = dptr.shape[0] - 1
    rptr = np.zeros(n + 1, np.int64)
    for t in range(didx.shape[0]):
        rptr[didx[t] + 1] += 1
    for p in range(n):
        rptr[p + 1] += rptr[p]
    cur = rptr[:-1].copy()
    ridx = np.empty(didx.shape[0], didx.dtype)
    for p in range(n):
        for t in range(dptr[p], dptr[p + 1]):
            q = didx[t]
            ridx[cur[q]] = p
            cur[q] += 1
    return rptr, ridx


@njit(parallel=True, cache=True)
def union_sorted_degree(dptr, didx, rptr, ridx):
    """Degree of each row of the union ``O(p) | R(p)``; sorts each ``O(p)`` in place on the way (rows short)."""
    n = dptr.shape[0] - 1
    deg = np.empty(n, np.int64)
    for p in prange(n):
        a = dptr[p]
        b = dptr[p + 1]
        for s in range(a + 1, b):
            v = didx[s]
            t = s - 1
            while t >= a and didx[t] > v:
                didx[t + 1] = didx[t]
                t -= 1
            didx[t + 1] = v
        i = a
        j = rptr[p]
        je = rptr[p + 1]
        c = 0
        while i < b or j < je:
            if j >= je or (i < b and didx[i] < ridx[j]):
                i += 1
            elif i >= b or ridx[j] < didx[i]:
                j += 1
            else:
                i += 1
                j += 1
            c += 1
        deg[p] = c
    return deg


@njit(parallel=True, cache=True)
def union_sorted_fill(dptr, didx, rptr, ridx, indptr, out):
    """Fill the union rows (ascending) into ``out``; ``O(p)`` must be sorted (:func:`union_sorted_degree`)."""
    n = dptr.shape[0] - 1
    for p in prange(n):
        i = dptr[p]
        b = dptr[p + 1]
        j = rptr[p]
        je = rptr[p + 1]
        o = indptr[p]
        while i < b or j < je:
            if j >= je or (i < b and didx[i] < ridx[j]):
                out[o] = didx[i]
                i += 1
            elif i >= b or ridx[j] < didx[i]:
                out[o] = ridx[j]
                j += 1
            else:
                out[o] = didx[i]
                i += 1
                j += 1
            o += 1
