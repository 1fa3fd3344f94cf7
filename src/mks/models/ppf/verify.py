"""Hypothesis verification: visibility from the sensor, the inlier score, and non-maximum suppression."""
from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import cKDTree

from mks.transform import transform_points, transform_vectors


def visible_mask(points: np.ndarray, normals: np.ndarray, viewpoint: np.ndarray, step: float, *,
                 max_incidence_deg: float = 75.0) -> np.ndarray:
    """Model points that a sensor at ``viewpoint`` can see, shape (N,) bool.

    A point is visible when it faces the sensor at an incidence below ``max_incidence_deg`` (range sensors
    return little from grazing surfaces, so those points are not expected) and no other facing point lies in front of
    it along nearly the same ray: rays are binned by direction (bins of 1.5 ``step`` at the median range) and a
    point is occluded when it lies behind the nearest point of its bin by more than ``step`` plus the depth its
    own surface spans across a bin (a z-buffer on the point samples that tolerates oblique surfaces).
    """
    ray = points - viewpoint
    rng = np.linalg.norm(ray, axis=1)
    facing = np.einsum("ij,ij->i", normals, -ray) > np.cos(np.radians(max_incidence_deg)) * rng
    idx = np.flatnonzero(facing & (rng > 0))
    if len(idx) == 0:
        return facing
    u = ray[idx] / rng[idx, None]
    axis = u.mean(axis=0)
    axis /= np.linalg.norm(axis)
    e1 = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    depth_axis = np.maximum(u @ axis, 1e-6)
    # Gnomonic projection: straight rays stay points, bins of equal angle near the axis.
    bin_angle = 1.5 * step / float(np.median(rng[idx]))
    uv = np.floor(np.column_stack([u @ e1, u @ e2]) / depth_axis[:, None] / bin_angle).astype(np.int64)
    uv -= uv.min(axis=0)
    key = uv[:, 0] * (uv[:, 1].max() + 1) + uv[:, 1]
    _, inv = np.unique(key, return_inverse=True)
    nearest = np.full(inv.max() + 1, np.inf)
    np.minimum.at(nearest, inv, rng[idx])
    cos_view = np.einsum("ij,ij->i", normals[idx], -u)
    slope = np.sqrt(np.maximum(1.0 - cos_view ** 2, 0.0)) / np.maximum(cos_view, 0.1)
    out = np.zeros(len(points), dtype=bool)
    out[idx] = rng[idx] <= nearest[inv] + step + slope * bin_angle * rng[idx]
    return out


def sphere_directions(n: int) -> np.ndarray:
    """``n`` unit vectors spread evenly over the sphere (Fibonacci lattice), shape (n, 3)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(1.0 - z * z)
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def view_coverage(points: np.ndarray, normals: np.ndarray, step: float, *, n_views: int = 40) -> float:
    """Largest fraction of the model points visible from one far viewpoint, over ``n_views`` directions.

    A full mesh shows about half of itself to any sensor, a model cut from one view nearly all of itself; the
    score divides by at least this fraction, so that a pose that hides most of the model (a box sunk into a
    table, one face flush with it) cannot score high on the few points it leaves visible.
    """
    c = points.mean(axis=0)
    far = 10.0 * float(np.linalg.norm(points - c, axis=1).max()) + step
    best = 0
    for d in sphere_directions(n_views):
        best = max(best, int(visible_mask(points, normals, c + far * d, step).sum()))
    return best / max(len(points), 1)


@dataclasses.dataclass(frozen=True)
class Verification:
    """Score of one pose: ``score`` over the counted (visible) model points, ``inlier_fraction`` over all of them,
    and the scene rows that explain model points (``scene_inliers``, for suppression). ``soft`` is ``score`` with
    each inlier weighted by ``1 - (d / inlier_distance)**2`` (d its distance to the scene): two poses that
    explain as many points, one of them fitting closer, differ in it (a near-symmetric object turned end to
    end)."""

    score: float
    inlier_fraction: float
    scene_inliers: np.ndarray
    visible: np.ndarray
    soft: float = 0.0


def verify_pose(T_scene_model: np.ndarray, model_points: np.ndarray, model_normals: np.ndarray,
                scene_tree: cKDTree, scene_normals: np.ndarray, *, inlier_distance: float, normal_cos: float,
                viewpoint: np.ndarray | None, step: float, coverage: float = 1.0) -> Verification:
    """Fraction of model points with a scene point within ``inlier_distance`` whose normal agrees within
    ``arccos(normal_cos)``.

    With a ``viewpoint`` only visible model points count, and the count is at least ``coverage`` (the model's
    :func:`view_coverage`) times the number of model points. The result's ``soft`` weights each counted inlier by
    ``1 - (d / inlier_distance)**2``, ``d`` its distance to the nearest scene point.
    """
    p = transform_points(T_scene_model, model_points)
    n = transform_vectors(T_scene_model, model_normals)
    dist, j = scene_tree.query(p, k=1, distance_upper_bound=inlier_distance)
    ok = np.isfinite(dist)
    rows = np.flatnonzero(ok)
    ok[rows] = np.einsum("ij,ij->i", n[rows], scene_normals[j[rows]]) >= normal_cos
    if viewpoint is None:
        vis = np.ones(len(p), dtype=bool)
        counted = max(len(p), 1)
    else:
        vis = visible_mask(p, n, viewpoint, step)
        counted = max(int(vis.sum()), coverage * len(p), 1)
    good = ok & vis
    soft = float(np.sum(1.0 - (dist[good] / inlier_distance) ** 2)) / counted
    return Verification(float(good.sum() / counted), float(ok.sum() / max(len(p), 1)),
                        np.unique(j[ok]), vis, soft)


def suppress(scores: np.ndarray, inliers: list[np.ndarray], n_scene: int, *, max_overlap: float) -> list[int]:
    """Greedy non-maximum suppression: best first, drop a hypothesis when more than ``max_overlap`` of its scene
    inliers already explain a kept one. Returns kept indices, best first."""
    claimed = np.zeros(n_scene, dtype=bool)
    kept = []
    for i in np.argsort(-np.asarray(scores), kind="stable"):
        rows = inliers[i]
        if len(rows) == 0:
            continue
        if claimed[rows].mean() > max_overlap:
            continue
        kept.append(int(i))
        claimed[rows] = True
    return kept
