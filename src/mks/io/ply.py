"""PLY point clouds (ascii, binary little- and big-endian): vertices with any properties, and faces.

plyfile parses the header (every PLY type and list property) and binary bodies, and writes headers and binary
files. Ascii *bodies* are parsed here with numpy instead: plyfile reads ascii line by line in Python, which takes
about 15 s for one 40,000-vertex Stanford scan (because of its 204,800-row ``range_grid`` list element); mks
parses the vertex block in one vectorised pass and skips elements it does not keep. Ascii bodies are written the
same way, with 9 significant digits per float32 (lossless).

Field mapping: ``nx ny nz`` are the frame's ``normal_x normal_y normal_z``; ``red green blue`` (uchar) are its
``rgb`` (uint8 x3) and ``alpha`` stays ``alpha``; every other scalar vertex property keeps its name and type.
Triangle (or other uniform polygon) faces go to ``meta["faces"]`` as an (M, k) int array and are written back.
A ``comment mks {...}`` header line carries what PLY has no place for: frame id, stamp, sensor pose, organized
shape, multi-component fields (written as ``name_0 .. name_{k-1}``) and non-standard schema attributes.
"""
from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np

from mks.errors import FormatError, InputError, SchemaError
from mks.frame import Frame
from mks.io._common import (atomic_writer, check_input_path, component_names, field_schema_for, format_rows,
                            frame_comment, group_columns, is_color, parse_frame_comment, parse_text_column,
                            warnings_if_parsed)
from mks.io.limits import current_limits

ENCODINGS = ("binary", "ascii", "binary_little_endian", "binary_big_endian")
_RENAME_IN = {"nx": "normal_x", "ny": "normal_y", "nz": "normal_z"}
_RENAME_OUT = {v: k for k, v in _RENAME_IN.items()}
_COLOR = ("red", "green", "blue")
_FACE_KEYS = ("vertex_indices", "vertex_index")


def _is_list(prop) -> bool:
    return hasattr(prop, "len_dtype")


def _parse_ply(p: Path):
    """(header as a PlyData, vertex columns, face polygons or None, dropped names)."""
    from plyfile import PlyData

    with open(p, "rb") as fh:
        try:
            # plyfile's own header parser (a private API of plyfile 1.x; every PLY test exercises it).
            ply = PlyData._parse_header(fh)
        except Exception as exc:  # PlyHeaderParseError, and UnicodeDecodeError on binary junk
            line = getattr(exc, "line", None)
            where = f" (header line {line})" if line is not None else ""
            raise FormatError(p, f"not a valid PLY header{where}: {exc}") from None
        body_start = fh.tell()
        names = [el.name for el in ply.elements]
        if "vertex" not in names:
            raise FormatError(p, f"PLY file has no vertex element (elements: {names})")
        _check_declared_sizes(ply, p.stat().st_size - body_start, p)
        fh.seek(0)
        header_lines = fh.read(body_start).count(b"\n")
        if ply.text:
            return ply, *_read_ascii_body(ply, fh.read(), header_lines, p)
        empty = [el.name for el in ply.elements if not el.properties]
        if empty:
            # numpy's memory map divides by the row size: a row of no bytes would crash the interpreter.
            raise FormatError(p, f"binary PLY element(s) {empty} have no properties")
        fh.seek(0)
        try:
            # plyfile reads binary scalars fast only through a memory map (else value by value in Python);
            # the arrays are copied out below, so the frame does not depend on the file afterwards.
            full = PlyData.read(fh, mmap="c")
        except MemoryError:
            raise FormatError(p, "the PLY header declares more data than can be held") from None
        except Exception as exc:  # PlyElementParseError, and ValueError on impossible sizes
            raise FormatError(p, f"malformed binary PLY body: {exc}") from None
    vertex = full["vertex"]
    dropped = [f"vertex.{pr.name}" for pr in vertex.properties if _is_list(pr)]
    columns = {pr.name: np.array(vertex.data[pr.name]) for pr in vertex.properties if not _is_list(pr)}
    polys = None
    if "face" in names:
        face = full["face"]
        key = next((k for k in _FACE_KEYS if k in face.data.dtype.names), None)
        dropped += [f"face.{pr.name}" for pr in face.properties if pr.name != key]
        polys = list(face.data[key]) if key is not None else None
        if key is None:
            dropped.append("face")
    return ply, columns, polys, dropped


