"""Correspondences between model and scene keypoints, grouped by geometric consistency, posed by RANSAC.

* :func:`match_descriptors`: every scene descriptor's nearest model descriptors in descriptor space (a k-d tree,
  :class:`mks.spatial.kdtree.KDIndex`), best first.
* :func:`geometric_consistency_groups`: the grouping of PCL's ``GeometricConsistencyGrouping`` (after Chen and
  Bhanu 2007). Correspondences ``(m_a, s_a)`` and ``(m_b, s_b)`` are consistent when a rigid motion could map both,
  that is when ``| |m_a - m_b| - |s_a - s_b| | < consensus``. Seeds are taken best first; a group grows from its
  seed by adding, in order, every correspondence consistent with all its members; seeds already in a group start
  none. Groups of at least ``min_size`` are returned.
* :func:`ransac_pose`: the rigid pose of one group by RANSAC over minimal 3-point samples (Kabsch), refitted on
  the largest consensus set.
"""
from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial.distance import cdist

from mks.errors import ConfigError, InputError
from mks.geometry.icp import kabsch
from mks.spatial.kdtree import KDIndex


@dataclasses.dataclass(frozen=True)
class Correspondences:
    """Model-scene keypoint correspondences, best (smallest descriptor distance) first.

    Attributes
    ----------
    model, scene : ndarray of int64, shape (C,)
        Keypoint numbers in the model and in the scene.
    distance : ndarray, shape (C,)
        Descriptor distance of each pair.
    """

    model: np.ndarray
    scene: np.ndarray
    distance: np.ndarray

    def __len__(self) -> int:
        return len(self.model)


