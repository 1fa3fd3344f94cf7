"""Helpers shared by the format modules: path checks, safe writing, schemas of read fields, rgb packing.

Every reader checks its path with :func:`check_input_path` and every writer goes through :func:`atomic_writer`, so
that a missing file, a directory or an existing output gives the same clear :class:`~mks.errors.MksError` for every
format, and a failed write never leaves a half-written file behind.
"""
from __future__ import annotations

import contextlib
import json
import math
import os
import stat
import warnings
from collections.abc import Iterator, Mapping
from pathlib import Path

import numpy as np

from mks.errors import FormatError, InputError, SchemaError
from mks.io.atomic import atomic_writer, check_output_path, check_output_paths  # noqa: F401  (one rule for all)
from mks.io.limits import current_limits, loads_json
from mks.schema import STANDARD_FIELDS, FieldSchema

# Comment lines that carry what a format has no place for (frame id, stamp, units, ranges) start with this tag.
MKS_TAG = "mks"


# The input most recently checked: the CLI names it when a read runs out of memory or recursion depth.
last_input: Path | None = None


def check_input_path(path: str | os.PathLike) -> Path:
    """The path as a :class:`~pathlib.Path`, or an :class:`InputError` if it is not a readable regular file.

    A missing path, a directory, and anything that is not a regular file once symlinks are followed (a FIFO,
    which would block the reader forever; a device such as ``/dev/zero``, which never ends; a socket) are
    refused with one line naming the path, before the file is opened.
    """
    p = Path(path)
    global last_input
    last_input = p
    try:
        st = os.stat(p)
    except FileNotFoundError:
        if p.is_symlink():
            raise InputError(f"{p}: is a broken symbolic link") from None
        raise InputError(f"{p}: no such file") from None
    except OSError as exc:
        raise InputError(f"{p}: cannot be read: {exc.strerror or exc}") from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError(f"{p}: is a directory, expected a file")
    if not stat.S_ISREG(st.st_mode):
        kind = ("a FIFO (named pipe)" if stat.S_ISFIFO(st.st_mode) else "a socket" if stat.S_ISSOCK(st.st_mode)
                else "a device" if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode) else "not a regular file")
        raise InputError(f"{p}: is {kind}, expected a regular file")
    return p


@contextlib.contextmanager
def warnings_if_parsed() -> Iterator[None]:
    """Hold back the warnings raised inside the block; show them only if the block succeeds.

    A file that turns out not to parse gets its one error line and nothing else (binary garbage read as a PCD
    must not first warn about unknown header keywords).
    """
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        yield
    for w in caught:
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno, source=w.source)


def read_bytes(path: Path) -> bytes:
    data = path.read_bytes()
    if not data:
        raise FormatError(path, "file is empty")
    return data


def field_schema_for(name: str, values: np.ndarray, path: Path, extra: Mapping | None = None) -> FieldSchema:
    """The schema of a field read from a file: the file's dtype and count, with the standard unit and range.

    ``extra`` (from an mks comment in the file) may restore a non-standard unit, range or resolution. A value
    outside the standard range does not make the file unreadable: the range is dropped with a warning.
    """
    arr = np.asarray(values)
    count = 1 if arr.ndim == 1 else int(arr.shape[1])
    base = STANDARD_FIELDS.get(name)
    if base is not None and base.count == count:
        fs = base.replace(dtype=arr.dtype.name)
    else:
        fs = FieldSchema(name, arr.dtype.name, count=count)
    if extra:
        keep = {k: extra[k] for k in ("unit", "valid_min", "valid_max", "resolution") if k in extra}
        try:
            fs = fs.replace(**keep)
        except (SchemaError, TypeError, ValueError) as exc:
            warnings.warn(f"{path}: ignoring the stored schema of field {name!r}: {exc}", stacklevel=3)
    if math.isfinite(fs.valid_min) or math.isfinite(fs.valid_max):
        try:
            fs.check(arr)
        except SchemaError as exc:
            warnings.warn(f"{path}: {exc}; reading field {name!r} without a valid range", stacklevel=3)
            fs = fs.replace(valid_min=-math.inf, valid_max=math.inf)
    return fs


def schema_extras(frame) -> dict[str, dict]:
    """Per field, the schema attributes a plain file format cannot hold (unit, range, resolution), if not default."""
    out: dict[str, dict] = {}
    for name, fs in frame.schema.items():
        base = STANDARD_FIELDS.get(name)
        ref = base if base is not None and base.count == fs.count else FieldSchema(name, fs.dtype, fs.count)
        diff = {k: getattr(fs, k) for k in ("unit", "valid_min", "valid_max", "resolution")
                if getattr(fs, k) != getattr(ref, k)}
        if diff:
            out[name] = {k: (v if not (isinstance(v, float) and math.isinf(v)) else ("inf" if v > 0 else "-inf"))
                         for k, v in diff.items()}
    return out


