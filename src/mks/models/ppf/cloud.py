"""Oriented, subsampled clouds for point pair features: the same steps for the model and the scene.

A cloud becomes two levels: a *dense* level (voxel centroids at ``dense_fraction`` of the step) with normals,
used by ICP and by verification, and the *PPF* level (voxels of one step, one point per normal cluster) that
trains and votes. Normals missing from the input are estimated on the dense level by PCA over a radius of one
step (:func:`mks.geometry.normals.estimate_normals_array`), so model and scene normals see the same scale.

The point pair feature depends on the sign of the normals, so the signs of cloud normals are chosen here: towards
the sensor when the viewpoint is known, otherwise by :func:`orient_normals` (the origin or a far sensor along the
direction the cloud was seen from, whichever makes the surfaces look convex). Mesh normals keep the sign their
face winding gives.
"""
from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import cKDTree

from mks.errors import InputError
from mks.models.ppf.sampling import voxel_subsample
from mks.spatial.kdtree import build_tree, check_tree
from mks.validation import as_normals, as_points, finite_rows


@dataclasses.dataclass(frozen=True)
class OrientedCloud:
    """Points (metres) and unit normals at the dense and the PPF level, each shape (N, 3). Without a given
    viewpoint, the one :func:`orient_normals` chose: the origin (``viewpoint``) or a far sensor along
    ``view_direction`` (both None when neither won). ``dense_tree`` is a cKDTree over ``dense_points``, built
    once and shared by normal estimation, ICP and verification (None where the cloud was made without it)."""

    dense_points: np.ndarray
    dense_normals: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    viewpoint: np.ndarray | None = None
    view_direction: np.ndarray | None = None
    dense_tree: cKDTree | None = dataclasses.field(default=None, repr=False, compare=False)


def view_direction(points: np.ndarray, normals: np.ndarray) -> np.ndarray | None:
    """The direction a single-view cloud was seen from, or None when it has none (a full model).

    Each normal is first turned away from the centroid (the centroid of a view of an object lies behind its
    surface); the normalized mean of those is the view direction when it is longer than 0.3, that is when most
    normals agree. A view dominated by one plane (a table) is ambiguous to that test; when the normals' scatter
    matrix has a dominant axis (eigenvalue > 0.7) the direction is that axis, on the side where the normals,
    made consistent with it, point away from the centroid.
    """
    c = points.mean(axis=0)
    s = np.sign(np.einsum("ij,ij->i", points - c, normals))
    s[s == 0] = 1.0
    mean = (normals * s[:, None]).mean(axis=0)
    length = float(np.linalg.norm(mean))
    if length > 0.3:
        return mean / length
    evals, evecs = np.linalg.eigh(normals.T @ normals / max(len(normals), 1))
    if evals[-1] < 0.7:
        return None
    axis = evecs[:, -1]
    consistent = normals * np.where(normals @ axis < 0, -1.0, 1.0)[:, None]
    return axis if np.einsum("ij,ij->", points - c, consistent) >= 0 else -axis


