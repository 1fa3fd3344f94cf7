"""Numba kernels of the organized (image) pipeline: fused window normals, comparator graphs with union-find, and
plane refinement.

The comparator, labelling and refinement kernels reproduce, operation for operation, the arithmetic of the numpy
code they replace (float32 where the comparators work in float32, float64 for plane distances and moments), so
that their labels are bit-for-bit those of the step-by-step implementation; they only avoid its temporaries and
passes. The window normals (float64 throughout, float32 results) agree with the two-pass integral image and the
trigonometric eigen solver to rounding (about 1e-6).
Per-pixel work runs with ``parallel=True`` over rows (numba's thread count); union-find and the chamfer passes
are sequential raster scans.
"""
from __future__ import annotations

import math

import numba
import numpy as np
from numba import prange

from mks.geometry._normals_kernels import null_vector3

# ------------------------------------------------------------------------------------------------ normals


@numba.njit(cache=True, inline="always")
def _jump(a, b, rel):  # pragma: no cover - compiled
    """Depth discontinuity between two ranges (False when either is NaN, as the numpy comparison is)."""
    m = a if a < b else b
    if math.isnan(a) or math.isnan(b):
        return False
    return abs(b - a) > rel * m


@numba.njit(parallel=True, cache=True)
def window_sizes(rng, window, reference_depth, max_window, depth_dependent, max_depth_change):  # pragma: no cover
    """Half-size (H, W) int64 of each pixel's window: ``window`` px at ``reference_depth``, grown with range, at
    most ``max_window``, and no farther than the chessboard distance to a depth discontinuity (at least 1).

    The same rule as :func:`mks.geometry.normals.organized_window_sizes` (which documents it), in one parallel
    pass for the sizes and the edges and two sequential chamfer passes (exact for the chessboard metric).
    """
    h, w = rng.shape
    r = np.empty((h, w), np.int64)
    dist = np.empty((h, w), np.int64)
    big = h + w + 1
    any_edge = np.zeros(h, np.bool_)
    for i in prange(h):
        for j in range(w):
            z = rng[i, j]
            if depth_dependent:
                zz = z if math.isfinite(z) else 0.0
                if zz < 0.0:
                    zz = 0.0
                v = np.rint(window * zz / reference_depth)
            else:
                v = float(window)
            if v < 1.0:
                v = 1.0
            if v > max_window:
                v = float(max_window)
            r[i, j] = np.int64(v)
            e = False
            if j + 1 < w and _jump(z, rng[i, j + 1], max_depth_change):
                e = True
            elif j > 0 and _jump(rng[i, j - 1], z, max_depth_change):
                e = True
            elif i + 1 < h and _jump(z, rng[i + 1, j], max_depth_change):
                e = True
            elif i > 0 and _jump(rng[i - 1, j], z, max_depth_change):
                e = True
            if e:
                dist[i, j] = 0
                any_edge[i] = True
            else:
                dist[i, j] = big
    if not any_edge.any():
        return r
    for i in range(h):  # forward chamfer pass
        for j in range(w):
            d = dist[i, j]
            if d == 0:
                continue
            if j > 0:
                d = min(d, dist[i, j - 1] + 1)
            if i > 0:
                d = min(d, dist[i - 1, j] + 1)
                if j > 0:
                    d = min(d, dist[i - 1, j - 1] + 1)
                if j + 1 < w:
                    d = min(d, dist[i - 1, j + 1] + 1)
            dist[i, j] = d
    for i in range(h - 1, -1, -1):  # backward pass
        for j in range(w - 1, -1, -1):
            d = dist[i, j]
            if d == 0:
                continue
            if j + 1 < w:
                d = min(d, dist[i, j + 1] + 1)
            if i + 1 < h:
                d = min(d, dist[i + 1, j] + 1)
                if j + 1 < w:
                    d = min(d, dist[i + 1, j + 1] + 1)
                if j > 0:
                    d = min(d, dist[i + 1, j - 1] + 1)
            dist[i, j] = d
    for i in prange(h):
        for j in range(w):
            d = dist[i, j] if dist[i, j] > 1 else 1
            if d < r[i, j]:
                r[i, j] = d
    return r


