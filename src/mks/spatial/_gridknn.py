"""Exact k-nearest-neighbour search over a uniform grid of cells, for 3-D points (numba, parallel over cells).

The points are sorted into cubic cells of side h (Morton order of the cells, so that nearby cells are stored
nearby), and the occupied cells are found through an open-addressing hash table: a cloud on a surface in a large
bounding box costs one entry per occupied cell, not one per cell of its box. A query scans its own cell, then
the cells of growing Chebyshev rings around it, nearest first, skipping a cell whose box is farther than the
current k-th candidate, and stops once the k-th distance is no larger than the distance from the query to the
outside of the scanned block. The answer is therefore exact; a query that would need more than a few rings (an
outlier far from the rest) is reported unresolved, for the caller's k-d tree.

The side h is chosen from the data: the point-weighted mean occupancy of a cell (points sharing a query's cell,
estimated on a sample of queries) is steered to a target, whatever the intrinsic dimension of the cloud (volume,
surface or curve). Very uneven clouds (a dense clump in a sparse cloud, many coincident points) make some cells
crowded; :func:`build` reports the expected work, so that callers can fall back to a tree.

Distances are summed left to right over the three coordinates (``dx*dx + dy*dy + dz*dz``), as
:func:`mks.spatial.kdtree.exact_distances` does, so the distances that decide a result are bit-identical to it.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

_EMPTY = np.uint64(0xFFFFFFFFFFFFFFFF)
_GOLD = np.uint64(0x9E3779B97F4A7C15)
#: Cells per axis are limited to 2^21 (three 21-bit Morton coordinates in one 64-bit key).
MAX_CELLS_AXIS = 1 << 21
#: Target point-weighted occupancy of a cell, per neighbour wanted (tuned on uniform and surface clouds).
OCCUPANCY_PER_K = 1.0
#: A threshold below the k-th distance shrinks the cells at most this many times.
MAX_SHRINK = 1.5
#: Rings of cells looked up once per cell and shared by its queries.
RING0 = 1
#: Further rings a query may add on its own before it is reported unresolved.
EXTRA_RINGS = 6
#: Relative slack on box distances and on the covered radius (far above the rounding of a cell coordinate).
SLACK = 1e-9


class Grid:
    """The sorted points and the cell tables of a grid (see :func:`build`)."""

    __slots__ = ("order", "pts", "cstart", "ccoord", "tkeys", "tvals", "shift", "lo", "h", "dims", "work",
                 "eps", "sparse")

    def __init__(self, order, pts, cstart, ccoord, tkeys, tvals, shift, lo, h, dims, work, eps, sparse):
        self.order, self.pts, self.cstart, self.ccoord = order, pts, cstart, ccoord
        self.tkeys, self.tvals, self.shift = tkeys, tvals, shift
        self.lo, self.h, self.dims, self.work, self.eps = lo, h, dims, work, eps
        #: Fraction of sampled points with fewer than k points in their block of 27 cells (they need more rings).
        self.sparse = sparse

    def suitable(self, k: int, max_crowding: float = 8.0, max_sparse: float = 0.05) -> bool:
        """Whether the grid serves k-NN queries well: cells not crowded (a dense clump), few points isolated
        (a sparse part of the cloud); otherwise a k-d tree does better."""
        return self.work <= max_crowding * max(2.0, OCCUPANCY_PER_K * k) and self.sparse <= max_sparse

    @property
    def n_cells(self) -> int:
        return len(self.cstart) - 1


# ------------------------------------------------------------------------------------------- keys
@njit(cache=True, inline="always")
def _spread(v):
    v = np.uint64(v) & np.uint64(0x1FFFFF)
    v = (v | (v << np.uint64(32))) & np.uint64(0x1F00000000FFFF)
    v = (v | (v << np.uint64(16))) & np.uint64(0x1F0000FF0000FF)
    v = (v | (v << np.uint64(8))) & np.uint64(0x100F00F00F00F00F)
    v = (v | (v << np.uint64(4))) & np.uint64(0x10C30C30C30C30C3)
    v = (v | (v << np.uint64(2))) & np.uint64(0x1249249249249249)
    return v


@njit(cache=True, inline="always")
def _key(ix, iy, iz):
    return _spread(ix) | (_spread(iy) << np.uint64(1)) | (_spread(iz) << np.uint64(2))


@njit(cache=True, inline="always")
def _cell_of(x, lo, inv_h, dim):
    c = np.int64(math.floor((x - lo) * inv_h))
    if c < 0:
        return np.int64(0)
    if c >= dim:
        return np.int64(dim - 1)
    return c


@njit(parallel=True, cache=True)
def _codes(P, lo, inv_h, dims):
    n = P.shape[0]
    out = np.empty(n, np.uint64)
    for i in prange(n):
        out[i] = _key(_cell_of(P[i, 0], lo[0], inv_h, dims[0]), _cell_of(P[i, 1], lo[1], inv_h, dims[1]),
                      _cell_of(P[i, 2], lo[2], inv_h, dims[2]))
    return out


@njit(cache=True, inline="always")
def _slot(key, shift):
    return np.int64((key * _GOLD) >> np.uint64(shift))


@njit(cache=True)
def _sample_occupancy(codes, sample_codes, bits):
    """Mean over the sample of the number of points sharing each sampled point's cell."""
    size = 1 << bits
    shift = 64 - bits
    keys = np.full(size, _EMPTY, np.uint64)
    cnt = np.zeros(size, np.int64)
    for c in sample_codes:
        s = _slot(c, shift)
        while keys[s] != _EMPTY and keys[s] != c:
            s = (s + 1) & (size - 1)
        keys[s] = c
    for c in codes:
        s = _slot(c, shift)
        while True:
            k = keys[s]
            if k == c:
                cnt[s] += 1
                break
            if k == _EMPTY:
                break
            s = (s + 1) & (size - 1)
    tot = 0
    for c in sample_codes:
        s = _slot(c, shift)
        while keys[s] != c:
            s = (s + 1) & (size - 1)
        tot += cnt[s]
    return tot / len(sample_codes)


