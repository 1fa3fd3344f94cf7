"""Numba kernels of the incrementally maintained SPG: a hashed cell grid, neighbour rows and their local repair.

Each live node i keeps a *row*: every other live node within its knowledge radius ``rho_i``, sorted by
(distance, id), in a fixed-width slot of flat arrays. Invariants (``docs/spatial.md``):

1. the row holds exactly the live nodes j != i with ``d(i, j) <= rho_i``;
2. ``rho_i <= T``;
3. the row holds at least m nodes, or ``rho_i = T``.

Then ``r_m(i)`` is the row's m-th distance (or exceeds T), so the out-set ``O(i)`` is a prefix of the row. An
inserted point p enters the rows of the nodes with ``d(i, p) <= rho_i`` (a *stab* query); a row that outgrows
its slot is cut between two distinct distances (never inside a tie), which lowers ``rho_i``. A deleted point
leaves the rows that hold it (the same stab query on its coordinates); only a row left with fewer than m nodes
(and ``rho_i < T``) is searched again. Rows are filled from the m + slack nearest neighbours.

The grid hashes cells of side c to slots (open addressing), so that empty space costs nothing; c bounds the
radii of all but a few "big" nodes, which the stab query checks one by one. Distances are summed left to right
as numpy does (pairwise for 8 or more columns), so that they are bit-identical to the static builder's.
"""
from __future__ import annotations

import numpy as np
from numba import njit, prange

#: Relative margin (in cell sides) on every grid bound: covers the rounding of a cell coordinate.
MARGIN = 1e-6
#: A node whose radius exceeds this fraction of the cell side is "big": checked by brute force in stabs.
BIG_FRACTION = 0.999
#: A grid of at most this many points is read whole instead of cell by cell (the recent grid, usually).
SMALL = 256
#: Grid-order node state below this: a dead node (-1: live, but not stabbed through the grid).
DEAD = -2.0


# ------------------------------------------------------------------------------------------ distances
@njit(inline="always")
def _dist(A, i, B, j):
    """``||A[i] - B[j]||`` with numpy's summation order (bit-identical to ``sqrt((diff * diff).sum(-1))``)."""
    k = A.shape[1]
    if k < 8:
        s = 0.0
        for c in range(k):
            diff = A[i, c] - B[j, c]
            s += diff * diff
        return np.sqrt(s)
    # numpy's pairwise sum of a short contiguous row: eight accumulators, then the remainder.
    r0 = r1 = r2 = r3 = r4 = r5 = r6 = r7 = 0.0
    d = A[i, 0] - B[j, 0]; r0 = d * d
    d = A[i, 1] - B[j, 1]; r1 = d * d
    d = A[i, 2] - B[j, 2]; r2 = d * d
    d = A[i, 3] - B[j, 3]; r3 = d * d
    d = A[i, 4] - B[j, 4]; r4 = d * d
    d = A[i, 5] - B[j, 5]; r5 = d * d
    d = A[i, 6] - B[j, 6]; r6 = d * d
    d = A[i, 7] - B[j, 7]; r7 = d * d
    c = 8
    while c + 8 <= k:
        d = A[i, c] - B[j, c]; r0 += d * d
        d = A[i, c + 1] - B[j, c + 1]; r1 += d * d
        d = A[i, c + 2] - B[j, c + 2]; r2 += d * d
        d = A[i, c + 3] - B[j, c + 3]; r3 += d * d
        d = A[i, c + 4] - B[j, c + 4]; r4 += d * d
        d = A[i, c + 5] - B[j, c + 5]; r5 += d * d
        d = A[i, c + 6] - B[j, c + 6]; r6 += d * d
        d = A[i, c + 7] - B[j, c + 7]; r7 += d * d
        c += 8
    s = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    while c < k:
        d = A[i, c] - B[j, c]
        s += d * d
        c += 1
    return np.sqrt(s)


@njit(cache=True)
def pair_dist(X, i, j):
    """``||X[i] - X[j]||`` as every kernel here computes it (for tests against numpy's formula)."""
    return _dist(X, i, X, j)


