"""The numba kernels of PPF: the pair table's keys, Hough voting, and greedy pose clustering.

Training and voting share one feature routine (:func:`pair_feature`), so a model pair and an identical scene pair
always quantize to the same key.

Voting runs over (model reference point x alpha) for each scene reference point (parallel over references).

For every scene reference ``s_r`` and every scene point ``s_i`` within the model diameter, the pair's feature is
looked up in the model table and each stored model pair ``(m_r, m_i)`` votes for ``(m_r, alpha)`` with
``alpha = phi_s - phi_m``. Improvements over Drost et al. (2010), after Hinterstoisser et al. (2016) and Vidal et
al. (2018):

- pairs whose normals are closer than ``min_normal_angle`` are skipped (as in training);
- a feature also looks up the neighbouring bin of every dimension whose value lies within ``spread`` of a bin
  edge, so noise that pushes a value over an edge still finds its model pairs;
- flags (one bit per alpha bin of ``phi_s``, per feature key) let a quantized (feature, phi_s) vote once per
  reference, so the many near-identical pairs of a flat patch do not swamp the accumulator;
- one scene pair gives each accumulator cell at most one vote.

Each reference returns its best ``n_peaks`` cells (those with at least ``peak_ratio`` of its maximum).
"""
from __future__ import annotations

import functools
import math
from concurrent.futures import ThreadPoolExecutor

import numba
import numpy as np

TWO_PI = 2.0 * math.pi


def grid_index(points: np.ndarray, cell: float) -> tuple[np.ndarray, ...]:
    """A uniform grid over points for radius queries of radius <= ``cell``.

    Returns ``(order, cell_keys, cell_start, cell_end, origin, dims, cell)``: point indices sorted by cell, the
    sorted distinct cell keys and each one's range in ``order``, the grid origin (3,), the grid size per axis (3,)
    and the cell edge.
    """
    p = np.ascontiguousarray(points, dtype=np.float64)
    order, cell_keys, cell_start, cell_end, origin, dims = _grid_build(p, float(cell))
    return order, cell_keys, cell_start, cell_end, origin, dims, float(cell)


@numba.njit(cache=True, nogil=True)
def _grid_build(p, cell):
    """The arrays of :func:`grid_index` in one pass each: cell keys, a stable LSD radix sort (16-bit digits, as
    many passes as the largest key needs) and the runs of equal keys."""
    n = len(p)
    origin = np.empty(3)
    for c in range(3):
        lo = p[0, c]
        for i in range(1, n):
            if p[i, c] < lo:
                lo = p[i, c]
        origin[c] = lo - 1e-9
    ijk = np.empty((n, 3), np.int64)
    dims = np.zeros(3, np.int64)
    for i in range(n):
        for c in range(3):
            v = np.int64(math.floor((p[i, c] - origin[c]) / cell))
            ijk[i, c] = v
            if v + 1 > dims[c]:
                dims[c] = v + 1
    key = np.empty(n, np.int64)
    kmax = 0
    for i in range(n):
        key[i] = (ijk[i, 0] * dims[1] + ijk[i, 1]) * dims[2] + ijk[i, 2]
        if key[i] > kmax:
            kmax = key[i]
    order = np.arange(n)
    tmp = np.empty(n, np.int64)
    count = np.empty(65537, np.int64)
    shift = 0
    while shift == 0 or (kmax >> shift) > 0:
        count[:] = 0
        for i in range(n):
            count[((key[order[i]] >> shift) & 0xFFFF) + 1] += 1
        for d in range(65536):
            count[d + 1] += count[d]
        for i in range(n):
            d = (key[order[i]] >> shift) & 0xFFFF
            tmp[count[d]] = order[i]
            count[d] += 1
        order, tmp = tmp, order
        shift += 16
        if shift >= 64:
            break
    n_cells = 0
    for i in range(n):
        if i == 0 or key[order[i]] != key[order[i - 1]]:
            n_cells += 1
    cell_keys = np.empty(n_cells, np.int64)
    cell_start = np.empty(n_cells, np.int64)
    cell_end = np.empty(n_cells, np.int64)
    c = -1
    for i in range(n):
        k = key[order[i]]
        if i == 0 or k != key[order[i - 1]]:
            c += 1
            cell_keys[c] = k
            cell_start[c] = i
            if c > 0:
                cell_end[c - 1] = i
    if n_cells > 0:
        cell_end[n_cells - 1] = n
    return order, cell_keys, cell_start, cell_end, origin, dims


