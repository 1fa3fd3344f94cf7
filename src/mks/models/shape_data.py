"""Labelled segments for shape classification: the segments-npz layout, single labelled clouds, and joining sets.

The *segments npz* layout is that of ``classify/mosd_learn_segments_box_vs_cylinder.npz`` in the shared data:

======================  ==========================================================================
array                   meaning
======================  ==========================================================================
``points``              (N, 3) float, all segments stacked, metres
``offsets``             (S + 1,) int, segment ``i`` is ``points[offsets[i]:offsets[i + 1]]``
``cls``                 (S,) int, index into ``class_names``
``class_names``         (C,) str
``scene`` (optional)    (S,) int, the capture each segment was cut from (the group of group-wise CV)
``obj`` (optional)      (S,) int, object id within the scene
======================  ==========================================================================

Files are read with ``allow_pickle=False``: an npz can hold only plain arrays, never code.
"""
from __future__ import annotations

import dataclasses
import os
import zipfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mks.errors import FormatError, InputError
from mks.io import check_input_path
from mks.io._common import atomic_writer


@dataclasses.dataclass(frozen=True)
class LabelledSegments:
    """Segments with a class label and a group each.

    Attributes
    ----------
    clouds : list of ndarray, each shape (n_i, 3)
        The segments' locations, metres.
    labels : ndarray of str, shape (S,)
        Class name of each segment.
    groups : ndarray of str, shape (S,)
        Group of each segment (``"FILE:scene"``), so that cross-validation can keep a capture's segments together.
    """

    clouds: list
    labels: np.ndarray
    groups: np.ndarray

    def __post_init__(self):
        s = len(self.clouds)
        if len(self.labels) != s or len(self.groups) != s:
            raise InputError(f"labelled segments: {s} clouds but {len(self.labels)} labels and "
                             f"{len(self.groups)} groups")

    def __len__(self) -> int:
        return len(self.clouds)

    @property
    def classes(self) -> list[str]:
        return sorted(set(self.labels.tolist()))


def _array(data, name: str, path: Path, *, required: bool = True):
    if name not in data.files:
        if required:
            raise FormatError(path, f"segments npz has no array {name!r}; it needs points, offsets, cls, "
                                    "class_names (and optionally scene)")
        return None
    return data[name]


def is_segments_npz(path: str | os.PathLike) -> bool:
    """Whether a file is an npz archive with the ``points`` and ``offsets`` arrays of the segments layout."""
    try:
        with zipfile.ZipFile(path) as z:
            names = set(z.namelist())
    except (OSError, zipfile.BadZipFile):
        return False
    return {"points.npy", "offsets.npy"} <= names


