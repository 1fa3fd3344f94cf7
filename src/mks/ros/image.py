"""``sensor_msgs/Image`` (+ ``CameraInfo``) to an organized :class:`~mks.frame.Frame`.

A depth image (``16UC1`` in millimetres, 0 = no return; ``32FC1`` in metres, NaN or 0 = no return) with its
camera's intrinsics ``K`` is projected through the pinhole model into the camera's optical frame (REP 103: x right,
y down, z forward): ``x = (u - cx) z / fx``, ``y = (v - cy) z / fy``. Colour images (``rgb8``, ``bgr8``,
``rgba8``, ``bgra8``, ``mono8``) become the ``rgb`` field (uint8 x 3) of an organized frame.
"""
from __future__ import annotations

import numpy as np

from mks.errors import InputError
from mks.frame import Frame

__all__ = ["IMAGE", "CAMERA_INFO", "DEPTH_ENCODINGS", "COLOR_ENCODINGS", "image_array", "intrinsics",
           "from_depth_image", "from_color_image"]

IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
#: encoding -> (numpy type code, channels, metres per unit)
DEPTH_ENCODINGS = {"16UC1": ("u2", 1, 1e-3), "mono16": ("u2", 1, 1e-3), "32FC1": ("f4", 1, 1.0)}
COLOR_ENCODINGS = {"rgb8": (3, (0, 1, 2)), "bgr8": (3, (2, 1, 0)), "rgba8": (4, (0, 1, 2)),
                   "bgra8": (4, (2, 1, 0)), "mono8": (1, (0, 0, 0))}


def _stamp_ns(msg) -> int:
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


def image_array(msg, code: str, channels: int, *, source: str = "Image") -> np.ndarray:
    """The pixels of an Image message as an array of shape (height, width) or (height, width, channels)."""
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    dt = np.dtype((">" if msg.is_bigendian else "<") + code)
    px = dt.itemsize * channels
    data = msg.data if isinstance(msg.data, np.ndarray) else np.frombuffer(bytes(msg.data), np.uint8)
    if h * w and step < w * px:
        raise InputError(f"{source}: step {step} is less than width {w} x {px} bytes")
    if h * w and data.size < (h - 1) * step + w * px:
        raise InputError(f"{source}: data holds {data.size} bytes, expected {h} x step {step} = {h * step}")
    if h * w == 0:
        return np.zeros((h, w, channels) if channels > 1 else (h, w), dtype=dt.newbyteorder("="))
    arr = np.ndarray((h, w, channels), dtype=dt, buffer=data, strides=(step, px, dt.itemsize))
    arr = arr.astype(dt.newbyteorder("="), copy=False)
    return arr[..., 0] if channels == 1 else arr


def intrinsics(info, *, source: str = "CameraInfo") -> tuple[float, float, float, float]:
    """``(fx, fy, cx, cy)`` in pixels from a CameraInfo (ROS 2 ``k`` or ROS 1 ``K``)."""
    k = getattr(info, "k", None)
    if k is None:
        k = getattr(info, "K", None)
    k = np.asarray(k, dtype=np.float64).reshape(-1)
    if k.size != 9 or not np.all(np.isfinite(k)) or k[0] <= 0 or k[4] <= 0:
        raise InputError(f"{source}: camera matrix K must have 9 finite entries with fx, fy > 0, got {k.tolist()}")
    return float(k[0]), float(k[4]), float(k[2]), float(k[5])


def from_depth_image(image, info, *, color=None, source: str = "Image") -> Frame:
    """An organized frame of 3-D points from a depth image and its CameraInfo.

    Parameters
    ----------
    image : Image
        ``16UC1`` (mm) or ``32FC1`` (m) depth.
    info : CameraInfo
        Intrinsics of the same camera; its width and height must match the image.
    color : Image, optional
        A colour image of the same size (registered to the depth), added as the ``rgb`` field.
    source : str
        Where the messages come from, for error messages.

    Returns
    -------
    Frame
        Organized ``(height, width)``; ``x y z`` (float32, metres, optical frame), NaN where there is no return.
    """
    enc = str(image.encoding)
    if enc not in DEPTH_ENCODINGS:
        raise InputError(f"{source}: depth encoding {enc!r} is not supported; use one of {sorted(DEPTH_ENCODINGS)}")
    code, ch, scale = DEPTH_ENCODINGS[enc]
    raw = image_array(image, code, ch, source=source)
    h, w = raw.shape
    if (int(info.height), int(info.width)) != (h, w):
        raise InputError(f"{source}: CameraInfo is {info.width}x{info.height} but the image is {w}x{h}")
    fx, fy, cx, cy = intrinsics(info, source=source)
    z = raw.astype(np.float32) * np.float32(scale)
    z[~(z > 0)] = np.nan  # 0 and NaN are no return
    u = np.arange(w, dtype=np.float32)
    v = np.arange(h, dtype=np.float32)
    x = (u[None, :] - np.float32(cx)) * z / np.float32(fx)
    y = (v[:, None] - np.float32(cy)) * z / np.float32(fy)
    fields = {"x": x.reshape(-1), "y": y.reshape(-1), "z": z.reshape(-1)}
    if color is not None:
        col = from_color_image(color, source=source)
        if col.shape != (h, w):
            raise InputError(f"{source}: colour image is {col.shape[1]}x{col.shape[0]}, depth is {w}x{h}")
        fields["rgb"] = col["rgb"]
    stamp_ns = _stamp_ns(image)
    return Frame(fields, shape=(h, w), frame_id=str(image.header.frame_id), stamp=stamp_ns * 1e-9,
                 meta={"format": "image", "encoding": enc, "stamp_ns": stamp_ns,
                       "intrinsics": {"fx": fx, "fy": fy, "cx": cx, "cy": cy}})


def from_color_image(image, *, source: str = "Image") -> Frame:
    """An organized frame whose only field is ``rgb`` (uint8, (N, 3)) from an 8-bit colour or mono image."""
    enc = str(image.encoding)
    if enc not in COLOR_ENCODINGS:
        raise InputError(f"{source}: colour encoding {enc!r} is not supported; use one of {sorted(COLOR_ENCODINGS)}")
    ch, order = COLOR_ENCODINGS[enc]
    px = image_array(image, "u1", ch, source=source)
    h, w = px.shape[:2]
    if ch == 1:
        px = px[..., None]
    rgb = np.ascontiguousarray(px[..., list(order)]).reshape(-1, 3)
    stamp_ns = _stamp_ns(image)
    return Frame({"rgb": rgb}, shape=(h, w), frame_id=str(image.header.frame_id), stamp=stamp_ns * 1e-9,
                 meta={"format": "image", "encoding": enc, "stamp_ns": stamp_ns})