def _decode_extras(items: Mapping) -> dict[str, dict]:
    out = {}
    for name, d in dict(items).items():
        if isinstance(d, Mapping):
            out[str(name)] = {k: (float(v) if v in ("inf", "-inf") else v) for k, v in d.items()}
    return out


def frame_comment(frame, *, shape: bool = False, pose: bool = False, dtypes: bool = False,
                  counts: bool = False, skip_counts: tuple[str, ...] = ()) -> str:
    """One line of JSON with what a PCD, PLY or CSV header cannot hold; empty when there is nothing to say.

    Always the frame id, stamp and non-default schema attributes; on request also the organized shape, the
    sensor pose, the dtypes and the component counts (for formats that store them nowhere else).
    """
    info: dict = {}
    if frame.frame_id:
        info["frame_id"] = frame.frame_id
    if frame.stamp:
        info["stamp"] = repr(frame.stamp)
    extras = schema_extras(frame)
    if extras:
        info["schema"] = extras
    if shape and frame.shape is not None:
        info["shape"] = list(frame.shape)
    if pose and not np.array_equal(frame.T_frame_sensor, np.eye(4)):
        info["T_frame_sensor"] = [repr(float(v)) for v in frame.T_frame_sensor.reshape(-1)]
    if dtypes:
        info["dtypes"] = {n: fs.dtype for n, fs in frame.schema.items()}
    if counts:
        multi = {n: fs.count for n, fs in frame.schema.items() if fs.count > 1 and n not in skip_counts}
        if multi:
            info["counts"] = multi
    return f"{MKS_TAG} {json.dumps(info, separators=(',', ':'))}" if info else ""


_COMMENT_DTYPES = frozenset({"bool", "int8", "int16", "int32", "int64", "uint8", "uint16", "uint32", "uint64",
                             "float16", "float32", "float64"})


def parse_frame_comment(text: str, path: Path) -> dict:
    """The settings of an mks comment (the text after the comment marker), or {} if it is not one.

    A comment that is not JSON is ignored with a warning (it may be someone else's). A JSON mks comment whose
    entries are invalid (a ``dtypes`` entry that is no numeric type, a ``counts`` entry that is no integer in
    ``[1, ReadLimits.max_values_per_point]``, a bad shape or pose) raises a :class:`FormatError` naming the
    file and the entry: its values decide how the file is read, so a guess would give silent garbage.
    """
    text = text.strip()
    if not text.startswith(MKS_TAG + " {"):
        return {}
    lim = current_limits()
    try:
        info = loads_json(text[len(MKS_TAG):], path, "mks comment")
    except FormatError as exc:
        if "nested" in str(exc) or "limit" in str(exc):
            raise
        warnings.warn(f"{path}: ignoring a malformed mks comment: {str(exc).split(': ', 2)[-1]}", stacklevel=3)
        return {}
    if not isinstance(info, dict):
        return {}
    out: dict = {}

    def bad(key: str, msg: str) -> FormatError:
        return FormatError(path, f"mks comment entry {key!r}: {msg}")

    if "frame_id" in info:
        if not isinstance(info["frame_id"], str):
            raise bad("frame_id", f"must be a string, got {info['frame_id']!r:.60}")
        out["frame_id"] = info["frame_id"]
    if "stamp" in info:
        try:
            out["stamp"] = float(info["stamp"])
        except (TypeError, ValueError):
            raise bad("stamp", f"must be a number, got {info['stamp']!r:.60}") from None
        if not math.isfinite(out["stamp"]):
            raise bad("stamp", f"must be finite, got {info['stamp']!r:.60}")
    if "schema" in info:
        if not isinstance(info["schema"], Mapping):
            raise bad("schema", "must be an object of per-field objects")
        out["schema"] = _decode_extras(info["schema"])
    shp = info.get("shape")
    if shp is not None:
        if not (isinstance(shp, list) and len(shp) == 2
                and all(isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= lim.max_points for v in shp)):
            raise bad("shape", f"must be two non-negative integers [height, width], got {shp!r:.60}")
        out["shape"] = tuple(shp)
    if "T_frame_sensor" in info:
        try:
            T = np.array([float(v) for v in info["T_frame_sensor"]][:17])
        except (TypeError, ValueError):
            raise bad("T_frame_sensor", "must be 16 numbers") from None
        if T.shape != (16,) or not np.all(np.isfinite(T)):
            raise bad("T_frame_sensor", "must be 16 finite numbers")
        out["T_frame_sensor"] = T.reshape(4, 4)
    if "dtypes" in info:
        d = info["dtypes"]
        if not isinstance(d, Mapping):
            raise bad("dtypes", f"must be an object of field: dtype, got {d!r:.60}")
        for name, v in d.items():
            if not isinstance(v, str) or v not in _COMMENT_DTYPES:
                raise bad("dtypes", f"field {name!r:.40}: {v!r:.40} is not a numeric dtype "
                          f"({', '.join(sorted(_COMMENT_DTYPES))})")
        out["dtypes"] = dict(d)
    if "counts" in info:
        c = info["counts"]
        if not isinstance(c, Mapping):
            raise bad("counts", f"must be an object of field: count, got {c!r:.60}")
        for name, v in c.items():
            if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= lim.max_values_per_point:
                raise bad("counts", f"field {name!r:.40}: {v!r:.40} is not an integer in "
                          f"[1, {lim.max_values_per_point}] (ReadLimits.max_values_per_point)")
        out["counts"] = dict(c)
    return out


