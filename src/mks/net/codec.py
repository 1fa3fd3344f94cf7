"""The wire format of a station's frames: a ROS 2 CDR PointCloud2 payload and a small JSON header attachment.

The payload is the frame as ROS 2 CDR bytes of ``sensor_msgs/msg/PointCloud2`` (:mod:`mks.ros.pointcloud2`,
rosbags' serializer), so that ROS 2 tools behind a Zenoh bridge can decode it. PointCloud2 knows only names,
datatypes and counts; the JSON attachment carries what it cannot: the characteristic output vector (each field's
dtype, count, unit, valid range and resolution), the pose ``T_world_sensor`` of the frame the points are in, the
frame's organized shape, a sequence number ``seq`` and the acquisition time ``stamp_ns`` (nanoseconds since the
Unix epoch, the clock both ends read for latency).

Header keys (all required unless marked): ``version`` (1), ``station``, ``sensor``, ``seq``, ``stamp_ns``,
``frame_id``, ``T_world_sensor`` (4x4 nested lists), ``T_frame_sensor`` (4x4), ``output`` (a list of field schemas:
``name dtype count unit valid_min valid_max resolution``; an infinite bound is ``null``), ``shape`` (``[h, w]`` or
``null``), ``points`` (rows) and ``acquired`` (points the acquisition cost).

An acquisition request (the body of a query to ``<key>/acquire``) is JSON too:
``{"roi": {"min": [x, y, z], "max": [x, y, z]} | null, "resolution": 1.0}``, the box in the frame the station's
payload is expressed in (the sensor's own frame).
"""
from __future__ import annotations

import dataclasses
import functools
import json
import math
import struct
import sys

import numpy as np

from mks.errors import InputError, SchemaError
from mks.frame import Frame
from mks.schema import FieldSchema, Schema
from mks.transform import check_transform

VERSION = 1
#: Largest payload a station sends or a driver accepts, bytes (64 MiB: about two million points).
DEFAULT_MAX_PAYLOAD = 64 << 20
#: Largest attachment or request body, bytes: a header is a few kB even with many fields.
MAX_HEADER = 64 << 10
_LAST_ROW = np.array([0.0, 0.0, 0.0, 1.0])
_EYE3 = np.eye(3)
_KEYS = ("version", "station", "sensor", "seq", "stamp_ns", "frame_id", "T_world_sensor", "T_frame_sensor",
         "output", "shape", "points", "acquired")


class AttachmentError(InputError):
    """A message's JSON header (or a request body) does not parse or lacks a key."""


class PayloadTooLarge(InputError):
    """A payload is above the largest size allowed."""

    def __init__(self, size: int, limit: int, where: str = ""):
        self.size, self.limit = int(size), int(limit)
        pre = f"{where}: " if where else ""
        super().__init__(f"{pre}payload of {size} bytes is above the limit of {limit} bytes")


def payload_limit(megabytes: float) -> int:
    """Bytes of a limit given in MiB (the unit of ``--max-payload-mb`` and the driver's ``max_payload_mb``)."""
    if not (isinstance(megabytes, (int, float)) and math.isfinite(megabytes) and megabytes > 0):
        raise InputError(f"max payload must be a positive number of MiB, got {megabytes!r}")
    return int(megabytes * (1 << 20))


@dataclasses.dataclass(frozen=True)
class Header:
    """The JSON header of one frame message (see the module docstring for the keys)."""

    station: str
    sensor: str
    seq: int
    stamp_ns: int
    frame_id: str
    T_world_sensor: np.ndarray
    T_frame_sensor: np.ndarray
    output: Schema
    shape: tuple[int, int] | None
    points: int
    acquired: int

    def to_dict(self) -> dict:
        return {"version": VERSION, "station": self.station, "sensor": self.sensor, "seq": int(self.seq),
                "stamp_ns": int(self.stamp_ns), "frame_id": self.frame_id,
                "T_world_sensor": np.asarray(self.T_world_sensor, dtype=np.float64).tolist(),
                "T_frame_sensor": np.asarray(self.T_frame_sensor, dtype=np.float64).tolist(),
                "output": schema_to_json(self.output), "shape": None if self.shape is None else list(self.shape),
                "points": int(self.points), "acquired": int(self.acquired)}


