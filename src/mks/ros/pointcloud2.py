"""``sensor_msgs/PointCloud2`` to and from :class:`~mks.frame.Frame`.

A cloud's fields become frame fields of the same name, dtype (PointField ``INT8`` ... ``FLOAT64``) and count, as
strided views on the message buffer where the layout allows (native byte order, no row padding): no copy. An
organized cloud (``height > 1``) keeps its shape; points without a return stay NaN. A PCL-packed ``rgb`` or
``rgba`` field becomes the frame's ``rgb`` (uint8 x 3) and, for ``rgba``, ``alpha``.

``frame.meta["pointcloud2"]`` keeps the message layout (field offsets, datatypes, point and row step, byte order)
and ``frame.meta["pointcloud2_data"]`` the message buffer, so that :func:`to_pointcloud2` writes the same bytes
back, padding included, also for a selection of the points (through ``frame.source_index``).
"""
from __future__ import annotations

import functools

import numpy as np

from mks.errors import InputError, SchemaError
from mks.frame import Frame
from mks.schema import STANDARD_FIELDS, FieldSchema

__all__ = ["INT8", "UINT8", "INT16", "UINT16", "INT32", "UINT32", "FLOAT32", "FLOAT64", "DATATYPES",
           "MSGTYPE", "from_pointcloud2", "points_view", "to_pointcloud2", "serialize_pointcloud2",
           "deserialize_pointcloud2", "deserialize_message", "layout_of"]

INT8, UINT8, INT16, UINT16, INT32, UINT32, FLOAT32, FLOAT64 = range(1, 9)
#: PointField datatype -> numpy type code (without byte order).
DATATYPES = {INT8: "i1", UINT8: "u1", INT16: "i2", UINT16: "u2", INT32: "i4", UINT32: "u4", FLOAT32: "f4",
             FLOAT64: "f8"}
_DATATYPE_OF = {np.dtype(code).name: dt for dt, code in DATATYPES.items()}
MSGTYPE = "sensor_msgs/msg/PointCloud2"
_PACKED = ("rgb", "rgba")
# Names PCL gives to padding "fields"; they are kept in the layout but not made frame fields.
_PADDING_NAMES = ("_", "")


def layout_of(msg) -> dict:
    """The layout of a PointCloud2 message as a JSON-able dict (what ``frame.meta["pointcloud2"]`` holds)."""
    return {
        "height": int(msg.height), "width": int(msg.width), "point_step": int(msg.point_step),
        "row_step": int(msg.row_step), "is_bigendian": bool(msg.is_bigendian), "is_dense": bool(msg.is_dense),
        "fields": [{"name": str(f.name), "offset": int(f.offset), "datatype": int(f.datatype),
                    "count": int(f.count)} for f in msg.fields],
    }


def _struct_dtype(fields: list[dict], point_step: int, bigendian: bool, *, source: str) -> np.dtype:
    key = tuple((f["name"], f["offset"], f["datatype"], f["count"]) for f in fields)
    try:
        return _cached_dtype(key, point_step, bigendian)
    except InputError as exc:
        raise InputError(f"{source}: {exc}") from None


@functools.lru_cache(maxsize=256)
def _cached_dtype(key: tuple, point_step: int, bigendian: bool) -> np.dtype:
    # Clouds of one topic share a layout: build its dtype once.
    return _build_dtype([{"name": n, "offset": o, "datatype": d, "count": c} for n, o, d, c in key], point_step,
                        bigendian, source="PointCloud2")


def _build_dtype(fields: list[dict], point_step: int, bigendian: bool, *, source: str) -> np.dtype:
    order = ">" if bigendian else "<"
    names, formats, offsets = [], [], []
    for f in fields:
        if f["count"] == 0 or f["name"] in _PADDING_NAMES:
            continue
        code = DATATYPES.get(f["datatype"])
        if code is None:
            raise InputError(f"field {f['name']!r} has unknown PointField datatype {f['datatype']} "
                             f"(known: 1 INT8 ... 8 FLOAT64)")
        if f["name"] in names:
            raise InputError(f"field {f['name']!r} appears twice")
        size = np.dtype(code).itemsize * f["count"]
        if f["offset"] < 0 or f["offset"] + size > point_step:
            raise InputError(f"field {f['name']!r} (offset {f['offset']}, {size} bytes) does not fit "
                             f"point_step {point_step}")
        names.append(f["name"])
        dt = np.dtype(order + code)
        formats.append(dt if f["count"] == 1 else (dt, (f["count"],)))
        offsets.append(f["offset"])
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": max(point_step, 1)})