def _check_declared_sizes(ply, body_bytes: int, p: Path) -> None:
    """Refuse element counts and property lists that the body's bytes cannot hold, before anything is read."""
    lim = current_limits()
    least = 0
    for el in ply.elements:
        if el.count < 0:
            raise FormatError(p, f"element {el.name!r} declares a negative count {el.count}")
        limit = lim.max_points if el.name == "vertex" else lim.max_faces
        if el.count > limit:
            raise FormatError(p, f"element {el.name!r} declares {el.count} rows, more than the limit {limit} "
                              f"(ReadLimits.{'max_points' if el.name == 'vertex' else 'max_faces'})")
        if len(el.properties) > lim.max_fields:
            raise FormatError(p, f"element {el.name!r} has {len(el.properties)} properties, more than the limit "
                              f"{lim.max_fields} (ReadLimits.max_fields)")
        if not ply.text:
            # (An ascii body is split into the lines present, so its counts cost no memory beyond the file's.)
            least += el.count * sum(np.dtype(pr.len_dtype if _is_list(pr) else pr.val_dtype).itemsize
                                    for pr in el.properties)
    if least > body_bytes:
        raise FormatError(p, f"truncated binary PLY body: the header declares rows of at least {least} bytes, "
                          f"the file holds {body_bytes}")


def _read_ascii_body(ply, body: bytes, header_lines: int, p: Path):
    lines = body.split(b"\n")
    pos = 0
    columns: dict[str, np.ndarray] = {}
    polys = None
    dropped: list[str] = []
    for el in ply.elements:
        chunk = lines[pos:pos + el.count]
        first_line = header_lines + pos + 1
        if len(chunk) < el.count or (el.count and not chunk[-1].strip()):
            have = sum(1 for ln in chunk if ln.strip())
            raise FormatError(p, f"truncated: element {el.name!r} declares {el.count} rows, the file holds {have}")
        pos += el.count
        lists = [pr for pr in el.properties if _is_list(pr)]
        if el.name == "vertex":
            dropped += [f"vertex.{pr.name}" for pr in lists]
            columns = _scalar_rows(el, chunk, first_line, p) if not lists else _mixed_rows(el, chunk, first_line, p)
        elif el.name == "face":
            rows = _mixed_rows(el, chunk, first_line, p)
            key = next((k for k in _FACE_KEYS if k in rows), None)
            dropped += [f"face.{pr.name}" for pr in el.properties if pr.name != key]
            polys = rows[key] if key is not None else None
            if key is None:
                dropped.append("face")
    return columns, polys, dropped


def _bad_row(el, chunk: list[bytes], first_line: int, p: Path, expected: int | None = None) -> FormatError:
    for k, raw in enumerate(chunk):
        tokens = raw.split()
        if expected is not None and len(tokens) != expected:
            return FormatError(p, f"element {el.name!r} row {k} has {len(tokens)} values, expected {expected}",
                               line=first_line + k)
        for pr, tok in zip(el.properties, tokens):
            try:
                parse_text_column(np.array([tok]), np.dtype(pr.val_dtype))
            except (ValueError, OverflowError):
                return FormatError(p, f"element {el.name!r} row {k}, property {pr.name!r}: "
                                   f"{tok.decode(errors='replace')!r} is not a valid {pr.val_dtype} value",
                                   line=first_line + k)
    return FormatError(p, f"element {el.name!r}: malformed values", line=first_line)