def schema_to_json(schema: Schema) -> list[dict]:
    """Field schemas as JSON-able dicts (infinite bounds as ``None``: JSON has no infinity)."""
    return [dict(d) for d in _fields_json(tuple(schema.values()))]


@functools.lru_cache(maxsize=256)
def _fields_json(fields: tuple[FieldSchema, ...]) -> tuple[dict, ...]:
    # A station sends one output vector over and over: convert it once.
    out = []
    for fs in fields:
        d = fs.to_dict()
        for k in ("valid_min", "valid_max"):
            if not math.isfinite(d[k]):
                d[k] = None
        out.append(d)
    return tuple(out)


def schema_from_json(items, *, where: str = "header") -> Schema:
    """The inverse of :func:`schema_to_json`.

    Raises
    ------
    AttachmentError
        If an entry is not a field schema.
    """
    if not isinstance(items, list) or not items:
        raise AttachmentError(f"{where}: 'output' must be a non-empty list of field schemas")
    fields = []
    for k, item in enumerate(items):
        if not isinstance(item, dict):
            raise AttachmentError(f"{where}: output[{k}] is not an object")
        d = dict(item)
        if d.get("valid_min", 0) is None:
            d["valid_min"] = -math.inf
        if d.get("valid_max", 0) is None:
            d["valid_max"] = math.inf
        try:
            fields.append(FieldSchema(**d))
        except (TypeError, SchemaError) as exc:
            raise AttachmentError(f"{where}: output[{k}]: {exc}") from None
    try:
        return Schema(fields)
    except SchemaError as exc:
        raise AttachmentError(f"{where}: {exc}") from None


# -------------------------------------------------------------------------------------------------- frames
def encode_frame(frame: Frame, *, station: str, sensor: str, seq: int, stamp_ns: int,
                 T_world_sensor: np.ndarray, acquired: int | None = None,
                 max_payload: int = DEFAULT_MAX_PAYLOAD, buffer: bytearray | None = None) -> tuple[bytes, bytes]:
    """A frame as ``(payload, attachment)``: PointCloud2 CDR bytes and the JSON header.

    Parameters
    ----------
    frame : Frame
        Its coordinates are in ``frame.frame_id``, whose pose in the world is ``T_world_sensor``.
    station, sensor : str
    seq : int
        Sequence number (one per published frame, from 0).
    stamp_ns : int
        Acquisition time, nanoseconds since the Unix epoch.
    T_world_sensor : array_like, shape (4, 4)
    acquired : int, optional
        Points the acquisition cost (default ``frame.n``).
    max_payload : int
        Largest payload in bytes.
    buffer : bytearray, optional
        Written over and returned as the payload when it has the payload's size (a publisher that hands each
        payload to Zenoh, which copies it, can reuse its buffers); otherwise a new bytearray is returned.

    Raises
    ------
    PayloadTooLarge
        If the serialized frame is larger than ``max_payload``.
    """
    T = _rigid(T_world_sensor, "T_world_sensor")
    # The shape goes in the header; a one-row organized frame would otherwise come back unorganized.
    payload = serialize_cloud(frame, stamp_ns=int(stamp_ns), frame_id=frame.frame_id, into=buffer)
    if len(payload) > max_payload:
        raise PayloadTooLarge(len(payload), max_payload, f"frame {seq} of {station}/{sensor}")
    return payload, _attachment(frame, station, sensor, seq, stamp_ns, T, acquired)