def match_descriptors(model_descriptors: np.ndarray, scene_descriptors: np.ndarray, *, k: int = 1,
                      max_distance: float = np.inf, ratio: float = 1.0, limit: int | None = None,
                      index: KDIndex | None = None) -> Correspondences:
    """Each scene descriptor's ``k`` nearest model descriptors.

    Parameters
    ----------
    model_descriptors : ndarray, shape (M, D)
    scene_descriptors : ndarray, shape (S, D)
    k : int
        Model neighbours per scene descriptor.
    max_distance : float
        Pairs farther apart in descriptor space are dropped.
    ratio : float
        Lowe's ratio test: a pair is kept only when its distance is at most ``ratio`` times that of the scene
        descriptor's ``k + 1``-th neighbour (1 disables the test).
    limit : int, optional
        Keep only this many pairs, the nearest.
    index : KDIndex, optional
        A k-d index over ``model_descriptors``.
    """
    md = np.asarray(model_descriptors, dtype=np.float64)
    sd = np.asarray(scene_descriptors, dtype=np.float64)
    if md.ndim != 2 or sd.ndim != 2 or md.shape[1] != sd.shape[1]:
        raise InputError(f"descriptors must be (M, D) and (S, D) with the same D, got {md.shape} and {sd.shape}")
    if int(k) != k or k < 1:
        raise ConfigError(f"k must be an integer >= 1, got {k!r}")
    if not 0 < ratio <= 1:
        raise ConfigError(f"ratio must be in (0, 1], got {ratio!r}")
    empty = Correspondences(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
    if len(md) == 0 or len(sd) == 0:
        return empty
    k = min(int(k), len(md))
    use_ratio = ratio < 1 and len(md) > k
    index = index or KDIndex(md)
    D, I = index.knn(sd, k + 1 if use_ratio else k, workers=1)
    if use_ratio:
        keep_ratio = D[:, :k] <= ratio * D[:, k:k + 1]
        D, I = D[:, :k], I[:, :k]
    else:
        keep_ratio = np.ones(D.shape, dtype=bool)
    ok = keep_ratio & (D <= max_distance) & (I >= 0)
    s_rows, col = np.nonzero(ok)
    m_rows, dist = I[s_rows, col], D[s_rows, col]
    order = np.lexsort((m_rows, s_rows, dist))
    if limit is not None:
        order = order[: int(limit)]
    return Correspondences(m_rows[order].astype(np.int64), s_rows[order].astype(np.int64), dist[order])


def geometric_consistency_groups(model_points: np.ndarray, scene_points: np.ndarray,
                                 corr: Correspondences, *, consensus: float, min_size: int = 5,
                                 max_seeds: int | None = None) -> list[np.ndarray]:
    """Groups of mutually consistent correspondences (see the module docstring).

    Parameters
    ----------
    model_points : ndarray, shape (M, 3)
        Model keypoint positions, metres.
    scene_points : ndarray, shape (S, 3)
        Scene keypoint positions, metres.
    corr : Correspondences
        Best first.
    consensus : float
        Largest difference of a pair's model and scene distances, metres (PCL's ``gc_size``).
    min_size : int
        Smallest group returned (PCL's ``gc_threshold``).
    max_seeds : int, optional
        Only the first this many correspondences may seed a group.

    Returns
    -------
    list of ndarray of int64
        Each group's correspondence numbers (into ``corr``), largest group first.
    """
    if not consensus > 0:
        raise ConfigError(f"consensus must be a positive distance in metres, got {consensus!r}")
    if int(min_size) != min_size or min_size < 3:
        raise ConfigError(f"min_size must be an integer >= 3, got {min_size!r}")
    c = len(corr)
    if c < min_size:
        return []
    mp = np.asarray(model_points, dtype=np.float64)[corr.model]
    sp = np.asarray(scene_points, dtype=np.float64)[corr.scene]
    consistent = np.abs(cdist(mp, mp) - cdist(sp, sp)) < consensus
    # Two correspondences on one model or one scene keypoint cannot both hold.
    consistent &= corr.model[:, None] != corr.model[None, :]
    consistent &= corr.scene[:, None] != corr.scene[None, :]
    taken = np.zeros(c, dtype=bool)
    groups = []
    n_seeds = c if max_seeds is None else min(c, int(max_seeds))
    for seed in range(n_seeds):
        if taken[seed]:
            continue
        allowed = consistent[seed].copy()
        members = [seed]
        for j in np.flatnonzero(allowed):
            if allowed[j]:
                members.append(int(j))
                allowed &= consistent[j]
        if len(members) >= min_size:
            g = np.array(sorted(members), dtype=np.int64)
            taken[g] = True
            groups.append(g)
    groups.sort(key=len, reverse=True)
    return groups


def ransac_pose(model_points: np.ndarray, scene_points: np.ndarray, *, inlier_distance: float,
                iterations: int = 200, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Rigid pose ``T_scene_model`` of matched points by RANSAC.

    Parameters
    ----------
    model_points, scene_points : ndarray, shape (C, 3)
        Matched positions, metres.
    inlier_distance : float
        A pair is an inlier when the moved model point lies this close to its scene point, metres.
    iterations : int
        Random minimal samples tried.
    seed : int
        Seed of the sampling.

    Returns
    -------
    T_scene_model : ndarray, shape (4, 4)
        Kabsch fit on the largest consensus set.
    inliers : ndarray of bool, shape (C,)
    """
    mp = np.asarray(model_points, dtype=np.float64)
    sp = np.asarray(scene_points, dtype=np.float64)
    if mp.shape != sp.shape or mp.ndim != 2 or mp.shape[1] != 3:
        raise InputError(f"matched points must both be (C, 3), got {mp.shape} and {sp.shape}")
    if len(mp) < 3:
        raise InputError(f"a rigid pose needs at least 3 correspondences, got {len(mp)}")
    rng = np.random.default_rng(seed)
    best = np.zeros(len(mp), dtype=bool)
    best_T = np.eye(4)

    def inliers_of(T):
        r = mp @ T[:3, :3].T + T[:3, 3] - sp
        return np.einsum("ij,ij->i", r, r) <= inlier_distance ** 2

    for _ in range(int(iterations)):
        pick = rng.choice(len(mp), 3, replace=False)
        a, b, c = mp[pick]
        # Nearly collinear samples fix no rotation about their line.
        if np.linalg.norm(np.cross(b - a, c - a)) < 1e-12:
            continue
        T = kabsch(mp[pick], sp[pick])
        ok = inliers_of(T)
        if ok.sum() > best.sum():
            best, best_T = ok, T
            if ok.all():
                break
    if best.sum() >= 3:
        # Refit on the consensus set, then take the consensus of the refit (twice converges in practice).
        for _ in range(2):
            T = kabsch(mp[best], sp[best])
            ok = inliers_of(T)
            if ok.sum() < best.sum():
                break
            best, best_T = ok, T
    return best_T, best


__all__ = ["Correspondences", "geometric_consistency_groups", "match_descriptors", "ransac_pose"]