def _scalar_rows(el, chunk: list[bytes], first_line: int, p: Path) -> dict[str, np.ndarray]:
    m = len(el.properties)
    tokens = b" ".join(chunk).split()
    if len(tokens) != el.count * m or any(len(ln.split()) != m for ln in chunk):
        raise _bad_row(el, chunk, first_line, p, expected=m)
    table = np.array(tokens, dtype=bytes).reshape(el.count, m) if el.count else np.zeros((0, m), "S1")
    out = {}
    for j, pr in enumerate(el.properties):
        try:
            out[pr.name] = parse_text_column(table[:, j], np.dtype(pr.val_dtype))
        except (ValueError, OverflowError):
            raise _bad_row(el, chunk, first_line, p) from None
    return out


def _mixed_rows(el, chunk: list[bytes], first_line: int, p: Path) -> dict[str, object]:
    """Rows with list properties: vectorised when every row has the same layout (triangles), else row by row."""
    fast = _uniform_rows(el, chunk)
    if fast is not None:
        return fast
    out: dict[str, list] = {pr.name: [] for pr in el.properties}
    for k, raw in enumerate(chunk):
        tokens = raw.split()
        at = 0
        try:
            for pr in el.properties:
                if _is_list(pr):
                    n = int(tokens[at])
                    if n < 0 or at + 1 + n > len(tokens):
                        raise IndexError
                    out[pr.name].append(tokens[at + 1:at + 1 + n])
                    at += 1 + n
                else:
                    out[pr.name].append(tokens[at])
                    at += 1
            if at != len(tokens):
                raise IndexError
        except (IndexError, ValueError):
            raise FormatError(p, f"element {el.name!r} row {k}: wrong number of values for its properties",
                              line=first_line + k) from None
    res: dict[str, object] = {}
    try:
        for pr in el.properties:
            dt = np.dtype(pr.val_dtype)
            if _is_list(pr):
                res[pr.name] = [parse_text_column(np.array(v, dtype=bytes), dt) for v in out[pr.name]]
            else:
                res[pr.name] = parse_text_column(np.array(out[pr.name], dtype=bytes), dt)
    except (ValueError, OverflowError):
        raise _bad_row(el, chunk, first_line, p) from None
    return res


def _uniform_rows(el, chunk: list[bytes]) -> dict[str, np.ndarray] | None:
    """Parse rows whose list lengths are all equal as one table (lists become (M, k) arrays); None otherwise."""
    if not chunk:
        return None
    split = [ln.split() for ln in chunk]
    m = len(split[0])
    if m == 0 or any(len(t) != m for t in split):
        return None
    table = np.array(split, dtype=bytes)
    out, at = {}, 0
    try:
        for pr in el.properties:
            dt = np.dtype(pr.val_dtype)
            if _is_list(pr):
                if at >= m:
                    return None
                lengths = parse_text_column(table[:, at], np.dtype(pr.len_dtype))
                k = int(lengths[0])
                if (lengths != k).any() or at + 1 + k > m:
                    return None
                out[pr.name] = parse_text_column(table[:, at + 1:at + 1 + k].reshape(-1), dt).reshape(-1, k)
                at += 1 + k
            else:
                if at >= m:
                    return None
                out[pr.name] = parse_text_column(table[:, at], dt)
                at += 1
    except (ValueError, OverflowError):
        return None
    return out if at == m else None


def read_ply(path: str | os.PathLike) -> Frame:
    """Read the vertices (and faces) of a PLY file into a :class:`~mks.frame.Frame`.

    Returns
    -------
    Frame
        One row per vertex. ``meta`` holds ``format="ply"``, ``encoding`` (``ascii``, ``binary_little_endian``
        or ``binary_big_endian``), ``faces`` when the file has uniform polygons, and ``dropped``: the names of
        properties and elements that a frame cannot hold (list properties of vertices, other elements).

    Raises
    ------
    FormatError
        For a malformed header or body (naming the file, and the line for ascii), or no vertex element.
    """
    with warnings_if_parsed():
        return _read_ply(path)