@numba.njit(cache=True)
def _angle(ax, ay, az, bx, by, bz):
    cx = ay * bz - az * by
    cy = az * bx - ax * bz
    cz = ax * by - ay * bx
    return math.atan2(math.sqrt(cx * cx + cy * cy + cz * cz), ax * bx + ay * by + az * bz)


@numba.njit(cache=True)
def pair_feature(p1, n1, p2, n2):
    """``(|d|, angle(n1, d), angle(n2, d), angle(n1, n2))`` of one pair of oriented points (arrays of 3)."""
    dx = p2[0] - p1[0]
    dy = p2[1] - p1[1]
    dz = p2[2] - p1[2]
    return (math.sqrt(dx * dx + dy * dy + dz * dz), _angle(n1[0], n1[1], n1[2], dx, dy, dz),
            _angle(n2[0], n2[1], n2[2], dx, dy, dz), _angle(n1[0], n1[1], n1[2], n2[0], n2[1], n2[2]))


@numba.njit(cache=True)
def _key(f1, f2, f3, f4, distance_step, distance_bins, angle_bins):
    qd = int(math.floor(f1 / distance_step))
    if qd >= distance_bins or qd < 0:
        return -1
    s = angle_bins / math.pi
    q2 = min(int(math.floor(f2 * s)), angle_bins - 1)
    q3 = min(int(math.floor(f3 * s)), angle_bins - 1)
    q4 = min(int(math.floor(f4 * s)), angle_bins - 1)
    return ((qd * angle_bins + q2) * angle_bins + q3) * angle_bins + q4


@numba.njit(cache=True, nogil=True)
def _model_pair_rows(p, n, frames, lo, hi, distance_step, distance_bins, angle_bins, min_normal_angle):
    m = len(p)
    size = (hi - lo) * m
    keys = np.empty(size, np.int64)
    ref = np.empty(size, np.int32)
    phi = np.empty(size, np.float32)
    k = 0
    for i in range(lo, hi):
        for j in range(m):
            if j == i:
                continue
            f1, f2, f3, f4 = pair_feature(p[i], n[i], p[j], n[j])
            if f4 < min_normal_angle:
                continue
            key = _key(f1, f2, f3, f4, distance_step, distance_bins, angle_bins)
            if key < 0:
                continue
            dx = p[j, 0] - p[i, 0]
            dy = p[j, 1] - p[i, 1]
            dz = p[j, 2] - p[i, 2]
            vy = frames[i, 1, 0] * dx + frames[i, 1, 1] * dy + frames[i, 1, 2] * dz
            vz = frames[i, 2, 0] * dx + frames[i, 2, 1] * dy + frames[i, 2, 2] * dz
            keys[k] = key
            ref[k] = i
            phi[k] = math.atan2(vz, vy)
            k += 1
    return keys[:k].copy(), ref[:k].copy(), phi[:k].copy()


