"""Oriented, subsampled clouds for point pair features: the same steps for the model and the scene.

A cloud becomes two levels: a *dense* level (voxel centroids at ``dense_fraction`` of the step) with normals,
used by ICP and by verification, and the *PPF* level (voxels of one step, one point per normal cluster) that
trains and votes. Normals missing from the input are estimated on the dense level by PCA over a radius of one
step (:func:`mks.geometry.normals.estimate_normals_array`), so model and scene normals see the same scale.

The point pair feature depends on the sign of the normals, so the signs of cloud normals are always chosen here:
towards the sensor when the viewpoint is known, otherwise towards the direction the cloud was seen from
(:func:`view_direction`). Mesh normals keep the sign their face winding gives.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from mks.errors import InputError
from mks.models.ppf.sampling import voxel_subsample


@dataclasses.dataclass(frozen=True)
class OrientedCloud:
    """Points (metres) and unit normals at the dense and the PPF level, each shape (N, 3), and the direction the
    cloud was seen from when its viewpoint was not given but could be told from the normals (else None)."""

    dense_points: np.ndarray
    dense_normals: np.ndarray
    points: np.ndarray
    normals: np.ndarray
    view_direction: np.ndarray | None = None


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


def orient_normals(points: np.ndarray, normals: np.ndarray,
                   viewpoint: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
    """Flip normals towards ``viewpoint`` (3,), or, when it is None, towards :func:`view_direction`; a cloud that has
    no single view direction gets each normal turned away from its centroid.

    Returns the oriented normals and the view direction used (None with a viewpoint or without a direction).
    """
    n = np.array(normals, dtype=np.float64)
    v = None
    if viewpoint is not None:
        toward = np.asarray(viewpoint, dtype=np.float64) - points
    else:
        v = view_direction(points, n)
        toward = (points - points.mean(axis=0)) if v is None else np.broadcast_to(v, n.shape)
    flip = np.einsum("ij,ij->i", n, toward) < 0
    n[flip] *= -1.0
    return n, v


def _estimate_normals(points: np.ndarray, radius: float) -> np.ndarray:
    from mks.geometry.normals import estimate_normals_array

    # Radius capped at the nearest 16 keeps the cost linear on dense clouds; signs are chosen by the caller.
    normals, _ = estimate_normals_array(points, radius=radius, max_nn=16)
    return np.asarray(normals, dtype=np.float64)


def prepare_cloud(points: np.ndarray, normals: np.ndarray | None, *, step: float, dense_fraction: float,
                  normal_radius: float, normal_cluster_deg: float, viewpoint: np.ndarray | None,
                  orient: bool = True) -> OrientedCloud:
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
    """
    p = np.asarray(points, dtype=np.float64)
    ok = np.isfinite(p).all(axis=1)
    n = None
    if normals is not None:
        n = np.asarray(normals, dtype=np.float64)
        length = np.linalg.norm(n, axis=1)
        ok &= np.isfinite(length) & (length > 0)
        n = n[ok] / length[ok, None]
    p = p[ok]
    if len(p) < 3:
        raise InputError(f"a cloud for point pair features needs at least 3 finite points, got {len(p)}")
    direction = None
    if n is not None and orient:
        n, direction = orient_normals(p, n, viewpoint)
    dense_p, dense_n = voxel_subsample(p, n, step * dense_fraction, normal_angle_deg=normal_cluster_deg)
    if dense_n is None:
        dense_n = _estimate_normals(dense_p, normal_radius)
        good = np.isfinite(dense_n).all(axis=1) & (np.linalg.norm(dense_n, axis=1) > 0.5)
        dense_p, dense_n = dense_p[good], dense_n[good]
        if len(dense_p) < 3:
            raise InputError("normals could not be estimated: the cloud is too sparse for the sampling step")
        dense_n, direction = orient_normals(dense_p, dense_n, viewpoint)
    ppf_p, ppf_n = voxel_subsample(dense_p, dense_n, step, normal_angle_deg=normal_cluster_deg)
    return OrientedCloud(dense_p, dense_n, ppf_p, ppf_n, direction)