@njit(cache=True)
def _cells(codes_sorted, pts_sorted, lo, inv_h, dims):
    """Cell starts, cell coordinates and the hash table of the occupied cells of Morton-sorted points."""
    n = codes_sorted.shape[0]
    nc = 1
    for i in range(1, n):
        if codes_sorted[i] != codes_sorted[i - 1]:
            nc += 1
    cstart = np.empty(nc + 1, np.int64)
    ccoord = np.empty((nc, 3), np.int64)
    bits = 1
    while (1 << bits) < 2 * nc:
        bits += 1
    size = 1 << bits
    shift = 64 - bits
    tkeys = np.full(size, _EMPTY, np.uint64)
    tvals = np.empty(size, np.int64)
    c = -1
    work = 0.0
    for i in range(n):
        if i == 0 or codes_sorted[i] != codes_sorted[i - 1]:
            if c >= 0:
                m = i - cstart[c]
                work += m * m
            c += 1
            cstart[c] = i
            for a in range(3):
                ccoord[c, a] = _cell_of(pts_sorted[i, a], lo[a], inv_h, dims[a])
            s = _slot(codes_sorted[i], shift)
            while tkeys[s] != _EMPTY:
                s = (s + 1) & (size - 1)
            tkeys[s] = codes_sorted[i]
            tvals[s] = c
    m = n - cstart[c]
    work += m * m
    cstart[nc] = n
    return cstart, ccoord, tkeys, tvals, shift, work


@njit(cache=True, inline="always")
def _lookup(tkeys, tvals, shift, key):
    size = tkeys.shape[0]
    s = _slot(key, shift)
    while True:
        k = tkeys[s]
        if k == key:
            return tvals[s]
        if k == _EMPTY:
            return -1
        s = (s + 1) & (size - 1)


