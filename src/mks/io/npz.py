"""The frame's own lossless format: a numpy ``.npz`` archive with the schema and metadata as JSON.

Members: ``__mks__`` (a JSON string: format version, field names, full schema, organized shape, frame id, stamp,
sensor pose, JSON-able ``meta``), ``field_<i>`` per field, ``dont_care_<i>`` per field with don't-care rows,
``source_index`` when the frame was selected from another, and ``meta_<key>`` for numpy arrays in ``meta`` (such as
``faces``). It loads with ``allow_pickle=False``: reading a file runs no code.

Reading checks every size before memory is taken (:func:`load_members`): each member's declared shape and
dtype against its stored size and :class:`~mks.io.ReadLimits`, its compression ratio, then the bytes are
decompressed as a stream that stops at the declared size (a zip bomb or a lying header costs nothing). The
``__mks__`` header is read and checked first, so that every array's shape is validated against it before the
array is decompressed, and every ``meta`` entry whose meaning mks relies on is type-checked.
"""
from __future__ import annotations

import json
import math
import os
import warnings
import zipfile
import zlib
from collections.abc import Callable
from pathlib import Path

import numpy as np

from mks.errors import FormatError, MksError
from mks.frame import Frame
from mks.io._common import atomic_writer, check_input_path, warnings_if_parsed
from mks.io.limits import current_limits, loads_json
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


_CHUNK = 1 << 24


def _member_header(fh, name: str, p: Path) -> tuple[tuple[int, ...], bool, np.dtype]:
    fmt = np.lib.format
    try:
        version = fmt.read_magic(fh)
        if version == (1, 0):
            shape, fortran, dtype = fmt.read_array_header_1_0(fh, max_header_size=10000)
        elif version in ((2, 0), (3, 0)):
            shape, fortran, dtype = fmt.read_array_header_2_0(fh, max_header_size=10000)
        else:
            raise ValueError(f"unknown .npy version {version}")
    except (ValueError, SyntaxError, TypeError, EOFError, OverflowError, RecursionError) as exc:
        raise FormatError(p, f"member {name!r} has no valid .npy header: {exc}") from None
    if dtype.hasobject:
        raise FormatError(p, f"member {name!r} holds Python objects (dtype {dtype}); mks never unpickles")
    if not all(isinstance(d, int) and d >= 0 for d in shape):
        raise FormatError(p, f"member {name!r} declares an invalid shape {shape}")
    return tuple(shape), bool(fortran), dtype


def load_members(path: str | os.PathLike, *, check: Callable[[str, tuple, np.dtype], None] | None = None,
                 only: Callable[[str], bool] | None = None,
                 what: str = "NPZ archive") -> dict[str, np.ndarray]:
    """The arrays of an ``.npz`` file, each size checked before it is decompressed.

    Parameters
    ----------
    path : path-like
    check : callable, optional
        ``check(name, shape, dtype)`` is called with each member's declared shape before its data are read; it
        raises to refuse the member (a :class:`FormatError` naming the file and field).
    only : callable, optional
        Read only the members whose name (without ``.npy``) it accepts.
    what : str
        What the file should be, for messages.

    Raises
    ------
    FormatError
        For a file that is no zip archive, a member that is no plain ``.npy`` array (objects are refused), a
        declared shape that disagrees with the stored size, a size over :class:`~mks.io.ReadLimits`, or a
        corrupt compressed stream.
    """
    p = Path(path)
    lim = current_limits()
    try:
        zf = zipfile.ZipFile(p)
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, ValueError, EOFError) as exc:
        raise FormatError(p, f"cannot read {what}: {exc}") from None
    out: dict[str, np.ndarray] = {}
    with zf:
        infos = zf.infolist()
        if len(infos) > 4 * lim.max_fields + 64:
            raise FormatError(p, f"{what} has {len(infos)} members, more than the limit {4 * lim.max_fields + 64} "
                              "(4 x ReadLimits.max_fields + 64)")
        names = [(i.filename[:-4] if i.filename.endswith(".npy") else i.filename, i) for i in infos]
        for name, info in names:
            if only is not None and not only(name):
                continue
            if name in out:
                raise FormatError(p, f"{what} holds member {name!r} twice")
            if info.file_size > lim.max_member_bytes:
                raise FormatError(p, f"member {name!r} declares {info.file_size} bytes, more than the limit "
                                  f"{lim.max_member_bytes} (ReadLimits.max_member_bytes)")
            if info.compress_type != zipfile.ZIP_STORED and \
                    info.file_size > lim.max_compression_ratio * max(info.compress_size, 1) + 4096:
                raise FormatError(p, f"member {name!r} would expand {info.compress_size} bytes to {info.file_size} "
                                  f"(more than {lim.max_compression_ratio:g}:1, ReadLimits.max_compression_ratio); "
                                  "a corrupt file or a zip bomb")
            try:
                with zf.open(info) as fh:
                    shape, fortran, dtype = _member_header(fh, name, p)
                    nbytes = math.prod(shape) * dtype.itemsize
                    header_bytes = fh.tell()
                    if header_bytes + nbytes != info.file_size:
                        raise FormatError(p, f"member {name!r} declares shape {shape} of {dtype} ({nbytes} bytes), "
                                          f"but holds {info.file_size - header_bytes} bytes of data")
                    if check is not None:
                        check(name, shape, dtype)
                    buf = bytearray(nbytes)
                    view, got = memoryview(buf), 0
                    while got < nbytes:
                        k = fh.readinto(view[got:got + _CHUNK])
                        if not k:
                            raise FormatError(p, f"member {name!r} ends after {got} of {nbytes} bytes")
                        got += k
                    fh.read(1)  # reach the end of the member, where zipfile checks its CRC
            except MksError:
                raise
            except (zlib.error, zipfile.BadZipFile, EOFError, OSError, ValueError, NotImplementedError) as exc:
                raise FormatError(p, f"member {name!r} is corrupt: {type(exc).__name__}: {exc}") from None
            arr = np.frombuffer(buf, dtype=dtype)
            out[name] = arr.reshape(shape, order="F" if fortran else "C")
    return out


