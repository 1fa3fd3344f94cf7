"""CSV and TSV feature tables: a header row of field names, one row per feature vector.

A cell ``*`` means "don't care" (an unused entry of an MKS model reference vector): it is stored as NaN and
marked in ``frame.dont_care[field]``. A text column named ``name`` becomes ``frame.meta["names"]`` (one string per
row); any other non-numeric cell is an error naming the file, line and column. A multi-component field is written
as columns ``name_0 .. name_{k-1}``. Tables written by mks start with a ``# mks {...}`` comment line holding the
dtypes, component counts, frame id, stamp, pose and organized shape, so that a frame round-trips exactly (float32
values are written with 9 significant digits, float64 with 17); readers such as ``numpy.loadtxt`` or
``pandas.read_csv(comment="#")`` skip it, and hand-written tables need none.
"""
from __future__ import annotations

import csv
import io as _io
import os
from pathlib import Path

import numpy as np

from mks.errors import FormatError, InputError, SchemaError
from mks.frame import Frame
from mks.io._common import (atomic_writer, check_input_path, component_names, field_schema_for, frame_comment,
                            group_columns, number_format, parse_frame_comment)

DONT_CARE = "*"
NAME_COLUMN = "name"


def _delimiter_for(path: Path, delimiter: str | None) -> str:
    if delimiter is not None:
        return delimiter
    return "\t" if path.suffix.lower() == ".tsv" else ","


def _first_bad(cells: np.ndarray, star: np.ndarray, rows_line: np.ndarray, col: int, name: str,
               path: Path) -> FormatError:
    for k, cell in enumerate(cells):
        if star[k]:
            continue
        try:
            float(cell)
        except ValueError:
            what = "an empty cell" if cell == "" else repr(str(cell))
            return FormatError(path, f"column {col + 1} ({name}): {what} is not a number (use {DONT_CARE} for "
                               "don't care, nan for a missing value)", line=int(rows_line[k]))
    return FormatError(path, f"column {col + 1} ({name}): unreadable values")


def _parse_column(cells: np.ndarray, lines: np.ndarray, col: int, name: str, dtype: str | None,
                  path: Path) -> tuple[np.ndarray, np.ndarray]:
    star = cells == DONT_CARE
    vals = cells[~star]
    out = None
    if not star.any():
        want = np.dtype(dtype) if dtype else None
        if want is None or want.kind in "iub":
            try:
                wide = vals.astype(np.uint64 if want is not None and want.kind == "u" and want.itemsize == 8
                                   else np.int64)
            except (ValueError, OverflowError):
                wide = None
            if wide is not None:
                if want is not None:
                    info = np.iinfo(want) if want.kind != "b" else np.iinfo(np.uint8)
                    if wide.size and (wide.min() < info.min or wide.max() > info.max):
                        k = int(np.flatnonzero((wide < info.min) | (wide > info.max))[0])
                        raise FormatError(path, f"column {col + 1} ({name}): {cells[k]} is out of range for {want}",
                                          line=int(lines[k]))
                    out = wide.astype(want)
                else:
                    out = wide
    if out is None:
        try:
            parsed = vals.astype(np.float64)
        except ValueError:
            raise _first_bad(cells, star, lines, col, name, path) from None
        if star.any():
            out = np.full(cells.shape, np.nan)
            out[~star] = parsed
        elif dtype and np.dtype(dtype).kind == "f":
            out = parsed.astype(dtype)
        else:
            out = parsed
    return out, star


