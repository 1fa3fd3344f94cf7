"""PCD (Point Cloud Library) files: ascii, binary and binary_compressed (LZF), every type, size and count.

Why a reader of our own rather than pypcd4 (evaluated, version 1.5.1): pypcd4 raises pydantic and bare runtime
errors without the file or line, accepts a header whose WIDTH x HEIGHT differs from POINTS and silently reads
short binary data; its ascii reader needs single-space separators; its ascii writer prints floats with ``%.10f``
(so small values do not round-trip); binary_compressed data is copied field by field into a new array; COUNT > 1
fields become ``name__0000`` columns. The format is simple enough that an exact, vectorised reader is short:
binary data becomes a structured view of its records, read into a ``bytes`` object of their own (no copy after the
read), binary_compressed data zero-copy views of the decompressed block (the codec is python-lzf), and ascii data
is parsed by numpy column by column.

Field mapping: a packed colour field ``rgb`` (F 4, or U/I 4) or ``rgba`` (U 4) becomes the frame's ``rgb``
(uint8, count 3); ``rgba`` also gives ``alpha``, and so does ``rgb`` when its top byte varies (a constant top byte
is kept in ``meta["pcd_rgb"]["pad"]``). ``meta["pcd_rgb"]`` remembers the packed field's name and type so that
writing the frame back reproduces the file's bytes. Padding fields named ``_`` are skipped. ``VIEWPOINT tx ty tz
qw qx qy qz`` is the frame's ``T_frame_sensor``. A ``# mks {...}`` comment line carries the frame id, stamp and
non-standard schema attributes, which PCD headers have no place for; PCL skips it as a comment.
"""
from __future__ import annotations

import dataclasses
import math
import os
import struct
import warnings
from pathlib import Path

import lzf
import numpy as np

from mks.errors import FormatError, InputError, SchemaError
from mks.frame import Frame
from mks.io._common import (atomic_writer, check_input_path, field_schema_for, format_rows, frame_comment, is_color,
                            pack_rgba, parse_frame_comment, parse_text_column, read_bytes, unpack_rgba,
                            warnings_if_parsed)
from mks.io.limits import current_limits
from mks.transform import from_quaternion

ENCODINGS = ("ascii", "binary", "binary_compressed")
_NUMPY_TYPE = {
    ("I", 1): "i1", ("I", 2): "<i2", ("I", 4): "<i4", ("I", 8): "<i8",
    ("U", 1): "u1", ("U", 2): "<u2", ("U", 4): "<u4", ("U", 8): "<u8",
    ("F", 4): "<f4", ("F", 8): "<f8",
}
_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS", "DATA")
_PAD = "_"
# An LZF back-reference expands 3 bytes to at most 264; a header claiming more is corrupt, not just large.
_LZF_MAX_RATIO = 100
_MAX_HEADER_LINES = 1000


@dataclasses.dataclass
class PcdHeader:
    """The parsed header of a PCD file."""

    version: str
    fields: list[str]
    sizes: list[int]
    types: list[str]
    counts: list[int]
    width: int
    height: int
    viewpoint: list[str]
    points: int
    encoding: str
    data_offset: int
    data_line: int
    mks: dict

    @property
    def row_bytes(self) -> int:
        return sum(s * c for s, c in zip(self.sizes, self.counts))

    def numpy_types(self) -> list[np.dtype]:
        return [np.dtype(_NUMPY_TYPE[(t, s)]) for t, s in zip(self.types, self.sizes)]

    def row_dtype(self) -> np.dtype:
        """Structured dtype of one row of binary data (padding fields as anonymous bytes)."""
        names, formats, offsets, off = [], [], [], 0
        for name, dt, c in zip(self.fields, self.numpy_types(), self.counts):
            if name != _PAD:
                names.append(name)
                formats.append((dt, (c,)) if c > 1 else dt)
                offsets.append(off)
            off += dt.itemsize * c
        return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": off})


