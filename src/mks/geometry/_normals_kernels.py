"""Numba kernels of normal estimation: window covariances from an integral image (built by
:func:`mks.geometry._organized_kernels.integral_moments`) and the closed-form 3x3 eigen solver.

Both are per-pixel / per-point work, so they run with ``parallel=True`` over rows (numba's thread count, set by
``NUMBA_NUM_THREADS`` or :func:`numba.set_num_threads`). All arithmetic is float64: the window sums of squares
of a 640x480 image lose about 6 digits to cancellation, which float32 could not spare.
"""
from __future__ import annotations

import math

import numba
import numpy as np
from numba import prange

from mks.spatial._gridknn import covariance_into


@numba.njit(parallel=True, cache=True)
def window_covariances(integral, r, valid, min_valid):  # pragma: no cover - compiled
    """Covariance (H*W, 6) of each pixel's window of half-size ``r[i, j]``, O(1) per pixel from ``integral``.

    NaN where the pixel is invalid or its window holds fewer than ``max(3, min_valid * (2r + 1)^2)`` valid pixels.
    """
    h, w = valid.shape
    out = np.empty((h * w, 6))
    for i in prange(h):
        for j in range(w):
            p = i * w + j
            rr = r[i, j]
            i0 = max(i - rr, 0)
            i1 = min(i + rr + 1, h)
            j0 = max(j - rr, 0)
            j1 = min(j + rr + 1, w)
            cnt = integral[i1, j1, 0] - integral[i0, j1, 0] - integral[i1, j0, 0] + integral[i0, j0, 0]
            side = 2.0 * rr + 1.0
            if (not valid[i, j]) or cnt < 3.0 or cnt < min_valid * side * side:
                for e in range(6):
                    out[p, e] = np.nan
                continue
            s = np.empty(9)
            for c in range(9):
                s[c] = (integral[i1, j1, c + 1] - integral[i0, j1, c + 1] - integral[i1, j0, c + 1]
                        + integral[i0, j0, c + 1])
            mx = s[0] / cnt
            my = s[1] / cnt
            mz = s[2] / cnt
            out[p, 0] = s[3] / cnt - mx * mx
            out[p, 1] = s[4] / cnt - mx * my
            out[p, 2] = s[5] / cnt - mx * mz
            out[p, 3] = s[6] / cnt - my * my
            out[p, 4] = s[7] / cnt - my * mz
            out[p, 5] = s[8] / cnt - mz * mz
    return out


@numba.njit(cache=True, inline="always")
def null_vector3(xx, xy, xz, yy, yz, zz, l0):  # pragma: no cover - compiled
    """Unit null vector of ``A - l0 I``: the best-conditioned cross product of two of its rows (NaN if none)."""
    a0 = xx - l0
    b1 = yy - l0
    c2 = zz - l0
    bx = xy * yz - xz * b1
    by = xz * xy - a0 * yz
    bz = a0 * b1 - xy * xy
    bn = bx * bx + by * by + bz * bz
    cx = xy * c2 - xz * yz
    cy = xz * xz - a0 * c2
    cz = a0 * yz - xy * xz
    cn = cx * cx + cy * cy + cz * cz
    if cn > bn:
        bx, by, bz, bn = cx, cy, cz, cn
    cx = b1 * c2 - yz * yz
    cy = yz * xz - xy * c2
    cz = xy * yz - b1 * xz
    cn = cx * cx + cy * cy + cz * cz
    if cn > bn:
        bx, by, bz, bn = cx, cy, cz, cn
    nv = math.sqrt(bn)
    if not nv > 1e-30:
        return np.nan, np.nan, np.nan
    return bx / nv, by / nv, bz / nv