def _check_meta(meta: dict, n: int, p: Path) -> None:
    """Type-check the meta entries whose meaning mks relies on; raise a FormatError naming the entry."""
    def bad(key, msg):
        return FormatError(p, f"meta[{key!r}] {msg}")

    if "pcd_rgb" in meta:
        info = meta["pcd_rgb"]
        if not isinstance(info, dict) or info.get("name") not in ("rgb", "rgba") \
                or info.get("type") not in ("F", "U", "I"):
            raise bad("pcd_rgb", "must be {name: rgb|rgba, type: F|U|I, pad: 0..255}")
        pad = info.get("pad", 255)
        if isinstance(pad, bool) or not isinstance(pad, int) or not 0 <= pad <= 255:
            raise bad("pcd_rgb", f"pad must be an integer in [0, 255], got {pad!r:.40}")
    if "pcd_viewpoint" in meta:
        vp = meta["pcd_viewpoint"]
        if not isinstance(vp, list) or len(vp) != 7 or not all(isinstance(v, (str, int, float)) for v in vp):
            raise bad("pcd_viewpoint", "must be 7 numbers (tx ty tz qw qx qy qz)")
    if "dropped" in meta:
        d = meta["dropped"]
        if not isinstance(d, list) or not all(isinstance(v, str) for v in d):
            raise bad("dropped", "must be a list of strings")
    if "names" in meta:
        names = meta["names"]
        if not isinstance(names, list) or len(names) != n or not all(isinstance(v, str) for v in names):
            raise bad("names", f"must be a list of {n} strings (one per row)")
    if "faces" in meta:
        f = meta["faces"]
        if not isinstance(f, np.ndarray) or f.ndim != 2 or f.dtype.kind not in "iu" or f.shape[1] < 3 \
                or (f.size and (int(f.min()) < 0 or int(f.max()) >= n)):
            raise bad("faces", f"must be an (M, k >= 3) integer array of row indices in [0, {n})")


def read_npz(path: str | os.PathLike) -> Frame:
    """Read a frame written by :func:`write_npz`.

    Raises
    ------
    FormatError
        If the file is not a zip archive, holds no ``__mks__`` entry, declares more than
        :class:`~mks.io.ReadLimits` allow, or its contents disagree with each other.
    """
    with warnings_if_parsed():
        return _read_npz(path)


