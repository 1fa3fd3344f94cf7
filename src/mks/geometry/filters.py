"""Point-cloud filters: voxel-grid downsampling, outlier removal, crop box, pass-through, non-finite removal.

Every filter returns ``(frame, index)``: the filtered frame and, for each of its rows, the row of the input it
comes from (for a voxel centroid: the input point nearest that centroid). The output's ``source_index`` composes
through chains of filters like :meth:`mks.frame.Frame.select`. Each selecting filter also has a ``*_mask``
function that returns the boolean mask over the input rows, for callers that want to keep an organized layout
(``frame.masked(mask)``).

Rows with a non-finite location are never kept by a geometric filter (their location is unknown).
"""
from __future__ import annotations

from collections.abc import Sequence

import numba
import numpy as np
from scipy.spatial import cKDTree

from mks.errors import InputError
from mks.frame import Frame
from mks.geometry._rows import column_min, finite_rows
from mks.geometry._voxelhash import group_keys, voxel_key
from mks.schema import NORMALS, XYZ
from mks.transform import check_transform, invert, transform_points

VOXEL_MODES = ("centroid", "nearest")
#: Non-float fields averaged (then rounded) in centroid mode; other integer fields are picked.
AVERAGED_INTEGER_FIELDS = ("rgb", "alpha")


def _check_frame(frame, who: str) -> Frame:
    if not isinstance(frame, Frame):
        raise InputError(f"{who} needs a Frame, got {type(frame).__name__}")
    if not frame.has_xyz:
        raise InputError(f"{who}: the frame has no x y z fields; fields are {frame.names}")
    return frame


def _select(frame: Frame, mask: np.ndarray) -> tuple[Frame, np.ndarray]:
    idx = np.flatnonzero(mask)
    return frame.select(idx), idx


# ------------------------------------------------------------------------------------------ non-finite
def finite_mask(frame: Frame, *, fields: Sequence[str] = XYZ) -> np.ndarray:
    """Rows whose named floating fields (default the location) are all finite, shape (N,), bool."""
    frame = _check_frame(frame, "finite_mask")
    keep = np.ones(frame.n, dtype=bool)
    for name in fields:
        arr = frame[name]
        if arr.dtype.kind == "f":
            keep &= np.isfinite(arr.reshape(frame.n, -1)).all(axis=1)
    return keep


def remove_non_finite(frame: Frame, *, fields: Sequence[str] = XYZ) -> tuple[Frame, np.ndarray]:
    """Drop rows whose location (or other named fields, e.g. the normals) holds NaN or inf.

    Returns
    -------
    frame : Frame
        Unorganized.
    index : ndarray of int64, shape (M,)
        Input row of each output row.
    """
    return _select(frame, finite_mask(frame, fields=fields))


# ------------------------------------------------------------------------------------------- voxel grid
@numba.njit(cache=True)
def _voxel_reduce(p, inv, nvox):  # pragma: no cover - compiled
    """Per voxel: point count, centroid, and the first point nearest the centroid (two passes, no temporaries)."""
    counts = np.zeros(nvox, dtype=np.int64)
    cent = np.zeros((nvox, 3))
    for i in range(len(inv)):
        v = inv[i]
        counts[v] += 1
        for c in range(3):
            cent[v, c] += p[i, c]
    for v in range(nvox):
        for c in range(3):
            cent[v, c] /= counts[v]
    best = np.full(nvox, np.inf)
    rep = np.full(nvox, -1, dtype=np.int64)
    for i in range(len(inv)):
        v = inv[i]
        d = (p[i, 0] - cent[v, 0]) ** 2 + (p[i, 1] - cent[v, 1]) ** 2 + (p[i, 2] - cent[v, 2]) ** 2
        if d < best[v] or rep[v] < 0:
            best[v] = d
            rep[v] = i
    return counts, cent, rep