def _ints(tokens: list[str], path: Path, line: int, key: str, *, minimum: int = 0) -> list[int]:
    try:
        vals = [int(t) for t in tokens]
    except ValueError:
        raise FormatError(path, f"{key} values must be integers, got {' '.join(tokens)!r}", line=line) from None
    if any(v < minimum for v in vals):
        raise FormatError(path, f"{key} values must be >= {minimum}, got {' '.join(tokens)!r}", line=line)
    return vals


def parse_header(buf: bytes, path: Path) -> PcdHeader:
    """Parse the header of a PCD file held in ``buf``; raise :class:`FormatError` naming the line at fault."""
    seen: dict[str, tuple[list[str], int]] = {}
    mks: dict = {}
    pos, line_no = 0, 0
    while True:
        end = buf.find(b"\n", pos)
        raw = buf[pos:] if end < 0 else buf[pos:end]
        line_no += 1
        if line_no > _MAX_HEADER_LINES:
            raise FormatError(path, f"no DATA line in the first {_MAX_HEADER_LINES} lines; not a PCD file")
        try:
            text = raw.decode("ascii").strip()
        except UnicodeDecodeError:
            raise FormatError(path, "header line is not ASCII text; not a PCD file (or no DATA line)",
                              line=line_no) from None
        next_pos = len(buf) if end < 0 else end + 1
        if text.startswith("#"):
            mks.update(parse_frame_comment(text[1:], path))
        elif text:
            key, *tokens = text.split()
            key = key.upper()
            if key not in _KEYS:
                warnings.warn(f"{path}:{line_no}: ignoring unknown PCD header keyword {key!r}", stacklevel=3)
            elif key in seen:
                raise FormatError(path, f"header keyword {key} appears twice", line=line_no)
            else:
                seen[key] = (tokens, line_no)
                if key == "DATA":
                    data_offset = next_pos
                    break
        if end < 0:
            raise FormatError(path, "the header ends without a DATA line (truncated file?)", line=line_no)
        pos = next_pos

    for key in ("FIELDS", "SIZE", "TYPE", "WIDTH", "HEIGHT"):
        if key not in seen:
            raise FormatError(path, f"header has no {key} line")
    fields, fline = seen["FIELDS"]
    if not fields:
        raise FormatError(path, "FIELDS names no field", line=fline)
    named = [f for f in fields if f != _PAD]
    dup = sorted({f for f in named if named.count(f) > 1})
    if dup:
        raise FormatError(path, f"field name(s) {dup} appear more than once in FIELDS", line=fline)
    nf = len(fields)
    lim = current_limits()
    if nf > lim.max_fields:
        raise FormatError(path, f"FIELDS names {nf} fields, more than the limit {lim.max_fields} "
                          "(ReadLimits.max_fields)", line=fline)

    def per_field(key: str, values: list, line: int) -> list:
        if len(values) != nf:
            raise FormatError(path, f"{key} has {len(values)} entries but FIELDS names {nf} fields", line=line)
        return values

    sizes = per_field("SIZE", _ints(seen["SIZE"][0], path, seen["SIZE"][1], "SIZE", minimum=1), seen["SIZE"][1])
    types = per_field("TYPE", [t.upper() for t in seen["TYPE"][0]], seen["TYPE"][1])
    if "COUNT" in seen:
        counts = per_field("COUNT", _ints(seen["COUNT"][0], path, seen["COUNT"][1], "COUNT", minimum=1),
                           seen["COUNT"][1])
    else:
        counts = [1] * nf
    if sum(counts) > lim.max_values_per_point:
        raise FormatError(path, f"COUNT asks for {sum(counts)} values per point, more than the limit "
                          f"{lim.max_values_per_point} (ReadLimits.max_values_per_point)", line=seen["COUNT"][1])
    for name, t, s in zip(fields, types, sizes):
        if t not in ("I", "U", "F"):
            raise FormatError(path, f"field {name!r} has unknown TYPE {t!r} (expected I, U or F)",
                              line=seen["TYPE"][1])
        if (t, s) not in _NUMPY_TYPE:
            raise FormatError(path, f"field {name!r}: TYPE {t} cannot have SIZE {s} "
                              f"(I and U: 1, 2, 4, 8; F: 4, 8)", line=seen["SIZE"][1])

    def single(key: str) -> int:
        tokens, line = seen[key]
        if len(tokens) != 1:
            raise FormatError(path, f"{key} needs one value, got {len(tokens)}", line=line)
        return _ints(tokens, path, line, key)[0]

    width, height = single("WIDTH"), single("HEIGHT")
    points = single("POINTS") if "POINTS" in seen else width * height
    for key, value in (("WIDTH", width), ("HEIGHT", height), ("POINTS", points)):
        if value > lim.max_points:
            raise FormatError(path, f"{key} {value} is more than the limit {lim.max_points} points "
                              "(ReadLimits.max_points)", line=seen[key][1] if key in seen else None)
    if width * height != points:
        line = seen["POINTS"][1] if "POINTS" in seen else seen["HEIGHT"][1]
        raise FormatError(path, f"WIDTH x HEIGHT = {width} x {height} = {width * height} does not match "
                          f"POINTS {points}", line=line)
    viewpoint = ["0", "0", "0", "1", "0", "0", "0"]
    if "VIEWPOINT" in seen:
        viewpoint, vline = seen["VIEWPOINT"]
        try:
            vals = [float(v) for v in viewpoint]
        except ValueError:
            vals = []
        if len(viewpoint) != 7 or not all(math.isfinite(v) for v in vals) or len(vals) != 7:
            raise FormatError(path, f"VIEWPOINT needs 7 finite numbers (tx ty tz qw qx qy qz), got "
                              f"{' '.join(viewpoint)!r}", line=vline)
        if math.sqrt(sum(v * v for v in vals[3:])) < 1e-9:
            raise FormatError(path, "VIEWPOINT quaternion is zero", line=vline)
    enc_tokens, dline = seen["DATA"]
    encoding = enc_tokens[0].lower() if len(enc_tokens) == 1 else " ".join(enc_tokens)
    if encoding not in ENCODINGS:
        raise FormatError(path, f"unknown DATA encoding {encoding!r} (expected one of {', '.join(ENCODINGS)})",
                          line=dline)
    version = seen.get("VERSION", (["?"], 0))[0]
    return PcdHeader(version=" ".join(version), fields=fields, sizes=sizes, types=types, counts=counts, width=width,
                     height=height, viewpoint=list(viewpoint), points=points, encoding=encoding,
                     data_offset=data_offset, data_line=dline + 1, mks=mks)