def encode_frame_parts(frame: Frame, *, station: str, sensor: str, seq: int, stamp_ns: int,
                       T_world_sensor: np.ndarray, acquired: int | None = None,
                       max_payload: int = DEFAULT_MAX_PAYLOAD) -> tuple[tuple[bytes, bytes, bytes], bytes] | None:
    """:func:`encode_frame` with the payload in three pieces, ``(head, points, tail)``, whose concatenation is
    its payload, when the frame's points already are one immutable buffer of PointCloud2 records: the ``points``
    piece is that buffer itself (a binary PCD file's records, see :func:`mks.io.pcd.read_pcd`). A shared-memory
    pool then writes the points once, straight from the file's bytes (:meth:`mks.net.shm.ShmPool.wrap`).

    Returns None for any other frame (use :func:`encode_frame`). Parameters and errors are those of
    :func:`encode_frame`.
    """
    pieces = serialize_cloud_parts(frame, stamp_ns=int(stamp_ns), frame_id=frame.frame_id)
    if pieces is None:
        return None
    T = _rigid(T_world_sensor, "T_world_sensor")
    size = sum(len(p) for p in pieces)
    if size > max_payload:
        raise PayloadTooLarge(size, max_payload, f"frame {seq} of {station}/{sensor}")
    return pieces, _attachment(frame, station, sensor, seq, stamp_ns, T, acquired)


def _attachment(frame: Frame, station: str, sensor: str, seq: int, stamp_ns: int, T: np.ndarray,
                acquired: int | None) -> bytes:
    header = Header(station, sensor, int(seq), int(stamp_ns), frame.frame_id, T, frame.T_frame_sensor,
                    frame.schema, frame.shape, frame.n, frame.n if acquired is None else int(acquired))
    return json.dumps(header.to_dict(), separators=(",", ":"), allow_nan=False).encode()


def serialize_cloud_parts(frame: Frame, *, stamp_ns: int, frame_id: str) -> tuple[bytes, bytes, bytes] | None:
    """:func:`serialize_cloud` as ``(head, points, tail)``: the message up to and with the 4-byte length of
    ``data``, the points (the frame's own buffer of records, not a copy) and the ``is_dense`` byte; None unless
    the frame's fields are views on one ``bytes`` object that holds exactly its records in the fresh layout.

    Only ``bytes`` qualify: the pieces are copied later, on a sender thread, and a buffer nobody can write to is
    still the frame's points then.
    """
    plan = _fresh_layout(frame)
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    if plan is None or not -(1 << 31) <= sec < (1 << 31):
        return None
    records = packed_records(frame, plan)
    if records is None:
        return None
    root = _base_buffer(frame[plan[0][0]])
    if type(root) is not bytes or len(root) != records.size or \
            np.frombuffer(root, dtype=np.uint8).ctypes.data != records.ctypes.data:
        return None
    h, w = frame.shape if frame.shape is not None else (1, frame.n)
    empty, _ = _template(tuple(plan), h, w, str(frame_id), True)
    if empty is None:
        return None
    at = len(empty) - 5  # where data's length goes
    head = bytearray(empty[:at + 4])
    head[at:] = records.size.to_bytes(4, "little")
    _STAMP.pack_into(head, 4, sec, nanosec)
    top = None
    if records.size % 4 == 0 and records.ctypes.data % 4 == 0:
        from mks.net._records import top_exponent

        top = top_exponent(records.view(np.uint32))
    finite = _coordinates_finite(frame, root, 0, records.size, top)
    return bytes(head), root, b"\x01" if finite else b"\x00"