def _buffer(data) -> np.ndarray:
    arr = data if isinstance(data, np.ndarray) else np.frombuffer(memoryview(data), dtype=np.uint8)
    if arr.dtype != np.uint8 or arr.ndim != 1:
        arr = arr.reshape(-1).view(np.uint8)
    return arr


def _points_view(buf: np.ndarray, sdt: np.dtype, h: int, w: int, point_step: int, row_step: int) -> np.ndarray:
    """The points as a structured array of shape (h, w): a view on ``buf``."""
    if h * w == 0:
        return np.zeros((h, w), dtype=sdt)
    if row_step == w * point_step:
        return buf[: h * row_step].view(sdt).reshape(h, w)
    return np.ndarray((h, w), dtype=sdt, buffer=buf, offset=0, strides=(row_step, point_step))


def _field_bytes(buf: np.ndarray, offset: int, h: int, w: int, step: int, row_step: int) -> np.ndarray:
    """The 4 bytes of one field of every point, shape (h * w, 4), uint8 (a view without row padding)."""
    if h * w == 0:
        return np.zeros((0, 4), dtype=np.uint8)
    if row_step == w * step:
        return np.ndarray((h * w, 4), dtype=np.uint8, buffer=buf, offset=offset, strides=(step, 1))
    grid = np.ndarray((h, w, 4), dtype=np.uint8, buffer=buf, offset=offset, strides=(row_step, step, 1))
    return grid.reshape(h * w, 4)


@functools.lru_cache(maxsize=1024)
def _schema_for(name: str, dtype: np.dtype, count: int) -> FieldSchema:
    std = STANDARD_FIELDS.get(name)
    if std is not None and std.count == count:
        if std.dtype == dtype.name:
            return std
        # Same meaning, other storage: keep the unit but not a range made for the standard dtype.
        return FieldSchema(name, dtype.name, count=count, unit=std.unit)
    return FieldSchema(name, dtype.name, count=count)


def from_pointcloud2(msg, *, unpack_rgb: bool = True, on_range: str = "error", source: str = "PointCloud2") -> Frame:
    """A frame from a ``sensor_msgs/PointCloud2`` message (a rosbags message object, ROS 1 or ROS 2).

    Parameters
    ----------
    msg : PointCloud2
        The message; its ``data`` may be a numpy uint8 array (as rosbags deserializes it) or bytes.
    unpack_rgb : bool
        Turn a PCL-packed ``rgb``/``rgba`` field (FLOAT32 or UINT32, count 1) into ``rgb`` (uint8, (N, 3)) and,
        for ``rgba``, ``alpha`` (uint8). Otherwise it stays the packed field.
    on_range : {"error", "clip"}
        What to do with values outside a standard field's valid range (normals outside [-1, 1], ...).
    source : str
        Where the message comes from, for error messages (a bag path and topic).

    Returns
    -------
    Frame
        N = height * width rows; organized ``(height, width)`` when ``height > 1``. ``frame_id`` and ``stamp``
        (seconds) come from the header; ``meta`` holds ``stamp_ns``, ``pointcloud2`` (the layout) and
        ``pointcloud2_data`` (the message buffer, not a copy).

    Raises
    ------
    InputError
        On an unknown datatype, a field that does not fit ``point_step``, rows that do not fit ``row_step``, or a
        buffer shorter than ``height * row_step``.
    """
    layout = layout_of(msg)
    h, w, step, row_step = layout["height"], layout["width"], layout["point_step"], layout["row_step"]
    n = h * w
    pts, buf = _checked_view(msg, layout, source)
    sdt = pts.dtype
    fields: dict[str, np.ndarray] = {}
    schema: list[FieldSchema] = []
    for name in sdt.names:
        arr = pts[name].reshape((n,) + sdt.fields[name][0].shape)
        base = sdt.fields[name][0].base
        if unpack_rgb and name in _PACKED and base.itemsize == 4 and arr.ndim == 1 and base.kind in "fiu":
            if "rgb" in fields:
                raise InputError(f"{source}: both a packed {name!r} and another rgb field")
            # The 4 bytes of (a << 24 | r << 16 | g << 8 | b): b g r a in little-endian order, a r g b in big.
            quad = _field_bytes(buf, sdt.fields[name][1], h, w, step, row_step)
            big = layout["is_bigendian"]
            fields["rgb"] = quad[:, 1:4] if big else quad[:, 2::-1]  # views when the layout allows
            schema.append(STANDARD_FIELDS["rgb"])
            layout["rgb_field"] = name
            if name == "rgba":
                fields["alpha"] = quad[:, 0] if big else quad[:, 3]
                schema.append(STANDARD_FIELDS["alpha"])
            continue
        fields[name] = arr
        schema.append(_schema_for(name, base.newbyteorder("="), arr.shape[1] if arr.ndim == 2 else 1))
    header = msg.header
    stamp_ns = int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)
    meta = {"format": "pointcloud2", "stamp_ns": stamp_ns, "pointcloud2": layout, "pointcloud2_data": buf}
    try:
        return Frame(fields, schema=schema, shape=(h, w) if h > 1 else None, frame_id=str(header.frame_id),
                     stamp=stamp_ns * 1e-9, meta=meta, on_range=on_range)
    except SchemaError as exc:
        raise SchemaError(f"{source}: {exc}") from None


