"""LAS and LAZ point clouds (ASPRS LAS 1.2-1.4) through laspy; LAZ compression through its lazrs backend.

Read: ``x y z`` (float64, the scaled coordinates), ``intensity`` (float32 of the 16-bit value), ``rgb`` (uint8;
16-bit LAS colours are shifted down 8 bits when any exceeds 255), the per-point dimensions ``classification``,
``return_number``, ``number_of_returns``, ``gps_time`` and every extra-bytes dimension by its name. Write: the
same, with every other field of count 1 as an extra-bytes dimension. Coordinates are stored as 32-bit integers
with ``scale`` metres per step (default 0.1 mm, enlarged when the extent needs it) from an offset at the minimum.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from mks.errors import FormatError, InputError
from mks.frame import Frame
from mks.io._common import check_input_path

_STANDARD = ("classification", "return_number", "number_of_returns", "gps_time")
_SKIP_EXTRA = {"x", "y", "z", "rgb", "intensity", *_STANDARD}


def _laspy():
    import laspy

    return laspy


def _check_las_header(p) -> None:
    """Check the sizes a LAS header declares against the file's bytes before laspy allocates for them."""
    import struct

    from mks.io.limits import current_limits

    size = p.stat().st_size
    with open(p, "rb") as fh:
        head = fh.read(375)
    if len(head) < 227 or head[:4] != b"LASF":
        return  # laspy gives the message for a file that is not LAS at all
    offset = struct.unpack_from("<I", head, 96)[0]
    record = struct.unpack_from("<H", head, 105)[0]
    count = struct.unpack_from("<I", head, 107)[0]
    if head[25] >= 4 and len(head) >= 255:  # LAS 1.4: the 64-bit point count
        count = max(count, struct.unpack_from("<Q", head, 247)[0])
    if offset > size:
        raise FormatError(p, f"LAS header puts the point data at byte {offset}, beyond the end of the "
                          f"{size}-byte file")
    header_size, n_vlr = struct.unpack_from("<H", head, 94)[0], struct.unpack_from("<I", head, 100)[0]
    if n_vlr * 54 > max(offset - header_size, 0):  # each VLR header is 54 bytes, all before the points
        raise FormatError(p, f"LAS header declares {n_vlr} variable-length records, more than the "
                          f"{max(offset - header_size, 0)} bytes before the point data can hold")
    if head[25] >= 4 and len(head) >= 247:
        evlr_start, n_evlr = struct.unpack_from("<QI", head, 235)
        if n_evlr and (evlr_start > size or n_evlr * 60 > size - evlr_start):
            raise FormatError(p, f"LAS header declares {n_evlr} extended records at byte {evlr_start}, more than "
                              f"the {size}-byte file holds")
    if count > current_limits().max_points:
        raise FormatError(p, f"LAS header declares {count} points, more than the limit "
                          f"{current_limits().max_points} (ReadLimits.max_points)")
    compressed = p.suffix.lower() == ".laz" or bool(head[104] & 0x80)
    ratio = current_limits().max_compression_ratio
    if compressed and count * record > ratio * max(size - offset, 1):
        raise FormatError(p, f"the LAZ header declares {count} points of {record} bytes, more than "
                          f"{ratio:g} times the {size - offset} compressed bytes the file holds "
                          "(ReadLimits.max_compression_ratio)")
    if compressed:
        _check_laszip_vlr(p, head, header_size, n_vlr, offset, record)
    if compressed and size - offset >= 8:
        _check_laz_chunk_table(p, size, offset, count)
    if not compressed and count * record > size - offset:
        raise FormatError(p, f"truncated: the LAS header declares {count} points of {record} bytes, the file "
                          f"holds {size - offset} bytes of point data")



_LASZIP_USER_ID = b"laszip encoded"
_LASZIP_RECORD_ID = 22204
_VARIABLE_CHUNKS = 0xFFFFFFFF


