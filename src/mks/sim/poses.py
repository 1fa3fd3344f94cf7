"""Sensor poses of the simulator: body and optical frames, look-at, and poses from position plus roll-pitch-yaw.

Two sensor frame conventions are used (both right-handed, ROS REP 103):

- **body**: x forward, y left, z up. The spinning laser's frame is a body frame (x = spindle axis).
- **optical** (``*_optical_frame``): z forward, x right, y down. Cameras (RGB-D, stereo, image) project in
  it, and the tactile pad senses along its +z.

``T_world_optical = T_world_body @ T_BODY_OPTICAL``. The maths lives in :mod:`mks.transform`; these names are
kept here for the simulator's users.
"""
from __future__ import annotations

from mks.transform import T_BODY_OPTICAL, look_at, optical_from_body, pose_from_xyz_rpy

__all__ = ["T_BODY_OPTICAL", "look_at", "optical_from_body", "pose_from_xyz_rpy"]