def voxel_keys(points: np.ndarray, voxel_size: float, *, origin=None) -> tuple[np.ndarray, np.ndarray]:
    """The voxel of each finite point: ``(inverse, rows)`` with ``inverse[i]`` the voxel number of ``rows[i]``.

    Voxel ``(i, j, k) = floor((p - origin) / size)``; voxels are numbered in order of their first point.
    """
    size = float(voxel_size)
    if not (np.isfinite(size) and size > 0):
        raise InputError(f"voxel size must be a positive distance in metres, got {voxel_size!r}")
    pts = np.asarray(points, dtype=np.float64)
    finite = finite_rows(pts)
    rows = np.flatnonzero(finite) if not finite.all() else np.arange(len(pts))
    p = pts[rows] if len(rows) < len(pts) else pts
    if origin is None:
        o = column_min(p) if len(p) else np.zeros(3)
    else:
        o = np.asarray(origin, dtype=np.float64)
    if o.shape != (3,) or not np.isfinite(o).all():
        raise InputError(f"voxel grid origin must be 3 finite numbers, got {origin!r}")
    key = voxel_key(np.ascontiguousarray(p), o, size)
    if len(key) and key.min() < 0:
        # Beyond 2**20 cells per axis a packed key would overflow: number whole integer rows instead.
        cells = np.floor((p - o) / size).astype(np.int64)
        _, first, inverse = np.unique(cells, axis=0, return_index=True, return_inverse=True)
        remap = np.empty(len(first), dtype=np.int64)
        remap[np.argsort(first, kind="stable")] = np.arange(len(first))
        return remap[inverse.reshape(-1)], rows
    inverse, _ = group_keys(key)
    return inverse, rows


def voxel_down_sample(frame: Frame, voxel_size: float, *, mode: str = "centroid", origin=None,
                      min_points: int = 1, average: Sequence[str] | None = None,
                      return_inverse: bool = False):
    """One point per occupied voxel of a regular grid.

    Parameters
    ----------
    frame : Frame
        Input; rows with NaN locations are dropped.
    voxel_size : float
        Edge length of a cubic voxel, metres (> 0).
    mode : {"centroid", "nearest"}
        ``centroid``: the output location is the mean of the voxel's points; fields in ``average`` are averaged
        (normals renormalised), all other fields are picked from the input point nearest the centroid.
        ``nearest``: the output row is the input point nearest its voxel's centroid, all fields unchanged.
    origin : array_like, shape (3,), optional
        A corner of the grid; default the minimum of the finite points.
    min_points : int
        Voxels with fewer points are dropped.
    average : sequence of str, optional
        Fields to average in centroid mode. Default: every floating field plus ``rgb`` and ``alpha`` (rounded);
        integer labels (``label``, ``segment``, ...) are picked, never averaged.
    return_inverse : bool
        Also return, for each input row, its output row (-1 for dropped rows).

    Returns
    -------
    frame : Frame
        Unorganized, one row per kept voxel, voxels in order of their first input point.
    index : ndarray of int64, shape (M,)
        Input row of each output row (the point nearest the voxel centroid).
    inverse : ndarray of int64, shape (N,)
        Only with ``return_inverse``.
    """
    frame = _check_frame(frame, "voxel_down_sample")
    if mode not in VOXEL_MODES:
        raise InputError(f"voxel_down_sample: mode must be one of {VOXEL_MODES}, got {mode!r}")
    if int(min_points) != min_points or min_points < 1:
        raise InputError(f"voxel_down_sample: min_points must be a positive integer, got {min_points!r}")
    pts = np.asarray(frame.xyz, dtype=np.float64)
    inv, rows = voxel_keys(pts, voxel_size, origin=origin)
    if len(rows) == 0:  # nothing finite: an empty result
        empty = np.zeros(0, dtype=np.int64)
        out = frame.select(empty)
        return (out, empty, np.full(frame.n, -1, dtype=np.int64)) if return_inverse else (out, empty)
    nvox = int(inv.max()) + 1
    finite_pts = pts if len(rows) == len(pts) else pts[rows]
    counts, cent, rep_local = _voxel_reduce(np.ascontiguousarray(finite_pts), inv, nvox)
    rep = rows[rep_local]
    keep_vox = counts >= min_points
    index = rep[keep_vox]
    out = frame.select(index)
    if mode == "centroid":
        fields = {}
        names = (set(average) if average is not None else
                 {n for n in frame.names if frame[n].dtype.kind == "f"} | set(AVERAGED_INTEGER_FIELDS))
        unknown = sorted(names - set(frame.names) - set(AVERAGED_INTEGER_FIELDS))
        if unknown:
            raise InputError(f"voxel_down_sample: cannot average unknown field(s) {unknown}")
        cent = cent[keep_vox]
        fields.update(x=cent[:, 0], y=cent[:, 1], z=cent[:, 2])
        for name in frame.names:
            if name not in names or name in XYZ:
                continue
            arr = frame[name].reshape(frame.n, -1)[rows]
            mean = np.stack([np.bincount(inv, weights=arr[:, c], minlength=nvox)[keep_vox]
                             for c in range(arr.shape[1])], axis=1) / counts[keep_vox, None]
            if frame[name].dtype.kind != "f":
                mean = np.rint(mean)
            fields[name] = mean[:, 0] if frame[name].ndim == 1 else mean
        if all(c in fields for c in NORMALS):
            nrm = np.column_stack([fields[c] for c in NORMALS])
            with np.errstate(invalid="ignore", divide="ignore"):
                nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
            fields.update({c: nrm[:, i] for i, c in enumerate(NORMALS)})
        fields = {k: v.astype(frame[k].dtype) for k, v in fields.items()}
        out = out.with_fields(fields, schema=[frame.schema[k] for k in fields], on_range="clip")
    if return_inverse:
        vox_to_out = np.full(nvox, -1, dtype=np.int64)
        vox_to_out[keep_vox] = np.arange(int(keep_vox.sum()))
        inverse = np.full(frame.n, -1, dtype=np.int64)
        inverse[rows] = vox_to_out[inv]
        return out, index, inverse
    return out, index


