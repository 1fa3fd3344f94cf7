"""The one shared rosbags type store, and conversions of ROS times and headers.

Messages that mks makes are ROS 2 Humble types (``sensor_msgs/msg/PointCloud2`` ...), serialized as CDR. ROS 1 bags
carry their own message definitions, which rosbags reads from the bag; :func:`ros1_typestore` (Noetic) is there for
writing ROS 1 data. Stores are built on first use, since building one takes a while.
"""
from __future__ import annotations

import functools

__all__ = ["typestore", "ros1_typestore", "msg_type", "stamp_to_ns", "ns_to_time", "make_header"]


@functools.cache
def typestore():
    """The shared rosbags type store of ROS 2 Humble messages (built once)."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


@functools.cache
def ros1_typestore():
    """A rosbags type store of ROS 1 Noetic messages, for ROS 1 data without embedded definitions."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC)


def msg_type(name: str):
    """The message class of a type name in the shared store, e.g. ``"sensor_msgs/msg/PointCloud2"``."""
    return typestore().types[name]


def stamp_to_ns(stamp) -> int:
    """Nanoseconds since the epoch of a ``builtin_interfaces/msg/Time`` (or ROS 1 ``time``: ``sec``, ``nanosec``)."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def ns_to_time(stamp_ns: int):
    """A ``builtin_interfaces/msg/Time`` from nanoseconds since the epoch."""
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return msg_type("builtin_interfaces/msg/Time")(sec=sec, nanosec=nanosec)


def make_header(stamp_ns: int, frame_id: str):
    """A ``std_msgs/msg/Header`` with a stamp in nanoseconds and a frame name."""
    return msg_type("std_msgs/msg/Header")(stamp=ns_to_time(stamp_ns), frame_id=str(frame_id))