def _check_laszip_vlr(p, head: bytes, header_size: int, n_vlr: int, offset: int, record: int) -> None:
    """Check the LASzip record (the compressor's settings) before the decompressor allocates for them.

    The record declares the chunk size (points per chunk, or ``0xFFFFFFFF`` for chunks of variable size) and the
    items of each point with their byte sizes. A chunk size of zero, items whose sizes do not add up to the point
    record length, or a record too short for its items is corrupt.
    """
    import struct

    with open(p, "rb") as fh:
        fh.seek(header_size)
        at = header_size
        for _ in range(n_vlr):
            vh = fh.read(54)
            if len(vh) < 54:
                return  # laspy names a truncated record list
            user_id, record_id, length = vh[2:18].rstrip(b"\0"), *struct.unpack_from("<HH", vh, 18)
            at += 54
            if user_id == _LASZIP_USER_ID and record_id == _LASZIP_RECORD_ID:
                body = fh.read(min(length, max(offset - at, 0)))
                break
            fh.seek(length, 1)
            at += length
        else:
            return  # no LASzip record: laspy refuses the file as not compressed
    if len(body) < 34:
        raise FormatError(p, f"the LASzip record holds {len(body)} bytes, fewer than its 34-byte header")
    chunk_size = struct.unpack_from("<I", body, 12)[0]
    n_items = struct.unpack_from("<H", body, 32)[0]
    if chunk_size == 0:
        raise FormatError(p, "the LASzip record declares chunks of 0 points")
    if 34 + 6 * n_items > len(body):
        raise FormatError(p, f"the LASzip record declares {n_items} point items, more than its {len(body)} "
                          "bytes hold")
    item_bytes = sum(struct.unpack_from("<H", body, 34 + 6 * i + 2)[0] for i in range(n_items))
    if n_items and item_bytes != record:
        raise FormatError(p, f"the LASzip record's point items take {item_bytes} bytes, the header's point "
                          f"records {record} bytes")


def _check_laz_chunk_table(p, size: int, offset: int, count: int) -> None:
    """Check the LAZ chunk table's declared chunk count before the decompressor allocates for it.

    The point data of a LAZ file opens with the byte offset of its chunk table, whose second word is the number of
    chunks. Every chunk holds at least one point, so a table declaring more chunks than points is corrupt; the
    decompressor would otherwise try to allocate for every declared chunk and abort the process.
    """
    import struct

    with open(p, "rb") as fh:
        fh.seek(offset)
        table_at = struct.unpack("<q", fh.read(8))[0]
        if table_at == -1:  # written without a table (streaming writer): the decompressor scans the chunks
            return
        if not offset + 8 <= table_at <= size - 8:
            raise FormatError(p, f"the LAZ chunk table offset {table_at} lies outside the {size}-byte file")
        fh.seek(table_at)
        _, chunks = struct.unpack("<II", fh.read(8))
    if chunks > max(count, 1):
        raise FormatError(p, f"the LAZ chunk table declares {chunks} chunks for {count} points")


def read_las(path: str | os.PathLike) -> Frame:
    """Read a ``.las`` or ``.laz`` file into an unorganized frame.

    Raises
    ------
    FormatError
        For a file that is not LAS/LAZ, is truncated or cannot be decompressed.
    """
    p = check_input_path(path)
    _check_las_header(p)
    laspy = _laspy()
    try:
        # The sequential decompressor: the parallel one allocates a buffer of the declared chunk size before
        # reading a byte, and a crafted chunk size (4 GB) aborts the interpreter in Rust, past any except clause.
        las = laspy.read(p, laz_backend=laspy.LazBackend.Lazrs)
        xyz = np.column_stack([np.asarray(las.x, dtype=np.float64), np.asarray(las.y, dtype=np.float64),
                               np.asarray(las.z, dtype=np.float64)])
        dims = set(las.point_format.dimension_names)
        fields: dict[str, np.ndarray] = {}
        if "intensity" in dims:
            fields["intensity"] = np.asarray(las.intensity, dtype=np.float32)
        if {"red", "green", "blue"} <= dims:
            rgb = np.column_stack([np.asarray(las.red), np.asarray(las.green), np.asarray(las.blue)]).astype(np.uint16)
            fields["rgb"] = (rgb >> 8 if rgb.size and rgb.max() > 255 else rgb).astype(np.uint8)
        for name in _STANDARD:
            # Every point format has classification and the return counts; all-zero ones carry nothing.
            if name in dims and (name == "gps_time" or np.any(np.asarray(las[name]))):
                fields[name] = np.asarray(las[name]).copy()
        for name in las.point_format.extra_dimension_names:
            fields[name] = np.asarray(las[name]).copy()
        header = las.header
    except (OSError, MemoryError):
        raise
    except Exception as exc:  # laspy and lazrs raise many types for damaged files
        raise FormatError(p, f"not a readable LAS/LAZ file: {_one_line(exc)}") from None
    fmt = "laz" if p.suffix.lower() == ".laz" else "las"
    meta = {"format": fmt, "encoding": "compressed" if fmt == "laz" else "binary",
            "las_version": f"{header.version.major}.{header.version.minor}",
            "las_point_format": int(header.point_format.id), "las_scale": np.asarray(header.scales).tolist()}
    return Frame.from_numpy(xyz, **fields, meta=meta)