def convexity(points: np.ndarray, normals: np.ndarray, *, k: int = 8, max_queries: int = 5000,
              tree: cKDTree | None = None) -> float:
    """How convex the surface looks from the side the normals point to, in [-1, 1].

    For (up to ``max_queries``, evenly strided) points, the offset from the point to the mean of its ``k`` nearest
    neighbours is projected on its normal: neighbours behind the tangent plane (negative projection) mean the
    surface curves away from the viewer. Returns minus the mean projection over the mean offset length.
    ``tree`` is a prebuilt cKDTree over ``points`` (built here when None).
    """
    if len(points) <= k:
        return 0.0
    rows = np.arange(0, len(points), max(1, len(points) // max_queries))
    tree = build_tree(points) if tree is None else check_tree(tree, len(points))
    _, idx = tree.query(points[rows], k=k + 1)
    offset = points[idx[:, 1:]].mean(axis=1) - points[rows]
    scale = float(np.linalg.norm(offset, axis=1).mean())
    return -float(np.einsum("ij,ij->i", normals[rows], offset).mean()) / scale if scale > 0 else 0.0


def _flip_towards(normals: np.ndarray, toward: np.ndarray) -> np.ndarray:
    out = np.array(normals, dtype=np.float64)
    out[np.einsum("ij,ij->i", out, toward) < 0] *= -1.0
    return out


def orient_normals(points: np.ndarray, normals: np.ndarray, viewpoint: np.ndarray | None, *,
                   margin: float = 0.05, tree: cKDTree | None = None
                   ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
    """Choose normal signs: towards ``viewpoint`` (3,) when it is given.

    Without one, the candidates are: towards the origin (where data saved in the sensor frame has its sensor),
    towards either side of :func:`view_direction` (a far sensor), or, for a cloud without a view direction, away
    from the centroid. The origin is kept unless another candidate makes the surface look clearly more convex
    (:func:`convexity` higher by more than ``margin``; objects bulge towards the sensor that saw them, while whole
    scenes, with concave room corners and convex objects, give no clear answer and keep the origin).
    Every candidate is tested on one k-d tree over ``points``: ``tree`` when given, else built once here.

    Returns
    -------
    normals : ndarray, shape (N, 3)
    viewpoint : ndarray (3,) or None
        The origin, when that candidate won.
    direction : ndarray (3,) or None
        The view direction, when a far sensor along it won.
    """
    if viewpoint is not None:
        return _flip_towards(normals, np.asarray(viewpoint, dtype=np.float64) - points), None, None
    n = np.asarray(normals, dtype=np.float64)
    candidates = [(_flip_towards(n, -points), np.zeros(3), None)]
    v = view_direction(points, n)
    if v is None:
        candidates.append((_flip_towards(n, points - points.mean(axis=0)), None, None))
    else:
        candidates += [(_flip_towards(n, np.broadcast_to(d, n.shape)), None, d) for d in (v, -v)]
    if tree is None and len(points) > 8:
        tree = build_tree(points)
    scores = [convexity(points, c[0], tree=tree) for c in candidates]
    best = int(np.argmax(scores))
    return candidates[best] if scores[best] > scores[0] + margin else candidates[0]


def _estimate_normals(points: np.ndarray, radius: float, tree: cKDTree) -> np.ndarray:
    from mks.geometry.normals import estimate_normals_array

    # Radius capped at the nearest 16 keeps the cost linear on dense clouds; signs are chosen by the caller.
    normals, _ = estimate_normals_array(points, radius=radius, max_nn=16, tree=tree)
    return np.asarray(normals, dtype=np.float64)


def prepare_cloud(points: np.ndarray, normals: np.ndarray | None, *, step: float, dense_fraction: float,
                  normal_radius: float, normal_cluster_deg: float, viewpoint: np.ndarray | None,
                  orient: bool = True, tree: cKDTree | None = None) -> OrientedCloud:
    """Subsample a cloud to the dense and PPF levels, estimating and orienting normals.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
        Points, metres; non-finite rows are dropped.
    normals : ndarray, shape (N, 3) or None
        Normals, if the input has them (their signs are re-chosen when ``orient``).
    step : float
        PPF sampling step, metres.
    dense_fraction : float
        Dense voxel edge as a fraction of ``step``.
    normal_radius : float
        PCA radius for estimated normals, metres.
    normal_cluster_deg : float
        Normal clustering angle within a voxel (see :func:`voxel_subsample`).
    viewpoint : ndarray, shape (3,), or None
        Sensor position in the cloud's frame, if known.
    orient : bool
        Choose the signs of given normals (False keeps them; estimated normals are always oriented).
    tree : scipy.spatial.cKDTree, optional
        Prebuilt index over the finite rows of ``points`` (with finite, non-zero normals when given), in order;
        used to orient given normals. Built here only when needed.

    Returns
    -------
    OrientedCloud
        With ``dense_tree``, the one k-d tree over the dense level.

    Notes
    -----
    NaN policy: rows holding NaN or inf, and rows whose normal is NaN, inf or zero, are dropped
    (``as_points(nan="drop")``); fewer than 3 rows left is an :class:`~mks.errors.InputError`.
    """
    p = as_points(points, nan="keep", name="points")
    ok = finite_rows(p)
    n = None
    if normals is not None:
        n = as_normals(normals, n=len(p), nan="keep", name="normals")
        ok &= finite_rows(n)
        n = n[ok]
    p = p[ok]
    if len(p) < 3:
        raise InputError(f"a cloud for point pair features needs at least 3 finite points, got {len(p)}")
    if tree is not None:
        tree = check_tree(tree, len(p))
    chosen, direction = None, None
    if n is not None and orient:
        n, chosen, direction = orient_normals(p, n, viewpoint, tree=tree)
    dense_p, dense_n = voxel_subsample(p, n, step * dense_fraction, normal_angle_deg=normal_cluster_deg)
    dense_tree = build_tree(dense_p)
    if dense_n is None:
        dense_n = _estimate_normals(dense_p, normal_radius, dense_tree)
        good = finite_rows(dense_n) & (np.linalg.norm(dense_n, axis=1) > 0.5)
        if not good.all():
            dense_p, dense_n = dense_p[good], dense_n[good]
            dense_tree = build_tree(dense_p)
        if len(dense_p) < 3:
            raise InputError("normals could not be estimated: the cloud is too sparse for the sampling step")
        dense_n, chosen, direction = orient_normals(dense_p, dense_n, viewpoint, tree=dense_tree)
    ppf_p, ppf_n = voxel_subsample(dense_p, dense_n, step, normal_angle_deg=normal_cluster_deg)
    return OrientedCloud(dense_p, dense_n, ppf_p, ppf_n, chosen, direction, dense_tree)
