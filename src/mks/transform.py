"""Rigid transforms as 4x4 homogeneous matrices named ``T_target_source`` (``p_target = T_target_source @ p_source``).

The pose maths of the whole package lives here: checks, inversion, applying poses, rotations from roll-pitch-yaw
and from quaternions (and back), and look-at poses in the body and optical frame conventions of ROS REP 103:

- **body**: x forward, y left, z up;
- **optical** (``*_optical_frame``): z forward, x right, y down; ``T_world_optical = T_world_body @ T_BODY_OPTICAL``.

Written with numpy alone (no ``scipy.spatial``), so that reading a file header or a spec stays light.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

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
    # Scalar arithmetic on 16 numbers: np.allclose costs ~40 us a call, and every derived frame checks its pose.
    # The tolerances are np.allclose's (rtol 1e-5 relative to the expected value).
    m = arr.tolist()
    if not all(math.isfinite(v) for row in m for v in row):
        raise InputError(f"{name} holds NaN or inf")
    last = m[3]
    if max(abs(last[0]), abs(last[1]), abs(last[2])) > 1e-9 or abs(last[3] - 1.0) > 1e-9 + 1e-5:
        raise InputError(f"{name} last row must be [0, 0, 0, 1], got {last}")
    r0, r1, r2 = m[0][:3], m[1][:3], m[2][:3]
    rows = (r0, r1, r2)
    for i in range(3):
        for j in range(i, 3):
            a, b = rows[i], rows[j]
            want = 1.0 if i == j else 0.0
            if abs(a[0] * b[0] + a[1] * b[1] + a[2] * b[2] - want) > atol + 1e-5 * want:
                raise InputError(f"{name} rotation part is not a proper rotation (orthonormal, det +1)")
    det = (r0[0] * (r1[1] * r2[2] - r1[2] * r2[1]) - r0[1] * (r1[0] * r2[2] - r1[2] * r2[0])
           + r0[2] * (r1[0] * r2[1] - r1[1] * r2[0]))
    if det < 0:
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
    # Written out rather than through scipy's Rotation: reading a PCD header should not import scipy.spatial.
    q = np.asarray(q_xyzw, dtype=np.float64).reshape(4)
    norm = np.linalg.norm(q)
    if not np.isfinite(norm) or norm == 0:
        raise InputError(f"a rotation quaternion must be finite and non-zero, got {q.tolist()}")
    return from_rotation_translation(_quaternion_matrix(q / norm), np.zeros(3) if t is None else t)


def _quaternion_matrix(q: np.ndarray) -> np.ndarray:
    """The rotation of a unit quaternion (x, y, z, w), in the symmetric form of scipy's ``Rotation.as_matrix``
    (the same floating-point operations, so poses written before and after agree bit for bit)."""
    x, y, z, w = q
    x2, y2, z2, w2 = x * x, y * y, z * z, w * w
    xy, zw, xz, yw, yz, xw = x * y, z * w, x * z, y * w, y * z, x * w
    return np.array([[x2 - y2 - z2 + w2, 2 * (xy - zw), 2 * (xz + yw)],
                     [2 * (xy + zw), -x2 + y2 - z2 + w2, 2 * (yz - xw)],
                     [2 * (xz - yw), 2 * (yz + xw), -x2 - y2 + z2 + w2]])


def _quaternion_product(p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """``p * q`` of quaternions (x, y, z, w): the rotation q, then p."""
    px, py, pz, pw = p
    qx, qy, qz, qw = q
    return np.array([pw * qx + qw * px + (py * qz - pz * qy), pw * qy + qw * py + (pz * qx - px * qz),
                     pw * qz + qw * pz + (px * qy - py * qx), pw * qw - (px * qx + py * qy + pz * qz)])


def rotation_from_rpy_deg(rpy_deg: Sequence[float]) -> np.ndarray:
    """The (3, 3) rotation of fixed-axis roll, pitch, yaw (degrees, about x, y, z): ``R = Rz(yaw) Ry(pitch) Rx(roll)``
    (REP 103)."""
    half = np.deg2rad(np.asarray(rpy_deg, dtype=np.float64).reshape(3)) / 2
    # Composed as quaternions, the way scipy's Rotation.from_euler("xyz") does, so that poses agree bit for bit
    # with those written through scipy.
    q = np.array([np.sin(half[0]), 0.0, 0.0, np.cos(half[0])])
    q = _quaternion_product(np.array([0.0, np.sin(half[1]), 0.0, np.cos(half[1])]), q)
    q = _quaternion_product(np.array([0.0, 0.0, np.sin(half[2]), np.cos(half[2])]), q)
    return _quaternion_matrix(q)


def rpy_deg_from_rotation(R: np.ndarray) -> np.ndarray:
    """Fixed-axis roll, pitch, yaw (degrees) of a rotation (or a pose's rotation part); the inverse of
    :func:`rotation_from_rpy_deg`, with pitch in [-90, 90] (at +-90 the yaw is 0 and the roll takes the rest)."""
    R = np.asarray(R, dtype=np.float64)[:3, :3]
    # Yaw first, then roll and pitch from Rz(-yaw) R = Ry(pitch) Rx(roll), whose middle row is exactly
    # [0, cos roll, -sin roll]: well conditioned even near pitch = +-90 degrees, where yaw and roll blend.
    yaw = np.arctan2(R[1, 0], R[0, 0]) if np.hypot(R[0, 0], R[1, 0]) > 1e-12 else 0.0
    c, s = np.cos(yaw), np.sin(yaw)
    top = c * R[0] + s * R[1]
    middle = -s * R[0] + c * R[1]
    roll = np.arctan2(-middle[2], middle[1])
    pitch = np.arctan2(-R[2, 0], top[0])
    return np.degrees([roll, pitch, yaw])


def rotation_from_quaternion(q_xyzw: Sequence[float]) -> np.ndarray:
    """The (3, 3) rotation of a quaternion (x, y, z, w), normalized first.

    Raises
    ------
    InputError
        If the quaternion has zero length or is not finite.
    """
    return from_quaternion(q_xyzw)[:3, :3]


def quaternion_from_rotation(R: np.ndarray) -> np.ndarray:
    """The unit quaternion (x, y, z, w), w >= 0, of a rotation (or a pose's rotation part)."""
    R = np.asarray(R, dtype=np.float64)[:3, :3]
    # Shepperd's method: divide by the largest of the four candidate components, for accuracy.
    tr = np.trace(R)
    k = int(np.argmax([tr, R[0, 0], R[1, 1], R[2, 2]]))
    if k == 0:
        w = 0.5 * np.sqrt(1.0 + tr)
        q = [(R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w), w]
    elif k == 1:
        x = 0.5 * np.sqrt(1.0 + 2 * R[0, 0] - tr)
        q = [x, (R[0, 1] + R[1, 0]) / (4 * x), (R[0, 2] + R[2, 0]) / (4 * x), (R[2, 1] - R[1, 2]) / (4 * x)]
    elif k == 2:
        y = 0.5 * np.sqrt(1.0 + 2 * R[1, 1] - tr)
        q = [(R[0, 1] + R[1, 0]) / (4 * y), y, (R[1, 2] + R[2, 1]) / (4 * y), (R[0, 2] - R[2, 0]) / (4 * y)]
    else:
        z = 0.5 * np.sqrt(1.0 + 2 * R[2, 2] - tr)
        q = [(R[0, 2] + R[2, 0]) / (4 * z), (R[1, 2] + R[2, 1]) / (4 * z), z, (R[1, 0] - R[0, 1]) / (4 * z)]
    q = np.asarray(q)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def pose_from_xyz_rpy(xyz: Sequence[float], rpy_deg: Sequence[float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """A pose from a position (metres) and fixed-axis roll, pitch, yaw (degrees): ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    return from_rotation_translation(rotation_from_rpy_deg(rpy_deg), np.asarray(xyz, dtype=np.float64))


#: ``T_body_optical``: the optical frame (z forward, x right, y down) in the body frame (x forward, z up).
T_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0, 0.0],
                           [-1.0, 0.0, 0.0, 0.0],
                           [0.0, -1.0, 0.0, 0.0],
                           [0.0, 0.0, 0.0, 1.0]])
T_BODY_OPTICAL.setflags(write=False)


def optical_from_body(T_world_body: np.ndarray) -> np.ndarray:
    """The optical frame (z forward) of a sensor whose body frame (x forward) is given."""
    return np.asarray(T_world_body, dtype=np.float64) @ T_BODY_OPTICAL


def look_at(eye: Sequence[float], target: Sequence[float], up: Sequence[float] = (0.0, 0.0, 1.0), *,
            optical: bool = True) -> np.ndarray:
    """The pose of a sensor at ``eye`` looking at ``target``, level with respect to ``up``.

    Parameters
    ----------
    eye, target : (3,) float
        World positions, metres.
    up : (3,) float
        World up; when the view is along it, the world x axis is used instead.
    optical : bool
        Return the optical frame (z towards the target, x right, y down) if True, else the body frame
        (x towards the target, y left, z up).

    Returns
    -------
    ndarray, shape (4, 4)
        ``T_world_sensor``.

    Raises
    ------
    InputError
        If eye and target coincide or are not finite.
    """
    eye = np.asarray(eye, dtype=np.float64)
    f = np.asarray(target, dtype=np.float64) - eye
    if not (np.isfinite(f).all() and np.linalg.norm(f) > 1e-12):
        raise InputError(f"look_at: eye {eye.tolist()} and target must be finite and distinct")
    f /= np.linalg.norm(f)
    u = np.asarray(up, dtype=np.float64)
    right = np.cross(f, u)
    if np.linalg.norm(right) < 1e-6:
        right = np.cross(f, [1.0, 0.0, 0.0])
        if np.linalg.norm(right) < 1e-6:
            right = np.cross(f, [0.0, 1.0, 0.0])
    right /= np.linalg.norm(right)
    down = np.cross(f, right)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([right, down, f])
    T[:3, 3] = eye
    return T if optical else T @ invert(T_BODY_OPTICAL)


def rotation_angle_deg(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """Geodesic angle between two rotations (or the rotation parts of two poses), degrees."""
    Ra = np.asarray(R_a)[:3, :3]
    Rb = np.asarray(R_b)[:3, :3]
    c = (np.trace(Ra.T @ Rb) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))