def write_las(frame: Frame, path: str | os.PathLike, *, force: bool = False, scale: float | None = None) -> Path:
    """Write a frame as LAS, or LAZ when ``path`` ends in ``.laz``.

    Parameters
    ----------
    frame : Frame
        Needs ``x y z``; every location must be finite (LAS cannot store NaN).
    path : path-like
    force : bool
        Replace an existing file.
    scale : float, optional
        Metres per integer step of the stored coordinates (default 1e-4, or larger for a huge extent).
    """
    from mks.io.atomic import atomic_writer

    laspy = _laspy()
    if not frame.has_xyz:
        raise InputError(f"{path}: LAS needs the fields x y z; the frame has {', '.join(frame.names) or 'none'}")
    xyz = np.asarray(frame.xyz, dtype=np.float64)
    bad = int((~np.isfinite(xyz).all(axis=1)).sum())
    if bad:
        raise InputError(f"{path}: LAS cannot store the {bad} point(s) with NaN or inf coordinates; "
                         "write frame.finite() instead")
    has_rgb = "rgb" in frame and frame.schema["rgb"].count == 3
    has_time = "gps_time" in frame
    point_format = {(False, False): 0, (False, True): 1, (True, False): 2, (True, True): 3}[(has_rgb, has_time)]
    header = laspy.LasHeader(point_format=point_format, version="1.2")
    lo = xyz.min(axis=0) if len(xyz) else np.zeros(3)
    span = float((xyz.max(axis=0) - lo).max()) if len(xyz) else 0.0
    step = scale if scale is not None else max(1e-4, span / 2e9)
    header.offsets = lo
    header.scales = np.full(3, step)
    extras = [n for n in frame.names if n not in _SKIP_EXTRA and frame.schema[n].count == 1]
    skipped = [n for n in frame.names if n not in _SKIP_EXTRA and n not in extras]
    if skipped:
        import warnings

        warnings.warn(f"{path}: LAS cannot hold the multi-value field(s) {', '.join(skipped)}: not written",
                      stacklevel=2)
    for name in extras:
        if len(name) > 32:
            raise InputError(f"{path}: LAS extra-bytes names have at most 32 characters; field {name!r} is longer")
        header.add_extra_dim(laspy.ExtraBytesParams(name=name, type=frame[name].dtype))
    las = laspy.LasData(header)
    las.x, las.y, las.z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    if "intensity" in frame:
        las.intensity = np.clip(np.rint(frame["intensity"]), 0, 65535).astype(np.uint16)
    if has_rgb:
        rgb = frame["rgb"].astype(np.uint16)
        las.red, las.green, las.blue = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    for name in _STANDARD:
        if name in frame:
            las[name] = frame[name]
    for name in extras:
        las[name] = frame[name]
    compress = Path(path).suffix.lower() == ".laz"
    with atomic_writer(path, force=force) as fh:
        las.write(fh, do_compress=compress)
    return Path(path)


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text[:200]