@numba.njit(cache=True, inline="always")
def _eig_small(xx, xy, xz, yy, yz, zz):  # pragma: no cover - compiled
    """Smallest eigenvalue ``l0``, trace and unit eigenvector of ``l0`` of one symmetric positive semi-definite
    3x3 matrix: ``(l0, trace, vx, vy, vz)``, NaN where undefined.

    The smallest root of the characteristic polynomial by Newton's method from 0: the polynomial is increasing
    and concave between 0 and its smallest root, so the iterates rise monotonically to it, in two or three
    steps on a flat window (``l0`` far below the others). Windows where it has not converged after 8 steps
    (near-double smallest roots) take the trigonometric solution of the cubic (Smith 1961), as
    ``mks.geometry._normals_kernels.eig_sym3`` does for every matrix. Then the eigenvector as the largest cross
    product of two rows of ``A - l0 I`` and ``l0`` as its Rayleigh quotient.
    """
    nan = np.nan
    scale = 0.0
    for a in (xx, xy, xz, yy, yz, zz):
        if not math.isfinite(a):
            return nan, nan, nan, nan, nan
        if abs(a) > scale:
            scale = abs(a)
    if not scale > 0.0:
        return nan, nan, nan, nan, nan
    xx = xx / scale
    xy = xy / scale
    xz = xz / scale
    yy = yy / scale
    yz = yz / scale
    zz = zz / scale
    tr = xx + yy + zz
    q = tr / 3.0
    dx = xx - q
    dy = yy - q
    dz = zz - q
    p1 = xy * xy + xz * xz + yz * yz
    p = math.sqrt(max((dx * dx + dy * dy + dz * dz + 2.0 * p1) / 6.0, 0.0))
    if not p > 1e-300:  # isotropic: every direction is an eigenvector; z, deterministic
        return max(q, 0.0) * scale, tr * scale, 0.0, 0.0, 1.0
    # f(l) = l^3 - c2 l^2 + c1 l - c0, the characteristic polynomial.
    c1 = xx * yy + xx * zz + yy * zz - p1
    c0 = xx * (yy * zz - yz * yz) - xy * (xy * zz - yz * xz) + xz * (xy * yz - yy * xz)
    l0 = 0.0
    converged = False
    for _ in range(8):
        f = ((l0 - tr) * l0 + c1) * l0 - c0
        df = (3.0 * l0 - 2.0 * tr) * l0 + c1
        if not df > 0.0:
            break
        step = f / df
        l0 -= step
        if abs(step) <= 1e-15 * tr:
            converged = True
            break
    if not converged:
        r = 0.5 / (p * p * p) * (dx * (dy * dz - yz * yz) - xy * (xy * dz - yz * xz) + xz * (xy * yz - dy * xz))
        phi = math.acos(min(max(r, -1.0), 1.0)) / 3.0
        l0 = q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
    vx, vy, vz = null_vector3(xx, xy, xz, yy, yz, zz, l0)
    if math.isnan(vx):
        return max(l0, 0.0) * scale, tr * scale, nan, nan, nan
    # Rayleigh quotient: second-order accurate in the eigenvector's error.
    ray = (vx * (xx * vx + xy * vy + xz * vz) + vy * (xy * vx + yy * vy + yz * vz)
           + vz * (xz * vx + yz * vy + zz * vz))
    return max(ray, 0.0) * scale, tr * scale, vx, vy, vz


@numba.njit(cache=True, inline="always")
def _box(integral, i0, i1, j0, j1, c):  # pragma: no cover - compiled
    return integral[i1, j1, c] - integral[i0, j1, c] - integral[i1, j0, c] + integral[i0, j0, c]