# ----------------------------------------------------------------------------------------------- grid
@njit(inline="always")
def _cell_of(x, q, origin, inv_h, out):
    for d in range(x.shape[1]):
        v = np.floor((x[q, d] - origin[d]) * inv_h)
        # Far outside any sane extent: clamped (still a valid cell, so answers stay exact).
        out[d] = np.int64(min(max(v, -4e18), 4e18))


@njit(inline="always")
def _slot(tab, cell):
    """Slot of ``cell`` in the table, or ``-1 - s`` with s the empty slot where it would go.

    The hash mixes all coordinates but the last and adds the last, so that the cells of a column (the last
    coordinate running) sit in neighbouring slots and their points next to each other."""
    dim = cell.shape[0]
    mask = tab.shape[0] - 1
    h = np.uint64(1469598103934665603)
    for d in range(dim - 1):
        h = (h ^ np.uint64(cell[d])) * np.uint64(1099511628211)
    h = (h ^ (h >> np.uint64(29))) + np.uint64(cell[dim - 1])
    s = np.int64(h & np.uint64(mask))
    while tab[s, dim + 1] > 0:
        same = True
        for d in range(dim):
            if tab[s, d] != cell[d]:
                same = False
                break
        if same:
            return s
        s = (s + 1) & mask
    return -1 - s


@njit(cache=True)
def grid_build(X, ids, origin, inv_h):
    """A hashed grid of the points ``X[ids]``: ``(tab, gids, gX)``.

    Slot s of ``tab`` (shape (size, dim + 2)) holds a cell's coordinates, the start of its points in ``gids``
    and their count (0: an empty slot); ``gX`` is a copy of their coordinates in the same order, so that a cell
    is read contiguously. Points are laid out in slot order.
    """
    n = ids.shape[0]
    dim = X.shape[1]
    size = 16
    while size < 2 * n:
        size *= 2
    tab = np.zeros((size, dim + 2), np.int64)
    slot_of = np.empty(n, np.int64)
    cell = np.empty(dim, np.int64)
    for t in range(n):
        _cell_of(X, ids[t], origin, inv_h, cell)
        s = _slot(tab, cell)
        if s < 0:
            s = -1 - s
            tab[s, :dim] = cell
        tab[s, dim + 1] += 1
        slot_of[t] = s
    acc = 0
    for s in range(size):
        tab[s, dim] = acc
        acc += tab[s, dim + 1]
    fill = tab[:, dim].copy()
    gids = np.empty(n, np.int64)
    gX = np.empty((n, dim), np.float64)
    for t in range(n):
        s = slot_of[t]
        gids[fill[s]] = ids[t]
        gX[fill[s], :] = X[ids[t], :]
        fill[s] += 1
    return tab, gids, gX


# ------------------------------------------------------------------------------------ sorted buffers
@njit(inline="always")
def _push(bd, bi, n, cap, d, j):
    """Insert (d, j) into the ascending (distance, id) buffer of ``n`` entries (at most ``cap``); new n."""
    if n == cap:
        if d > bd[cap - 1] or (d == bd[cap - 1] and j > bi[cap - 1]):
            return n
        t = cap - 1
    else:
        t = n
        n += 1
    while t > 0 and (bd[t - 1] > d or (bd[t - 1] == d and bi[t - 1] > j)):
        bd[t] = bd[t - 1]
        bi[t] = bi[t - 1]
        t -= 1
    bd[t] = d
    bi[t] = j
    return n


@njit(inline="always")
def _odometer(off, r):
    """Advance the offset vector through the cube [-r, r]^dim, the last coordinate fastest (the cells of a
    column lie in neighbouring slots); False when done."""
    for d in range(off.shape[0] - 1, -1, -1):
        if off[d] < r:
            off[d] += 1
            return True
        off[d] = -r
    return False