def _read_ply(path) -> Frame:
    p = check_input_path(path)
    if p.stat().st_size == 0:
        raise FormatError(p, "file is empty")
    ply, raw, polys, dropped = _parse_ply(p)
    n = ply["vertex"].count
    info: dict = {}
    for c in ply.comments:
        info.update(parse_frame_comment(c, p))
    columns = {name: np.asarray(a).astype(np.asarray(a).dtype.newbyteorder("="), copy=False)
               for name, a in raw.items()}
    meta: dict = {"format": "ply", "encoding": "ascii" if ply.text else
                  ("binary_big_endian" if ply.byte_order == ">" else "binary_little_endian")}
    if all(c in columns for c in _COLOR) and all(columns[c].dtype == np.uint8 for c in _COLOR) \
            and "rgb" not in columns:
        first = list(columns).index("red")
        rgb = np.column_stack([columns.pop(c) for c in _COLOR])
        items = list(columns.items())
        items.insert(first, ("rgb", rgb))
        columns = dict(items)
    renamed = {}
    for name, arr in columns.items():
        new = _RENAME_IN.get(name, name)
        renamed[new if new == name or new not in columns else name] = arr
    columns = group_columns(renamed, info.get("counts", {}), p)
    if polys is not None:
        faces = _uniform_faces(polys, n, p, dropped)
        if faces is not None:
            meta["faces"] = faces
    dropped += [el.name for el in ply.elements if el.name not in ("vertex", "face")]
    if dropped:
        meta["dropped"] = dropped
    extras = info.get("schema", {})
    schema = [field_schema_for(nm, a, p, extras.get(nm)) for nm, a in columns.items()]
    shape = info.get("shape")
    if shape is not None and shape[0] * shape[1] != n:
        warnings.warn(f"{p}: ignoring the stored organized shape {shape}: the file has {n} vertices", stacklevel=2)
        shape = None
    try:
        return Frame(columns, schema=schema, shape=shape, frame_id=info.get("frame_id", ""),
                     stamp=info.get("stamp", 0.0), T_frame_sensor=info.get("T_frame_sensor"), meta=meta)
    except (SchemaError, InputError) as exc:
        raise FormatError(p, str(exc)) from None


def _uniform_faces(polys, n: int, p: Path, dropped: list[str]) -> np.ndarray | None:
    if isinstance(polys, np.ndarray) and polys.ndim == 2 and polys.shape[1] >= 3:
        faces = polys.astype(np.int64)
        if faces.size and (faces.min() < 0 or faces.max() >= n):
            raise FormatError(p, f"face vertex index out of range for {n} vertices")
        return faces
    if len(polys) == 0:
        return np.zeros((0, 3), dtype=np.int64)
    lengths = np.fromiter((len(f) for f in polys), dtype=np.int64, count=len(polys))
    if (lengths != lengths[0]).any() or lengths[0] < 3:
        dropped.append("face (polygons of mixed size; read it with mks.io.read_mesh)")
        return None
    faces = np.vstack(polys).astype(np.int64)
    if faces.min() < 0 or faces.max() >= n:
        raise FormatError(p, f"face vertex index out of range for {n} vertices")
    return faces


def _ply_values(name: str, arr: np.ndarray) -> np.ndarray:
    dt = arr.dtype
    if dt.kind == "b":
        return arr.astype(np.uint8)
    if dt.kind == "f" and dt.itemsize < 4:
        warnings.warn(f"field {name!r}: PLY has no {dt} type; stored as float32 (lossless)", stacklevel=4)
        return arr.astype(np.float32)
    if dt.kind in "iu" and dt.itemsize == 8:
        small = np.dtype(f"{dt.kind}4")
        info = np.iinfo(small)
        if arr.size and (arr.min() < info.min or arr.max() > info.max):
            raise InputError(f"field {name!r}: PLY has no 64-bit integers and its values do not fit {small}")
        warnings.warn(f"field {name!r}: PLY has no 64-bit integers; stored as {small} (values fit)", stacklevel=4)
        return arr.astype(small)
    return arr


