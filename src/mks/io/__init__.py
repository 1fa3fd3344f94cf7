"""File I/O: point clouds (PCD, PLY, LAS/LAZ, XYZ/PTS, E57 read-only), meshes, the frame's own NPZ, CSV/TSV feature tables.

``read(path)`` and ``write(frame, path)`` pick the format from the file extension::

    frame = mks.io.read("scene.pcd")
    mks.io.write(frame, "scene.ply", encoding="binary")
    mesh = mks.io.read_mesh("bunny.obj")
    samples = mks.io.sample_mesh(mesh, 10_000, seed=0)

Every reader raises :class:`~mks.errors.FormatError` (naming the file and line) on malformed input and
:class:`~mks.errors.InputError` for a missing file or a directory; writers never overwrite without ``force``.
"""
from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np

from mks.errors import InputError
from mks.io._common import check_input_path, check_output_path, check_output_paths, warnings_if_parsed
from mks.io.atomic import atomic_writer
from mks.io.limits import DEFAULT_LIMITS, ReadLimits, current_limits, read_limits
from mks.io.jsonable import to_jsonable
from mks.io.mesh import read_mesh, sample_mesh

FORMATS = {".pcd": "pcd", ".ply": "ply", ".npz": "npz", ".csv": "csv", ".tsv": "tsv", ".las": "las", ".laz": "laz",
           ".xyz": "xyz", ".pts": "pts", ".e57": "e57"}
# Encodings each writer accepts; the first is the default.
ENCODINGS = {
    "pcd": ("binary_compressed", "binary", "ascii"),
    "ply": ("binary", "ascii", "binary_little_endian", "binary_big_endian"),
    "npz": ("compressed", "uncompressed"),
    "csv": ("ascii",),
    "tsv": ("ascii",),
    "las": ("binary",),
    "laz": ("compressed",),
    "xyz": ("ascii",),
    "pts": ("ascii",),
    "e57": ("binary",),
}
READ_ONLY = {"e57"}  # formats mks reads but does not write

__all__ = ["FORMATS", "ENCODINGS", "format_of", "lost_in", "read", "write", "read_mesh", "sample_mesh", "to_jsonable",
           "check_input_path", "check_output_path", "check_output_paths", "atomic_writer", "ReadLimits",
           "DEFAULT_LIMITS", "current_limits", "read_limits"]


def format_of(path: str | os.PathLike, format: str | None = None) -> str:
    """The format name (``pcd``, ``ply``, ``npz``, ``csv``, ``tsv``) of a path, from ``format`` or its extension."""
    if format is not None:
        fmt = format.lower().lstrip(".")
        if fmt not in ENCODINGS:
            raise InputError(f"unknown format {format!r}; known: {', '.join(ENCODINGS)}")
        return fmt
    ext = Path(path).suffix.lower()
    if ext not in FORMATS:
        raise InputError(f"{path}: unknown file extension {ext or '(none)'!r}; known: {', '.join(FORMATS)}")
    return FORMATS[ext]


def lost_in(frame, format: str) -> list[str]:
    """What of ``frame`` a file of ``format`` cannot hold (empty for NPZ, which holds everything)."""
    lost = []
    if format in ("pcd", "csv", "tsv", "las", "laz", "xyz", "pts") and frame.meta.get("faces") is not None:
        lost.append("faces (meta['faces'])")
    if format in ("pcd", "ply", "las", "laz", "xyz", "pts"):
        if frame.dont_care:
            lost.append(f"don't-care marks of field(s) {', '.join(frame.dont_care)}")
        if frame.meta.get("names") is not None:
            lost.append("row names (meta['names'])")
    if format != "npz" and not np.array_equal(frame.source_index, np.arange(frame.n)):
        lost.append("source_index")
    return lost