@njit(inline="always")
def _locate(Q, q, origin, inv_h, base, frac):
    """Cell of ``Q[q]`` and the position inside it (0 <= frac < 1, in cell sides)."""
    for d in range(Q.shape[1]):
        v = (Q[q, d] - origin[d]) * inv_h
        f = np.floor(v)
        base[d] = np.int64(min(max(f, -4e18), 4e18))
        frac[d] = min(max(v - f, 0.0), 1.0)


@njit(inline="always")
def _box2(off, frac):
    """Squared distance (in cell sides) from the point at ``frac`` in its cell to the cell at offset ``off``."""
    s = 0.0
    for d in range(off.shape[0]):
        o = off[d]
        if o < 0:
            t = frac[d] + (-o - 1)
        elif o > 0:
            t = o - frac[d]
        else:
            t = 0.0
        s += t * t
    return s


@njit(inline="always")
def _reach2(r_h):
    """Squared bound (in cell sides) that a cell's box distance must pass to be read, with rounding slack."""
    b = r_h * (1.0 + MARGIN) + MARGIN
    return b * b


@njit(inline="always")
def _scan_range(Q, q, qid, lo, hi, gids, gX, gS, T, bd, bi, n, cap):
    """Push the live entries ``lo:hi`` of a grid's storage within T of ``Q[q]`` (other than ``qid``)."""
    for e in range(lo, hi):
        if gS[e] > DEAD:
            j = gids[e]
            if j != qid:
                d = _dist(gX, e, Q, q)
                if d <= T:
                    n = _push(bd, bi, n, cap, d, j)
    return n


@njit(inline="always")
def _scan_cell(Q, q, qid, cell, tab, gids, gX, gS, T, bd, bi, n, cap):
    s = _slot(tab, cell)
    if s >= 0:
        dim = cell.shape[0]
        n = _scan_range(Q, q, qid, tab[s, dim], tab[s, dim] + tab[s, dim + 1], gids, gX, gS, T, bd, bi, n, cap)
    return n


@njit(inline="always")
def _scan_all(Q, q, qid, gids, gX, gS, T, bd, bi, n, cap):
    return _scan_range(Q, q, qid, 0, gids.shape[0], gids, gX, gS, T, bd, bi, n, cap)


@njit(inline="always")
def _knn_one(Q, q, qid, A, B, ncells, SA, SB, origin, inv_h, h, T, bd, bi, cap, cell, base, off, frac):
    """The ``cap`` nearest live nodes (other than ``qid``) within T of ``Q[q]``, sorted; returns how many.

    A and B are two grids (tuples from :func:`grid_build`) with the same origin and cell side h, holding
    ``ncells`` occupied cells together. Rings of cells are read outwards; a cell farther than the current
    cap-th distance (or T) is skipped."""
    dim = Q.shape[1]
    _locate(Q, q, origin, inv_h, base, frac)
    T_h = T * inv_h
    n = 0
    small = B[1].shape[0] <= SMALL
    if small:
        n = _scan_all(Q, q, qid, B[1], B[2], SB, T, bd, bi, n, cap)
    r = 0
    while True:
        if (2.0 * r + 1.0) ** dim > 4.0 * ncells + 64.0:
            # The cube outgrew the occupied cells: read every point once instead.
            n = 0
            n = _scan_all(Q, q, qid, A[1], A[2], SA, T, bd, bi, n, cap)
            n = _scan_all(Q, q, qid, B[1], B[2], SB, T, bd, bi, n, cap)
            return n
        off[:] = -r
        while True:
            ring = False
            for d in range(dim):
                if off[d] == r or off[d] == -r:
                    ring = True
                    break
            if ring:  # ring r only: the cube inside it was read before
                bound = bd[cap - 1] * inv_h if n == cap else T_h
                if _box2(off, frac) <= _reach2(min(bound, T_h)):
                    for d in range(dim):
                        cell[d] = base[d] + off[d]
                    n = _scan_cell(Q, q, qid, cell, A[0], A[1], A[2], SA, T, bd, bi, n, cap)
                    if not small:
                        n = _scan_cell(Q, q, qid, cell, B[0], B[1], B[2], SB, T, bd, bi, n, cap)
            if not _odometer(off, r):
                break
        # Every unread point is farther than r cells from Q[q].
        lim = (r - MARGIN) * h
        if lim > T or (n == cap and bd[cap - 1] < lim):
            return n
        r += 1