@njit(cache=True)
def _gather(P, order):
    n = order.shape[0]
    out = np.empty((n, 3))
    for i in range(n):
        j = order[i]
        out[i, 0] = P[j, 0]
        out[i, 1] = P[j, 1]
        out[i, 2] = P[j, 2]
    return out


def _choose_h(P: np.ndarray, lo: np.ndarray, span: np.ndarray, k: int, rng_seed: int = 0) -> float:
    """A cell side whose point-weighted occupancy is about ``OCCUPANCY_PER_K * k`` (a few trial passes)."""
    n = len(P)
    target = max(2.0, OCCUPANCY_PER_K * k)
    ext = float(span.max())
    if ext <= 0:
        return 1.0
    floor = ext * 1e-6
    vol = float(np.prod(np.maximum(span, floor)))
    h = (vol * target / n) ** (1.0 / 3.0)
    ns = min(n, 2048)
    sample = np.random.default_rng(rng_seed).choice(n, ns, replace=False) if ns < n else np.arange(n)
    bits = 1
    while (1 << bits) < 2 * ns:
        bits += 1
    dim_est = 2.0
    prev = None
    for _ in range(6):
        h = max(h, ext / (MAX_CELLS_AXIS - 1))
        dims = np.minimum(np.floor(span / h).astype(np.int64) + 1, MAX_CELLS_AXIS)
        codes = _codes(P, lo, 1.0 / h, dims)
        occ = _sample_occupancy(codes, codes[sample], bits)
        if 0.7 * target <= occ <= 1.4 * target:
            break
        if prev is not None and prev[1] != occ and occ > 1.0 and prev[1] > 1.0:
            d = math.log((occ - 1.0) / (prev[1] - 1.0)) / math.log(h / prev[0])
            dim_est = min(3.0, max(1.0, d))
        prev = (h, occ)
        grow = (max(target - 1.0, 0.5) / max(occ - 1.0, 0.05)) ** (1.0 / dim_est)
        h *= min(max(grow, 0.125), 8.0)
    return h


def build(P: np.ndarray, k: int, max_radius: float = math.inf) -> Grid | None:
    """The grid of finite 3-D points ``P`` (N, 3) for k-NN queries with about ``k`` neighbours.

    ``max_radius``: no answer reaches farther (the SPG's T); cells are then made no larger than about it, so
    that one ring of cells covers every query and the cells beyond T are skipped. Returns None where a grid
    does not fit (all points equal, or no extent to speak of against the coordinates' magnitude).
    """
    P = np.ascontiguousarray(P, dtype=np.float64)
    n = len(P)
    lo = P.min(axis=0)
    span = P.max(axis=0) - lo
    mag = float(np.abs(P).max()) if n else 0.0
    if n < 2 or not np.isfinite(span).all() or not span.max() > 0:
        return None
    h = _choose_h(P, lo, span, k)
    if max_radius < h:
        h = max(float(max_radius), h / MAX_SHRINK)
    if not (h > 1e-9 * max(mag, 1e-300)):
        return None
    dims = np.minimum(np.floor(span / h).astype(np.int64) + 1, MAX_CELLS_AXIS)
    codes = _codes(P, lo, 1.0 / h, dims)
    order = np.argsort(codes)
    pts = _gather(P, order)
    cstart, ccoord, tkeys, tvals, shift, work = _cells(codes[order], pts, lo, 1.0 / h, dims)
    eps = SLACK * (h + mag)
    ns = min(n, 1024)
    sample = np.random.default_rng(1).choice(n, ns, replace=False) if ns < n else np.arange(n)
    sparse = _sparse_fraction(np.sort(sample), cstart, ccoord, tkeys, tvals, shift, dims, _OFFS, k)
    return Grid(order.astype(np.int64), pts, cstart, ccoord, tkeys, tvals, int(shift), lo, float(h), dims,
                float(work) / n, eps, sparse)