# ------------------------------------------------------------------------------------------------- reading
#: Bytes read first to find a binary file's header; a longer header makes the reader take the whole file at once.
_HEADER_PROBE = 64 * 2**10


def _probe_binary(path: Path) -> tuple[PcdHeader, dict[str, np.ndarray]] | None:
    """A binary file's header and fields, its point records read into a ``bytes`` object of their own: a frame
    of its fields is one buffer of records, which a station puts into shared memory in one copy (see
    :func:`mks.net.codec.encode_frame_parts`). None when the file is not binary or its header does not end, with
    its DATA line's newline, in the first :data:`_HEADER_PROBE` bytes (the caller then reads the whole file); the
    header's warnings are given only when the header is taken."""
    with open(path, "rb") as f:
        head = f.read(_HEADER_PROBE)
        if not head:
            return None  # the full read says the file is empty
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                h = parse_header(head, path)
            except FormatError:
                return None  # a header longer than the probe, or a bad one: the full read says which
        if h.encoding != "binary" or head[h.data_offset - 1:h.data_offset] != b"\n":
            return None
        dt = h.row_dtype()
        need = h.points * dt.itemsize
        _check_binary_size(os.fstat(f.fileno()).st_size - h.data_offset, need, h, dt, path)
        f.seek(h.data_offset)
        data = f.read(need)
    _check_binary_size(len(data), need, h, dt, path)  # (the file may have shrunk since)
    for w in caught:
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno, source=w.source)
    rows = np.frombuffer(data, dtype=dt, count=h.points)
    return h, {name: rows[name] for name in dt.names}