@njit(parallel=True, cache=True)
def knn_rows(Q, qids, A, B, ncells, SA, SB, origin, inv_h, h, T, cap, m, bd, bi, nfound, cnt, rho, rad):
    """For each query node, its ``cap`` nearest others, and the row they give (see :func:`decide_row`).

    ``bd``/``bi`` (nq, cap) receive the sorted candidates, ``nfound`` how many; ``cnt``/``rho`` the row length
    and knowledge radius; ``rad`` the radius of a full radius search where the row would cut a tie (else -1).
    """
    nq = Q.shape[0]
    dim = Q.shape[1]
    for q in prange(nq):
        cell = np.empty(dim, np.int64)
        base = np.empty(dim, np.int64)
        off = np.empty(dim, np.int64)
        frac = np.empty(dim, np.float64)
        n = _knn_one(Q, q, qids[q], A, B, ncells, SA, SB, origin, inv_h, h, T, bd[q], bi[q], cap, cell, base, off,
                     frac)
        nfound[q] = n
        cnt[q], rho[q], rad[q] = decide_row(bd[q], n, cap, m, T)


@njit(cache=True)
def decide_rows(bd, nfound, cap, m, T, cnt, rho, rad):
    for q in range(bd.shape[0]):
        cnt[q], rho[q], rad[q] = decide_row(bd[q], nfound[q], cap, m, T)


@njit(inline="always")
def decide_row(bd, n, cap, m, T):
    """``(count, rho, radius)`` of a row from the sorted distances of the ``cap`` nearest (``n`` found).

    Fewer than cap found: all nodes within T are known (rho = T). Otherwise the row is the longest prefix of at
    least m entries that ends before a change of distance; none: a radius search (radius >= 0) must collect
    the tie group."""
    if n < cap:
        return n, T, -1.0
    k = cap - 1  # keep at most cap - 1: the cap-th tells whether the cut splits a tie
    j = k
    while j >= m and j >= 1 and not (bd[j - 1] < bd[j]):
        j -= 1
    if j >= m and j >= 1:
        return j, bd[j - 1], -1.0
    return 0, 0.0, bd[k]


@njit(inline="always")
def _radius_range(Q, q, qid, lo, hi, gids, gX, gS, r, bd, bi, total, width):
    """Push the live entries ``lo:hi`` of a grid's storage within ``r`` of ``Q[q]`` (other than ``qid``) while
    fewer than ``width`` are held, and count the rest; returns the new count."""
    for e in range(lo, hi):
        j = gids[e]
        if j != qid and gS[e] > DEAD:
            d = _dist(gX, e, Q, q)
            if d <= r:
                if total < width:
                    total = _push(bd, bi, total, width, d, j)
                else:
                    total += 1
    return total