@njit(cache=True)
def _sparse_fraction(sample, cstart, ccoord, tkeys, tvals, shift, dims, offs, k):
    """Fraction of the sampled positions (ascending) whose 27-cell block holds fewer than k points."""
    nbc = np.empty(offs.shape[0], np.int64)
    c = 0
    bad = 0
    for p in sample:
        while cstart[c + 1] <= p:
            c += 1
        _neighbour_cells(c, offs, ccoord, tkeys, tvals, shift, dims, nbc)
        tot = 0
        for t in range(offs.shape[0]):
            if nbc[t] >= 0:
                tot += cstart[nbc[t] + 1] - cstart[nbc[t]]
        if tot < k:
            bad += 1
    return bad / max(1, sample.shape[0])


def _offsets(R: int) -> np.ndarray:
    r = np.arange(-R, R + 1)
    o = np.stack(np.meshgrid(r, r, r, indexing="ij"), axis=-1).reshape(-1, 3)
    key = np.abs(o).max(axis=1) * 1000 + (o * o).sum(axis=1)
    return np.ascontiguousarray(o[np.argsort(key, kind="stable")], dtype=np.int64)


_OFFS = _offsets(RING0)


# ---------------------------------------------------------------------------------------------- scan
@njit(cache=True, inline="always")
def _box_d2(qx, qy, qz, cx, cy, cz, lo, h):
    d2 = 0.0
    a = lo[0] + cx * h
    if qx < a:
        d2 += (a - qx) * (a - qx)
    elif qx > a + h:
        d2 += (qx - a - h) * (qx - a - h)
    a = lo[1] + cy * h
    if qy < a:
        d2 += (a - qy) * (a - qy)
    elif qy > a + h:
        d2 += (qy - a - h) * (qy - a - h)
    a = lo[2] + cz * h
    if qz < a:
        d2 += (a - qz) * (a - qz)
    elif qz > a + h:
        d2 += (qz - a - h) * (qz - a - h)
    return d2


@njit(cache=True, inline="always")
def _scan_cell(c, pts, cstart, qx, qy, qz, bs, bi, rank):
    """Merge the points of cell c into the k best (bs squared distances ascending, bi positions); equal
    distances are ordered by ``rank`` (the input row), so that the answer does not depend on the scan order."""
    K = bs.shape[0]
    for j in range(cstart[c], cstart[c + 1]):
        dx = pts[j, 0] - qx
        dy = pts[j, 1] - qy
        dz = pts[j, 2] - qz
        s = dx * dx + dy * dy + dz * dz
        last = bs[K - 1]
        if s < last or (s == last and bi[K - 1] >= 0 and rank[j] < rank[bi[K - 1]]):
            rj = rank[j]
            t = K - 1
            while t > 0 and (bs[t - 1] > s or (bs[t - 1] == s and rank[bi[t - 1]] > rj)):
                bs[t] = bs[t - 1]
                bi[t] = bi[t - 1]
                t -= 1
            bs[t] = s
            bi[t] = j


@njit(cache=True, inline="always")
def _covered(qx, qy, qz, cx, cy, cz, R, lo, h, dims):
    """Distance from the query to the outside of the block of cells within Chebyshev distance R of its cell
    (inf on a side where the block reaches the edge of the grid: no point lies beyond it)."""
    cov = np.inf
    q3 = (qx, qy, qz)
    c3 = (cx, cy, cz)
    for a in range(3):
        if c3[a] - R > 0:
            cov = min(cov, q3[a] - (lo[a] + (c3[a] - R) * h))
        if c3[a] + R < dims[a] - 1:
            cov = min(cov, lo[a] + (c3[a] + R + 1) * h - q3[a])
    return cov


@njit(cache=True, inline="always")
def _radius_of(bs, bi, q, mm, weights, weighted):
    """Current radius: the m-th smallest distance from row q to another row (inf if not yet reached)."""
    if not weighted:
        # self is at distance 0, so the (m+1)-th candidate is the m-th other row
        return math.sqrt(bs[mm]) if mm < bs.shape[0] else np.inf
    cum = weights[q] - 1
    if cum >= mm:
        return 0.0
    for t in range(bs.shape[0]):
        j = bi[t]
        if j < 0:
            break
        if j == q:
            continue
        cum += weights[j]
        if cum >= mm:
            return math.sqrt(bs[t])
    return np.inf


