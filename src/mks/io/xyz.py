"""XYZ and PTS text point clouds: one point per line, ``x y z [intensity] [r g b]``, separated by spaces, tabs or
commas.

The number of columns says what a line holds: 3 ``x y z``; 4 adds ``intensity``; 6 adds colour ``r g b``
(integers 0..255, or floats in [0, 1] as Open3D writes ``.xyzrgb``); 7 has both (the Leica PTS layout). A PTS
file starts with a line holding the point count; lines starting with ``#`` or ``//`` are comments.
"""
from __future__ import annotations

import os
import re
from pathlib import Path

import numpy as np

from mks.errors import FormatError, InputError
from mks.frame import Frame
from mks.io._common import check_input_path

_SPLIT = re.compile(r"[\s,;]+")
_LAYOUTS = {3: "x y z", 4: "x y z intensity", 6: "x y z r g b", 7: "x y z intensity r g b"}


def read_xyz(path: str | os.PathLike, *, pts: bool | None = None) -> Frame:
    """Read an XYZ or PTS text file (``pts`` defaults to the ``.pts`` extension).

    Raises
    ------
    FormatError
        Naming the line: a line with another number of columns than the first, a value that is not a number,
        colours out of range, or a PTS count that does not match.
    """
    p = check_input_path(path)
    pts = p.suffix.lower() == ".pts" if pts is None else pts
    try:
        text = p.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise FormatError(p, f"not a text point cloud (byte {exc.start} is not UTF-8 text)") from None
    rows: list[tuple[int, list[str]]] = []
    declared = None
    for lineno, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s or s.startswith("#") or s.startswith("//"):
            continue
        tokens = _SPLIT.split(s.strip(",; "))
        if pts and declared is None and not rows:
            if len(tokens) != 1:
                raise FormatError(p, f"a PTS file starts with the point count; got {len(tokens)} values",
                                  line=lineno)
            try:
                declared = int(tokens[0])
            except ValueError:
                raise FormatError(p, f"the PTS point count {tokens[0]!r} is not an integer", line=lineno) from None
            continue
        rows.append((lineno, tokens))
    if not rows:
        if pts and declared not in (None, 0):
            raise FormatError(p, f"the header declares {declared} points, the file holds none")
        return Frame.from_numpy(np.zeros((0, 3)), meta={"format": "pts" if pts else "xyz", "encoding": "ascii"})
    ncol = len(rows[0][1])
    if ncol not in _LAYOUTS:
        raise FormatError(p, f"{ncol} columns; expected 3 ({_LAYOUTS[3]}), 4, 6 or 7 ({_LAYOUTS[7]})",
                          line=rows[0][0])
    for lineno, tokens in rows:
        if len(tokens) != ncol:
            raise FormatError(p, f"{len(tokens)} values, but the first point has {ncol} ({_LAYOUTS[ncol]})",
                              line=lineno)
    try:
        data = np.array([t for _, tokens in rows for t in tokens], dtype=np.float64).reshape(-1, ncol)
    except ValueError:
        for lineno, tokens in rows:
            for t in tokens:
                try:
                    float(t)
                except ValueError:
                    raise FormatError(p, f"{t!r} is not a number", line=lineno) from None
        raise
    if pts and declared is not None and declared != len(data):
        raise FormatError(p, f"the header declares {declared} points, the file holds {len(data)}")
    fields: dict[str, np.ndarray] = {}
    if ncol in (4, 7):
        fields["intensity"] = data[:, 3].astype(np.float32)
    if ncol in (6, 7):
        c = data[:, -3:]
        if not np.isfinite(c).all():
            raise FormatError(p, "colour columns hold NaN or inf")
        if np.all(c == np.rint(c)) and c.min() >= 0 and c.max() <= 255 and c.max() > 1:
            rgb = c.astype(np.uint8)
        elif c.min() >= 0 and c.max() <= 1:
            rgb = np.rint(c * 255.0).astype(np.uint8)
        else:
            i = int(np.flatnonzero(((c < 0) | (c > 255)).any(axis=1) | ((c != np.rint(c)) & (c > 1)).any(axis=1))[0])
            raise FormatError(p, f"columns {ncol - 2}-{ncol} are read as colours r g b (0..255 or 0..1), got "
                                 f"{' '.join(f'{v:g}' for v in c[i])}", line=rows[i][0])
        fields["rgb"] = rgb
    meta = {"format": "pts" if pts else "xyz", "encoding": "ascii", "columns": _LAYOUTS[ncol]}
    return Frame.from_numpy(data[:, :3], **fields, meta=meta)


def write_xyz(frame: Frame, path: str | os.PathLike, *, force: bool = False, pts: bool | None = None) -> Path:
    """Write ``x y z [intensity] [r g b]`` text (PTS: with the point count first).

    Floats are written with enough digits to read back bit-exactly (9 for float32, 17 for float64). Fields other
    than ``x y z intensity rgb`` are named in a warning and not written.
    """
    from mks.io.atomic import atomic_writer

    if not frame.has_xyz:
        raise InputError(f"{path}: XYZ needs the fields x y z; the frame has {', '.join(frame.names) or 'none'}")
    pts = Path(path).suffix.lower() == ".pts" if pts is None else pts
    has_rgb = "rgb" in frame and frame.schema["rgb"].count == 3
    has_i = "intensity" in frame
    lost = [n for n in frame.names if n not in ("x", "y", "z", "intensity") and not (has_rgb and n == "rgb")]
    if lost:
        import warnings

        warnings.warn(f"{path}: {'PTS' if pts else 'XYZ'} text holds x y z [intensity] [r g b]; not written: "
                      f"{', '.join(lost)}", stacklevel=2)
    xyz = frame.xyz
    digits = 9 if xyz.dtype == np.float32 else 17
    cols = [xyz[:, 0], xyz[:, 1], xyz[:, 2]]
    fmt = [f"%.{digits}g"] * 3
    if has_i:
        cols.append(frame["intensity"])
        fmt.append("%.9g" if frame["intensity"].dtype == np.float32 else "%.17g")
    if has_rgb:
        cols += [frame["rgb"][:, 0], frame["rgb"][:, 1], frame["rgb"][:, 2]]
        fmt += ["%d"] * 3
    with atomic_writer(path, force=force, text=True) as fh:
        if pts:
            fh.write(f"{frame.n}\n")
        if frame.n:
            np.savetxt(fh, np.column_stack(cols), fmt=fmt, delimiter=" ")
    return Path(path)