def _checked_view(msg, layout: dict, source: str) -> tuple[np.ndarray, np.ndarray]:
    h, w, step, row_step = layout["height"], layout["width"], layout["point_step"], layout["row_step"]
    n = h * w
    sdt = _struct_dtype(layout["fields"], step, layout["is_bigendian"], source=source)
    buf = _buffer(msg.data)
    if n:
        if step <= 0:
            raise InputError(f"{source}: point_step is {step} for {n} points")
        if row_step < w * step:
            raise InputError(f"{source}: row_step {row_step} is less than width {w} x point_step {step}")
        need = (h - 1) * row_step + w * step
        if buf.size < need:
            raise InputError(f"{source}: data holds {buf.size} bytes, expected {h} x row_step {row_step} = "
                             f"{h * row_step}")
    return _points_view(buf, sdt, h, w, step, row_step), buf


def points_view(msg, *, source: str = "PointCloud2") -> np.ndarray:
    """The points of a PointCloud2 message as a structured array of shape ``(height, width)``: a view on its
    ``data`` (no copy), one named field per PointField (padding fields left out), in the message's byte order.

    Raises
    ------
    InputError
        As :func:`from_pointcloud2`, for a layout the data does not hold.
    """
    return _checked_view(msg, layout_of(msg), source)[0]


# ------------------------------------------------------------------------------------------------ writing
def _datatype_for(name: str, arr: np.ndarray) -> tuple[int, np.ndarray]:
    """The PointField datatype for a field's values, and the values in a dtype that has one."""
    dt = arr.dtype
    if dt.name in _DATATYPE_OF:
        return _DATATYPE_OF[dt.name], arr
    if dt.kind == "b":
        return UINT8, arr.astype(np.uint8)
    if dt.kind == "f":
        return FLOAT32, arr.astype(np.float32)
    if dt.kind in "iu":
        # PointCloud2 has no 64-bit integers: narrow when the values fit, else say so.
        target = np.dtype(np.int32 if dt.kind == "i" else np.uint32)
        info = np.iinfo(target)
        if arr.size == 0 or (arr.min() >= info.min and arr.max() <= info.max):
            return _DATATYPE_OF[target.name], arr.astype(target)
        raise SchemaError(f"field {name!r} ({dt}) holds values beyond {target}, and PointCloud2 has no "
                          f"64-bit integer type")
    raise SchemaError(f"field {name!r} has dtype {dt}, which PointCloud2 cannot hold")


def _align(offset: int, size: int) -> int:
    return -(-offset // size) * size


def _fields_to_write(frame: Frame, rgb_field: str) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}
    packed = "rgb" in frame and frame.schema["rgb"].count == 3 and frame.schema["rgb"].np_dtype == np.uint8
    for name in frame.names:
        if packed and name == "rgb":
            out[rgb_field] = None  # placeholder: packed below
        elif packed and name == "alpha" and rgb_field == "rgba":
            continue
        else:
            out[name] = frame[name]
    return out


def _packed_rgb(frame: Frame, name: str, old: np.ndarray | None) -> np.ndarray:
    rgb = frame["rgb"].astype(np.uint32)
    v = (rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2]
    if name == "rgba" and "alpha" in frame:
        v |= frame["alpha"].astype(np.uint32) << 24
    elif old is not None:
        v |= old & np.uint32(0xFF000000)  # keep the byte PCL leaves above r g b
    return v