@njit(parallel=True, cache=True)
def radius_rows(Q, qids, A, B, ncells, SA, SB, origin, inv_h, radius, width, out_d, out_i, out_n):
    """All live nodes (other than ``qids[q]``) within ``radius[q]`` of each query, sorted, up to ``width``;
    ``out_n[q]`` is the full count (larger than width: call again wider)."""
    nq = Q.shape[0]
    dim = Q.shape[1]
    for q in prange(nq):
        cell = np.empty(dim, np.int64)
        base = np.empty(dim, np.int64)
        off = np.empty(dim, np.int64)
        frac = np.empty(dim, np.float64)
        r = radius[q]
        _locate(Q, q, origin, inv_h, base, frac)
        total = 0
        bd = out_d[q]
        bi = out_i[q]
        reach = r * inv_h * (1.0 + MARGIN) + MARGIN + 1.0
        brute = not (reach < 1e6) or (2.0 * np.floor(reach) + 1.0) ** dim > 4.0 * ncells + 64.0
        lim2 = _reach2(r * inv_h)
        for g in range(2):
            G = A if g == 0 else B
            gS = SA if g == 0 else SB
            tab = G[0]
            gids = G[1]
            gX = G[2]
            if brute or (g == 1 and gids.shape[0] <= SMALL):
                total = _radius_range(Q, q, qids[q], 0, gids.shape[0], gids, gX, gS, r, bd, bi, total, width)
                continue
            R = np.int64(np.floor(reach))
            off[:] = -R
            while True:
                if _box2(off, frac) <= lim2:
                    for d in range(dim):
                        cell[d] = base[d] + off[d]
                    s = _slot(tab, cell)
                    if s >= 0:
                        total = _radius_range(Q, q, qids[q], tab[s, dim], tab[s, dim] + tab[s, dim + 1], gids, gX,
                                              gS, r, bd, bi, total, width)
                if not _odometer(off, R):
                    break
        out_n[q] = total


# --------------------------------------------------------------------------------------------- stabs
@njit(inline="always")
def _stab_range(Q, q, qid, lo, hi, gids, gX, gS, out_i, out_d, o, n, cap):
    """Count (and write, while under ``cap``) the entries ``lo:hi`` of a grid's storage whose stab radius reaches
    ``Q[q]`` (other than ``qid``); returns the new count."""
    for e in range(lo, hi):
        r = gS[e]
        if r >= 0.0:
            dj = _dist(gX, e, Q, q)
            if dj <= r:
                j = gids[e]
                if j != qid:
                    if n < cap:
                        out_i[o + n] = j
                        out_d[o + n] = dj
                    n += 1
    return n


@njit(inline="always")
def _stab_one(Q, q, qid, A, B, SA, SB, origin, inv_h, reach, bigids, bigr, X, cell, base, off, frac, out_i, out_d,
              o, cap):
    """Nodes i (not qid) with ``d(i, Q[q]) <= S_i``: in the grid cells within ``reach`` cell sides of Q[q] (S:
    the grid-order stab radii, negative for nodes left to the big list), then the big nodes one by one. Writes
    the first ``cap`` from ``o``; returns how many there are."""
    dim = Q.shape[1]
    _locate(Q, q, origin, inv_h, base, frac)
    R = np.int64(np.ceil(reach))
    lim2 = _reach2(reach)
    n = 0
    for g in range(2):
        G = A if g == 0 else B
        gS = SA if g == 0 else SB
        tab = G[0]
        gids = G[1]
        gX = G[2]
        if g == 1 and gids.shape[0] <= SMALL:
            n = _stab_range(Q, q, qid, 0, gids.shape[0], gids, gX, gS, out_i, out_d, o, n, cap)
            continue
        off[:] = -R
        while True:
            if _box2(off, frac) <= lim2:
                for d in range(dim):
                    cell[d] = base[d] + off[d]
                s = _slot(tab, cell)
                if s >= 0:
                    n = _stab_range(Q, q, qid, tab[s, dim], tab[s, dim] + tab[s, dim + 1], gids, gX, gS, out_i,
                                    out_d, o, n, cap)
            if not _odometer(off, R):
                break
    for t in range(bigids.shape[0]):
        j = bigids[t]
        if j != qid:
            dj = _dist(X, j, Q, q)
            if dj <= bigr[t]:
                if n < cap:
                    out_i[o + n] = j
                    out_d[o + n] = dj
                n += 1
    return n


