"""Subsampling for point pair features: voxel centroids that keep distinct normals apart.

Drost et al. subsample model and scene so that points are about ``tau_d * diameter`` apart. A plain voxel grid
averages the two faces meeting at an edge into one point with a meaningless normal; following Vidal et al. (2018),
the points of one voxel are clustered by normal direction first and each cluster keeps its own averaged point.
"""
from __future__ import annotations

import numba
import numpy as np

from mks.errors import InputError
from mks.geometry.filters import voxel_keys


def voxel_subsample(points: np.ndarray, normals: np.ndarray | None, step: float, *,
                    normal_angle_deg: float = 30.0) -> tuple[np.ndarray, np.ndarray | None]:
    """Voxel-grid subsampling that keeps one averaged point per voxel and normal cluster.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
        Finite points, metres (voxels as :func:`mks.geometry.filters.voxel_keys` numbers them).
    normals : ndarray, shape (N, 3) or None
        Unit normals; without them each voxel gives its centroid.
    step : float
        Voxel edge, metres.
    normal_angle_deg : float
        Points of one voxel whose normals differ from a cluster's first normal by more than this start a new
        cluster (180 disables the clustering).

    Returns
    -------
    points : ndarray, shape (M, 3)
        Cluster centroids, voxels in order of their first point.
    normals : ndarray, shape (M, 3) or None
        Normalized mean normal of each cluster.
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"points must have shape (N, 3), got {p.shape}")
    if not step > 0:
        raise InputError(f"voxel step must be positive, got {step}")
    if not np.isfinite(p).all():
        raise InputError("voxel_subsample needs finite points; drop NaN rows first")
    if len(p) == 0:
        return p.copy(), (None if normals is None else np.zeros((0, 3)))
    inverse, _ = voxel_keys(p, step)
    # Voxels are numbered in order of their first point: a counting sort is the stable sort by voxel.
    order, bounds = _group_order(inverse, int(inverse.max()) + 1)
    starts = bounds[:-1]
    if normals is None:
        counts = np.diff(bounds)
        return np.add.reduceat(p[order], starts, axis=0) / counts[:, None], None
    n = np.asarray(normals, dtype=np.float64)
    if n.shape != p.shape:
        raise InputError(f"normals must have shape {p.shape}, got {n.shape}")
    cos_thr = float(np.cos(np.radians(min(max(normal_angle_deg, 0.0), 180.0))))
    if normal_angle_deg >= 180.0:
        cos_thr = -2.0
    out_p, out_n = _normal_clusters(p, n, order, bounds, cos_thr)
    return out_p, out_n


@numba.njit(cache=True)
def _group_order(inverse, n_groups):
    """Rows sorted by group, stable, and the group bounds (n_groups + 1,): a counting sort."""
    bounds = np.zeros(n_groups + 1, np.int64)
    for i in range(len(inverse)):
        bounds[inverse[i] + 1] += 1
    for g in range(n_groups):
        bounds[g + 1] += bounds[g]
    fill = bounds[:-1].copy()
    order = np.empty(len(inverse), np.int64)
    for i in range(len(inverse)):
        g = inverse[i]
        order[fill[g]] = i
        fill[g] += 1
    return order, bounds


@numba.njit(cache=True)
def _normal_clusters(p_all, n_all, order, bounds, cos_thr):
    """Normal clusters of each voxel; voxel ``g`` holds rows ``order[bounds[g]:bounds[g + 1]]``."""
    m = len(order)
    sums = np.zeros((m, 3))
    nsum = np.zeros((m, 3))
    seed = np.zeros((m, 3))
    count = np.zeros(m)
    k = 0
    for g in range(len(bounds) - 1):
        first = k
        for oi in range(bounds[g], bounds[g + 1]):
            i = order[oi]
            found = -1
            for c in range(first, k):
                if seed[c, 0] * n_all[i, 0] + seed[c, 1] * n_all[i, 1] + seed[c, 2] * n_all[i, 2] >= cos_thr:
                    found = c
                    break
            if found < 0:
                found = k
                for j in range(3):
                    seed[k, j] = n_all[i, j]
                k += 1
            for j in range(3):
                sums[found, j] += p_all[i, j]
                nsum[found, j] += n_all[i, j]
            count[found] += 1.0
    out_p = np.empty((k, 3))
    out_n = np.empty((k, 3))
    for c in range(k):
        norm = np.sqrt(nsum[c, 0] ** 2 + nsum[c, 1] ** 2 + nsum[c, 2] ** 2)
        for j in range(3):
            out_p[c, j] = sums[c, j] / count[c]
            out_n[c, j] = nsum[c, j] / norm if norm > 0 else seed[c, j]
    return out_p, out_n
