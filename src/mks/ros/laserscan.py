"""``sensor_msgs/LaserScan`` to :class:`~mks.frame.Frame`: the standard projection of a planar scan.

Beam ``i`` points at ``angle_min + i * angle_increment`` (radians, counter-clockwise about the sensor's z axis, from
its x axis, after REP 103) and was measured ``i * time_increment`` seconds after the header stamp. A range outside
``[range_min, range_max]``, inf or NaN is no return.
"""
from __future__ import annotations

import numpy as np

from mks.errors import InputError
from mks.frame import Frame
from mks.schema import FieldSchema

__all__ = ["MSGTYPE", "from_laserscan", "beam_angles", "valid_ranges"]

MSGTYPE = "sensor_msgs/msg/LaserScan"
_SCHEMA = [FieldSchema("range", "float32", unit="m"), FieldSchema("angle", "float32", unit="rad"),
           FieldSchema("time", "float32", unit="s")]


def beam_angles(msg) -> np.ndarray:
    """Angle of each beam, shape (N,), radians (float64)."""
    n = len(msg.ranges)
    return float(msg.angle_min) + np.arange(n, dtype=np.float64) * float(msg.angle_increment)


def valid_ranges(msg) -> np.ndarray:
    """Whether each beam has a return: finite and inside ``[range_min, range_max]``, shape (N,), bool."""
    r = np.asarray(msg.ranges, dtype=np.float32)
    with np.errstate(invalid="ignore"):
        return np.isfinite(r) & (r >= np.float32(msg.range_min)) & (r <= np.float32(msg.range_max))


def from_laserscan(msg, *, keep_invalid: bool = False, source: str = "LaserScan") -> Frame:
    """A frame from a ``sensor_msgs/LaserScan`` message (a rosbags message object, ROS 1 or ROS 2).

    Parameters
    ----------
    msg : LaserScan
    keep_invalid : bool
        Keep beams without a return with NaN locations, so that the frame stays organized as 1 x N. Otherwise
        they are dropped (``frame.source_index`` then gives each point's beam index).
    source : str
        Where the message comes from, for error messages.

    Returns
    -------
    Frame
        Fields ``x y z`` (float32, metres, in the scan's frame; z = 0), ``range`` (m, as recorded), ``angle``
        (rad), ``time`` (s after the header stamp, ``i * time_increment``) and ``intensity`` when the scan has
        one per beam. ``stamp`` is the header stamp in seconds; ``meta["stamp_ns"]`` the exact one.

    Raises
    ------
    InputError
        If ``intensities`` is neither empty nor one per range.
    """
    r = np.asarray(msg.ranges, dtype=np.float32)
    n = r.shape[0]
    intens = np.asarray(msg.intensities, dtype=np.float32)
    if intens.size not in (0, n):
        raise InputError(f"{source}: {intens.size} intensities for {n} ranges")
    angles = beam_angles(msg)
    valid = valid_ranges(msg)
    # Project in float64, store float32: a 200 m range keeps sub-millimetre precision.
    rr = np.where(valid, r, np.nan).astype(np.float64)
    x = (rr * np.cos(angles)).astype(np.float32)
    y = (rr * np.sin(angles)).astype(np.float32)
    z = np.where(valid, np.float32(0), np.float32(np.nan))
    fields = {"x": x, "y": y, "z": z, "range": r, "angle": angles.astype(np.float32),
              "time": (np.arange(n, dtype=np.float64) * float(msg.time_increment)).astype(np.float32)}
    if intens.size:
        fields["intensity"] = intens
    stamp_ns = int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)
    meta = {"format": "laserscan", "stamp_ns": stamp_ns, "laserscan": {
        "angle_min": float(msg.angle_min), "angle_max": float(msg.angle_max),
        "angle_increment": float(msg.angle_increment), "time_increment": float(msg.time_increment),
        "scan_time": float(msg.scan_time), "range_min": float(msg.range_min), "range_max": float(msg.range_max)}}
    frame = Frame(fields, schema=_SCHEMA, shape=(1, n), frame_id=str(msg.header.frame_id), stamp=stamp_ns * 1e-9,
                  meta=meta)
    return frame if keep_invalid else frame.select(valid)