@njit(cache=True)
def _knn_query(q, c, nbc, offs, pts, cstart, ccoord, tkeys, tvals, shift, lo, h, dims, eps, bs, bi,
               mode, mm, T, weights, weighted, max_ring, rank):
    """Scan for query point q (sorted position) of cell c; returns the ring reached, or -1 if unresolved.

    mode 0: k-NN, stop when the k-th distance is covered. mode 1: SPG, stop when ``min(r_m, T)`` is covered.
    """
    K = bs.shape[0]
    for t in range(K):
        bs[t] = np.inf
        bi[t] = -1
    qx = pts[q, 0]
    qy = pts[q, 1]
    qz = pts[q, 2]
    cx = ccoord[c, 0]
    cy = ccoord[c, 1]
    cz = ccoord[c, 2]
    T2 = T * T
    for t in range(nbc.shape[0]):
        cc = nbc[t]
        if cc < 0:
            continue
        lim = min(bs[K - 1], T2)
        if lim < np.inf:
            d2 = _box_d2(qx, qy, qz, cx + offs[t, 0], cy + offs[t, 1], cz + offs[t, 2], lo, h)
            if d2 > lim * (1.0 + 4 * SLACK) + eps * eps:
                continue
        _scan_cell(cc, pts, cstart, qx, qy, qz, bs, bi, rank)
    R = RING0
    while True:
        if mode == 0:
            need = math.sqrt(bs[K - 1])
        else:
            need = min(_radius_of(bs, bi, q, mm, weights, weighted), T)
        if need <= _covered(qx, qy, qz, cx, cy, cz, R, lo, h, dims) - eps:
            return R
        if R >= max_ring:
            return -1
        R += 1
        lim = min(bs[K - 1], T2)
        for dx in range(-R, R + 1):
            ix = cx + dx
            if ix < 0 or ix >= dims[0]:
                continue
            for dy in range(-R, R + 1):
                iy = cy + dy
                if iy < 0 or iy >= dims[1]:
                    continue
                edge = abs(dx) == R or abs(dy) == R
                step = 1 if edge else 2 * R
                dz = -R
                while dz <= R:
                    iz = cz + dz
                    if 0 <= iz < dims[2]:
                        lim = min(bs[K - 1], T2)
                        ok = True
                        if lim < np.inf:
                            d2 = _box_d2(qx, qy, qz, ix, iy, iz, lo, h)
                            ok = d2 <= lim * (1.0 + 4 * SLACK) + eps * eps
                        if ok:
                            cc = _lookup(tkeys, tvals, shift, _key(ix, iy, iz))
                            if cc >= 0:
                                _scan_cell(cc, pts, cstart, qx, qy, qz, bs, bi, rank)
                    dz += step


@njit(cache=True, inline="always")
def _neighbour_cells(c, offs, ccoord, tkeys, tvals, shift, dims, nbc):
    for t in range(offs.shape[0]):
        ix = ccoord[c, 0] + offs[t, 0]
        iy = ccoord[c, 1] + offs[t, 1]
        iz = ccoord[c, 2] + offs[t, 2]
        if ix < 0 or iy < 0 or iz < 0 or ix >= dims[0] or iy >= dims[1] or iz >= dims[2]:
            nbc[t] = -1
        else:
            nbc[t] = _lookup(tkeys, tvals, shift, _key(ix, iy, iz))


_BLOCK = 64  # cells per parallel work item