def read_table(path: str | os.PathLike, *, delimiter: str | None = None) -> Frame:
    """Read a CSV or TSV feature table into a :class:`~mks.frame.Frame`.

    Parameters
    ----------
    path : path-like
    delimiter : str, optional
        Cell separator; default tab for ``.tsv``, comma otherwise.

    Returns
    -------
    Frame
        One row per table row, one field per column (integer columns as int64, others float64, unless the
        file's mks comment gives dtypes); ``dont_care`` marks ``*`` cells; ``meta["names"]`` holds a ``name``
        column.

    Raises
    ------
    FormatError
        For an empty file, a bad header (empty or repeated names), a row with the wrong number of cells or a
        non-numeric cell; the message names the file, line and column.
    """
    p = check_input_path(path)
    try:
        text = p.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError as exc:
        raise FormatError(p, f"not UTF-8 text: {exc.reason} at byte {exc.start}") from None
    if not text.strip():
        raise FormatError(p, "file is empty")
    delim = _delimiter_for(p, delimiter)
    info: dict = {}
    # Leading '#' lines are comments (an mks comment holds JSON, whose commas must not be split as cells).
    all_lines = text.splitlines(keepends=True)
    skip = 0
    while skip < len(all_lines) and (all_lines[skip].lstrip().startswith("#") or not all_lines[skip].strip()):
        if all_lines[skip].strip():
            info.update(parse_frame_comment(all_lines[skip].lstrip()[1:], p))
        skip += 1
    header: list[str] | None = None
    rows: list[list[str]] = []
    lines: list[int] = []
    reader = csv.reader(_io.StringIO("".join(all_lines[skip:])), delimiter=delim)
    try:
        for row in reader:
            if not row or all(not c.strip() for c in row):
                continue
            if header is None:
                header = [c.strip() for c in row]
                hline = skip + reader.line_num
                continue
            rows.append(row)
            lines.append(skip + reader.line_num)
    except csv.Error as exc:
        raise FormatError(p, f"malformed {('TSV' if delim == chr(9) else 'CSV')}: {exc}",
                          line=skip + reader.line_num) from None
    if header is None:
        raise FormatError(p, "has no header row")
    bad = [h for h in header if not h]
    if bad:
        raise FormatError(p, "header has an empty column name", line=hline)
    dup = sorted({h for h in header if header.count(h) > 1})
    if dup:
        raise FormatError(p, f"header repeats column name(s) {dup}", line=hline)
    width = len(header)
    for row, line in zip(rows, lines):
        if len(row) != width:
            raise FormatError(p, f"row has {len(row)} cells, the header has {width}", line=line)
    n = len(rows)
    line_arr = np.asarray(lines, dtype=np.int64)
    dtypes = info.get("dtypes", {})
    counts = {k: v for k, v in info.get("counts", {}).items()}
    comp_dtype = {c: dtypes.get(f) for f, k in counts.items() for c in component_names(f, int(k))}
    columns: dict[str, np.ndarray] = {}
    stars: dict[str, np.ndarray] = {}
    meta: dict = {"format": "tsv" if delim == "\t" else "csv", "encoding": "ascii"}
    for j, name in enumerate(header):
        cells = np.array([r[j].strip() for r in rows], dtype=str) if n else np.zeros(0, dtype=str)
        if name == NAME_COLUMN:
            meta["names"] = cells.tolist()
            continue
        arr, star = _parse_column(cells, line_arr, j, name, comp_dtype.get(name, dtypes.get(name)), p)
        columns[name] = arr
        if star.any():
            stars[name] = star
    grouped = group_columns(columns, counts, p)
    dont_care = {}
    for name, arr in grouped.items():
        parts = component_names(name, arr.shape[1]) if arr.ndim == 2 and name not in columns else [name]
        masks = [stars[c] for c in parts if c in stars]
        if masks:
            dont_care[name] = np.logical_or.reduce(masks)
            if arr.dtype.kind != "f":
                grouped[name] = arr.astype(np.float64)
                grouped[name][dont_care[name].reshape(-1, *([1] * (arr.ndim - 1))).repeat(
                    arr.shape[1] if arr.ndim == 2 else 1, axis=-1).reshape(arr.shape)] = np.nan
    extras = info.get("schema", {})
    schema = [field_schema_for(nm, a, p, extras.get(nm)) for nm, a in grouped.items()]
    try:
        return Frame(grouped, schema=schema, shape=info.get("shape"), frame_id=info.get("frame_id", ""),
                     stamp=info.get("stamp", 0.0), T_frame_sensor=info.get("T_frame_sensor"),
                     dont_care=dont_care, meta=meta)
    except (SchemaError, InputError) as exc:
        raise FormatError(p, str(exc)) from None


def _format(arr: np.ndarray) -> list[str]:
    fmt = number_format(arr.dtype)
    return [fmt % v for v in (arr.astype(np.int64) if arr.dtype.kind == "b" else arr).tolist()]


def write_table(frame: Frame, path: str | os.PathLike, *, delimiter: str | None = None, force: bool = False,
                comment: bool = True) -> None:
    """Write a frame as a CSV or TSV table (see the module docstring for the layout).

    Parameters
    ----------
    frame : Frame
    path : path-like
        Must not exist unless ``force``; its folder must exist.
    delimiter : str, optional
        Default tab for ``.tsv``, comma otherwise.
    force : bool
        Overwrite an existing file.
    comment : bool
        Start with the ``# mks {...}`` line that makes the round trip exact.
    """
    p = Path(path)
    delim = _delimiter_for(p, delimiter)
    n = frame.n
    header: list[str] = []
    cols: list[list[str]] = []
    names = frame.meta.get("names")
    if names is not None:
        if NAME_COLUMN in frame or len(names) != n:
            raise InputError(f"meta['names'] has {len(names)} entries for {n} rows (or a field is called "
                             f"{NAME_COLUMN!r})")
        header.append(NAME_COLUMN)
        cols.append([str(s) for s in names])
    for name, fs in frame.schema.items():
        arr = np.asarray(frame[name])
        dc = frame.dont_care.get(name)
        for i, col in enumerate(component_names(name, fs.count)):
            text = _format(arr if fs.count == 1 else arr[:, i])
            if dc is not None:
                for k in np.flatnonzero(dc):
                    text[k] = DONT_CARE
            header.append(col)
            cols.append(text)
    buf = _io.StringIO()
    if comment:
        line = frame_comment(frame, shape=True, pose=True, dtypes=True, counts=True)
        if line:
            buf.write(f"# {line}\n")
    writer = csv.writer(buf, delimiter=delim, lineterminator="\n")
    writer.writerow(header)
    if n:
        writer.writerows(zip(*cols))
    with atomic_writer(p, force=force) as fh:
        fh.write(buf.getvalue().encode("utf-8"))
