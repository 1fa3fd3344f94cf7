"""Sensor poses: body and optical frames, look-at, and poses from position plus roll-pitch-yaw.

Two sensor frame conventions are used (both right-handed):

- **body** (REP 103): x forward, y left, z up. The spinning laser's frame is a body frame (x = spindle axis).
- **optical** (REP 103 ``*_optical_frame``): z forward, x right, y down. Cameras (RGB-D, stereo, image) project in
  it, and the tactile pad senses along its +z.

``T_world_optical = T_world_body @ T_BODY_OPTICAL``.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial.transform import Rotation

from mks.errors import InputError

T_BODY_OPTICAL = np.array([[0.0, 0.0, 1.0, 0.0],
                           [-1.0, 0.0, 0.0, 0.0],
                           [0.0, -1.0, 0.0, 0.0],
                           [0.0, 0.0, 0.0, 1.0]])
T_BODY_OPTICAL.setflags(write=False)


def pose_from_xyz_rpy(xyz: Sequence[float], rpy_deg: Sequence[float] = (0.0, 0.0, 0.0)) -> np.ndarray:
    """A pose from a position (metres) and fixed-axis roll, pitch, yaw (degrees): ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", np.asarray(rpy_deg, dtype=np.float64), degrees=True).as_matrix()
    T[:3, 3] = np.asarray(xyz, dtype=np.float64)
    return T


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
    return T if optical else T @ np.linalg.inv(T_BODY_OPTICAL)