@njit(parallel=True, cache=True)
def _knn_kernel(pts, cstart, ccoord, tkeys, tvals, shift, lo, h, dims, eps, offs, k, max_ring, order):
    """k nearest points of every point: squared distances and sorted positions (n, k), -1 rows unresolved."""
    n = pts.shape[0]
    nc = cstart.shape[0] - 1
    D2 = np.empty((n, k))
    I = np.empty((n, k), np.int64)
    ok = np.ones(n, np.bool_)
    nblk = (nc + _BLOCK - 1) // _BLOCK
    dummy = np.ones(1, np.int64)
    for b in prange(nblk):
        bs = np.empty(k)
        bi = np.empty(k, np.int64)
        nbc = np.empty(offs.shape[0], np.int64)
        for c in range(b * _BLOCK, min(nc, (b + 1) * _BLOCK)):
            _neighbour_cells(c, offs, ccoord, tkeys, tvals, shift, dims, nbc)
            for q in range(cstart[c], cstart[c + 1]):
                R = _knn_query(q, c, nbc, offs, pts, cstart, ccoord, tkeys, tvals, shift, lo, h, dims, eps,
                               bs, bi, 0, 0, np.inf, dummy, False, max_ring, order)
                if R < 0:
                    ok[q] = False
                for t in range(k):
                    D2[q, t] = bs[t]
                    I[q, t] = bi[t]
    return D2, I, ok


@njit(cache=True, inline="always")
def covariance_into(pts, ids, n_valid, out, o):  # pragma: no cover - compiled
    """``out[o]`` = the covariance (xx xy xz yy yz zz) of the rows ``pts[ids]``, the ids below 0 or from
    ``n_valid`` on left out; NaN with fewer than 3. Shared by the grid k-NN normals and
    :func:`mks.geometry._normals_kernels.gather_cov`, so both sum in one order."""
    cnt = 0
    sx = sy = sz = 0.0
    sxx = sxy = sxz = syy = syz = szz = 0.0
    for t in range(ids.shape[0]):
        j = ids[t]
        if j < 0 or j >= n_valid:
            continue
        x = pts[j, 0]
        y = pts[j, 1]
        z = pts[j, 2]
        cnt += 1
        sx += x
        sy += y
        sz += z
        sxx += x * x
        sxy += x * y
        sxz += x * z
        syy += y * y
        syz += y * z
        szz += z * z
    if cnt < 3:
        for e in range(6):
            out[o, e] = np.nan
        return
    mx = sx / cnt
    my = sy / cnt
    mz = sz / cnt
    out[o, 0] = sxx / cnt - mx * mx
    out[o, 1] = sxy / cnt - mx * my
    out[o, 2] = sxz / cnt - mx * mz
    out[o, 3] = syy / cnt - my * my
    out[o, 4] = syz / cnt - my * mz
    out[o, 5] = szz / cnt - mz * mz


@njit(parallel=True, cache=True)
def _cov_kernel(pts, cstart, ccoord, tkeys, tvals, shift, lo, h, dims, eps, offs, k, max_ring, order, out):
    """Covariance (xx xy xz yy yz zz) of the k nearest points (itself included) of every point, written to
    ``out[order[q]]``; returns the sorted positions of unresolved queries as a mask."""
    n = pts.shape[0]
    nc = cstart.shape[0] - 1
    ok = np.ones(n, np.bool_)
    nblk = (nc + _BLOCK - 1) // _BLOCK
    dummy = np.ones(1, np.int64)
    for b in prange(nblk):
        bs = np.empty(k)
        bi = np.empty(k, np.int64)
        nbc = np.empty(offs.shape[0], np.int64)
        for c in range(b * _BLOCK, min(nc, (b + 1) * _BLOCK)):
            _neighbour_cells(c, offs, ccoord, tkeys, tvals, shift, dims, nbc)
            for q in range(cstart[c], cstart[c + 1]):
                R = _knn_query(q, c, nbc, offs, pts, cstart, ccoord, tkeys, tvals, shift, lo, h, dims, eps,
                               bs, bi, 0, 0, np.inf, dummy, False, max_ring, order)
                if R < 0:
                    ok[q] = False
                    continue
                covariance_into(pts, bi, pts.shape[0], out, order[q])
    return ok