def write_ply(frame: Frame, path: str | os.PathLike, *, encoding: str = "binary", force: bool = False) -> None:
    """Write a frame as a PLY file: one vertex per row, and faces from ``meta["faces"]`` if present.

    Parameters
    ----------
    frame : Frame
    path : path-like
        Must not exist unless ``force``; its folder must exist.
    encoding : {"binary", "ascii", "binary_little_endian", "binary_big_endian"}
        ``binary`` is little-endian.
    force : bool
        Overwrite an existing file.
    """
    from plyfile import PlyData, PlyElement

    if encoding not in ENCODINGS:
        raise InputError(f"PLY encoding must be one of {', '.join(ENCODINGS)}, got {encoding!r}")
    n = frame.n
    cols: list[tuple[str, np.ndarray]] = []
    color = is_color(frame)
    for name, fs in frame.schema.items():
        arr = np.asarray(frame[name])
        if color and name == "rgb":
            cols += [(c, arr[:, i]) for i, c in enumerate(_COLOR)]
            continue
        out = _RENAME_OUT.get(name, name) if not any(k in frame for k in _RENAME_IN) else name
        for i, col in enumerate(component_names(out, fs.count)):
            cols.append((col, arr if fs.count == 1 else arr[:, i]))
    seen: set[str] = set()
    for col, _ in cols:
        if col in seen or not col or any(ch.isspace() for ch in col):
            raise InputError(f"cannot write PLY property {col!r} (duplicate or contains whitespace)")
        seen.add(col)
    values = [(c, _ply_values(c, a)) for c, a in cols]
    big = encoding == "binary_big_endian"
    dt = np.dtype([(c, a.dtype.newbyteorder(">") if big else a.dtype.newbyteorder("<")) for c, a in values])
    vertices = np.empty(n, dtype=dt)
    for c, a in values:
        vertices[c] = a
    elements = [PlyElement.describe(vertices, "vertex")]
    faces = frame.meta.get("faces")
    if faces is not None:
        faces = np.asarray(faces)
        if faces.ndim == 2 and faces.shape[1] >= 3 and (faces.size == 0 or (faces.min() >= 0 and faces.max() < n)):
            fa = np.empty(len(faces), dtype=[("vertex_indices", "O")])
            fa["vertex_indices"] = list(faces.astype(np.int32))
            elements.append(PlyElement.describe(fa, "face", len_types={"vertex_indices": "u1"},
                                                val_types={"vertex_indices": "i4"}))
        else:
            warnings.warn("meta['faces'] does not index this frame's rows; faces not written", stacklevel=2)
    comment = frame_comment(frame, shape=True, pose=True, counts=True, skip_counts=("rgb",) if color else ())
    ply = PlyData(elements, text=encoding == "ascii", byte_order=">" if big else "<",
                  comments=[comment] if comment else [])
    with atomic_writer(path, force=force) as fh:
        if encoding != "ascii":
            ply.write(fh)
            return
        # plyfile writes ascii row by row in Python; its header plus a vectorised body is the same file, faster.
        fh.write((ply.header + "\n").encode("ascii"))
        fh.write(format_rows([vertices[c] for c in vertices.dtype.names]).encode("ascii"))
        if len(elements) > 1:
            tri = np.asarray(faces, dtype=np.int64)
            cols = [np.full(len(tri), tri.shape[1], dtype=np.int64)] + [tri[:, i] for i in range(tri.shape[1])]
            fh.write(format_rows(cols).encode("ascii"))
