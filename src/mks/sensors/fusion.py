"""Fusion: several sensors' frames in one feature-location frame of the robot base.

- :func:`fuse` moves each frame into the base frame through its pose and stacks the rows; same-named fields
  reported at different precision are coerced to the coarser (:func:`mks.schema.coarser`), as the MKS paper asks
  ("forcing a higher precision range to become a lower one").
- :func:`project_features` attaches camera features (colour, edge strength, any image field) to 3-D points by
  projecting them through the camera's intrinsics and extrinsics, with a z-buffer so that a point hidden behind
  another does not take the colour of the surface in front: the paper's camera + laser integration.
- :func:`edge_strength` is the image feature the paper names beside colour: Sobel gradient magnitude.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from mks.errors import InputError, SchemaError
from mks.frame import Frame, concatenate
from mks.schema import FieldSchema, Schema, coarser
from mks.transform import check_transform, invert, transform_points


def fuse(frames: Sequence[Frame], poses: Sequence[np.ndarray], *, base_frame: str = "base",
         fields: Sequence[str] = ()) -> Frame:
    """Stack frames from several sensors in the base frame.

    Parameters
    ----------
    frames : sequence of Frame
        Each with locations ``x y z`` in its own ``frame_id``.
    poses : sequence of ndarray, shape (4, 4)
        ``T_base_frame`` of each frame.
    base_frame : str
        Name of the result's frame.
    fields : sequence of str
        Fields to keep; empty keeps the fields every frame has (in the first frame's order).

    Returns
    -------
    Frame
        Organized (the images stacked) when all inputs are organized with one width; otherwise unorganized and
        without the rows that have no finite location. Each shared field has the coarser of the inputs' schemas
        and its values are coerced to it; ``meta["sources"]`` lists each input's sensor and row count, in order.

    Raises
    ------
    InputError
        If there is no frame, or the counts of frames and poses differ.
    SchemaError
        If a frame has no locations or lacks a requested field, or two schemas of a field cannot be coerced.
    """
    frames = list(frames)
    poses = list(poses)
    if not frames:
        raise InputError("fuse needs at least one frame")
    if len(poses) != len(frames):
        raise InputError(f"fuse got {len(frames)} frames but {len(poses)} poses")
    for k, fr in enumerate(frames):
        if not fr.has_xyz:
            raise SchemaError(f"fuse: frame {k} ({fr.meta.get('sensor', fr.frame_id)!r}) has no x y z")
    if fields:
        keep = list(fields)
        for k, fr in enumerate(frames):
            missing = [f for f in keep if f not in fr]
            if missing:
                raise SchemaError(f"fuse: frame {k} ({fr.meta.get('sensor', fr.frame_id)!r}) lacks {missing}")
    else:
        keep = [n for n in frames[0].names if all(n in fr for fr in frames[1:])]
    # Images of one width stack into one organized frame; otherwise the result is a plain point set, where
    # rows without a return carry nothing.
    organized = all(fr.is_organized for fr in frames) and len({fr.shape[1] for fr in frames}) == 1
    moved = []
    for fr, T in zip(frames, poses):
        drop = [n for n in fr.names if n not in keep]
        sub = fr.without_fields(*drop) if drop else fr
        if not organized:
            sub = sub.finite()
        moved.append(sub.transformed(check_transform(T, "T_base_frame"), frame_id=base_frame))
    out = concatenate(moved, coerce=True, frame_id=base_frame)
    sources = [(fr.meta.get("sensor", fr.frame_id), fr.n) for fr in frames]
    return out.with_meta(meta={"sources": sources})


def coarser_schema(schemas: Sequence[Schema], fields: Sequence[str] = ()) -> Schema:
    """The output vector :func:`fuse` gives for inputs of these vectors (shared or named fields, coarser)."""
    schemas = list(schemas)
    names = list(fields) if fields else [n for n in schemas[0] if all(n in s for s in schemas[1:])]
    out = []
    for n in names:
        fs = schemas[0][n]
        for s in schemas[1:]:
            fs = coarser(fs, s[n])
        out.append(fs)
    return Schema(out)


def camera_matrix(K) -> np.ndarray:
    """Validate intrinsics: a (3, 3) matrix ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]`` with fx, fy > 0."""
    K = np.asarray(K, dtype=np.float64)
    if K.shape == (4,):  # fx, fy, cx, cy
        fx, fy, cx, cy = K
        K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0 \
            or not np.allclose(K[2], (0, 0, 1)) or K[1, 0] != 0:
        raise InputError(f"camera intrinsics must be [[fx, s, cx], [0, fy, cy], [0, 0, 1]] with fx, fy > 0, "
                         f"or (fx, fy, cx, cy); got {K.tolist()}")
    return K


def project(points_camera: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Pixel coordinates (u = column, v = row; pixel centres at integers) of points in the camera optical frame
    (z forward, x right, y down), shape (N, 3) -> (N, 2); points with z <= 0 get NaN."""
    p = np.asarray(points_camera, dtype=np.float64)
    z = p[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        zz = np.where(z > 0, z, np.nan)
        u = K[0, 0] * p[:, 0] / zz + K[0, 1] * p[:, 1] / zz + K[0, 2]
        v = K[1, 1] * p[:, 1] / zz + K[1, 2]
    return np.column_stack([u, v])


def project_features(cloud: Frame, image: Frame, *, K, T_base_cloud: np.ndarray, T_base_camera: np.ndarray,
                     fields: Sequence[str] = ("rgb",), occlusion_tolerance: float | None = 0.02,
                     drop_unseen: bool = True) -> Frame:
    """Attach image features to the 3-D points the camera sees.

    Parameters
    ----------
    cloud : Frame
        Points with ``x y z`` in its ``frame_id``.
    image : Frame
        Organized camera frame, shape (height, width), holding ``fields``.
    K : array_like, shape (3, 3) or (4,)
        Camera intrinsics, pixels.
    T_base_cloud, T_base_camera : ndarray, shape (4, 4)
        Poses of the cloud's frame and of the camera (optical frame: z forward, x right, y down) in the base.
    fields : sequence of str
        Image fields to attach (``rgb``, ``intensity``, ``edge``, ...).
    occlusion_tolerance : float or None
        A point is seen only if no other point of the cloud projects to its pixel more than this much nearer
        (metres); None trusts every projection.
    drop_unseen : bool
        Drop points outside the image or hidden; otherwise keep them, with NaN (float fields) or 0 (integer
        fields) and an added ``seen`` field (uint8, 1 = seen).

    Returns
    -------
    Frame
        The cloud's rows (all, or the seen ones, unorganized) in its own frame, with the image fields added.
    """
    if not image.is_organized:
        raise InputError("project_features needs an organized camera image")
    missing = [f for f in fields if f not in image]
    if missing:
        raise SchemaError(f"camera image lacks field(s) {missing}; it has {image.names}")
    K = camera_matrix(K)
    h, w = image.shape
    T_camera_cloud = invert(check_transform(T_base_camera, "T_base_camera")) @ check_transform(T_base_cloud,
                                                                                               "T_base_cloud")
    pc = transform_points(T_camera_cloud, np.asarray(cloud.xyz, dtype=np.float64))
    uv = project(pc, K)
    with np.errstate(invalid="ignore"):
        col = np.rint(uv[:, 0])
        row = np.rint(uv[:, 1])
        seen = (col >= 0) & (col < w) & (row >= 0) & (row < h)
    seen &= np.isfinite(pc).all(axis=1)
    pix = np.zeros(cloud.n, dtype=np.int64)
    pix[seen] = row[seen].astype(np.int64) * w + col[seen].astype(np.int64)
    if occlusion_tolerance is not None and seen.any():
        zbuf = np.full(h * w, np.inf)
        np.minimum.at(zbuf, pix[seen], pc[seen, 2])
        seen[seen] = pc[seen, 2] <= zbuf[pix[seen]] + float(occlusion_tolerance)
    added: dict[str, np.ndarray] = {}
    schemas: list[FieldSchema] = []
    for name in fields:
        src = image[name]
        fs = image.schema[name]
        if drop_unseen:
            added[name] = src[pix[seen]]
        else:
            fill = np.nan if fs.is_float else 0
            vals = np.full((cloud.n,) + src.shape[1:], fill, dtype=src.dtype)
            vals[seen] = src[pix[seen]]
            added[name] = vals
        schemas.append(fs)
    if drop_unseen:
        base = cloud.select(seen)
    else:
        base = cloud
        added["seen"] = seen.astype(np.uint8)
        schemas.append(FieldSchema("seen", "uint8", valid_min=0, valid_max=1))
    return base.with_fields(added, schema=schemas)


def edge_strength(image: np.ndarray) -> np.ndarray:
    """Sobel gradient magnitude of an image, shape (H, W) -> (H, W), float32; NaN pixels count as 0."""
    from scipy import ndimage

    img = np.nan_to_num(np.asarray(image, dtype=np.float32), nan=0.0)
    gx = ndimage.sobel(img, axis=1, mode="nearest")
    gy = ndimage.sobel(img, axis=0, mode="nearest")
    return np.hypot(gx, gy).astype(np.float32)