def to_pointcloud2(frame: Frame, *, stamp_ns: int | None = None, frame_id: str | None = None,
                   is_bigendian: bool | None = None):
    """A ``sensor_msgs/msg/PointCloud2`` (rosbags message object, ROS 2 Humble) from a frame.

    Parameters
    ----------
    frame : Frame
        Every field is written. ``rgb`` (uint8, (N, 3)) is packed PCL-style into one FLOAT32 ``rgb`` field (or
        UINT32 ``rgba`` with ``alpha``, when the frame came from such a cloud or has ``alpha``).
    stamp_ns : int, optional
        Header stamp in nanoseconds; default ``frame.meta["stamp_ns"]`` when it agrees with ``frame.stamp``,
        else ``frame.stamp`` in nanoseconds.
    frame_id : str, optional
        Header frame; default ``frame.frame_id``.
    is_bigendian : bool, optional
        Byte order of the data; default the original message's, else little-endian.

    Returns
    -------
    PointCloud2
        ``height x width`` is the frame's organized shape, else ``1 x N``. A frame made by
        :func:`from_pointcloud2` (or a selection of its rows) keeps the original layout and padding bytes, so
        that an unchanged frame gives the original message byte for byte; new fields are appended.
    """
    old = frame.meta.get("pointcloud2")
    old = old if isinstance(old, dict) and "fields" in old else None
    rgb_field = (old or {}).get("rgb_field") or ("rgba" if "alpha" in frame else "rgb")
    values = _fields_to_write(frame, rgb_field)
    old_fields = {f["name"]: f for f in (old or {}).get("fields", [])}
    usable = old is not None and all(
        name in values for name, f in old_fields.items() if f["count"] and f["name"] not in _PADDING_NAMES)
    if usable and is_bigendian is not None and is_bigendian != old["is_bigendian"]:
        usable = False
    h, w = frame.shape if frame.shape is not None else (1, frame.n)
    n = h * w
    bigendian = bool(old["is_bigendian"]) if usable else bool(is_bigendian)
    layout: list[dict] = [dict(f) for f in old["fields"]] if usable else []
    step = int(old["point_step"]) if usable else 0
    placed = {f["name"] for f in layout}
    encoded: dict[str, np.ndarray] = {}
    for name, arr in values.items():
        if name == rgb_field and arr is None:
            datatype = old_fields[name]["datatype"] if name in old_fields else (UINT32 if name == "rgba" else FLOAT32)
            count = 1
        else:
            datatype, arr = _datatype_for(name, arr)
            count = 1 if arr.ndim == 1 else arr.shape[1]
            encoded[name] = arr
        if name in placed:
            f = old_fields[name]
            if f["count"] != count or (name != rgb_field and f["datatype"] != datatype
                                       and not _fits(arr, f["datatype"])):
                usable = False
                break
            continue
        size = np.dtype(DATATYPES[datatype]).itemsize
        offset = _align(step, size)
        layout.append({"name": name, "offset": offset, "datatype": datatype, "count": count})
        step = offset + size * count
        placed.add(name)
    if not usable and old is not None:
        # The frame no longer matches the message it came from: write a fresh layout.
        clean = frame.with_meta(meta={k: v for k, v in frame.meta.items()
                                      if k not in ("pointcloud2", "pointcloud2_data")})
        return to_pointcloud2(clean, stamp_ns=_stamp_ns(frame, stamp_ns), frame_id=frame_id,
                              is_bigendian=is_bigendian)
    if not old:
        align = max([np.dtype(DATATYPES[f["datatype"]]).itemsize for f in layout] + [1])
        step = _align(step, min(align, 4)) if layout else 0
    same_shape = usable and (old["height"], old["width"]) == (h, w) and step == old["point_step"]
    row_step = int(old["row_step"]) if same_shape else w * step
    data = np.zeros(h * row_step, dtype=np.uint8)
    if usable:
        _copy_old_bytes(frame, old, data, h, w, step, row_step)
    sdt = _struct_dtype(layout, step, bigendian, source="to_pointcloud2")
    # Write through the (h, w) view: reshaping a view with row padding would copy.
    pts = _points_view(data, sdt, h, w, step, row_step) if n else None
    if pts is not None:
        for f in layout:
            name = f["name"]
            if name not in values:
                continue
            target = pts[name]
            if name == rgb_field and values[name] is None:
                u = _u32(target)
                u[...] = _packed_rgb(frame, name, u.astype(np.uint32).reshape(n) if usable else None).reshape(h, w)
            else:
                arr = encoded[name]
                if arr.dtype != target.dtype.newbyteorder("="):
                    arr = FieldSchema(name, target.dtype.newbyteorder("=").name,
                                      count=f["count"]).check(arr, source="to_pointcloud2")
                target[...] = arr.reshape(target.shape)
    finite = all(bool(np.isfinite(frame[c]).all()) for c in ("x", "y", "z")
                 if c in frame and frame.schema[c].is_float)
    # Keep a recorded is_dense=false on the same cloud (false is always legal), so that it round-trips.
    is_dense = finite and not (same_shape and old.get("is_dense") is False)
    point_field = _msg("sensor_msgs/msg/PointField")
    fields = [point_field(name=f["name"], offset=f["offset"], datatype=f["datatype"], count=f["count"])
              for f in layout]
    from mks.ros.typestore import make_header

    return _msg(MSGTYPE)(
        header=make_header(_stamp_ns(frame, stamp_ns), frame.frame_id if frame_id is None else frame_id),
        height=h, width=w, fields=fields, is_bigendian=bigendian, point_step=step, row_step=row_step,
        data=data, is_dense=is_dense)