def load_segments(path: str | os.PathLike) -> LabelledSegments:
    """Read a segments npz (layout in the module docstring).

    Raises
    ------
    FormatError
        If the file is not an npz, an array is missing or has the wrong shape or type, offsets are not an
        increasing cover of ``points``, or a class index is out of range. The message names the file and array.
    """
    p = check_input_path(path)
    try:
        data = np.load(p, allow_pickle=False)
    except (ValueError, OSError, zipfile.BadZipFile, EOFError) as exc:
        raise FormatError(p, f"not a readable npz file ({exc})") from None
    if not hasattr(data, "files"):
        raise FormatError(p, "holds a single array; a segments npz holds points, offsets, cls and class_names")
    with data:
        try:
            points = _array(data, "points", p)
            offsets = _array(data, "offsets", p)
            cls = _array(data, "cls", p)
            names = _array(data, "class_names", p)
            scene = _array(data, "scene", p, required=False)
        except ValueError as exc:  # an object array, which allow_pickle=False refuses
            raise FormatError(p, f"an array cannot be read without pickle ({exc})") from None
    if points.ndim != 2 or points.shape[1] != 3 or points.dtype.kind not in "fiu":
        raise FormatError(p, f"array 'points' must be numeric with shape (N, 3), got {points.dtype} "
                             f"{points.shape}")
    if offsets.ndim != 1 or offsets.dtype.kind not in "iu" or len(offsets) < 2:
        raise FormatError(p, f"array 'offsets' must be 1-D integers of length S + 1 >= 2, got {offsets.dtype} "
                             f"{offsets.shape}")
    steps = np.diff(offsets.astype(np.int64))
    if offsets[0] != 0 or offsets[-1] != len(points) or (steps <= 0).any():
        bad = np.flatnonzero(steps <= 0)
        where = f"; segment {int(bad[0])} is empty or reversed" if len(bad) else ""
        raise FormatError(p, f"array 'offsets' must rise strictly from 0 to {len(points)} (the number of "
                             f"points){where}")
    s = len(offsets) - 1
    if names.ndim != 1 or names.dtype.kind not in "US" or len(names) == 0:
        raise FormatError(p, f"array 'class_names' must be a 1-D array of strings, got {names.dtype} "
                             f"{names.shape}")
    if cls.shape != (s,) or cls.dtype.kind not in "iu":
        raise FormatError(p, f"array 'cls' must be {s} integers (one per segment), got {cls.dtype} {cls.shape}")
    if ((cls < 0) | (cls >= len(names))).any():
        k = int(np.flatnonzero((cls < 0) | (cls >= len(names)))[0])
        raise FormatError(p, f"array 'cls': segment {k} has class {int(cls[k])}, outside 0..{len(names) - 1}")
    if scene is None:
        scene = np.arange(s)
    elif scene.shape != (s,):
        raise FormatError(p, f"array 'scene' must have one entry per segment ({s}), got shape {scene.shape}")
    pts = points.astype(np.float64, copy=False)
    clouds = [pts[offsets[i]:offsets[i + 1]] for i in range(s)]
    labels = np.asarray(names.astype(str))[cls]
    groups = np.asarray([f"{p.name}:{g}" for g in scene.tolist()])
    return LabelledSegments(clouds, labels, groups)


def labelled_cloud(label: str, cloud, *, group: str) -> LabelledSegments:
    """One cloud (a Frame or an (N, 3) array) as a one-segment set."""
    if not label:
        raise InputError(f"{group}: the class label is empty")
    return LabelledSegments([cloud], np.asarray([label]), np.asarray([group]))


def join_segments(sets: Sequence[LabelledSegments]) -> LabelledSegments:
    """Several sets as one, in order."""
    if not sets:
        raise InputError("no labelled segments given")
    clouds = [c for s in sets for c in s.clouds]
    return LabelledSegments(clouds, np.concatenate([s.labels for s in sets]),
                            np.concatenate([s.groups for s in sets]))


def save_segments(path: str | os.PathLike, clouds: Sequence, labels: Sequence[str],
                  groups: Sequence | None = None, *, force: bool = False) -> Path:
    """Write segments in the segments-npz layout (compressed; ``scene`` numbers the distinct groups).

    Parameters
    ----------
    path : path-like
        Output ``.npz``; must not exist unless ``force``.
    clouds : sequence of array_like, each shape (n_i, 3)
    labels : sequence of str
    groups : sequence, optional
        Group of each segment; default each segment its own group.
    """
    if len(clouds) == 0 or len(clouds) != len(labels):
        raise InputError(f"save_segments: need as many labels as clouds (>= 1), got {len(clouds)} clouds and "
                         f"{len(labels)} labels")
    arrays = []
    for k, c in enumerate(clouds):
        a = np.asarray(getattr(c, "xyz", c), dtype=np.float32)
        if a.ndim != 2 or a.shape[1] != 3 or len(a) == 0:
            raise InputError(f"save_segments: segment {k} must have shape (n, 3) with n >= 1, got {a.shape}")
        arrays.append(a)
    names, cls = np.unique(np.asarray(labels, dtype=str), return_inverse=True)
    g = np.arange(len(clouds)) if groups is None else np.asarray(groups)
    if len(g) != len(clouds):
        raise InputError(f"save_segments: {len(g)} groups for {len(clouds)} clouds")
    _, scene = np.unique(g.astype(str), return_inverse=True)
    offsets = np.concatenate([[0], np.cumsum([len(a) for a in arrays])]).astype(np.int64)
    p = Path(path)
    with atomic_writer(p, force=force) as fh:
        np.savez_compressed(fh, points=np.concatenate(arrays), offsets=offsets, cls=cls.astype(np.int64),
                            scene=scene.astype(np.int64), class_names=names)
    return p