@numba.njit(parallel=True, cache=True)
def window_normals(integral, r, valid, min_valid, pts, viewpoint):  # pragma: no cover - compiled
    """Normals (H*W, 3) float32 toward ``viewpoint`` and surface variation (H*W,) float32 of each pixel's window.

    One pass per pixel: the window moments from the integral image (as ``window_covariances``), the smallest
    eigenpair (:func:`_eig_small`), the orientation (as ``orient``) and the curvature
    ``min(λ0 / (λ0 + λ1 + λ2), 1)``; NaN where any of those is undefined. ``pts`` (H*W, 3) float64 are the
    pixels' locations in the viewpoint's frame.
    """
    h, w = valid.shape
    nrm = np.empty((h * w, 3), np.float32)
    curv = np.empty(h * w, np.float32)
    nan32 = np.float32(np.nan)
    for i in prange(h):
        for j in range(w):
            p = i * w + j
            rr = r[i, j]
            i0 = max(i - rr, 0)
            i1 = min(i + rr + 1, h)
            j0 = max(j - rr, 0)
            j1 = min(j + rr + 1, w)
            cnt = _box(integral, i0, i1, j0, j1, 0)
            side = 2.0 * rr + 1.0
            if (not valid[i, j]) or cnt < 3.0 or cnt < min_valid * side * side:
                nrm[p, 0] = nan32
                nrm[p, 1] = nan32
                nrm[p, 2] = nan32
                curv[p] = nan32
                continue
            mx = _box(integral, i0, i1, j0, j1, 1) / cnt
            my = _box(integral, i0, i1, j0, j1, 2) / cnt
            mz = _box(integral, i0, i1, j0, j1, 3) / cnt
            cxx = _box(integral, i0, i1, j0, j1, 4) / cnt - mx * mx
            cxy = _box(integral, i0, i1, j0, j1, 5) / cnt - mx * my
            cxz = _box(integral, i0, i1, j0, j1, 6) / cnt - mx * mz
            cyy = _box(integral, i0, i1, j0, j1, 7) / cnt - my * my
            cyz = _box(integral, i0, i1, j0, j1, 8) / cnt - my * mz
            czz = _box(integral, i0, i1, j0, j1, 9) / cnt - mz * mz
            e0, tot, vx, vy, vz = _eig_small(cxx, cxy, cxz, cyy, cyz, czz)
            d = (vx * (viewpoint[0] - pts[p, 0]) + vy * (viewpoint[1] - pts[p, 1])
                 + vz * (viewpoint[2] - pts[p, 2]))
            if d < 0.0:
                vx, vy, vz = -vx, -vy, -vz
            nrm[p, 0] = np.float32(vx)
            nrm[p, 1] = np.float32(vy)
            nrm[p, 2] = np.float32(vz)
            c = 0.0 if tot == 0.0 else e0 / tot
            curv[p] = np.float32(c if not c > 1.0 else 1.0)
    return nrm, curv


# ------------------------------------------------------------------------------------ comparator graphs
_HALF = np.float32(0.5)


@numba.njit(parallel=True, cache=True)
def centred_planes(x, y, z, origin, h, w):  # pragma: no cover - compiled
    """Coordinates about the sensor origin (3, H, W) float32, squared ranges (H, W) float32 and validity, as
    :class:`mks.geometry.organized.OrganizedView` computes them (float32 throughout)."""
    xyz = np.empty((3, h, w), np.float32)
    r2 = np.empty((h, w), np.float32)
    valid = np.empty((h, w), np.bool_)
    ox = np.float32(origin[0])
    oy = np.float32(origin[1])
    oz = np.float32(origin[2])
    for i in prange(h):
        for j in range(w):
            p = i * w + j
            a = x[p] - ox
            b = y[p] - oy
            c = z[p] - oz
            xyz[0, i, j] = a
            xyz[1, i, j] = b
            xyz[2, i, j] = c
            s = a * a + b * b + c * c
            r2[i, j] = s
            valid[i, j] = math.isfinite(s)
    return xyz, r2, valid


@numba.njit(parallel=True, cache=True)
def plane_graph(xyz, r2, valid, nx, ny, nz, cos_t, t, depth_dependent):  # pragma: no cover - compiled
    """Edges of the :class:`~mks.geometry.organized.PlaneComparator` restricted to valid pairs, and the pixels
    that take part (valid with a finite normal): ``(take_part (H, W), right (H, W-1), down (H-1, W))``.

    ``nx ny nz`` are (N,) float32 normals; float32 arithmetic in the comparator's order of operations.
    """
    h, w = valid.shape
    off = np.empty((h, w), np.float32)
    part = np.empty((h, w), np.bool_)
    for i in prange(h):
        for j in range(w):
            p = i * w + j
            off[i, j] = -(nx[p] * xyz[0, i, j] + ny[p] * xyz[1, i, j] + nz[p] * xyz[2, i, j])
            part[i, j] = valid[i, j] and math.isfinite(nx[p])
    right = np.zeros((h, max(w - 1, 1)), np.bool_)
    down = np.zeros((max(h - 1, 1), w), np.bool_)
    one = np.float32(1.0)
    for i in prange(h):
        for j in range(w):
            if not valid[i, j]:
                continue
            p = i * w + j
            if j + 1 < w and valid[i, j + 1]:
                q = p + 1
                dot = nx[p] * nx[q] + ny[p] * ny[q] + nz[p] * nz[q]
                sc = _HALF * (r2[i, j] + r2[i, j + 1]) if depth_dependent else one
                right[i, j] = dot > cos_t and abs(off[i, j] - off[i, j + 1]) < sc * t
            if i + 1 < h and valid[i + 1, j]:
                q = p + w
                dot = nx[p] * nx[q] + ny[p] * ny[q] + nz[p] * nz[q]
                sc = _HALF * (r2[i, j] + r2[i + 1, j]) if depth_dependent else one
                down[i, j] = dot > cos_t and abs(off[i, j] - off[i + 1, j]) < sc * t
    return part, right, down