# ------------------------------------------------------------------------------------------- outliers
def statistical_outlier_mask(points: np.ndarray, *, k: int = 20, std_ratio: float = 2.0,
                             workers: int = -1) -> np.ndarray:
    """Inliers of statistical outlier removal (as PCL's StatisticalOutlierRemoval), shape (N,), bool.

    For each finite point, the mean distance to its ``k`` nearest other points; a point is kept when that mean
    is at most ``mu + std_ratio * sigma`` of all those means. NaN rows are not kept.
    """
    if int(k) != k or k < 1:
        raise InputError(f"statistical outlier removal: k must be a positive integer, got {k!r}")
    if not np.isfinite(std_ratio):
        raise InputError(f"statistical outlier removal: std_ratio must be finite, got {std_ratio!r}")
    pts = np.asarray(points, dtype=np.float64)
    rows = np.flatnonzero(finite_rows(pts))
    keep = np.zeros(len(pts), dtype=bool)
    if len(rows) <= 1:
        keep[rows] = True
        return keep
    p = pts[rows]
    kk = min(int(k), len(p) - 1)
    dist, _ = cKDTree(p).query(p, k=kk + 1, workers=workers)
    mean_d = dist[:, 1:].mean(axis=1)  # column 0 is the point itself
    thresh = mean_d.mean() + std_ratio * mean_d.std()
    keep[rows] = mean_d <= thresh
    return keep


def radius_outlier_mask(points: np.ndarray, *, radius: float = 0.05, min_neighbors: int = 5,
                        workers: int = -1) -> np.ndarray:
    """Inliers of radius outlier removal: points with at least ``min_neighbors`` other points within
    ``radius`` metres, shape (N,), bool. NaN rows are not kept."""
    if not (np.isfinite(radius) and radius > 0):
        raise InputError(f"radius outlier removal: radius must be a positive distance, got {radius!r}")
    if int(min_neighbors) != min_neighbors or min_neighbors < 0:
        raise InputError(f"radius outlier removal: min_neighbors must be an integer >= 0, got {min_neighbors!r}")
    pts = np.asarray(points, dtype=np.float64)
    rows = np.flatnonzero(finite_rows(pts))
    keep = np.zeros(len(pts), dtype=bool)
    if len(rows):
        p = pts[rows]
        counts = cKDTree(p).query_ball_point(p, radius, return_length=True, workers=workers) - 1
        keep[rows] = counts >= min_neighbors
    return keep


def statistical_outlier_removal(frame: Frame, *, k: int = 20, std_ratio: float = 2.0,
                                workers: int = -1) -> tuple[Frame, np.ndarray]:
    """Remove statistical outliers (see :func:`statistical_outlier_mask`); returns ``(frame, index)``."""
    frame = _check_frame(frame, "statistical_outlier_removal")
    return _select(frame, statistical_outlier_mask(frame.xyz, k=k, std_ratio=std_ratio, workers=workers))


