"""Rigid transforms as 4x4 homogeneous matrices named ``T_target_source`` (``p_target = T_target_source @ p_source``)."""
from __future__ import annotations

import numpy as np

from mks.errors import InputError


def check_transform(T, name: str = "T", *, atol: float = 1e-5) -> np.ndarray:
    """Validate a rigid transform and return it as a float64 (4, 4) array.

    Raises
    ------
    InputError
        If the shape is not (4, 4), an entry is not finite, the last row is not ``[0, 0, 0, 1]``, or the rotation
        part is not orthonormal with determinant +1 within ``atol``.
    """
    arr = np.asarray(T, dtype=np.float64)
    if arr.shape != (4, 4):
        raise InputError(f"{name} must have shape (4, 4), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise InputError(f"{name} holds NaN or inf")
    if not np.allclose(arr[3], (0, 0, 0, 1), atol=1e-9):
        raise InputError(f"{name} last row must be [0, 0, 0, 1], got {arr[3].tolist()}")
    R = arr[:3, :3]
    if not np.allclose(R @ R.T, np.eye(3), atol=atol) or np.linalg.det(R) < 0:
        raise InputError(f"{name} rotation part is not a proper rotation (orthonormal, det +1)")
    return arr


def transform_points(T_target_source: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a pose to points, shape (N, 3) -> (N, 3); NaN rows stay NaN."""
    T = np.asarray(T_target_source)
    p = np.asarray(points)
    out_dtype = p.dtype if p.dtype.kind == "f" else np.float64
    # einsum, not matmul: a (N, 3) @ (3, 3) product goes through BLAS threads that thrash on a busy machine.
    return np.einsum("ij,nj->ni", T[:3, :3].astype(out_dtype), p) + T[:3, 3].astype(out_dtype)


def transform_vectors(T_target_source: np.ndarray, vectors: np.ndarray) -> np.ndarray:
    """Rotate direction vectors (normals), shape (N, 3) -> (N, 3)."""
    T = np.asarray(T_target_source)
    v = np.asarray(vectors)
    out_dtype = v.dtype if v.dtype.kind == "f" else np.float64
    return np.einsum("ij,nj->ni", T[:3, :3].astype(out_dtype), v)


def invert(T_target_source: np.ndarray) -> np.ndarray:
    """``T_source_target`` from ``T_target_source``."""
    T = np.asarray(T_target_source, dtype=np.float64)
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def from_rotation_translation(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """A 4x4 pose from a (3, 3) rotation and a (3,) translation."""
    out = np.eye(4)
    out[:3, :3] = np.asarray(R, dtype=np.float64)
    out[:3, 3] = np.asarray(t, dtype=np.float64)
    return out


def from_quaternion(q_xyzw: np.ndarray, t: np.ndarray | None = None) -> np.ndarray:
    """A 4x4 pose from a unit quaternion (x, y, z, w) and an optional translation."""
    from scipy.spatial.transform import Rotation

    R = Rotation.from_quat(np.asarray(q_xyzw, dtype=np.float64)).as_matrix()
    return from_rotation_translation(R, np.zeros(3) if t is None else t)


def rotation_angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Geodesic angle between two rotations (or the rotation parts of two poses), degrees."""
    Ra = np.asarray(R_a)[:3, :3]
    Rb = np.asarray(R_b)[:3, :3]
    c = (np.trace(Ra.T @ Rb) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))