@numba.njit(cache=True, inline="always")
def _euclid_edge(xyz, rng, levels, t, depth_dependent, i, j, i2, j2, w):  # pragma: no cover - compiled
    dx = xyz[0, i, j] - xyz[0, i2, j2]
    dy = xyz[1, i, j] - xyz[1, i2, j2]
    dz = xyz[2, i, j] - xyz[2, i2, j2]
    d2 = dx * dx + dy * dy + dz * dz
    lim = (_HALF * (rng[i, j] + rng[i2, j2])) * t if depth_dependent else t
    if not d2 < lim * lim:
        return False
    p = i * w + j
    q = i2 * w + j2
    for s in range(levels.shape[0]):
        if levels[s, p] * levels[s, q] == 2:
            return False
    return True


@numba.njit(parallel=True, cache=True)
def euclid_graph(xyz, r2, take, t, depth_dependent, levels):  # pragma: no cover - compiled
    """Edges of the :class:`~mks.geometry.organized.EuclideanComparator` between pixels of ``take`` (H, W), cut
    across a stack plane's level: ``levels`` (S, N) int8 codes, a pair is cut when for some plane the product
    of its codes is 2 (one at or below the level, one above). Float32 arithmetic in the comparator's order."""
    h, w = take.shape
    rng = np.empty((h, w), np.float32)
    for i in prange(h):
        for j in range(w):
            rng[i, j] = np.sqrt(r2[i, j])
    right = np.zeros((h, max(w - 1, 1)), np.bool_)
    down = np.zeros((max(h - 1, 1), w), np.bool_)
    for i in prange(h):
        for j in range(w):
            if not take[i, j]:
                continue
            if j + 1 < w and take[i, j + 1]:
                right[i, j] = _euclid_edge(xyz, rng, levels, t, depth_dependent, i, j, i, j + 1, w)
            if i + 1 < h and take[i + 1, j]:
                down[i, j] = _euclid_edge(xyz, rng, levels, t, depth_dependent, i, j, i + 1, j, w)
    return right, down


# --------------------------------------------------------------------------------------------- labels
@numba.njit(cache=True)
def relabel_by_size(flat, min_size, max_size):  # pragma: no cover - compiled
    """Components renumbered by decreasing size (ties: smaller id first), those outside the size range -1.

    The rule of :func:`mks.geometry.organized.relabel_by_size`; ``max_size < 0`` means no upper bound.
    """
    n = flat.shape[0]
    k = 0
    for i in range(n):
        if flat[i] + 1 > k:
            k = flat[i] + 1
    out = np.full(n, -1, np.int32)
    if k == 0:
        return out
    sizes = np.zeros(k, np.int64)
    for i in range(n):
        if flat[i] >= 0:
            sizes[flat[i]] += 1
    order = np.argsort(-sizes, kind="mergesort")
    new = np.full(k, -1, np.int32)
    nxt = 0
    for o in order:
        s = sizes[o]
        if s >= max(min_size, 1) and (max_size < 0 or s <= max_size):
            new[o] = nxt
            nxt += 1
    for i in range(n):
        if flat[i] >= 0:
            out[i] = new[flat[i]]
    return out


@numba.njit(cache=True)
def group_rows(labels, k):  # pragma: no cover - compiled
    """Rows of each label ``0 .. k-1`` ascending, concatenated, and the start of each label: a counting sort,
    the same as a stable argsort of ``labels`` restricted to labels >= 0 (negative labels are left out)."""
    counts = np.zeros(k + 1, np.int64)
    for v in labels:
        if 0 <= v < k:
            counts[v + 1] += 1
    starts = np.cumsum(counts)
    pos = starts[:-1].copy()
    order = np.empty(starts[-1], np.int64)
    for i in range(labels.shape[0]):
        v = labels[i]
        if 0 <= v < k:
            order[pos[v]] = i
            pos[v] += 1
    return order, starts


