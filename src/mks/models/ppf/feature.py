"""The point pair feature of Drost et al. (2010), its quantization and the local frames used in voting.

For two oriented points ``(p1, n1)`` and ``(p2, n2)`` with ``d = p2 - p1`` the feature is

    F = (|d|, angle(n1, d), angle(n2, d), angle(n1, n2)),

each angle in ``[0, pi]`` and computed from the actual vectors (``atan2(|a x b|, a . b)``, which stays accurate near 0
and pi, where ``arccos`` of a dot product does not). PCL's ``computePPFPairFeature`` is known to return other angles
(PCL issue #1131); the tests check this definition directly.

The *local frame* of an oriented point maps the point to the origin and its normal to +x. Two pairs with equal
features then differ only by a rotation about x, by ``alpha = phi_scene - phi_model``, where ``phi`` is the angle of
the second point about x in the frame of the first (:func:`planar_angles`).
"""
from __future__ import annotations

import numpy as np

from mks.errors import InputError


def vector_angles(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle between vectors, shape (..., 3) x (..., 3) -> (...), radians in [0, pi]; 0 where one is zero."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    return np.arctan2(np.linalg.norm(np.cross(a, b), axis=-1), np.einsum("...i,...i->...", a, b))


def point_pair_features(p1: np.ndarray, n1: np.ndarray, p2: np.ndarray, n2: np.ndarray) -> np.ndarray:
    """The 4-D point pair feature of oriented point pairs.

    Parameters
    ----------
    p1, n1, p2, n2 : array_like, shape (..., 3)
        Points (metres) and unit normals of the first and second point of each pair.

    Returns
    -------
    ndarray, shape (..., 4)
        ``(|d|, angle(n1, d), angle(n2, d), angle(n1, n2))`` with ``d = p2 - p1``; distance in metres, angles in
        radians in ``[0, pi]``.
    """
    p1, n1, p2, n2 = (np.asarray(v, dtype=np.float64) for v in (p1, n1, p2, n2))
    if p1.shape[-1:] != (3,) or n1.shape != p1.shape or p2.shape != p1.shape or n2.shape != p1.shape:
        raise InputError(f"points and normals must share a shape (..., 3); got {p1.shape}, {n1.shape}, "
                         f"{p2.shape}, {n2.shape}")
    d = p2 - p1
    return np.stack([np.linalg.norm(d, axis=-1), vector_angles(n1, d), vector_angles(n2, d),
                     vector_angles(n1, n2)], axis=-1)


def local_frames(normals: np.ndarray) -> np.ndarray:
    """Rotations that take each unit normal to +x, shape (N, 3) -> (N, 3, 3), each a proper rotation.

    The rows are ``(n, u, w)`` with ``(u, w)`` an orthonormal basis of the tangent plane chosen by the branch-free
    construction of Duff et al. (2017); any fixed choice works, as long as model and scene use the same one.
    """
    n = np.asarray(normals, dtype=np.float64)
    x, y, z = n[..., 0], n[..., 1], n[..., 2]
    sign = np.where(z >= 0, 1.0, -1.0)
    a = -1.0 / (sign + z)
    b = x * y * a
    u = np.stack([1.0 + sign * x * x * a, sign * b, -sign * x], axis=-1)
    w = np.stack([b, sign + y * y * a, -y], axis=-1)
    return np.stack([n, u, w], axis=-2)


def planar_angles(frames: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Angle of each offset ``d`` about the x axis of the reference's local frame, radians in (-pi, pi].

    Parameters
    ----------
    frames : ndarray, shape (..., 3, 3)
        Local frames of the reference points (:func:`local_frames`).
    d : ndarray, shape (..., 3)
        Second point minus reference point.
    """
    v = np.einsum("...ij,...j->...i", frames, d)
    return np.arctan2(v[..., 2], v[..., 1])


def pose_from_alignment(scene_point, scene_frame, model_point, model_frame, alpha) -> np.ndarray:
    """``T_scene_model`` that maps a model oriented point onto a scene oriented point, turned by ``alpha`` about the
    normal: ``x_scene = R_s^T R_x(alpha) R_m (x_model - m) + s``.

    All inputs may carry a leading batch dimension; returns shape (..., 4, 4).
    """
    alpha = np.asarray(alpha, dtype=np.float64)
    c, s = np.cos(alpha), np.sin(alpha)
    Rx = np.zeros(alpha.shape + (3, 3))
    Rx[..., 0, 0] = 1.0
    Rx[..., 1, 1] = c
    Rx[..., 1, 2] = -s
    Rx[..., 2, 1] = s
    Rx[..., 2, 2] = c
    Rs = np.asarray(scene_frame, dtype=np.float64)
    Rm = np.asarray(model_frame, dtype=np.float64)
    R = np.swapaxes(Rs, -1, -2) @ Rx @ Rm
    t = np.asarray(scene_point, dtype=np.float64) - np.einsum("...ij,...j->...i", R, model_point)
    T = np.zeros(R.shape[:-2] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def quantize_features(features: np.ndarray, distance_step: float, angle_bins: int,
                      distance_bins: int) -> np.ndarray:
    """Hash keys of features: ``((q_d * A + q_1) * A + q_2) * A + q_3`` with ``A = angle_bins``.

    Parameters
    ----------
    features : ndarray, shape (..., 4)
        Point pair features (:func:`point_pair_features`).
    distance_step : float
        Width of a distance bin, metres.
    angle_bins : int
        Number of bins over ``[0, pi]``.
    distance_bins : int
        Number of distance bins; longer distances get key -1.

    Returns
    -------
    ndarray of int64, shape (...)
        Keys in ``[0, distance_bins * angle_bins**3)``, or -1.
    """
    f = np.asarray(features, dtype=np.float64)
    qd = np.floor(f[..., 0] / distance_step).astype(np.int64)
    qa = np.minimum(np.floor(f[..., 1:] * (angle_bins / np.pi)).astype(np.int64), angle_bins - 1)
    key = ((qd * angle_bins + qa[..., 0]) * angle_bins + qa[..., 1]) * angle_bins + qa[..., 2]
    return np.where((qd >= 0) & (qd < distance_bins), key, -1)