@numba.njit(cache=True, inline="always")
def _eig_one(c, evals, evec, m):  # pragma: no cover - compiled
    """Closed-form eigen-decomposition of one symmetric 3x3 matrix (see ``mks.geometry.normals.eig_sym3``)."""
    scale = 0.0
    finite = True
    for e in range(6):
        a = c[m, e]
        if not math.isfinite(a):
            finite = False
        elif abs(a) > scale:
            scale = abs(a)
    if not finite or not scale > 0.0:
        for e in range(3):
            evals[m, e] = np.nan
            evec[m, e] = np.nan
        return
    xx = c[m, 0] / scale
    xy = c[m, 1] / scale
    xz = c[m, 2] / scale
    yy = c[m, 3] / scale
    yz = c[m, 4] / scale
    zz = c[m, 5] / scale
    q = (xx + yy + zz) / 3.0
    p1 = xy * xy + xz * xz + yz * yz
    dx = xx - q
    dy = yy - q
    dz = zz - q
    p = math.sqrt(max((dx * dx + dy * dy + dz * dz + 2.0 * p1) / 6.0, 0.0))
    pz = p > 1e-300
    inv = 1.0 / p if pz else 0.0
    r = 0.5 * inv ** 3 * (dx * (dy * dz - yz * yz) - xy * (xy * dz - yz * xz) + xz * (xy * yz - dy * xz))
    phi = math.acos(min(max(r, -1.0), 1.0)) / 3.0
    l2 = q + 2.0 * p * math.cos(phi)
    l0 = q + 2.0 * p * math.cos(phi + 2.0 * math.pi / 3.0)
    l1 = 3.0 * q - l2 - l0
    if not pz:  # isotropic: every direction is an eigenvector; z, deterministic
        vx, vy, vz = 0.0, 0.0, 1.0
    else:
        vx, vy, vz = null_vector3(xx, xy, xz, yy, yz, zz, l0)
    if not vx == vx:
        evals[m, 0] = max(l0, 0.0) * scale
        evals[m, 1] = max(l1, 0.0) * scale
        evals[m, 2] = max(l2, 0.0) * scale
        for e in range(3):
            evec[m, e] = np.nan
        return
    # Rayleigh quotient: second-order accurate smallest eigenvalue (the cubic loses digits near double roots).
    ray = (vx * (xx * vx + xy * vy + xz * vz) + vy * (xy * vx + yy * vy + yz * vz)
           + vz * (xz * vx + yz * vy + zz * vz))
    l0 = min(ray, l1)
    l1 = 3.0 * q - l2 - l0
    evals[m, 0] = max(l0, 0.0) * scale
    evals[m, 1] = max(l1, 0.0) * scale
    evals[m, 2] = max(l2, 0.0) * scale
    evec[m, 0] = vx
    evec[m, 1] = vy
    evec[m, 2] = vz


@numba.njit(parallel=True, cache=True)
def eig_sym3(cov6):  # pragma: no cover - compiled
    """Eigenvalues (M, 3) ascending and smallest-eigenvalue unit eigenvectors (M, 3) of (M, 6) matrices."""
    n = cov6.shape[0]
    evals = np.empty((n, 3))
    evec = np.empty((n, 3))
    for m in prange(n):
        _eig_one(cov6, evals, evec, m)
    return evals, evec


@numba.njit(parallel=True, cache=True)
def gather_cov(pts, idx, n_valid):  # pragma: no cover - compiled
    """Covariance entries of the rows ``pts[idx[i]]`` (entries >= n_valid or < 0 are absent), in parallel."""
    m = idx.shape[0]
    out = np.empty((m, 6))
    for i in prange(m):
        covariance_into(pts, idx[i], n_valid, out, i)
    return out


@numba.njit(parallel=True, cache=True)
def organized_prepare(img, origin):  # pragma: no cover - compiled
    """``(valid (H, W) bool, range (H, W) float64 with NaN where invalid, centre (3,))`` of an (H, W, 3) image in
    one parallel pass; ``centre`` is the mean of the valid points (zeros when there are none)."""
    h, w, _ = img.shape
    valid = np.zeros((h, w), np.bool_)
    rng = np.empty((h, w))
    sums = np.zeros((h, 4))
    for i in prange(h):
        for j in range(w):
            x = img[i, j, 0]
            y = img[i, j, 1]
            z = img[i, j, 2]
            if math.isfinite(x) and math.isfinite(y) and math.isfinite(z):
                valid[i, j] = True
                dx = x - origin[0]
                dy = y - origin[1]
                dz = z - origin[2]
                rng[i, j] = math.sqrt(dx * dx + dy * dy + dz * dz)
                sums[i, 0] += 1.0
                sums[i, 1] += x
                sums[i, 2] += y
                sums[i, 3] += z
            else:
                rng[i, j] = np.nan
    tot = sums.sum(axis=0)
    centre = np.zeros(3)
    if tot[0] > 0:
        for c in range(3):
            centre[c] = tot[c + 1] / tot[0]
    return valid, rng, centre


@numba.njit(parallel=True, cache=True)
def orient(normals, points, viewpoint):  # pragma: no cover - compiled
    """Flip, in place, each normal that points away from ``viewpoint`` (NaN rows stay NaN)."""
    for i in prange(normals.shape[0]):
        d = (normals[i, 0] * (viewpoint[0] - points[i, 0]) + normals[i, 1] * (viewpoint[1] - points[i, 1])
             + normals[i, 2] * (viewpoint[2] - points[i, 2]))
        if d < 0.0:
            normals[i, 0] = -normals[i, 0]
            normals[i, 1] = -normals[i, 1]
            normals[i, 2] = -normals[i, 2]
    return normals