@numba.njit(cache=True)
def refine_planes(lab, pts, nx, ny, nz, r2, models, boxes, refine_distance, cos_t):  # pragma: no cover
    """Grow each plane, in order, over the unassigned pixels connected to it (4-neighbours, inside its box) that
    lie within ``refine_distance * r2`` of its model and whose normals are within the angle (or unknown).

    ``lab`` (H, W) int32 is changed in place; ``boxes`` (L, 4) int64 are ``r0, r1, c0, c1`` (half-open, already
    grown by the margin and clipped); ``r2`` (H, W) float32 squared ranges (inf where invalid); ``pts`` and
    the normal components ``nx ny nz`` (N,) are taken to float64. A flood fill from the plane's pixels: the
    pixels that a box-wise ``ndimage.label`` of the candidates joins to the plane.
    """
    h, w = lab.shape
    stack = np.empty(h * w, np.int64)
    for k in range(models.shape[0]):
        r0, r1, c0, c1 = boxes[k, 0], boxes[k, 1], boxes[k, 2], boxes[k, 3]
        if r1 <= r0:
            continue
        a, b, c, d = models[k, 0], models[k, 1], models[k, 2], models[k, 3]
        top = 0
        for i in range(r0, r1):
            for j in range(c0, c1):
                if lab[i, j] == k:
                    stack[top] = i * w + j
                    top += 1
        while top > 0:
            top -= 1
            p = stack[top]
            i = p // w
            j = p - i * w
            for t in range(4):
                if t == 0:
                    i2, j2 = i, j - 1
                elif t == 1:
                    i2, j2 = i, j + 1
                elif t == 2:
                    i2, j2 = i - 1, j
                else:
                    i2, j2 = i + 1, j
                if i2 < r0 or i2 >= r1 or j2 < c0 or j2 >= c1 or lab[i2, j2] >= 0:
                    continue
                q = i2 * w + j2
                dist = abs(pts[q, 0] * a + pts[q, 1] * b + pts[q, 2] * c + d)
                lim = np.float32(refine_distance) * r2[i2, j2]
                if not dist < lim:
                    continue
                cs = np.float64(nx[q]) * a + np.float64(ny[q]) * b + np.float64(nz[q]) * c
                if cs < cos_t:
                    continue
                lab[i2, j2] = k
                stack[top] = q
                top += 1
    return lab


@numba.njit(parallel=True, cache=True)
def label_boundaries(lab):  # pragma: no cover - compiled
    """Labelled pixels (>= 0) of (H, W) with a 4-neighbour of another label, or on the image border."""
    h, w = lab.shape
    out = np.zeros((h, w), np.bool_)
    for i in prange(h):
        for j in range(w):
            v = lab[i, j]
            if v < 0:
                continue
            if i == 0 or j == 0 or i == h - 1 or j == w - 1:
                out[i, j] = True
            elif lab[i, j - 1] != v or lab[i, j + 1] != v or lab[i - 1, j] != v or lab[i + 1, j] != v:
                out[i, j] = True
    return out


@numba.njit(cache=True)
def label_boxes(lab, k, margin):  # pragma: no cover - compiled
    """Bounding box of each label ``0 .. k-1`` of (H, W), grown by ``margin`` pixels and clipped: (k, 4) int64
    ``r0, r1, c0, c1`` (half-open; ``r1 = r0 = 0`` for an absent label)."""
    h, w = lab.shape
    box = np.empty((k, 4), np.int64)
    for t in range(k):
        box[t, 0] = h
        box[t, 1] = -1
        box[t, 2] = w
        box[t, 3] = -1
    for i in range(h):
        for j in range(w):
            v = lab[i, j]
            if 0 <= v < k:
                box[v, 0] = min(box[v, 0], i)
                box[v, 1] = max(box[v, 1], i)
                box[v, 2] = min(box[v, 2], j)
                box[v, 3] = max(box[v, 3], j)
    for t in range(k):
        if box[t, 1] < 0:
            box[t, 0] = box[t, 1] = box[t, 2] = box[t, 3] = 0
            continue
        box[t, 0] = max(box[t, 0] - margin, 0)
        box[t, 1] = min(box[t, 1] + 1 + margin, h)
        box[t, 2] = max(box[t, 2] - margin, 0)
        box[t, 3] = min(box[t, 3] + 1 + margin, w)
    return box