@njit(parallel=True, cache=True)
def _spg_kernel(pts, cstart, ccoord, tkeys, tvals, shift, lo, h, dims, eps, offs, m, T, weights, weighted,
                max_ring, ids, order):
    """Out-sets of the SPG rows in sorted numbering: ``ids[q, :count[q]]`` (sorted positions, no self).

    status[q]: 0 done, 1 ties at the radius (more rows within it than the m + 2 kept: see :func:`_tie_sets`),
    2 unresolved (a far outlier: the caller's tree). ``rad[q]`` is ``min(r_m, T)``, ``ring[q]`` the ring
    whose block covers it.
    """
    n = pts.shape[0]
    nc = cstart.shape[0] - 1
    K = m + 2
    count = np.zeros(n, np.int64)
    status = np.zeros(n, np.int8)
    rad = np.empty(n)
    ring = np.zeros(n, np.int64)
    nblk = (nc + _BLOCK - 1) // _BLOCK
    for b in prange(nblk):
        bs = np.empty(K)
        bi = np.empty(K, np.int64)
        nbc = np.empty(offs.shape[0], np.int64)
        for c in range(b * _BLOCK, min(nc, (b + 1) * _BLOCK)):
            _neighbour_cells(c, offs, ccoord, tkeys, tvals, shift, dims, nbc)
            for q in range(cstart[c], cstart[c + 1]):
                R = _knn_query(q, c, nbc, offs, pts, cstart, ccoord, tkeys, tvals, shift, lo, h, dims, eps,
                               bs, bi, 1, m, T, weights, weighted, max_ring, order)
                if R < 0:
                    status[q] = 2
                    continue
                r = min(_radius_of(bs, bi, q, m, weights, weighted), T)
                rad[q] = r
                ring[q] = R
                if bi[K - 1] >= 0 and math.sqrt(bs[K - 1]) <= r:
                    status[q] = 1
                    continue
                o = 0
                for t in range(K):
                    j = bi[t]
                    if j < 0 or math.sqrt(bs[t]) > r:
                        break
                    if j != q:
                        ids[q, o] = j
                        o += 1
                count[q] = o
    return count, status, rad, ring


@njit(parallel=True, cache=True)
def _tie_sets(pts, cstart, ccoord, tkeys, tvals, shift, dims, rows, rad, ring, cell_of_row, ptr, out, fill):
    """Every sorted position within ``rad[q]`` of each row q in ``rows`` (ring ``ring[q]`` covers it):
    counts (fill False) or the sets themselves into ``out[ptr[t]:]`` (fill True)."""
    nr = rows.shape[0]
    cnt = np.zeros(nr, np.int64)
    for t in prange(nr):
        q = rows[t]
        c = cell_of_row[q]
        R = ring[q]
        r = rad[q]
        qx = pts[q, 0]
        qy = pts[q, 1]
        qz = pts[q, 2]
        o = 0
        for dx in range(-R, R + 1):
            ix = ccoord[c, 0] + dx
            if ix < 0 or ix >= dims[0]:
                continue
            for dy in range(-R, R + 1):
                iy = ccoord[c, 1] + dy
                if iy < 0 or iy >= dims[1]:
                    continue
                for dz in range(-R, R + 1):
                    iz = ccoord[c, 2] + dz
                    if iz < 0 or iz >= dims[2]:
                        continue
                    cc = _lookup(tkeys, tvals, shift, _key(ix, iy, iz))
                    if cc < 0:
                        continue
                    for j in range(cstart[cc], cstart[cc + 1]):
                        if j == q:
                            continue
                        ex = pts[j, 0] - qx
                        ey = pts[j, 1] - qy
                        ez = pts[j, 2] - qz
                        if math.sqrt(ex * ex + ey * ey + ez * ez) <= r:
                            if fill:
                                out[ptr[t] + o] = j
                            o += 1
        cnt[t] = o
    return cnt


@njit(cache=True)
def _row_cells(cstart, n):
    out = np.empty(n, np.int64)
    for c in range(cstart.shape[0] - 1):
        for q in range(cstart[c], cstart[c + 1]):
            out[q] = c
    return out


