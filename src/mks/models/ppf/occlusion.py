"""Occlusion-aware verification of a pose hypothesis against a whole scene seen from one viewpoint.

A model point in a hypothesized pose is *occluded* when the scene holds a point on (nearly) the same ray from the
sensor that is clearly nearer: nothing can be said about it, so it leaves the score's denominator. It is a
*free-space violation* when the scene holds a point on that ray clearly farther: the sensor saw through where the
model claims a surface. Violations stay in the denominator as unexplained points, so a pose that floats in front
of what was seen scores low, while a correct pose partly hidden behind other objects keeps a high score.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from mks.errors import InputError
from mks.transform import transform_points, transform_vectors


def occlusion_aware_score(T_scene_model: np.ndarray, model_points: np.ndarray, model_normals: np.ndarray,
                          scene_points: np.ndarray, viewpoint: np.ndarray, *, inlier_distance: float,
                          depth_margin: float = 0.02, angular_radius: float = np.radians(0.25)) -> dict:
    """Score a pose by the model points the scene explains, among those it could have seen.

    Parameters
    ----------
    T_scene_model : ndarray, shape (4, 4)
        Hypothesized pose, ``p_scene = T_scene_model @ p_model``.
    model_points, model_normals : ndarray, shape (M, 3)
        Dense model samples and their outward normals, model frame, metres.
    scene_points : ndarray, shape (N, 3)
        The whole scene (not only the candidate cluster), in the scene frame; NaN rows are ignored.
    viewpoint : ndarray, shape (3,)
        Sensor position in the scene frame.
    inlier_distance : float
        A model point is explained by a scene point within this distance, metres.
    depth_margin : float
        Metres by which a scene point on the same ray must be nearer (occluder) or farther (violation).
    angular_radius : float
        Radians: the scene point nearest in direction to a model point's ray stands for that ray when it lies
        within this angle (a few times the sensors' angular sampling); farther, the ray is unobserved.

    Returns
    -------
    dict
        ``score`` (explained / counted), ``counted``, ``explained``, ``occluded``, ``violations``.
    """
    vp = np.asarray(viewpoint, dtype=np.float64).reshape(3)
    sp = np.asarray(scene_points, dtype=np.float64)
    sp = sp[np.isfinite(sp).all(axis=1)]
    if sp.ndim != 2 or sp.shape[1] != 3 or len(sp) == 0:
        raise InputError(f"occlusion_aware_score needs a non-empty (N, 3) scene, got {sp.shape}")
    mp = transform_points(T_scene_model, np.asarray(model_points, dtype=np.float64))
    mn = transform_vectors(T_scene_model, np.asarray(model_normals, dtype=np.float64))
    to_vp = vp - mp
    rng_m = np.linalg.norm(to_vp, axis=1)
    facing = np.einsum("ij,ij->i", mn, to_vp) > 0  # back faces cannot be seen
    rel = sp - vp
    rng_s = np.linalg.norm(rel, axis=1)
    # The scene point nearest in direction to each model point's ray (chord length ~ angle on the unit sphere).
    dist, j = cKDTree(rel / rng_s[:, None]).query(-to_vp / rng_m[:, None], distance_upper_bound=angular_radius)
    observed = facing & np.isfinite(dist)
    r_scene = np.where(observed, rng_s[np.minimum(j, len(sp) - 1)], np.nan)
    with np.errstate(invalid="ignore"):
        occluded = observed & (r_scene < rng_m - depth_margin)
        violation = observed & (r_scene > rng_m + depth_margin)
    counted = facing & ~occluded
    d, _ = cKDTree(sp).query(mp[counted], distance_upper_bound=inlier_distance)
    # A point is explained by a scene point near it, unless the sensor saw through it along its own ray.
    explained = int((np.isfinite(d) & ~violation[counted]).sum())
    n = int(counted.sum())
    return {"score": explained / n if n else 0.0, "counted": n, "explained": explained, "facing": int(facing.sum()),
            "occluded": int(occluded.sum()), "violations": int((violation & counted).sum())}