@numba.njit(parallel=True, cache=True)
def integral_moments(img, valid, centre, nblocks):  # pragma: no cover - compiled
    """Zero-padded integral image (H + 1, W + 1, 10) of the moments ``1, x, y, z, xx, xy, xz, yy, yz, zz`` of the
    valid pixels about ``centre`` (pixel-major: one window corner is one cache line of 10 channels).

    Row blocks in parallel, each summed in one pass (row prefix plus the row above, in the block); then each block
    but the first gets the column totals of the blocks above it: one write of the image and one update of the
    lower blocks, instead of a write and a full second pass. The sums differ from the two-pass ones by rounding
    only (float64 throughout).
    """
    h, w = valid.shape
    nch = 10
    out = np.empty((h + 1, w + 1, nch))
    for j in range(w + 1):
        for c in range(nch):
            out[0, j, c] = 0.0
    nb = max(1, min(nblocks, h))
    step = (h + nb - 1) // nb
    for b in prange(nb):
        lo = b * step
        hi = min(h, lo + step)
        acc = np.empty(nch)
        for i in range(lo, hi):
            for c in range(nch):
                acc[c] = 0.0
                out[i + 1, 0, c] = 0.0
            first = i == lo
            for j in range(w):
                if valid[i, j]:
                    x = img[i, j, 0] - centre[0]
                    y = img[i, j, 1] - centre[1]
                    z = img[i, j, 2] - centre[2]
                    acc[0] += 1.0
                    acc[1] += x
                    acc[2] += y
                    acc[3] += z
                    acc[4] += x * x
                    acc[5] += x * y
                    acc[6] += x * z
                    acc[7] += y * y
                    acc[8] += y * z
                    acc[9] += z * z
                if first:
                    for c in range(nch):
                        out[i + 1, j + 1, c] = acc[c]
                else:
                    for c in range(nch):
                        out[i + 1, j + 1, c] = acc[c] + out[i, j + 1, c]
    # Column totals above each block, then added to the block's rows.
    base = np.zeros((nb, w + 1, nch))
    for b in range(1, nb):
        last = min(h, b * step)
        for j in range(w + 1):
            for c in range(nch):
                base[b, j, c] = base[b - 1, j, c] + out[last, j, c] if b > 1 else out[last, j, c]
    for b in range(1, nb):
        lo = b * step
        hi = min(h, lo + step)
        for i in prange(lo, hi):
            for j in range(w + 1):
                for c in range(nch):
                    out[i + 1, j, c] += base[b, j, c]
    return out


def integral(img: np.ndarray, valid: np.ndarray, centre: np.ndarray) -> np.ndarray:
    """:func:`integral_moments` with one row block per numba thread."""
    return integral_moments(img, valid, centre, numba.get_num_threads())


@numba.njit(cache=True)
def group_moments(pts, order, starts, centres):  # pragma: no cover - compiled
    """Per group ``k`` (rows ``order[starts[k]:starts[k+1]]``, in that order): the count, sums (3,) and sums of
    products (6,) of its finite points about ``centres[k]`` (the loop of ``mks.geometry.segments.label_moments``
    on that group alone), and the group's coordinates gathered, ``cols`` (3, len(order))."""
    k = starts.shape[0] - 1
    cnt = np.zeros(k)
    s1 = np.zeros((k, 3))
    s2 = np.zeros((k, 6))
    cols = np.empty((3, order.shape[0]))
    for g in range(k):
        for t in range(starts[g], starts[g + 1]):
            i = order[t]
            cols[0, t] = pts[i, 0]
            cols[1, t] = pts[i, 1]
            cols[2, t] = pts[i, 2]
            x = pts[i, 0] - centres[g, 0]
            y = pts[i, 1] - centres[g, 1]
            z = pts[i, 2] - centres[g, 2]
            if not (np.isfinite(x) and np.isfinite(y) and np.isfinite(z)):
                continue
            cnt[g] += 1
            s1[g, 0] += x
            s1[g, 1] += y
            s1[g, 2] += z
            s2[g, 0] += x * x
            s2[g, 1] += x * y
            s2[g, 2] += x * z
            s2[g, 3] += y * y
            s2[g, 4] += y * z
            s2[g, 5] += z * z
    return cnt, s1, s2, cols