def _read_npz(path) -> Frame:
    p = check_input_path(path)
    if p.stat().st_size == 0:
        raise FormatError(p, "file is empty")
    lim = current_limits()
    head: dict = {}

    def check(name, shape, dtype):
        if name == _KEY:
            if shape != () or dtype.kind != "U":
                raise FormatError(p, f"its {_KEY} entry is not a JSON string")
            if dtype.itemsize > 4 * lim.max_text_bytes:
                raise FormatError(p, f"its {_KEY} entry of {dtype.itemsize} bytes is longer than the limit "
                                  f"{4 * lim.max_text_bytes} (4 x ReadLimits.max_text_bytes)")
            return
        if not head:
            raise FormatError(p, f"not an mks frame archive (no {_KEY} entry)")
        n = head["n"]
        if name.startswith(("field_", "dont_care_")) or name == "source_index":
            if len(shape) == 0 or shape[0] != n:
                raise FormatError(p, f"member {name!r} has shape {shape}, expected {n} rows (header 'n')")
            if len(shape) > 2 or math.prod(shape[1:]) > lim.max_values_per_point:
                raise FormatError(p, f"member {name!r} has shape {shape}: more than "
                                  f"{lim.max_values_per_point} values per row (ReadLimits.max_values_per_point)")

    try:
        with zipfile.ZipFile(p) as zf:
            listed = zf.namelist()
            compressed = any(i.compress_type != zipfile.ZIP_STORED for i in zf.infolist())
    except (zipfile.BadZipFile, zipfile.LargeZipFile, OSError, ValueError, EOFError) as exc:
        raise FormatError(p, f"cannot read NPZ archive: {exc}") from None
    if _KEY + ".npy" not in listed:
        members = sorted(n[:-4] if n.endswith(".npy") else n for n in listed)
        raise FormatError(p, f"not an mks frame archive (no {_KEY} entry; arrays: {members[:8]})")
    # The header first: every other member's shape is checked against it before that member is decompressed.
    raw = load_members(p, check=check, only=lambda name: name == _KEY)[_KEY]
    h = loads_json(str(raw), p, f"{_KEY} entry")
    if not isinstance(h, dict) or h.get("format") != "mks-frame":
        raise FormatError(p, f"its {_KEY} entry is not an mks frame header")
    n = h.get("n")
    if isinstance(n, bool) or not isinstance(n, int) or not 0 <= n <= lim.max_points:
        raise FormatError(p, f"header field 'n' must be an integer in [0, {lim.max_points}], got {n!r:.40}")
    head.update(h)
    arrays = load_members(p, check=check, only=lambda name: name != _KEY)
    try:
        if int(head.get("version", 0)) > FORMAT_VERSION:
            raise ValueError(f"written by a newer mks (format version {head['version']})")
        names = list(head["fields"])
        if len(names) > lim.max_fields:
            raise ValueError(f"{len(names)} fields, more than the limit {lim.max_fields} (ReadLimits.max_fields)")
        schema = Schema.from_list(head["schema"])
        fields = {name: arrays[f"field_{i}"] for i, name in enumerate(names)}
        dont_care = {name: arrays[f"dont_care_{i}"] for i, name in enumerate(names) if f"dont_care_{i}" in arrays}
        meta = head.get("meta") or {}
        if not isinstance(meta, dict):
            raise ValueError("header field 'meta' must be an object")
        meta = dict(meta)
        meta_arrays = head.get("meta_arrays") or []
        if not isinstance(meta_arrays, list) or not all(isinstance(k, str) for k in meta_arrays):
            raise ValueError("header field 'meta_arrays' must be a list of strings")
        for i, key in enumerate(meta_arrays):
            meta[key] = arrays[f"meta_{i}"]
        _check_meta(meta, int(head["n"]), p)
        meta.update(format="npz", encoding="compressed" if compressed else "uncompressed")
        shape = head.get("shape")
        if shape is not None and (not isinstance(shape, list) or len(shape) != 2):
            raise ValueError(f"header field 'shape' must be [height, width] or null, got {shape!r:.40}")
        frame = Frame(fields, schema=schema, shape=None if shape is None else tuple(shape),
                      frame_id=head.get("frame_id", ""), stamp=head.get("stamp", 0.0),
                      T_frame_sensor=head.get("T_frame_sensor"), source_index=arrays.get("source_index"),
                      dont_care=dont_care, meta=meta)
        if frame.n != int(head["n"]):
            raise ValueError(f"header says {head['n']} rows, the arrays hold {frame.n}")
        return frame
    except MksError as exc:
        if isinstance(exc, FormatError) and exc.path == str(p):
            raise
        raise FormatError(p, str(exc)) from None
    except (KeyError, TypeError, ValueError, OverflowError) as exc:
        raise FormatError(p, f"inconsistent mks frame archive: {type(exc).__name__}: {exc}") from None