@njit(parallel=True, cache=True)
def _compact(count, ids, dptr, out):
    for q in prange(count.shape[0]):
        o = dptr[q]
        for t in range(count[q]):
            out[o + t] = ids[q, t]


@njit(parallel=True, cache=True)
def _place(rows, tptr, tie_ids, dptr, flat):
    for t in prange(rows.shape[0]):
        o = dptr[rows[t]]
        for u in range(tptr[t], tptr[t + 1]):
            flat[o + u - tptr[t]] = tie_ids[u]


# -------------------------------------------------------------------------------------------- public
def knn(grid: Grid, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The k nearest indexed points of every indexed point (itself included), by squared distance.

    Returns ``(D2, I, ok)`` in the grid's sorted numbering (``grid.order[p]`` is the input row of position p):
    squared distances (n, k) ascending, positions (n, k) (-1 where fewer than k points exist), and a mask of
    the rows answered (the others are far outliers for a tree). Ties at the k-th distance are cut by input row (the lower first).
    """
    return _knn_kernel(grid.pts, grid.cstart, grid.ccoord, grid.tkeys, grid.tvals, grid.shift, grid.lo, grid.h,
                       grid.dims, grid.eps, _OFFS, int(k), RING0 + EXTRA_RINGS, grid.order)


def knn_covariances(grid: Grid, k: int, out: np.ndarray) -> np.ndarray:
    """Covariance of each point's k nearest points (itself included) into ``out[row]`` (rows in input
    numbering); returns the input rows that were not answered (far outliers), for a tree."""
    ok = _cov_kernel(grid.pts, grid.cstart, grid.ccoord, grid.tkeys, grid.tvals, grid.shift, grid.lo, grid.h,
                     grid.dims, grid.eps, _OFFS, int(k), RING0 + EXTRA_RINGS, grid.order, out)
    return grid.order[~ok]


def spg_out_sets(grid: Grid, m: int, T: float, weights: np.ndarray | None, itype=np.int32
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The SPG out-sets ``{j != i : d(i, j) <= min(r_m(i), T)}`` of every point, in sorted numbering.

    Returns ``(counts, ids, unresolved)``: set sizes (n,) and the concatenated sets (sorted positions) of the
    positions in order, and the positions left for a tree (their counts are 0 and their sets empty here).
    """
    n = len(grid.pts)
    ids = np.empty((n, m), dtype=itype)
    w = np.ones(1, np.int64) if weights is None else np.ascontiguousarray(weights[grid.order], dtype=np.int64)
    count, status, rad, ring = _spg_kernel(grid.pts, grid.cstart, grid.ccoord, grid.tkeys, grid.tvals, grid.shift,
                                           grid.lo, grid.h, grid.dims, grid.eps, _OFFS, int(m), float(T), w,
                                           weights is not None, RING0 + EXTRA_RINGS, ids, grid.order)
    ties = np.flatnonzero(status == 1)
    tie_ids = None
    if ties.size:
        cells = _row_cells(grid.cstart, n)
        args = (grid.pts, grid.cstart, grid.ccoord, grid.tkeys, grid.tvals, grid.shift, grid.dims, ties, rad, ring,
                cells)
        tc = _tie_sets(*args, np.zeros(1, np.int64), np.zeros(1, itype), False)
        tptr = np.zeros(len(ties) + 1, np.int64)
        np.cumsum(tc, out=tptr[1:])
        tie_ids = np.empty(int(tptr[-1]), dtype=itype)
        _tie_sets(*args, tptr, tie_ids, True)
        count[ties] = tc
    dptr = np.zeros(n + 1, np.int64)
    np.cumsum(count, out=dptr[1:])
    flat = np.empty(int(dptr[-1]), dtype=itype)
    plain = count.copy()
    plain[ties] = 0
    _compact(plain, ids, dptr, flat)
    del ids
    if tie_ids is not None:
        _place(ties, tptr, tie_ids, dptr, flat)
    return count, flat, np.flatnonzero(status == 2)