def _check_binary_size(have: int, need: int, h: PcdHeader, dt: np.dtype, path: Path) -> None:
    if have < need:
        raise FormatError(path, f"truncated: the header promises {h.points} points ({need} bytes of binary data), "
                          f"the file holds {have} bytes ({have // max(dt.itemsize, 1)} whole points)")


def _read_binary(buf: bytes, h: PcdHeader, path: Path) -> dict[str, np.ndarray]:
    dt = h.row_dtype()
    need = h.points * dt.itemsize
    _check_binary_size(len(buf) - h.data_offset, need, h, dt, path)
    rows = np.frombuffer(buf, dtype=dt, count=h.points, offset=h.data_offset)
    return {name: rows[name] for name in dt.names}


def _read_compressed(buf: bytes, h: PcdHeader, path: Path) -> dict[str, np.ndarray]:
    start = h.data_offset
    if len(buf) - start < 8:
        raise FormatError(path, "truncated: binary_compressed data has no size words")
    csize, usize = struct.unpack_from("<II", buf, start)
    need = h.points * h.row_bytes
    if usize != need:
        raise FormatError(path, f"the header promises {h.points} points ({need} bytes), but the compressed block "
                          f"holds {usize} bytes ({usize / max(h.row_bytes, 1):g} points)")
    body = buf[start + 8:start + 8 + csize]
    if len(body) < csize:
        raise FormatError(path, f"truncated: the compressed block should have {csize} bytes, the file holds "
                          f"{len(body)}")
    if need == 0:
        data = b""
    else:
        if usize > current_limits().max_member_bytes:
            raise FormatError(path, f"binary_compressed block of {usize} bytes is more than the limit "
                              f"{current_limits().max_member_bytes} (ReadLimits.max_member_bytes)")
        if usize > _LZF_MAX_RATIO * csize + 1024:
            raise FormatError(path, f"corrupt binary_compressed data: {csize} compressed bytes cannot hold {usize}")
        try:
            data = lzf.decompress(body, usize)
        except ValueError as exc:
            raise FormatError(path, f"corrupt binary_compressed data: {exc}") from None
        if data is None or len(data) != usize:
            got = "more" if data is None else len(data)
            raise FormatError(path, f"corrupt binary_compressed data: decompressed to {got} bytes, expected {usize}")
    out, off = {}, 0
    # The decompressed block is column-major: all values of field 0, then of field 1, ...
    for name, dt, c in zip(h.fields, h.numpy_types(), h.counts):
        if name != _PAD:
            arr = np.frombuffer(data, dtype=dt, count=h.points * c, offset=off)
            out[name] = arr.reshape(h.points, c) if c > 1 else arr
        off += h.points * c * dt.itemsize
    return out


def _ascii_error(lines: list[bytes], h: PcdHeader, path: Path) -> FormatError:
    """Find the first malformed line of an ascii body, for an exact message (only on the error path)."""
    total = sum(h.counts)
    names = [f"{n}[{i}]" if c > 1 else n for n, c in zip(h.fields, h.counts) for i in range(c)]
    types = [(t, s) for t, s, c in zip(h.types, h.sizes, h.counts) for _ in range(c)]
    row = 0
    for k, raw in enumerate(lines):
        tokens = raw.split()
        if not tokens:
            continue
        line = h.data_line + k
        if row >= h.points:
            return FormatError(path, f"more data lines than the header's POINTS {h.points}", line=line)
        if len(tokens) != total:
            return FormatError(path, f"point {row} has {len(tokens)} values, expected {total}", line=line)
        for col, (tok, (t, s)) in enumerate(zip(tokens, types)):
            try:
                v = float(tok) if t == "F" else int(tok)
            except ValueError:
                if t == "F" and tok.isdigit():
                    continue
                what = "a number" if t == "F" else "an integer"
                return FormatError(path, f"column {col + 1} (field {names[col]}): {tok.decode(errors='replace')!r} "
                                   f"is not {what}", line=line)
            if t != "F":
                info = np.iinfo(np.dtype(_NUMPY_TYPE[(t, s)]))
                if not info.min <= v <= info.max:
                    return FormatError(path, f"column {col + 1} (field {names[col]}): {v} is out of range for "
                                       f"{t} {s}", line=line)
        row += 1
    return FormatError(path, f"truncated: the header promises {h.points} points, the data holds {row}")