# ------------------------------------------------------------------------------------------- rgb packing
def unpack_rgba(packed: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Split packed colours ``0xAARRGGBB`` (uint32 or float32 bits) into rgb (N, 3) uint8 and alpha (N,) uint8."""
    u32 = np.ascontiguousarray(packed).view("<u4") if packed.dtype.kind == "f" else packed.astype("<u4", copy=False)
    b = np.ascontiguousarray(u32).view(np.uint8).reshape(-1, 4)
    # Little-endian bytes are b, g, r, a.
    return b[:, [2, 1, 0]], b[:, 3].copy()


def pack_rgba(rgb: np.ndarray, alpha: np.ndarray | int) -> np.ndarray:
    """Pack rgb (N, 3) uint8 and alpha into uint32 ``0xAARRGGBB``."""
    rgb = np.asarray(rgb, dtype=np.uint32)
    a = np.broadcast_to(np.asarray(alpha, dtype=np.uint32), (rgb.shape[0],))
    return (a << 24) | (rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]


def is_color(frame, name: str = "rgb") -> bool:
    """True if the frame's field is colour in the standard layout (uint8, 3 components)."""
    if name not in frame:
        return False
    fs = frame.schema[name]
    return fs.dtype == "uint8" and fs.count == 3


# ------------------------------------------------------------------------------ multi-component fields
def component_names(name: str, count: int) -> list[str]:
    """Column names of a field in formats with one column per component: ``name`` or ``name_0 .. name_{k-1}``."""
    return [name] if count == 1 else [f"{name}_{i}" for i in range(count)]


def group_columns(columns: Mapping[str, np.ndarray], counts: Mapping[str, int], path: Path) -> dict[str, np.ndarray]:
    """Regroup columns ``name_0 .. name_{k-1}`` into one (N, k) field for each ``name: k`` in ``counts``."""
    out = dict(columns)
    for name, k in counts.items():
        try:
            k = int(k)
        except (TypeError, ValueError):
            continue
        cols = component_names(name, k)
        if k < 2 or name in out or not all(c in out for c in cols):
            warnings.warn(f"{path}: cannot regroup the columns of field {name!r} (count {k})", stacklevel=3)
            continue
        block = np.column_stack([out[c] for c in cols])
        first = list(out).index(cols[0])
        items = [(n, a) for n, a in out.items() if n not in cols]
        items.insert(first, (name, block))
        out = dict(items)
    return out


# ------------------------------------------------------------------------------------------ text bodies
def number_format(dtype: np.dtype) -> str:
    """printf format that writes a value of ``dtype`` so that reading it back gives the same bits.

    9 significant digits identify every float32 and 17 every float64: the decimal lies within a sixth of half
    an ulp of the value, so parsing it as float64 and rounding to float32 cannot cross a rounding boundary.
    """
    dt = np.dtype(dtype)
    if dt.kind == "f":
        return "%.9g" if dt.itemsize <= 4 else "%.17g"
    return "%d"


def format_rows(columns: list[np.ndarray], *, sep: str = " ") -> str:
    """Text lines of 1-D columns, each value written losslessly (see :func:`number_format`)."""
    if not columns or len(columns[0]) == 0:
        return ""
    line = sep.join(number_format(c.dtype) for c in columns) + "\n"
    lists = [(c.astype(np.int64) if c.dtype.kind == "b" else c).tolist() for c in columns]
    return "".join(line % row for row in zip(*lists))


def parse_text_column(cells: np.ndarray, dtype: np.dtype) -> np.ndarray:
    """Parse a column of numeric text cells (a bytes or str array) as ``dtype``.

    Floats are parsed as float64 and rounded (exact for the output of :func:`format_rows`); integers are parsed
    exactly and range-checked. Raises ValueError on a non-numeric or out-of-range cell.
    """
    dt = np.dtype(dtype)
    if dt.kind == "f":
        return cells.astype(np.float64).astype(dt)
    wide = cells.astype(np.uint64 if dt.kind == "u" else np.int64)
    info = np.iinfo(dt)
    if wide.size and (wide.min() < info.min or wide.max() > info.max):
        raise ValueError(f"value out of range for {dt}")
    return wide.astype(dt)