def serialize_cloud(frame: Frame, *, stamp_ns: int, frame_id: str, into: bytearray | None = None) -> bytearray:
    """The ROS 2 CDR bytes of ``sensor_msgs/msg/PointCloud2`` for a frame, equal byte for byte to
    :func:`mks.ros.pointcloud2.serialize_pointcloud2`, with one write of the point data.

    rosbags serializes the message with an empty ``data``; the points are then written in place of that empty
    ``uint8[]`` (its 4-byte length, then the bytes, then the closing ``is_dense`` byte). A ``uint8[]`` needs no
    alignment, so nothing else moves. A frame of plain PointField types (no packed colour, no layout kept from a
    message it was read from) gets its layout here; the message around the points is serialized once per layout
    and frame name, and only its stamp (the first 8 bytes after the CDR encapsulation header) and ``is_dense`` are
    written per frame. The points of such a frame are written

    - in one copy when its fields already are views on one buffer of records in that layout with no padding (a
      binary PCD file, a decoded PointCloud2): see :func:`packed_records`;
    - else each field once, straight into the payload through a structured view.

    Any other frame goes through :func:`mks.ros.pointcloud2.to_pointcloud2`. ``into``, a bytearray of the
    payload's size, is written over (every byte) and returned instead of a new one.
    """
    from mks.ros.pointcloud2 import serialize_pointcloud2, to_pointcloud2

    plan = _fresh_layout(frame)
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    if plan is not None and -(1 << 31) <= sec < (1 << 31):
        h, w = frame.shape if frame.shape is not None else (1, frame.n)
        # is_dense is the last byte: it is written below, once the points are known to be finite or not.
        empty, fill = _template(tuple(plan), h, w, str(frame_id), True)
        data = None
    else:
        msg = to_pointcloud2(frame, stamp_ns=stamp_ns, frame_id=frame_id)
        empty, fill = _serialize_empty(msg), None
        data = np.ascontiguousarray(msg.data, dtype=np.uint8).reshape(-1)
    if empty is None:  # not the CDR this splice expects: let the full serializer do it
        return bytearray(serialize_pointcloud2(frame, stamp_ns=stamp_ns, frame_id=frame_id))
    size = data.size if fill is None else frame.n * fill.itemsize
    head = len(empty) - 5
    total = len(empty) + size
    if isinstance(into, bytearray) and len(into) == total:
        out = into
        if fill is not None and size and sum(c * k for _, _, _, c, k in plan[:-1]) != plan[-1][1]:
            np.frombuffer(out, dtype=np.uint8, count=size, offset=head + 4)[:] = 0  # padding bytes are zero
    else:
        out = bytearray(total)  # zero-filled, like the message buffer, so padding bytes agree
    out[:head] = empty[:head]
    out[head:head + 4] = int(size).to_bytes(4, "little")
    if fill is None:
        np.frombuffer(out, dtype=np.uint8, count=size, offset=head + 4)[:] = data
        out[-1:] = empty[-1:]
        return out
    _STAMP.pack_into(out, 4, sec, nanosec)
    top = None  # the largest exponent field of the points' 32-bit words, when one pass saw them all
    if size:
        records = packed_records(frame, plan)
        if records is not None:
            if size % 4 == 0 and (head + 4) % 4 == 0:
                from mks.net._records import copy_words

                top = copy_words(np.frombuffer(out, dtype=np.uint32, count=size // 4, offset=head + 4),
                                 records.view(np.uint32))
            else:
                np.frombuffer(out, dtype=np.uint8, count=size, offset=head + 4)[:] = records
        else:
            pts = np.frombuffer(out, dtype=fill, count=frame.n, offset=head + 4)
            for name in fill.names:
                pts[name] = frame[name]
    out[-1] = 1 if _coordinates_finite(frame, out, head + 4, size, top) else 0
    return out


def packed_records(frame: Frame, plan) -> np.ndarray | None:
    """The frame's points as one C-contiguous uint8 array of ``n * point_step`` bytes (a view, no copy) when its
    fields are views on one buffer of records laid out as ``plan`` (see :func:`_fresh_layout`) with no padding
    between or after the fields, in little-endian order; else None."""
    fields, step = plan[:-1], plan[-1][1]
    n = frame.n
    if n < 2 or not fields or sum(c * size for _, _, _, c, size in fields) != step or _BIG_ENDIAN_HOST:
        return None
    first = frame[fields[0][0]]
    start = first.__array_interface__["data"][0]
    for name, offset, _, count, size in fields:
        arr = frame[name]
        if (arr.__array_interface__["data"][0] != start + offset or arr.strides[0] != step
                or (count > 1 and arr.strides[1] != size) or not arr.dtype.isnative):
            return None
    root = _base_buffer(first)
    try:
        memory = np.frombuffer(root, dtype=np.uint8) if not isinstance(root, np.ndarray) else \
            root.reshape(-1).view(np.uint8)
    except (TypeError, ValueError, AttributeError):
        return None
    at = start - memory.__array_interface__["data"][0]
    if not (0 <= at and at + n * step <= memory.size):
        return None  # the records are not all in the buffer the fields share (or that is a copy of it)
    return memory[at:at + n * step]


def _base_buffer(arr: np.ndarray):
    """The object at the end of an array's chain of bases: the buffer its memory belongs to (or the array)."""
    while isinstance(arr, np.ndarray) and arr.base is not None:
        arr = arr.base
    return arr


_BIG_ENDIAN_HOST = sys.byteorder == "big"  # the payload is little-endian CDR: a native block is not it


def _coordinates_finite(frame: Frame, out: bytes | bytearray, offset: int, size: int, top) -> bool:
    """Whether every float x y z of the frame is finite (the message's ``is_dense``): from the exponent bits of
    the coordinates when each is one float32 array (exact), else from the pass over the written records when it
    found no word with all exponent bits set, else from the coordinates' values."""
    coords = [frame[c] for c in ("x", "y", "z") if c in frame and frame.schema[c].is_float]
    if not coords or not size:
        return True
    from mks.net._records import EXPONENT, top_exponent

    if top is None:
        if all(a.dtype == np.float32 and a.ndim == 1 and a.flags.c_contiguous for a in coords):
            return all(top_exponent(a.view(np.uint32)) != EXPONENT for a in coords)
        if size % 4 == 0 and offset % 4 == 0:
            top = top_exponent(np.frombuffer(out, dtype=np.uint32, count=size // 4, offset=offset))
    if top is not None and top != EXPONENT:
        return True
    return all(_all_finite(a) for a in coords)


_STAMP = struct.Struct("<iI")  # builtin_interfaces/Time: int32 sec, uint32 nanosec, little-endian CDR


def _serialize_empty(msg) -> bytes | None:
    """rosbags' CDR of ``msg`` with an empty ``data``; None when it is not a little-endian CDR ending in that
    empty ``uint8[]`` and the ``is_dense`` byte."""
    from mks.ros.pointcloud2 import MSGTYPE
    from mks.ros.typestore import typestore

    try:
        empty = bytes(typestore().serialize_cdr(dataclasses.replace(msg, data=np.zeros(0, dtype=np.uint8)),
                                                MSGTYPE))
    except TypeError:  # not a dataclass message
        return None
    if len(empty) < 13 or empty[-5:-1] != b"\x00\x00\x00\x00" or empty[:2] != b"\x00\x01":
        return None
    return empty


@functools.lru_cache(maxsize=64)
def _template(plan: tuple, h: int, w: int, frame_id: str, finite: bool) -> tuple[bytes | None, np.dtype]:
    """The serialized empty message of a fresh layout (stamp 0) and the structured dtype of one point."""
    msg, sdt = _empty_message(plan, h, w, frame_id=frame_id, is_dense=finite)
    return _serialize_empty(msg), sdt


# PointField datatypes of the numpy types PointCloud2 holds as they are (see mks.ros.pointcloud2).
_PLAIN = {"int8": 1, "uint8": 2, "int16": 3, "uint16": 4, "int32": 5, "uint32": 6, "float32": 7, "float64": 8}


def _fresh_layout(frame: Frame) -> list[tuple[str, int, int, int, int]] | None:
    """``(name, offset, datatype, count, itemsize)`` per field, as :func:`mks.ros.pointcloud2.to_pointcloud2`
    lays out a frame it did not read (each field aligned to its size, in the frame's order); None when that
    function must do it (packed colour, a kept message layout, a type PointCloud2 lacks)."""
    if frame.meta.get("pointcloud2") is not None:
        return None
    out, step, align = [], 0, 1
    for name, fs in frame.schema.items():
        datatype = _PLAIN.get(fs.dtype)
        if datatype is None or (name == "rgb" and fs.count == 3 and fs.dtype == "uint8"):
            return None
        size = np.dtype(fs.dtype).itemsize
        offset = -(-step // size) * size
        out.append((name, offset, datatype, fs.count, size))
        step, align = offset + size * fs.count, max(align, size)
    if out:
        a = min(align, 4)
        out.append(("", -(-step // a) * a, 0, 0, 0))  # the point step
    return out


def _all_finite(values: np.ndarray) -> bool:
    # A sum is one pass with no temporary; it is finite when every value is, unless it overflows (then ask again).
    with np.errstate(over="ignore", invalid="ignore"):
        total = values.sum()
    return math.isfinite(total) or bool(np.isfinite(values).all())


def _empty_message(plan, h: int, w: int, *, frame_id: str, is_dense: bool):
    """The PointCloud2 of a fresh layout with no data and stamp 0, and the structured dtype of one point."""
    from mks.ros.pointcloud2 import DATATYPES, MSGTYPE
    from mks.ros.typestore import make_header, msg_type

    fields, step = (plan[:-1], plan[-1][1]) if plan else ([], 0)
    point_field = msg_type("sensor_msgs/msg/PointField")
    msg = msg_type(MSGTYPE)(
        header=make_header(0, frame_id), height=h, width=w,
        fields=[point_field(name=n, offset=o, datatype=d, count=c) for n, o, d, c, _ in fields],
        is_bigendian=False, point_step=step, row_step=w * step, data=np.zeros(0, dtype=np.uint8),
        is_dense=is_dense)
    formats = []
    for _, _, d, c, _ in fields:
        dt = np.dtype("<" + DATATYPES[d])
        formats.append(dt if c == 1 else (dt, (c,)))
    sdt = np.dtype({"names": [f[0] for f in fields], "formats": formats, "offsets": [f[1] for f in fields],
                    "itemsize": max(step, 1)})
    return msg, sdt


def _rigid(T, name: str) -> np.ndarray:
    """:func:`mks.transform.check_transform` with a fast path for a valid pose: the checks written as a few
    reductions, since they run on every frame sent and received. Raises its ``InputError`` otherwise."""
    m = np.asarray(T, dtype=np.float64)
    if m.shape == (4, 4) and (m == _EYE4).all():
        return m
    if m.shape == (4, 4) and np.isfinite(m).all():
        R = m[:3, :3]
        if (np.abs(m[3] - _LAST_ROW).max() <= 1e-9 and np.abs(R @ R.T - _EYE3).max() <= 1e-5
                and np.linalg.det(R) >= 0):
            return m
    return check_transform(m, name)  # says what is wrong (or accepts what the fast path's tighter bounds did not)


def _is_identity(T: np.ndarray) -> bool:
    return bool((T == _EYE4).all())


_EYE4 = np.eye(4)


def _matrix(d: dict, key: str, where: str) -> np.ndarray:
    try:
        m = np.asarray(d[key], dtype=np.float64)
    except (TypeError, ValueError):
        raise AttachmentError(f"{where}: {key!r} is not a 4x4 matrix of numbers") from None
    try:
        return _rigid(m, key)
    except Exception as exc:
        raise AttachmentError(f"{where}: {exc}") from None


def decode_header(raw: bytes | None, *, where: str = "attachment") -> Header:
    """Parse a frame message's JSON header.

    Raises
    ------
    AttachmentError
        If it is missing, too large, not JSON, or lacks or mistypes a key (the message names the key).
    """
    if raw is None:
        raise AttachmentError(f"{where}: the message has no attachment (expected the mks JSON header)")
    d = _json_object(raw, where, limit=f"the {MAX_HEADER}-byte limit of a header")
    missing = [k for k in _KEYS if k not in d]
    if missing:
        raise AttachmentError(f"{where}: missing key(s) {missing}")
    if d["version"] != VERSION:
        raise AttachmentError(f"{where}: header version {d['version']!r}, this mks reads version {VERSION}")
    for k in ("station", "sensor", "frame_id"):
        if not isinstance(d[k], str):
            raise AttachmentError(f"{where}: {k!r} must be a string")
    for k in ("seq", "stamp_ns", "points", "acquired"):
        if isinstance(d[k], bool) or not isinstance(d[k], int) or d[k] < 0:
            raise AttachmentError(f"{where}: {k!r} must be an integer >= 0, got {d[k]!r}")
    shape = d["shape"]
    if shape is not None:
        if (not isinstance(shape, list) or len(shape) != 2
                or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in shape)):
            raise AttachmentError(f"{where}: 'shape' must be null or [height, width], got {shape!r}")
        shape = (shape[0], shape[1])
        if shape[0] * shape[1] != d["points"]:
            raise AttachmentError(f"{where}: shape {list(shape)} does not hold {d['points']} points")
    return Header(d["station"], d["sensor"], d["seq"], d["stamp_ns"], d["frame_id"],
                  _matrix(d, "T_world_sensor", where), _matrix(d, "T_frame_sensor", where),
                  _output_schema(d["output"], where), shape, d["points"], d["acquired"])


def _output_schema(items, where: str) -> Schema:
    """:func:`schema_from_json`, remembered for output vectors seen before (a station sends one over and over)."""
    try:
        key = tuple(tuple(item.items()) for item in items) if isinstance(items, list) else None
        hash(key)
    except (AttributeError, TypeError):  # not a list of flat objects: let the parser say what is wrong
        key = None
    if key is None:
        return schema_from_json(items, where=where)
    schema = _SCHEMAS.get(key)
    if schema is None:
        schema = schema_from_json(items, where=where)
        if len(_SCHEMAS) >= 256:
            _SCHEMAS.clear()
        _SCHEMAS[key] = schema
    return schema


_SCHEMAS: dict[tuple, Schema] = {}


def decode_frame(payload: bytes | memoryview, attachment: bytes | None, *,
                 max_payload: int = DEFAULT_MAX_PAYLOAD, where: str = "message") -> tuple[Frame, Header]:
    """The frame and header of a message made by :func:`encode_frame`.

    The frame's fields have the header's schemas (its characteristic output vector), in the header's order;
    ``meta`` holds ``station``, ``sensor``, ``seq``, ``stamp_ns``, ``T_world_sensor`` and ``acquired``.

    Raises
    ------
    PayloadTooLarge
        Before anything is parsed, if the payload is above ``max_payload``.
    AttachmentError
        If the header does not parse.
    InputError, SchemaError
        If the payload is not a PointCloud2, or its fields or point count disagree with the header.
    """
    if len(payload) > max_payload:
        raise PayloadTooLarge(len(payload), max_payload, where)
    header = decode_header(attachment, where=f"{where} attachment")
    return decode_payload(payload, header, max_payload=max_payload, where=where), header


def decode_payload(payload: bytes | memoryview, header: Header, *, max_payload: int = DEFAULT_MAX_PAYLOAD,
                   where: str = "message") -> Frame:
    """The frame of a message's payload, given its parsed header (see :func:`decode_frame`, which is
    :func:`decode_header` then this). The fields are views on ``payload`` where its layout allows: keep it alive
    and unchanged while the frame is in use (``bytes`` are immutable).

    Raises
    ------
    PayloadTooLarge, InputError, SchemaError
        As :func:`decode_frame`.
    """
    if len(payload) > max_payload:
        raise PayloadTooLarge(len(payload), max_payload, where)
    from mks.ros.pointcloud2 import deserialize_message, from_pointcloud2, points_view

    try:
        msg = deserialize_message(payload)
        pts = points_view(msg, source=f"{where} payload")
    except InputError as exc:
        raise InputError(f"{where} payload: {exc}") from None
    n = pts.size
    if n != header.points:
        raise SchemaError(f"{where}: the payload holds {n} points, the header says {header.points}")
    names = list(header.output)
    direct = pts.dtype.names is not None and set(pts.dtype.names) == set(names) and all(
        _same_storage(pts.dtype.fields[k][0], header.output[k]) for k in names)
    if direct:
        # The header's fields as views on the payload: nothing is copied, the frame checks the values once.
        fields = {k: pts[k].reshape((n,) + pts.dtype.fields[k][0].shape) for k in names}
    else:  # packed colour, other byte order or storage: the full reader unpacks it
        try:
            cloud = from_pointcloud2(msg, on_range="clip", source=f"{where} payload")
        except InputError as exc:
            raise InputError(f"{where} payload: {exc}") from None
        if set(cloud.names) != set(names):
            raise SchemaError(f"{where}: the payload's fields {cloud.names} are not the header's {names}")
        fields = {k: cloud[k] for k in names}
    meta = {"station": header.station, "sensor": header.sensor, "seq": header.seq, "stamp_ns": header.stamp_ns,
            "T_world_sensor": header.T_world_sensor, "acquired": header.acquired}
    try:
        # (the header's pose is checked already; an identity one need not be checked again)
        T = header.T_frame_sensor
        frame = Frame(fields, schema=header.output, shape=header.shape, frame_id=header.frame_id,
                      stamp=header.stamp_ns * 1e-9, T_frame_sensor=None if _is_identity(T) else T, meta=meta)
    except SchemaError as exc:
        raise SchemaError(f"{where}: the payload breaks the header's output vector: {exc}") from None
    return frame


@functools.lru_cache(maxsize=1024)
def _same_storage(dt: np.dtype, fs: FieldSchema) -> bool:
    """Whether a payload field (numpy dtype, maybe a sub-array) holds a header field as it is."""
    base, shape = (dt.subdtype if dt.subdtype is not None else (dt, ()))
    count = shape[0] if shape else 1
    return base.isnative and base.name == fs.dtype and count == fs.count and len(shape) <= 1


# ------------------------------------------------------------------------------------------------ requests
def encode_request(*, roi: tuple | None = None, resolution: float = 1.0) -> bytes:
    """The JSON body of an acquisition query: a box ``(lo, hi)`` in the sensor frame (or None) and a
    resolution (relative to the sensor's own, 1 = unchanged)."""
    body: dict = {"roi": None, "resolution": float(resolution)}
    if roi is not None:
        lo, hi = (np.asarray(v, dtype=np.float64).reshape(3) for v in roi)
        body["roi"] = {"min": lo.tolist(), "max": hi.tolist()}
    return json.dumps(body, allow_nan=False).encode()


def decode_request(raw: bytes | None, *, where: str = "request") -> tuple[tuple[np.ndarray, np.ndarray] | None,
                                                                            float]:
    """Parse an acquisition query's body into ``(roi, resolution)``; an empty body asks for the full frame.

    Raises
    ------
    AttachmentError
        If the body is not JSON, has unknown keys, or holds a box that is not finite with min <= max, or a
        resolution that is not > 0.
    """
    if raw is None or len(raw) == 0:
        return None, 1.0
    d = _json_object(raw, where, limit=f"the {MAX_HEADER}-byte limit")
    unknown = sorted(set(d) - {"roi", "resolution"})
    if unknown:
        raise AttachmentError(f"{where}: unknown key(s) {unknown}; allowed: ['resolution', 'roi']")
    res = d.get("resolution", 1.0)
    if isinstance(res, bool) or not isinstance(res, (int, float)) or not (math.isfinite(res) and res > 0):
        raise AttachmentError(f"{where}: 'resolution' must be a number > 0, got {res!r}")
    roi = d.get("roi")
    if roi is None:
        return None, float(res)
    if not isinstance(roi, dict) or set(roi) != {"min", "max"}:
        raise AttachmentError(f"{where}: 'roi' must be {{\"min\": [x, y, z], \"max\": [x, y, z]}} or null")
    try:
        lo, hi = (np.asarray(roi[k], dtype=np.float64) for k in ("min", "max"))
    except (TypeError, ValueError):
        raise AttachmentError(f"{where}: 'roi' corners must be lists of 3 numbers") from None
    if lo.shape != (3,) or hi.shape != (3,) or not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        raise AttachmentError(f"{where}: 'roi' corners must be 3 finite numbers each")
    if np.any(lo > hi):
        raise AttachmentError(f"{where}: 'roi' min {lo.tolist()} is above max {hi.tolist()}")
    return (lo, hi), float(res)


def _json_object(raw, where: str, *, limit: str) -> dict:
    """``raw`` (at most MAX_HEADER bytes) parsed as a JSON object, or an AttachmentError naming ``where``."""
    if len(raw) > MAX_HEADER:
        raise AttachmentError(f"{where}: {len(raw)} bytes, above {limit}")
    try:
        d = json.loads(bytes(raw))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise AttachmentError(f"{where}: not JSON: {exc}") from None
    if not isinstance(d, dict):
        raise AttachmentError(f"{where}: expected a JSON object, got {type(d).__name__}")
    return d