def _parse_column(col: np.ndarray, t: str, s: int, packed_color: bool) -> np.ndarray:
    dt = np.dtype(_NUMPY_TYPE[(t, s)])
    if t == "F":
        if packed_color and s == 4:
            # PCL writes a float rgb field in ascii as the uint32 of its bits; older files hold the float itself.
            digits = np.char.isdigit(col)
            bits = np.zeros(col.shape, dtype=np.uint32)
            bits[digits] = parse_text_column(col[digits], np.uint32)
            bits[~digits] = col[~digits].astype(np.float64).astype(np.float32).view(np.uint32)
            return bits.view(np.float32)
    return parse_text_column(col, dt)


def _read_ascii(buf: bytes, h: PcdHeader, path: Path) -> dict[str, np.ndarray]:
    total = sum(h.counts)
    lines = buf[h.data_offset:].split(b"\n")
    # Each value takes at least one character and one separator: check the promise before any table is built
    # (the exact message costs one pass over the lines that are there).
    if h.points * total > (len(buf) - h.data_offset + 1) // 2:
        raise _ascii_error(lines, h, path)
    tokens = buf[h.data_offset:].split()
    nonempty = sum(1 for ln in lines if ln.strip())
    if len(tokens) != h.points * total or nonempty != h.points:
        raise _ascii_error(lines, h, path)
    if h.points and any(len(ln.split()) != total for ln in lines if ln.strip()):
        raise _ascii_error(lines, h, path)
    table = np.array(tokens, dtype=bytes).reshape(h.points, total) if h.points else np.zeros((0, total), "S1")
    out, col = {}, 0
    for name, t, s, c in zip(h.fields, h.types, h.sizes, h.counts):
        if name != _PAD:
            block = table[:, col:col + c]
            try:
                arr = _parse_column(block.reshape(-1), t, s, name in ("rgb", "rgba") and c == 1)
            except ValueError:
                raise _ascii_error(lines, h, path) from None
            out[name] = arr.reshape(h.points, c) if c > 1 else arr
        col += c
    return out


def _viewpoint_pose(viewpoint: list[str], path: Path) -> np.ndarray:
    vals = np.array([float(v) for v in viewpoint])
    q_wxyz = vals[3:]
    norm = np.linalg.norm(q_wxyz)
    if abs(norm - 1.0) > 1e-3:
        warnings.warn(f"{path}: VIEWPOINT quaternion has norm {norm:g}; normalised", stacklevel=4)
    return from_quaternion(np.r_[q_wxyz[1:], q_wxyz[0]] / norm, vals[:3])


def read_pcd(path: str | os.PathLike) -> Frame:
    """Read a PCD file into a :class:`~mks.frame.Frame`.

    Parameters
    ----------
    path : path-like

    Returns
    -------
    Frame
        Organized (``shape = (HEIGHT, WIDTH)``) when HEIGHT > 1. Fields are zero-copy views of the file's (or the
        decompressed) bytes where the layout allows. ``meta`` holds ``format="pcd"``, ``encoding``,
        ``pcd_version``, ``pcd_viewpoint`` and, for colour, ``pcd_rgb``.

    Raises
    ------
    FormatError
        Naming the file and line for a malformed header, a truncated or inconsistent body, or a bad value.
    InputError
        If the path is missing or a directory.
    """
    with warnings_if_parsed():
        return _read_pcd(path)