def radius_outlier_removal(frame: Frame, *, radius: float = 0.05, min_neighbors: int = 5,
                           workers: int = -1) -> tuple[Frame, np.ndarray]:
    """Remove points with few neighbours (see :func:`radius_outlier_mask`); returns ``(frame, index)``."""
    frame = _check_frame(frame, "radius_outlier_removal")
    return _select(frame, radius_outlier_mask(frame.xyz, radius=radius, min_neighbors=min_neighbors,
                                              workers=workers))


# --------------------------------------------------------------------------------- crop and pass-through
def crop_box_mask(points: np.ndarray, min_bound, max_bound, *, T_frame_box: np.ndarray | None = None,
                  negative: bool = False) -> np.ndarray:
    """Points inside an axis-aligned box (bounds inclusive), optionally posed, shape (N,), bool.

    Parameters
    ----------
    points : array_like, shape (N, 3)
    min_bound, max_bound : array_like, shape (3,)
        Box corners in the box's own frame, metres (``-inf``/``inf`` for an open side).
    T_frame_box : array_like, shape (4, 4), optional
        Pose of the box in the points' frame; default identity (box axes = frame axes).
    negative : bool
        Keep the points outside the box instead. NaN rows are never kept.
    """
    lo = np.asarray(min_bound, dtype=np.float64)
    hi = np.asarray(max_bound, dtype=np.float64)
    if lo.shape != (3,) or hi.shape != (3,) or np.isnan(lo).any() or np.isnan(hi).any():
        raise InputError(f"crop box bounds must be 3 numbers each, got {min_bound!r} and {max_bound!r}")
    if (lo > hi).any():
        raise InputError(f"crop box min bound {lo.tolist()} exceeds max bound {hi.tolist()}")
    pts = np.asarray(points, dtype=np.float64)
    if T_frame_box is not None:
        pts = transform_points(invert(check_transform(T_frame_box, "T_frame_box")), pts)
    finite = finite_rows(pts)
    with np.errstate(invalid="ignore"):
        inside = ((pts >= lo) & (pts <= hi)).all(axis=1)
    return finite & (~inside if negative else inside)


def crop_box(frame: Frame, min_bound, max_bound, *, T_frame_box: np.ndarray | None = None,
             negative: bool = False) -> tuple[Frame, np.ndarray]:
    """Keep the points inside (or outside) a box; see :func:`crop_box_mask`. Returns ``(frame, index)``."""
    frame = _check_frame(frame, "crop_box")
    return _select(frame, crop_box_mask(frame.xyz, min_bound, max_bound, T_frame_box=T_frame_box,
                                        negative=negative))


def pass_through_mask(frame: Frame, field: str, min_value: float = -np.inf, max_value: float = np.inf, *,
                      negative: bool = False, component: int | None = None) -> np.ndarray:
    """Rows whose ``field`` lies in ``[min_value, max_value]`` (as PCL's PassThrough), shape (N,), bool.

    ``component`` picks one component of a multi-component field. NaN values are never kept, nor are rows
    with a NaN location.
    """
    frame = _check_frame(frame, "pass_through")
    if field not in frame:
        raise InputError(f"pass_through: frame has no field {field!r}; fields are {frame.names}")
    if np.isnan(min_value) or np.isnan(max_value) or min_value > max_value:
        raise InputError(f"pass_through: invalid limits [{min_value}, {max_value}] for field {field!r}")
    arr = frame[field]
    if arr.ndim == 2:
        if component is None or not 0 <= component < arr.shape[1]:
            raise InputError(f"pass_through: field {field!r} has {arr.shape[1]} components; "
                             f"give component in 0..{arr.shape[1] - 1}")
        arr = arr[:, component]
    vals = arr.astype(np.float64)
    finite = np.isfinite(vals) & frame.finite_mask()
    with np.errstate(invalid="ignore"):
        inside = (vals >= min_value) & (vals <= max_value)
    return finite & (~inside if negative else inside)


def pass_through(frame: Frame, field: str, min_value: float = -np.inf, max_value: float = np.inf, *,
                 negative: bool = False, component: int | None = None) -> tuple[Frame, np.ndarray]:
    """Keep rows whose ``field`` lies within limits; see :func:`pass_through_mask`. Returns ``(frame, index)``."""
    return _select(frame, pass_through_mask(frame, field, min_value, max_value, negative=negative,
                                            component=component))
