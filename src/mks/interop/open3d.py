"""Frames to and from Open3D point clouds, legacy (``open3d.geometry.PointCloud``) and tensor
(``open3d.t.geometry.PointCloud``). Needs the optional extra ``mks[open3d]``.

Mapping: ``x y z`` are Open3D's points (``positions``), ``normal_x normal_y normal_z`` its normals and the uint8
``rgb`` field its colours (floats in [0, 1] in Open3D; ``round(255 c)`` back, so 8-bit colours round-trip
exactly). A tensor cloud also carries every other field as a point attribute of the same name and dtype; a legacy
cloud cannot, so those fields are named in a warning and left out.
"""
from __future__ import annotations

import warnings

import numpy as np

from mks.errors import InputError
from mks.frame import Frame
from mks.schema import NORMALS, XYZ


def _open3d():
    try:
        import open3d
    except ImportError:
        raise InputError("Open3D is not installed; install the extra: pip install 'mks[open3d]'") from None
    return open3d


def to_open3d(frame: Frame, *, tensor: bool = False):
    """An Open3D point cloud of ``frame``.

    Parameters
    ----------
    frame : Frame
        Needs ``x y z``. An organized frame becomes an unorganized cloud of all its rows (NaN points included).
    tensor : bool
        ``False``: a legacy ``open3d.geometry.PointCloud`` (float64 points, normals and colours only).
        ``True``: an ``open3d.t.geometry.PointCloud`` holding every field with its own dtype.

    Returns
    -------
    open3d.geometry.PointCloud or open3d.t.geometry.PointCloud
    """
    o3d = _open3d()
    if not frame.has_xyz:
        raise InputError(f"an Open3D point cloud needs the fields x y z; the frame has {', '.join(frame.names)}")
    has_rgb = "rgb" in frame and frame.schema["rgb"].count == 3
    other = [n for n in frame.names if n not in XYZ and not (frame.has_normals and n in NORMALS)
             and not (has_rgb and n == "rgb")]
    if not tensor:
        pcd = o3d.geometry.PointCloud()
        pcd.points = o3d.utility.Vector3dVector(np.asarray(frame.xyz, dtype=np.float64))
        if frame.has_normals:
            pcd.normals = o3d.utility.Vector3dVector(np.asarray(frame.normals, dtype=np.float64))
        if has_rgb:
            pcd.colors = o3d.utility.Vector3dVector(_colour_floats(frame["rgb"], np.float64))
        if other:
            warnings.warn(f"a legacy Open3D point cloud cannot hold the field(s) {', '.join(other)}: left out "
                          "(to_open3d(tensor=True) keeps them)", stacklevel=2)
        return pcd
    pcd = o3d.t.geometry.PointCloud()
    pcd.point["positions"] = o3d.core.Tensor(np.ascontiguousarray(frame.xyz))
    if frame.has_normals:
        pcd.point["normals"] = o3d.core.Tensor(np.ascontiguousarray(frame.normals))
    if has_rgb:
        pcd.point["colors"] = o3d.core.Tensor(_colour_floats(frame["rgb"], np.float32))
    for name in other:
        values = np.ascontiguousarray(frame[name])
        pcd.point[name] = o3d.core.Tensor(values.reshape(len(values), -1))
    return pcd


def from_open3d(pcd, **kwargs) -> Frame:
    """A frame of an Open3D point cloud (legacy or tensor).

    Parameters
    ----------
    pcd : open3d.geometry.PointCloud or open3d.t.geometry.PointCloud
    **kwargs
        :class:`~mks.frame.Frame` settings: ``frame_id``, ``stamp``, ``T_frame_sensor``, ``meta``.

    Returns
    -------
    Frame
        ``x y z`` with the cloud's dtype (float64 for a legacy cloud), normals and colours when present (colours
        as uint8 ``rgb``), and each other attribute of a tensor cloud as a field of the same name.
    """
    o3d = _open3d()
    if isinstance(pcd, o3d.geometry.PointCloud):
        xyz = np.asarray(pcd.points)
        normals = np.asarray(pcd.normals) if pcd.has_normals() else None
        rgb = _colour_bytes(np.asarray(pcd.colors)) if pcd.has_colors() else None
        return Frame.from_numpy(xyz, normals=normals, rgb=rgb, **kwargs)
    if isinstance(pcd, o3d.t.geometry.PointCloud):
        attrs = {name: pcd.point[name].cpu().numpy() for name in pcd.point}
        if "positions" not in attrs:
            raise InputError("the Open3D tensor point cloud has no positions")
        xyz = attrs.pop("positions")
        normals = attrs.pop("normals", None)
        colors = attrs.pop("colors", None)
        rgb = None
        if colors is not None:
            rgb = colors.astype(np.uint8) if colors.dtype.kind in "iu" else _colour_bytes(colors)
        fields = {n: (v[:, 0] if v.ndim == 2 and v.shape[1] == 1 else v) for n, v in attrs.items()}
        return Frame.from_numpy(xyz, normals=normals, rgb=rgb, **fields, **kwargs)
    raise InputError(f"expected an Open3D PointCloud (legacy or tensor), got {type(pcd).__name__}")


def _colour_floats(rgb: np.ndarray, dtype) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(rgb, dtype=dtype) / dtype(255.0))


def _colour_bytes(colors: np.ndarray) -> np.ndarray:
    return np.rint(np.clip(colors, 0.0, 1.0) * 255.0).astype(np.uint8)