def _read_pcd(path) -> Frame:
    p = check_input_path(path)
    probed = _probe_binary(p)
    if probed is not None:
        h, raw = probed
    else:
        buf = read_bytes(p)
        h = parse_header(buf, p)
        if h.encoding == "binary":
            raw = _read_binary(buf, h, p)
        elif h.encoding == "binary_compressed":
            raw = _read_compressed(buf, h, p)
        else:
            raw = _read_ascii(buf, h, p)

    meta: dict = {"format": "pcd", "encoding": h.encoding, "pcd_version": h.version, "pcd_viewpoint": h.viewpoint}
    fields: dict[str, np.ndarray] = {}
    types = {n: t for n, t in zip(h.fields, h.types)}
    for name, arr in raw.items():
        packed = (name in ("rgb", "rgba") and arr.ndim == 1 and arr.dtype.itemsize == 4
                  and "alpha" not in raw and (name == "rgb" or "rgb" not in raw))
        if not packed:
            fields[name] = arr
            continue
        rgb, alpha = unpack_rgba(arr)
        fields["rgb"] = rgb
        info = {"name": name, "type": types[name]}
        if name == "rgba" or (alpha.size and (alpha != alpha[0]).any()):
            fields["alpha"] = alpha
        else:
            info["pad"] = int(alpha[0]) if alpha.size else 0
        meta["pcd_rgb"] = info
    extras = h.mks.get("schema", {})
    schema = [field_schema_for(n, a, p, extras.get(n)) for n, a in fields.items()]
    shape = (h.height, h.width) if h.height > 1 else h.mks.get("shape")
    try:
        return Frame(fields, schema=schema, shape=shape, frame_id=h.mks.get("frame_id", ""),
                     stamp=h.mks.get("stamp", 0.0), T_frame_sensor=_viewpoint_pose(h.viewpoint, p), meta=meta)
    except (SchemaError, InputError) as exc:
        raise FormatError(p, str(exc)) from None


# ------------------------------------------------------------------------------------------------- writing
@dataclasses.dataclass
class _Column:
    name: str
    type: str
    size: int
    count: int
    values: np.ndarray  # (N,) or (N, count), little-endian dtype of (type, size)
    packed_color: bool = False


def _pcd_type(dt: np.dtype, name: str) -> tuple[str, int, np.dtype]:
    if dt.kind == "f":
        if dt.itemsize < 4:
            warnings.warn(f"field {name!r}: PCD has no {dt} type; stored as F 4 (lossless)", stacklevel=4)
        return ("F", 8, np.dtype("<f8")) if dt.itemsize > 4 else ("F", 4, np.dtype("<f4"))
    if dt.kind == "b":
        warnings.warn(f"field {name!r}: PCD has no boolean type; stored as U 1", stacklevel=4)
        return "U", 1, np.dtype("u1")
    t = "I" if dt.kind == "i" else "U"
    return t, dt.itemsize, np.dtype(_NUMPY_TYPE[(t, dt.itemsize)])


def _columns(frame: Frame) -> list[_Column]:
    cols: list[_Column] = []
    color = is_color(frame)
    info = dict(frame.meta.get("pcd_rgb") or {})
    has_alpha = "alpha" in frame and frame.schema["alpha"].dtype == "uint8" and frame.schema["alpha"].count == 1
    if info.get("name") not in ("rgb", "rgba") or info.get("type") not in ("F", "U", "I"):
        info = {"name": "rgba", "type": "U"} if has_alpha else {"name": "rgb", "type": "F"}
    for name, fs in frame.schema.items():
        if any(ch.isspace() for ch in name) or name.startswith("#"):
            raise InputError(f"field name {name!r} cannot be written to PCD (whitespace or leading '#')")
        if color and name == "alpha" and has_alpha:
            continue
        if color and name == "rgb":
            pad = info.get("pad", 255)
            if isinstance(pad, bool) or not isinstance(pad, (int, np.integer)) or not 0 <= pad <= 255:
                raise InputError(f"meta['pcd_rgb']['pad'] must be an integer in [0, 255], got {pad!r:.40}")
            alpha = frame["alpha"] if has_alpha else int(pad)
            packed = pack_rgba(frame["rgb"], alpha).astype("<u4")
            t = info["type"]
            values = packed.view("<f4") if t == "F" else packed.view("<i4") if t == "I" else packed
            cols.append(_Column(info["name"], t, 4, 1, values, packed_color=True))
            continue
        t, s, dt = _pcd_type(fs.np_dtype, name)
        cols.append(_Column(name, t, s, fs.count, np.asarray(frame[name]).astype(dt, copy=False)))
    return cols


