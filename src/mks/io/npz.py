"""The frame's own lossless format: a numpy ``.npz`` archive with the schema and metadata as JSON.

Members: ``__mks__`` (a JSON string: format version, field names, full schema, organized shape, frame id, stamp,
sensor pose, JSON-able ``meta``), ``field_<i>`` per field, ``dont_care_<i>`` per field with don't-care rows,
``source_index`` when the frame was selected from another, and ``meta_<key>`` for numpy arrays in ``meta`` (such as
``faces``). It loads with ``allow_pickle=False``: reading a file runs no code.
"""
from __future__ import annotations

import json
import os
import warnings
import zipfile

import numpy as np

from mks.errors import FormatError, MksError
from mks.frame import Frame
from mks.io._common import atomic_writer, check_input_path
from mks.schema import Schema

FORMAT_VERSION = 1
_KEY = "__mks__"


def _jsonable(value) -> bool:
    try:
        json.dumps(value)
    except (TypeError, ValueError):
        return False
    return True


def write_npz(frame: Frame, path: str | os.PathLike, *, compressed: bool = True, force: bool = False) -> None:
    """Write a frame losslessly (every field, dtype, schema, shape, pose, don't-care mask and index map).

    ``meta`` entries that are neither JSON-able nor numpy arrays are left out with a warning.
    """
    arrays: dict[str, np.ndarray] = {}
    names = frame.names
    for i, name in enumerate(names):
        arrays[f"field_{i}"] = np.ascontiguousarray(frame[name])
        if name in frame.dont_care:
            arrays[f"dont_care_{i}"] = np.asarray(frame.dont_care[name])
    src = np.asarray(frame.source_index)
    if not np.array_equal(src, np.arange(frame.n)):  # only a selected frame has a map worth storing
        arrays["source_index"] = src
    meta, meta_arrays = {}, []
    for key, value in frame.meta.items():
        if isinstance(value, np.ndarray) and value.dtype != object:
            meta_arrays.append(str(key))
            arrays[f"meta_{len(meta_arrays) - 1}"] = value
        elif _jsonable(value):
            meta[str(key)] = value
        else:
            warnings.warn(f"meta[{key!r}] ({type(value).__name__}) cannot be stored in NPZ; left out", stacklevel=2)
    head = {
        "format": "mks-frame", "version": FORMAT_VERSION, "fields": names, "schema": frame.schema.to_list(),
        "shape": None if frame.shape is None else list(frame.shape), "frame_id": frame.frame_id,
        "stamp": frame.stamp, "T_frame_sensor": frame.T_frame_sensor.tolist(), "meta": meta,
        "meta_arrays": meta_arrays, "n": frame.n,
    }
    arrays[_KEY] = np.array(json.dumps(head))
    with atomic_writer(path, force=force) as fh:
        (np.savez_compressed if compressed else np.savez)(fh, **arrays)


def read_npz(path: str | os.PathLike) -> Frame:
    """Read a frame written by :func:`write_npz`.

    Raises
    ------
    FormatError
        If the file is not a zip archive, holds no ``__mks__`` entry, or its contents disagree with each other.
    """
    p = check_input_path(path)
    if p.stat().st_size == 0:
        raise FormatError(p, "file is empty")
    try:
        with np.load(p, allow_pickle=False) as z:
            members = set(z.files)
            if _KEY not in members:
                raise FormatError(p, f"not an mks frame archive (no {_KEY} entry; arrays: {sorted(members)[:8]})")
            head = json.loads(str(z[_KEY]))
            arrays = {k: z[k] for k in members if k != _KEY}
            compressed = any(info.compress_type != zipfile.ZIP_STORED for info in z.zip.infolist())
    except MksError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError, KeyError, json.JSONDecodeError) as exc:
        raise FormatError(p, f"cannot read NPZ archive: {exc}") from None
    try:
        if not isinstance(head, dict) or head.get("format") != "mks-frame":
            raise ValueError("its __mks__ entry is not an mks frame header")
        if int(head.get("version", 0)) > FORMAT_VERSION:
            raise ValueError(f"written by a newer mks (format version {head['version']})")
        names = list(head["fields"])
        schema = Schema.from_list(head["schema"])
        fields = {name: arrays[f"field_{i}"] for i, name in enumerate(names)}
        dont_care = {name: arrays[f"dont_care_{i}"] for i, name in enumerate(names) if f"dont_care_{i}" in arrays}
        meta = dict(head.get("meta") or {})
        for i, key in enumerate(head.get("meta_arrays") or []):
            meta[key] = arrays[f"meta_{i}"]
        meta.update(format="npz", encoding="compressed" if compressed else "uncompressed")
        shape = head.get("shape")
        frame = Frame(fields, schema=schema, shape=None if shape is None else tuple(shape),
                      frame_id=head.get("frame_id", ""), stamp=head.get("stamp", 0.0),
                      T_frame_sensor=head.get("T_frame_sensor"), source_index=arrays.get("source_index"),
                      dont_care=dont_care, meta=meta)
        if "n" in head and frame.n != int(head["n"]):
            raise ValueError(f"header says {head['n']} rows, the arrays hold {frame.n}")
        return frame
    except MksError as exc:
        raise FormatError(p, str(exc)) from None
    except (KeyError, TypeError, ValueError) as exc:
        raise FormatError(p, f"inconsistent mks frame archive: {type(exc).__name__}: {exc}") from None