def read(path: str | os.PathLike, *, format: str | None = None, limits: ReadLimits | None = None):
    """Read a point cloud or feature table into a :class:`~mks.frame.Frame`, choosing the reader by extension.

    Parameters
    ----------
    path : path-like
        ``.pcd``, ``.ply``, ``.npz`` (written by :func:`write`), ``.csv`` or ``.tsv``.
    format : str, optional
        Override the extension.
    limits : ReadLimits, optional
        The largest sizes the file may declare (default :data:`DEFAULT_LIMITS`, or those of an enclosing
        :func:`read_limits` block).

    Returns
    -------
    Frame
        ``meta["format"]`` and ``meta["encoding"]`` tell how the file was stored.

    Raises
    ------
    FormatError
        For a malformed file, or one that declares more than ``limits`` allow; warnings are shown only when the
        file parses.
    InputError
        If the path is missing, a directory, or not a regular file (a FIFO, a device, a socket).
    """
    with read_limits(limits), warnings_if_parsed():
        return _read(path, format)


def _read(path, format):
    check_input_path(path)
    fmt = format_of(path, format)
    if fmt == "pcd":
        from mks.io.pcd import read_pcd

        return read_pcd(path)
    if fmt == "ply":
        from mks.io.ply import read_ply

        return read_ply(path)
    if fmt == "npz":
        from mks.io.npz import read_npz

        return read_npz(path)
    if fmt in ("las", "laz"):
        from mks.io.las import read_las

        return read_las(path)
    if fmt in ("xyz", "pts"):
        from mks.io.xyz import read_xyz

        return read_xyz(path, pts=fmt == "pts")
    if fmt == "e57":
        from mks.io.e57 import read_e57

        return read_e57(path)
    from mks.io.table import read_table

    return read_table(path, delimiter="\t" if fmt == "tsv" else ",")


def write(frame, path: str | os.PathLike, *, encoding: str | None = None, force: bool = False,
          format: str | None = None) -> Path:
    """Write a frame, choosing the writer by extension.

    Parameters
    ----------
    frame : Frame
    path : path-like
        Must not exist unless ``force``; its folder must exist.
    encoding : str, optional
        PCD: ``binary_compressed`` (default), ``binary`` or ``ascii``. PLY: ``binary`` (default, little-endian)
        or ``ascii``. NPZ: ``compressed`` (default) or ``uncompressed``. CSV/TSV: ``ascii``.
    force : bool
        Overwrite an existing file.
    format : str, optional
        Override the extension.

    Returns
    -------
    Path
        The path written.
    """
    fmt = format_of(path, format)
    if fmt in READ_ONLY:
        raise InputError(f"{path}: mks reads {fmt.upper()} but does not write it; write .las, .laz, .pcd or .ply")
    allowed = ENCODINGS[fmt]
    enc = allowed[0] if encoding is None else encoding
    if enc not in allowed:
        raise InputError(f"{fmt.upper()} cannot be written with encoding {encoding!r}; choose one of "
                         f"{', '.join(allowed)}")
    check_output_path(path, force=force)
    lost = lost_in(frame, fmt)
    if lost:
        warnings.warn(f"{path}: {fmt.upper()} cannot hold {'; '.join(lost)}: not written", stacklevel=2)
    if fmt == "pcd":
        from mks.io.pcd import write_pcd

        write_pcd(frame, path, encoding=enc, force=force)
    elif fmt == "ply":
        from mks.io.ply import write_ply

        write_ply(frame, path, encoding=enc, force=force)
    elif fmt == "npz":
        from mks.io.npz import write_npz

        write_npz(frame, path, compressed=enc == "compressed", force=force)
    elif fmt in ("las", "laz"):
        from mks.io.las import write_las

        write_las(frame, path, force=force)
    elif fmt in ("xyz", "pts"):
        from mks.io.xyz import write_xyz

        write_xyz(frame, path, force=force, pts=fmt == "pts")
    else:
        from mks.io.table import write_table

        write_table(frame, path, delimiter="\t" if fmt == "tsv" else ",", force=force)
    return Path(path)