def model_pair_keys(p, n, frames, distance_step, distance_bins, angle_bins, min_normal_angle):
    """Key, reference index and planar angle of every ordered model pair that is kept (distance within the bins,
    normals at least ``min_normal_angle`` apart). Returns ``(keys int64, ref int32, phi float32)``.

    Blocks of reference rows run on a thread pool (the kernel releases the GIL; a ``parallel=True`` kernel
    would cost a minute of compilation).
    """
    m = len(p)
    rows = max(1, min(m, (1 << 22) // max(m, 1)))
    blocks = [(lo, min(m, lo + rows)) for lo in range(0, m, rows)]
    args = (float(distance_step), int(distance_bins), int(angle_bins), float(min_normal_angle))
    parts = _threaded(lambda b: _model_pair_rows(p, n, frames, b[0], b[1], *args), blocks)
    return (np.concatenate([q[0] for q in parts]), np.concatenate([q[1] for q in parts]),
            np.concatenate([q[2] for q in parts]))


def n_threads() -> int:
    """Threads for the kernels: numba's setting (``NUMBA_NUM_THREADS``)."""
    return max(1, int(numba.config.NUMBA_NUM_THREADS))


def _threaded(fn, items):
    items = list(items)
    workers = min(n_threads(), len(items))
    if workers <= 1:
        return [fn(it) for it in items]
    with ThreadPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(fn, items))


def radius_grid(points: np.ndarray, cell: float) -> tuple | None:
    """A grid over finite ``points`` (N, 3) for :func:`nearest_within`: :func:`grid_index` and the points in
    cell order. None when the cell keys would not fit in int64 (more than about 2**20 cells per axis)."""
    p = np.ascontiguousarray(points, dtype=np.float64)
    if len(p) == 0 or not cell > 0:
        return None
    lo, hi = _bounds(p)
    span = (hi - lo) / cell + 2.0
    if not np.isfinite(span).all() or float(np.prod(span)) > 2.0 ** 62:
        return None
    grid = grid_index(p, cell)
    return grid + (_take_rows(p, grid[0]),)


@numba.njit(cache=True, nogil=True)
def _bounds(p):
    lo = p[0].copy()
    hi = p[0].copy()
    for i in range(1, len(p)):
        for c in range(3):
            lo[c] = min(lo[c], p[i, c])
            hi[c] = max(hi[c], p[i, c])
    return lo, hi


@numba.njit(cache=True, nogil=True)
def _take_rows(p, rows):
    out = np.empty((len(rows), 3))
    for i in range(len(rows)):
        for c in range(3):
            out[i, c] = p[rows[i], c]
    return out


@numba.njit(cache=True, nogil=True)
def _first_at_least(keys, k):
    # A binary search by hand: np.searchsorted costs seconds of compilation.
    a, b = 0, len(keys)
    while a < b:
        mid = (a + b) >> 1
        if keys[mid] < k:
            a = mid + 1
        else:
            b = mid
    return a


@numba.njit(cache=True, nogil=True)
def _nearest_in_grid(q, order, cell_keys, cell_start, cell_end, origin, dims, cell, sorted_p, r, out_d, out_i):
    """For each query row: the nearest grid point closer than ``r`` (ties: the lower index), else inf and N (the
    convention of ``cKDTree.query`` with ``distance_upper_bound``)."""
    n = len(order)
    n_keys = len(cell_keys)
    r2 = r * r
    reach = int(math.ceil(r / cell))
    for t in range(len(q)):
        qx, qy, qz = q[t, 0], q[t, 1], q[t, 2]
        best = r2
        bi = n
        fx = (qx - origin[0]) / cell
        fy = (qy - origin[1]) / cell
        fz = (qz - origin[2]) / cell
        # Far outside the grid (or NaN): nothing within reach.
        if (fx > -reach - 1.0 and fx < dims[0] + reach + 1.0 and fy > -reach - 1.0 and fy < dims[1] + reach + 1.0
                and fz > -reach - 1.0 and fz < dims[2] + reach + 1.0):
            gx = int(math.floor(fx))
            gy = int(math.floor(fy))
            gz = int(math.floor(fz))
            z_lo = max(gz - reach, 0)
            z_hi = min(gz + reach, dims[2] - 1)
            for ix in range(max(gx - reach, 0), min(gx + reach + 1, dims[0])):
                for iy in range(max(gy - reach, 0), min(gy + reach + 1, dims[1])):
                    # The cells of one (ix, iy) column have consecutive keys: one search, then a scan.
                    base = (ix * dims[1] + iy) * dims[2]
                    c = _first_at_least(cell_keys, base + z_lo)
                    while c < n_keys and cell_keys[c] <= base + z_hi:
                        for oi in range(cell_start[c], cell_end[c]):
                            dx = sorted_p[oi, 0] - qx
                            dy = sorted_p[oi, 1] - qy
                            dz = sorted_p[oi, 2] - qz
                            dd = dx * dx + dy * dy + dz * dz
                            if dd < best or (dd == best and bi < n and order[oi] < bi):
                                best = dd
                                bi = order[oi]
                        c += 1
        if bi < n:
            out_d[t] = math.sqrt(best)
            out_i[t] = bi
        else:
            out_d[t] = math.inf
            out_i[t] = n


def nearest_within(grid: tuple, queries: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Nearest point of a :func:`radius_grid` to each query (Q, 3) among those closer than ``radius``: distances
    (Q,) and indices (Q,) into the grid's points, inf and N where there is none, as
    ``cKDTree.query(queries, distance_upper_bound=radius)`` returns them. Any ``radius`` works; one at most the
    grid's cell visits 27 cells per query."""
    order, cell_keys, cell_start, cell_end, origin, dims, cell, sorted_p = grid
    q = np.ascontiguousarray(queries, dtype=np.float64).reshape(-1, 3)
    out_d = np.empty(len(q))
    out_i = np.empty(len(q), np.int64)
    _nearest_in_grid(q, order, cell_keys, cell_start, cell_end, origin, dims, float(cell), sorted_p, float(radius),
                     out_d, out_i)
    return out_d, out_i


@numba.njit(cache=True, nogil=True)
def _gather(px, py, pz, sp, order, cell_keys, cell_start, cell_end, origin, dims, cell, r2, out):
    """Indices of the points within ``sqrt(r2)`` of ``(px, py, pz)`` (itself excluded) into ``out``; the count."""
    gx = int((px - origin[0]) / cell)
    gy = int((py - origin[1]) / cell)
    gz = int((pz - origin[2]) / cell)
    n = 0
    for ix in range(max(gx - 1, 0), min(gx + 2, dims[0])):
        for iy in range(max(gy - 1, 0), min(gy + 2, dims[1])):
            for iz in range(max(gz - 1, 0), min(gz + 2, dims[2])):
                ck = (ix * dims[1] + iy) * dims[2] + iz
                pos = _first_at_least(cell_keys, ck)
                if pos >= len(cell_keys) or cell_keys[pos] != ck:
                    continue
                for oi in range(cell_start[pos], cell_end[pos]):
                    j = order[oi]
                    dx = sp[j, 0] - px
                    dy = sp[j, 1] - py
                    dz = sp[j, 2] - pz
                    dd = dx * dx + dy * dy + dz * dz
                    if dd <= r2 and dd > 0.0:
                        out[n] = j
                        n += 1
    return n


@numba.njit(cache=True, nogil=True)
def _bin_range(q, limit, spread, is_distance):
    """First bin and bin count (1 or 2) of a feature value ``q`` in bin units: the neighbouring bin is added when
    ``q`` lies within ``spread`` of its edge."""
    b = int(math.floor(q))
    if b >= limit:
        if is_distance:
            return limit, 0
        b = limit - 1
    frac = q - b
    if frac < spread and b > 0:
        return b - 1, 2
    if frac > 1.0 - spread and b + 1 < limit:
        return b, 2
    return b, 1


#: Cells of :func:`cos_bin_table` over the cosine's range [-1, 1].
COS_CELLS = 1 << 13


@functools.lru_cache(maxsize=16)
def cos_bin_table(angle_bins: int, spread: float, cells: int = COS_CELLS) -> np.ndarray:
    """What :func:`_bin_range` answers for an angle, tabulated over its cosine, shape (cells,) int64.

    Cell ``k`` covers cosines ``[-1 + 2k / cells, -1 + 2(k + 1) / cells]``. Its entry is ``4 * first_bin + count``
    when every angle of the cell (widened by far more than the rounding of a cosine or an arc tangent) gets that
    answer, and -1 where a bin edge or a spread threshold lies inside: there the kernel computes the angle. The
    table thus gives exactly the bins of the arc tangent while skipping it for almost every pair.
    """
    k = np.arange(cells)
    c_lo = np.clip(-1.0 + 2.0 * k / cells - 1e-12, -1.0, 1.0)
    c_hi = np.clip(-1.0 + 2.0 * (k + 1) / cells + 1e-12, -1.0, 1.0)
    scale = angle_bins / math.pi
    q_lo = np.arccos(c_hi) * scale - 1e-9
    q_hi = np.arccos(c_lo) * scale + 1e-9
    # Where the answer changes: at every bin edge and at both spread thresholds of every bin.
    marks = np.sort(np.concatenate([np.arange(angle_bins + 1.0), np.arange(angle_bins) + spread,
                                    np.arange(angle_bins) + 1.0 - spread]))
    inside = np.searchsorted(marks, q_lo, side="right") != np.searchsorted(marks, q_hi, side="left")
    out = np.full(cells, -1, np.int64)
    for i in np.flatnonzero(~inside):
        first, count = _bin_range(0.5 * (q_lo[i] + q_hi[i]), angle_bins, spread, False)
        out[i] = 4 * first + count
    return out


@numba.njit(cache=True, nogil=True)
def _cos_cell(c, half_cells):
    """The :func:`cos_bin_table` cell of a cosine (clamped to [-1, 1]; NaN goes to the first cell)."""
    if c > 1.0:
        c = 1.0
    elif not c >= -1.0:
        c = -1.0
    return min(int((c + 1.0) * half_cells), int(2 * half_cells) - 1)


@numba.njit(cache=True, nogil=True)
def _top_cells(acc, touched, n_touched, n_peaks, top_v, top_c):
    """The ``n_peaks`` best touched cells into ``top_v, top_c`` (best first); clears the touched cells."""
    top_v[:] = 0
    top_c[:] = -1
    for t in range(n_touched):
        cidx = touched[t]
        v = acc[cidx]
        acc[cidx] = 0
        if v > top_v[n_peaks - 1]:
            k = n_peaks - 1
            while k > 0 and top_v[k - 1] < v:
                top_v[k] = top_v[k - 1]
                top_c[k] = top_c[k - 1]
                k -= 1
            top_v[k] = v
            top_c[k] = cidx


@numba.njit(cache=True, nogil=True)
def _vote_range(r_lo, r_hi, sp, sn, refs, frames, order, cell_keys, cell_start, cell_end, origin, dims, cell,
                slots, offsets, e_ref, e_phi, n_model, distance_step, distance_bins, angle_bins, alpha_bins,
                min_normal_angle, spread, radius, n_peaks, peak_ratio, cos_bins, inv_n):
    """Vote for references ``r_lo <= ri < r_hi`` (see :func:`vote`); returns their rows of the outputs.
    ``cos_bins`` is :func:`cos_bin_table` for the angle bins, ``inv_n`` the inverse lengths of ``sn``."""
    n_refs = r_hi - r_lo
    half_cells = 0.5 * len(cos_bins)
    out_m = np.full((n_refs, n_peaks), -1, np.int64)
    out_a = np.full((n_refs, n_peaks), -1, np.int64)
    out_v = np.zeros((n_refs, n_peaks), np.int64)
    stats = np.zeros(3, np.int64)
    a_bins = angle_bins
    ang_scale = a_bins / math.pi
    alpha_step = TWO_PI / alpha_bins
    cos_min = math.cos(min_normal_angle)
    n_cells = n_model * alpha_bins
    acc = np.zeros(n_cells, np.int32)
    touched = np.empty(n_cells, np.int64)
    cell_stamp = np.full(n_cells, -1, np.int64)
    fstamp = np.full(len(offsets) - 1, -1, np.int64)
    fbits = np.zeros(len(offsets) - 1, np.uint64)
    lo = np.zeros(4, np.int64)
    cnt = np.zeros(4, np.int64)
    near = np.empty(len(sp), np.int64)
    top_v = np.zeros(n_peaks, np.int64)
    top_c = np.zeros(n_peaks, np.int64)
    pair_id = 0
    for ri in range(r_lo, r_hi):
        n_touched = 0
        r = refs[ri]
        px, py, pz = sp[r, 0], sp[r, 1], sp[r, 2]
        nx, ny, nz = sn[r, 0], sn[r, 1], sn[r, 2]
        n_near = _gather(px, py, pz, sp, order, cell_keys, cell_start, cell_end, origin, dims, cell,
                         radius * radius, near)
        for t in range(n_near):
            j = near[t]
            mx, my, mz = sn[j, 0], sn[j, 1], sn[j, 2]
            # Cheap pre-filter on the dot product before any arc tangent.
            if nx * mx + ny * my + nz * mz > cos_min:
                continue
            dx = sp[j, 0] - px
            dy = sp[j, 1] - py
            dz = sp[j, 2] - pz
            dist = math.sqrt(dx * dx + dy * dy + dz * dz)
            lo[0], cnt[0] = _bin_range(dist / distance_step, distance_bins, spread, True)
            if cnt[0] == 0:
                continue
            # The angle bins from the cosines through the table; the arc tangent only where it cannot decide.
            inv_d = 1.0 / dist
            code = cos_bins[_cos_cell((nx * dx + ny * dy + nz * dz) * inv_n[r] * inv_d, half_cells)]
            if code >= 0:
                lo[1], cnt[1] = code >> 2, code & 3
            else:
                lo[1], cnt[1] = _bin_range(_angle(nx, ny, nz, dx, dy, dz) * ang_scale, a_bins, spread, False)
            code = cos_bins[_cos_cell((mx * dx + my * dy + mz * dz) * inv_n[j] * inv_d, half_cells)]
            if code >= 0:
                lo[2], cnt[2] = code >> 2, code & 3
            else:
                lo[2], cnt[2] = _bin_range(_angle(mx, my, mz, dx, dy, dz) * ang_scale, a_bins, spread, False)
            code = cos_bins[_cos_cell((nx * mx + ny * my + nz * mz) * inv_n[r] * inv_n[j], half_cells)]
            if code >= 0:
                lo[3], cnt[3] = code >> 2, code & 3
            else:
                lo[3], cnt[3] = _bin_range(_angle(nx, ny, nz, mx, my, mz) * ang_scale, a_bins, spread, False)
            pair_id += 1
            stats[0] += 1
            # The planar angle only once a bin holds model pairs (most features match none).
            have_phi = False
            phi_s = 0.0
            bit = np.uint64(0)
            # The (up to 16) bins, in the order of a 4-bit counter whose bit k picks dimension k's second bin
            # (dimension 0 fastest): the order in which cells are first touched decides ties among peaks.
            for i3 in range(cnt[3]):
                c3 = lo[3] + i3
                for i2 in range(cnt[2]):
                    k2 = (lo[2] + i2) * a_bins + c3
                    for i1 in range(cnt[1]):
                        k1 = (lo[1] + i1) * a_bins * a_bins + k2
                        for i0 in range(cnt[0]):
                            slot = slots[(lo[0] + i0) * a_bins * a_bins * a_bins + k1]
                            if slot < 0:
                                continue
                            if not have_phi:
                                vy = frames[ri, 1, 0] * dx + frames[ri, 1, 1] * dy + frames[ri, 1, 2] * dz
                                vz = frames[ri, 2, 0] * dx + frames[ri, 2, 1] * dy + frames[ri, 2, 2] * dz
                                phi_s = math.atan2(vz, vy)
                                phi_pos = phi_s if phi_s >= 0.0 else phi_s + TWO_PI
                                bit = np.uint64(1) << np.uint64(min(int(phi_pos / alpha_step), alpha_bins - 1))
                                have_phi = True
                            if fstamp[slot] != ri:
                                fstamp[slot] = ri
                                fbits[slot] = np.uint64(0)
                            if fbits[slot] & bit:
                                continue
                            fbits[slot] |= bit
                            e_lo = offsets[slot]
                            e_hi = offsets[slot + 1]
                            stats[1] += 1
                            stats[2] += e_hi - e_lo
                            for e in range(e_lo, e_hi):
                                a = phi_s - e_phi[e]
                                if a < 0.0:
                                    a += TWO_PI
                                ab = min(int(a / alpha_step), alpha_bins - 1)
                                cidx = e_ref[e] * alpha_bins + ab
                                # One vote per scene pair and cell.
                                if cell_stamp[cidx] != pair_id:
                                    cell_stamp[cidx] = pair_id
                                    if acc[cidx] == 0:
                                        touched[n_touched] = cidx
                                        n_touched += 1
                                    acc[cidx] += 1
        _top_cells(acc, touched, n_touched, n_peaks, top_v, top_c)
        for k in range(n_peaks):
            if top_c[k] < 0 or top_v[k] < peak_ratio * top_v[0]:
                break
            out_m[ri - r_lo, k] = top_c[k] // alpha_bins
            out_a[ri - r_lo, k] = top_c[k] % alpha_bins
            out_v[ri - r_lo, k] = top_v[k]
    return out_m, out_a, out_v, stats


def vote(sp, sn, refs, frames, grid, slots, offsets, e_ref, e_phi, n_model, distance_step, distance_bins,
         angle_bins, alpha_bins, min_normal_angle, spread, radius, n_peaks, peak_ratio):
    """Vote for every reference point.

    Parameters
    ----------
    sp, sn : ndarray, shape (Ns, 3)
        Scene points (metres) and unit normals.
    refs : ndarray of int64, shape (R,)
        Reference point indices; ``frames`` (R, 3, 3) their local frames.
    grid : tuple
        :func:`grid_index` of ``sp`` with cell ``grid[-1] >= radius``.
    slots, offsets, e_ref, e_phi
        The model table: key -> slot (-1 unused), CSR over slots, entries' reference points and planar angles.
    n_model : int
        Number of model points.
    distance_step, distance_bins, angle_bins, alpha_bins, min_normal_angle, spread, radius, n_peaks, peak_ratio
        See the module docstring.

    Returns
    -------
    model_ref, alpha_bin, votes : ndarray of int64, shape (R, n_peaks)
        Best cells per reference, best first (-1 / 0 where unused).
    counts : ndarray of int64, shape (3,)
        Pairs voting, non-empty table lookups, model pairs retrieved.
    """
    order, cell_keys, cell_start, cell_end, origin, dims, cell = grid
    n_refs = len(refs)
    n_blocks = min(n_refs, 4 * n_threads()) if n_refs else 0
    blocks = [(k * n_refs // n_blocks, (k + 1) * n_refs // n_blocks) for k in range(n_blocks)]
    args = (sp, sn, refs, frames, order, cell_keys, cell_start, cell_end, origin, dims, float(cell), slots,
            offsets, e_ref, e_phi, int(n_model), float(distance_step), int(distance_bins), int(angle_bins),
            int(alpha_bins), float(min_normal_angle), float(spread), float(radius), int(n_peaks),
            float(peak_ratio), cos_bin_table(int(angle_bins), float(spread)),
            1.0 / np.sqrt(sn[:, 0] ** 2 + sn[:, 1] ** 2 + sn[:, 2] ** 2))
    parts = _threaded(lambda b: _vote_range(b[0], b[1], *args), blocks)
    if not parts:
        empty = np.zeros((0, n_peaks), np.int64)
        return empty, empty, empty, np.zeros(3, np.int64)
    return (np.concatenate([q[0] for q in parts]), np.concatenate([q[1] for q in parts]),
            np.concatenate([q[2] for q in parts]), np.sum([q[3] for q in parts], axis=0))


@numba.njit(cache=True)
def greedy_clusters(R, c, rot_cos, trans_thr):
    """Assign poses (sorted best first) to the first cluster whose seed is within both thresholds.

    ``R`` (H, 3, 3) rotations, ``c`` (H, 3) model centroids in the scene; ``rot_cos = 1 + 2 cos(theta)`` is the
    bound on ``trace(R_seed^T R)``. Returns the cluster label of each pose (labels in order of creation).
    """
    h = len(R)
    labels = np.empty(h, np.int64)
    seeds = np.empty(h, np.int64)
    n_clusters = 0
    t2 = trans_thr * trans_thr
    for i in range(h):
        found = -1
        for k in range(n_clusters):
            s = seeds[k]
            dx = c[i, 0] - c[s, 0]
            dy = c[i, 1] - c[s, 1]
            dz = c[i, 2] - c[s, 2]
            if dx * dx + dy * dy + dz * dz > t2:
                continue
            tr = 0.0
            for a in range(3):
                for b in range(3):
                    tr += R[s, a, b] * R[i, a, b]
            if tr >= rot_cos:
                found = k
                break
        if found < 0:
            seeds[n_clusters] = i
            found = n_clusters
            n_clusters += 1
        labels[i] = found
    return labels