def _viewpoint_tokens(frame: Frame) -> list[str]:
    stored = frame.meta.get("pcd_viewpoint")
    T = frame.T_frame_sensor
    if isinstance(stored, (list, tuple)) and len(stored) == 7:
        try:
            if np.allclose(_viewpoint_pose([str(v) for v in stored], Path("<meta>")), T, rtol=0, atol=1e-12):
                return [str(v) for v in stored]
        except (ValueError, InputError):
            pass
    from scipy.spatial.transform import Rotation

    x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
    return [f"{v:.17g}" for v in (*T[:3, 3], w, x, y, z)]


def _ascii_body(cols: list[_Column], n: int) -> bytes:
    if n == 0:
        return b""
    flat = []
    for c in cols:
        vals = c.values.reshape(n, -1)
        if c.packed_color:
            # As PCL does: a float rgb is written as the uint32 of its bits (some colours are NaN as floats).
            vals = vals.view("<u4")
        flat += [vals[:, i] for i in range(vals.shape[1])]
    return format_rows(flat).encode("ascii")


def write_pcd(frame: Frame, path: str | os.PathLike, *, encoding: str = "binary_compressed",
              force: bool = False) -> None:
    """Write a frame as a PCD file.

    Parameters
    ----------
    frame : Frame
    path : path-like
        Must not exist unless ``force``; its folder must exist.
    encoding : {"ascii", "binary", "binary_compressed"}
    force : bool
        Overwrite an existing file.

    Notes
    -----
    ``rgb`` (uint8 x3) and ``alpha`` are packed into one 4-byte field as PCL expects (see the module docstring).
    An organized frame is written with WIDTH x HEIGHT; NaN points are kept. Fields keep their dtype (float16 and
    bool become F 4 and U 1, with a warning).
    """
    if encoding not in ENCODINGS:
        raise InputError(f"PCD encoding must be one of {', '.join(ENCODINGS)}, got {encoding!r}")
    if not frame.names:
        raise InputError("cannot write a frame without fields to PCD")
    cols = _columns(frame)
    n = frame.n
    h, w = frame.shape if frame.shape is not None else (1, n)
    comment = frame_comment(frame, shape=frame.shape is not None and h == 1)
    lines = ["# .PCD v0.7 - Point Cloud Data file format"]
    if comment:
        lines.append(f"# {comment}")
    lines += [
        "VERSION 0.7",
        "FIELDS " + " ".join(c.name for c in cols),
        "SIZE " + " ".join(str(c.size) for c in cols),
        "TYPE " + " ".join(c.type for c in cols),
        "COUNT " + " ".join(str(c.count) for c in cols),
        f"WIDTH {w}",
        f"HEIGHT {h}",
        "VIEWPOINT " + " ".join(_viewpoint_tokens(frame)),
        f"POINTS {n}",
        f"DATA {encoding}",
    ]
    header = ("\n".join(lines) + "\n").encode("ascii")
    if encoding == "ascii":
        body = _ascii_body(cols, n)
    elif encoding == "binary":
        dt = np.dtype([(f"f{i}", c.values.dtype, (c.count,)) if c.count > 1 else (f"f{i}", c.values.dtype)
                       for i, c in enumerate(cols)])
        rows = np.empty(n, dtype=dt)
        for i, c in enumerate(cols):
            rows[f"f{i}"] = c.values
        body = rows.tobytes()
    else:
        raw = b"".join(np.ascontiguousarray(c.values).tobytes() for c in cols)
        if raw:
            packed = lzf.compress(raw, len(raw) + len(raw) // 16 + 64)
            if packed is None:  # cannot happen with this bound; guard against a codec change
                raise FormatError(path, "LZF compression failed")
        else:
            packed = b""
        body = struct.pack("<II", len(packed), len(raw)) + packed
    with atomic_writer(path, force=force) as fh:
        fh.write(header)
        fh.write(body)