def _fits(arr: np.ndarray, datatype: int) -> bool:
    try:
        FieldSchema("v", np.dtype(DATATYPES[datatype]).name, count=1 if arr.ndim == 1 else arr.shape[1]).check(arr)
    except SchemaError:
        return False
    return True


def _copy_old_bytes(frame: Frame, old: dict, data: np.ndarray, h: int, w: int, step: int, row_step: int) -> None:
    """Fill ``data`` with the original message's bytes of each row (so padding survives)."""
    buf = frame.meta.get("pointcloud2_data")
    if not isinstance(buf, np.ndarray) or buf.dtype != np.uint8 or buf.ndim != 1:
        return
    h0, w0, step0, row0 = old["height"], old["width"], old["point_step"], old["row_step"]
    n0 = h0 * w0
    src = frame.source_index
    if (h, w, step, row_step) == (h0, w0, step0, row0) and np.array_equal(src, np.arange(n0)):
        if buf.size >= data.size:
            data[:] = buf[: data.size]
        return
    if n0 == 0 or buf.size < (h0 - 1) * row0 + w0 * step0:
        return
    if src.size == 0 or src.min() < 0 or src.max() >= n0:
        return
    starts = (src // w0) * row0 + (src % w0) * step0
    k = min(step, step0)
    rows = buf[starts[:, None] + np.arange(k)]
    dst = np.ndarray((h, w, step), dtype=np.uint8, buffer=data, strides=(row_step, step, 1))
    dst[..., :k] = rows.reshape(h, w, k)


def _u32(view: np.ndarray) -> np.ndarray:
    """A 4-byte field viewed as uint32 in the message's byte order."""
    order = view.dtype.byteorder
    return view.view((order if order in "<>" else "=") + "u4")


def _stamp_ns(frame: Frame, stamp_ns: int | None) -> int:
    if stamp_ns is not None:
        return int(stamp_ns)
    kept = frame.meta.get("stamp_ns")
    if isinstance(kept, (int, np.integer)) and abs(int(kept) * 1e-9 - frame.stamp) < 1e-6:
        return int(kept)
    return int(round(frame.stamp * 1e9))


def _msg(name: str):
    from mks.ros.typestore import msg_type

    return msg_type(name)


def serialize_pointcloud2(frame: Frame, *, stamp_ns: int | None = None, frame_id: str | None = None,
                          little_endian: bool = True) -> bytes:
    """A frame as the ROS 2 CDR bytes of a ``sensor_msgs/msg/PointCloud2`` (see :func:`to_pointcloud2`)."""
    from mks.ros.typestore import typestore

    msg = to_pointcloud2(frame, stamp_ns=stamp_ns, frame_id=frame_id)
    return bytes(typestore().serialize_cdr(msg, MSGTYPE, little_endian=little_endian))


def deserialize_pointcloud2(raw: bytes | memoryview, **kwargs) -> Frame:
    """A frame from the ROS 2 CDR bytes of a ``sensor_msgs/msg/PointCloud2``; ``kwargs`` go to
    :func:`from_pointcloud2`. The frame's fields are views on ``raw`` where the layout allows."""
    return from_pointcloud2(deserialize_message(raw), **kwargs)


def deserialize_message(raw: bytes | memoryview):
    """The rosbags ``PointCloud2`` message of ROS 2 CDR bytes; its ``data`` is a view on ``raw`` (rosbags slices
    what it is given, and slicing a memoryview copies nothing).

    Raises
    ------
    InputError
        If the bytes are not a CDR PointCloud2.
    """
    from mks.ros.typestore import typestore

    view = raw if isinstance(raw, memoryview) else memoryview(raw)
    try:
        return typestore().deserialize_cdr(view, MSGTYPE)
    except Exception as exc:  # rosbags raises SerdeError, struct.error, ...
        raise InputError(f"not a CDR PointCloud2 message: {exc}") from None
