"""Keypoints for local descriptors: uniform (one real point per voxel) and intrinsic shape signatures (ISS).

* :func:`uniform_keypoints` keeps, in every voxel of edge ``step``, the cloud point nearest the voxel's centroid
  (as PCL's ``UniformSampling``): keypoints are real points, evenly spread.
* :func:`iss_keypoints` follows Zhong (2009), "Intrinsic shape signatures": the scatter matrix of each point's
  neighbourhood within ``salient_radius`` has eigenvalues ``l1 >= l2 >= l3``; a point is a candidate when the
  neighbourhood is three-dimensional (``l3`` above rounding) and not symmetric about an axis
  (``l2 / l1 < gamma_21`` and ``l3 / l2 < gamma_32``) and it has enough neighbours; candidates whose ``l3``
  (the saliency) is the largest within ``nms_radius`` are kept.
"""
from __future__ import annotations

import numpy as np

from mks.errors import ConfigError, InputError
from mks.geometry.filters import voxel_keys
from mks.geometry.normals import eig_sym3, neighbourhood_covariances
from mks.spatial.kdtree import KDIndex


# Relative size of a smallest eigenvalue that counts as zero.
_FLAT = 1e-9


def _points(points) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"keypoints need points of shape (N, 3), got {p.shape}")
    if not np.isfinite(p).all():
        raise InputError("keypoints: points must be finite (drop NaN rows first)")
    return p


def _positive(value, name):
    if not (np.isfinite(value) and value > 0):
        raise ConfigError(f"{name} must be a positive distance in metres, got {value!r}")


def uniform_keypoints(points: np.ndarray, step: float) -> np.ndarray:
    """Rows of the points nearest their voxel's centroid, one per occupied voxel of edge ``step`` (metres).

    Returns
    -------
    ndarray of int64, shape (K,)
        Sorted row numbers into ``points``.
    """
    p = _points(points)
    _positive(step, "keypoint step")
    if len(p) == 0:
        return np.zeros(0, dtype=np.int64)
    inverse, rows = voxel_keys(p, step)
    n_vox = int(inverse.max()) + 1
    counts = np.bincount(inverse, minlength=n_vox).astype(np.float64)
    centroid = np.column_stack([np.bincount(inverse, weights=p[rows, c], minlength=n_vox) for c in range(3)])
    centroid /= counts[:, None]
    d2 = ((p[rows] - centroid[inverse]) ** 2).sum(axis=1)
    # Per voxel, the row of least distance (ties: the first row).
    order = np.lexsort((rows, d2, inverse))
    first = np.ones(len(order), dtype=bool)
    first[1:] = inverse[order[1:]] != inverse[order[:-1]]
    return np.sort(rows[order[first]])


def iss_keypoints(points: np.ndarray, *, salient_radius: float, nms_radius: float, gamma_21: float = 0.975,
                  gamma_32: float = 0.975, min_neighbors: int = 5, index: KDIndex | None = None) -> np.ndarray:
    """Intrinsic shape signature keypoints (Zhong 2009).

    Parameters
    ----------
    points : ndarray, shape (N, 3)
        Finite points, metres.
    salient_radius : float
        Radius of the scatter matrix, metres.
    nms_radius : float
        Non-maximum suppression radius, metres.
    gamma_21, gamma_32 : float
        Upper bounds of the eigenvalue ratios ``l2 / l1`` and ``l3 / l2``, in (0, 1].
    min_neighbors : int
        Fewest neighbours within ``salient_radius`` (the point included) of a keypoint.
    index : KDIndex, optional
        A k-d index over ``points``.

    Returns
    -------
    ndarray of int64, shape (K,)
        Sorted row numbers of the keypoints.
    """
    p = _points(points)
    _positive(salient_radius, "salient_radius")
    _positive(nms_radius, "nms_radius")
    for name, g in (("gamma_21", gamma_21), ("gamma_32", gamma_32)):
        if not 0 < g <= 1:
            raise ConfigError(f"{name} must be in (0, 1], got {g!r}")
    if int(min_neighbors) != min_neighbors or min_neighbors < 3:
        raise ConfigError(f"min_neighbors must be an integer >= 3, got {min_neighbors!r}")
    if len(p) < 3:
        return np.zeros(0, dtype=np.int64)
    index = index or KDIndex(p)
    cov = neighbourhood_covariances(p, radius=float(salient_radius))
    evals, _ = eig_sym3(np.nan_to_num(cov, nan=0.0))
    l3, l2, l1 = evals[:, 0], evals[:, 1], evals[:, 2]
    indptr, nb, _ = index.radius(p, float(salient_radius))
    n_nb = np.diff(indptr)
    with np.errstate(invalid="ignore", divide="ignore"):
        # l3 at rounding level (a plane) is no saliency.
        cand = (l2 < gamma_21 * l1) & (l3 < gamma_32 * l2) & (l3 > _FLAT * (l1 + l2 + l3)) & (n_nb >= min_neighbors)
    cand &= np.isfinite(cov).all(axis=1)
    rows = np.flatnonzero(cand)
    if len(rows) == 0:
        return rows.astype(np.int64)
    saliency = np.where(cand, l3, -np.inf)
    indptr, nb, _ = index.radius(p[rows], float(nms_radius))
    owner = np.repeat(np.arange(len(rows)), np.diff(indptr))
    best = np.full(len(rows), -np.inf)
    np.maximum.at(best, owner, saliency[nb])
    # A candidate survives when no neighbour is more salient (ties: both kept).
    return np.sort(rows[saliency[rows] >= best]).astype(np.int64)


__all__ = ["iss_keypoints", "uniform_keypoints"]