@njit(parallel=True, cache=True)
def stab(Q, qids, A, B, SA, SB, bigids, bigr, X, origin, inv_h, reach, offsets, caps, out_i, out_d, out_count):
    """For each query row q, the nodes it stabs (:func:`_stab_one`): up to ``caps[q]`` of them written from
    ``offsets[q]``, the full count in ``out_count[q]`` (rows over their cap: call again with room)."""
    nq = Q.shape[0]
    dim = Q.shape[1]
    for q in prange(nq):
        cell = np.empty(dim, np.int64)
        base = np.empty(dim, np.int64)
        off = np.empty(dim, np.int64)
        frac = np.empty(dim, np.float64)
        out_count[q] = _stab_one(Q, q, qids[q], A, B, SA, SB, origin, inv_h, reach, bigids, bigr, X, cell, base,
                                 off, frac, out_i, out_d, offsets[q], caps[q])


# --------------------------------------------------------------------------------------- row updates
@njit(cache=True)
def remove_from_rows(targets, gone, Lid, Ld, cnt):
    """Remove node ``gone[e]`` from the row of ``targets[e]`` for every pair e."""
    for e in range(targets.shape[0]):
        i = targets[e]
        g = gone[e]
        n = cnt[i]
        t = 0
        while t < n and Lid[i, t] != g:
            t += 1
        if t == n:
            continue
        for u in range(t, n - 1):
            Lid[i, u] = Lid[i, u + 1]
            Ld[i, u] = Ld[i, u + 1]
        cnt[i] = n - 1


@njit(cache=True)
def add_to_rows(start, targets, new, dist, Lid, Ld, cnt, rho, m, width):
    """Add node ``new[e]`` at distance ``dist[e]`` to the row of ``targets[e]`` (pairs from ``start`` on) where
    it lies within the row's radius; a row longer than ``width`` is cut at the last change of distance at or
    after m. Returns -1, or the pair after which a row could not be cut (the caller widens the rows and resumes
    from the next pair)."""
    for e in range(start, targets.shape[0]):
        i = targets[e]
        d = dist[e]
        if not (d <= rho[i]):
            continue
        j = new[e]
        n = cnt[i]
        t = n
        while t > 0 and (Ld[i, t - 1] > d or (Ld[i, t - 1] == d and Lid[i, t - 1] > j)):
            Ld[i, t] = Ld[i, t - 1]
            Lid[i, t] = Lid[i, t - 1]
            t -= 1
        Ld[i, t] = d
        Lid[i, t] = j
        n += 1
        cnt[i] = n
        if n > width:
            k = width
            while k >= m and k >= 1 and not (Ld[i, k - 1] < Ld[i, k]):
                k -= 1
            if k >= m and k >= 1:
                cnt[i] = k
                rho[i] = Ld[i, k - 1]
            else:
                return e
    return -1


@njit(parallel=True, cache=True)
def store_rows(qids, bd, bi, cnt, rho, Lid, Ld, Lcnt, Lrho):
    for q in prange(qids.shape[0]):
        i = qids[q]
        n = cnt[q]
        for t in range(n):
            Lid[i, t] = bi[q, t]
            Ld[i, t] = bd[q, t]
        Lcnt[i] = n
        Lrho[i] = rho[q]


# ------------------------------------------------------------------------------------------ read-out
@njit(parallel=True, cache=True)
def out_radii(ids, Ld, cnt, m, T, out):
    """``r_i = min(r_m(i), T)`` of each node from its row (the m-th distance, or T when the row is shorter)."""
    for q in prange(ids.shape[0]):
        i = ids[q]
        out[q] = Ld[i, m - 1] if cnt[i] >= m else T


@njit(cache=True)
def out_sets(ids, row_of, Lid, Ld, cnt, m, T):
    """The out-sets ``O(i)`` (row numbers) of the nodes ``ids``: ``(counts, flat)``."""
    n = ids.shape[0]
    counts = np.empty(n, np.int64)
    total = 0
    for q in range(n):
        i = ids[q]
        r = Ld[i, m - 1] if cnt[i] >= m else T
        k = 0
        while k < cnt[i] and Ld[i, k] <= r:
            k += 1
        counts[q] = k
        total += k
    flat = np.empty(total, np.int64)
    o = 0
    for q in range(n):
        i = ids[q]
        for k in range(counts[q]):
            flat[o] = row_of[Lid[i, k]]
            o += 1
    return counts, flat
