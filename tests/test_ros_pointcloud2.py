"""PointCloud2 <-> Frame. Oracles: values unpacked point by point with :mod:`struct` from the message bytes,
rosbags' own CDR serialization and deserialization, and the PCL packing convention for rgb."""
from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mks.errors import InputError
from mks.frame import Frame
from mks.ros.pointcloud2 import (
    DATATYPES, FLOAT32, MSGTYPE, UINT8, UINT32, deserialize_pointcloud2, from_pointcloud2, serialize_pointcloud2,
    to_pointcloud2,
)
from mks.ros.typestore import make_header, msg_type, typestore

_STRUCT = {1: "b", 2: "B", 3: "h", 4: "H", 5: "i", 6: "I", 7: "f", 8: "d"}
NAMES = ["x", "y", "z", "intensity", "t", "ring", "a", "b", "c", "d"]


def _cloud(fields, *, h, w, point_step, row_step, big, data, dense=True, stamp_ns=1_700_000_000_123_456_789):
    pf = msg_type("sensor_msgs/msg/PointField")
    return msg_type(MSGTYPE)(
        header=make_header(stamp_ns, "lidar"), height=h, width=w,
        fields=[pf(name=n, offset=o, datatype=d, count=c) for n, o, d, c in fields],
        is_bigendian=big, point_step=point_step, row_step=row_step,
        data=np.frombuffer(bytes(data), dtype=np.uint8), is_dense=dense)


@st.composite
def layouts(draw):
    k = draw(st.integers(1, 5))
    names = draw(st.permutations(NAMES))[:k]
    fields, offset = [], 0
    for name in names:
        dt = draw(st.integers(1, 8))
        count = draw(st.integers(1, 3))
        offset += draw(st.integers(0, 3))  # a gap before the field
        fields.append((name, offset, dt, count))
        offset += np.dtype(DATATYPES[dt]).itemsize * count
    point_step = offset + draw(st.integers(0, 5))  # padding after the last field
    h = draw(st.integers(1, 3))
    w = draw(st.integers(0, 4))
    row_step = w * point_step + draw(st.sampled_from([0, 0, 3]))
    big = draw(st.booleans())
    data = draw(st.binary(min_size=h * row_step, max_size=h * row_step))
    return fields, h, w, point_step, row_step, big, data


def _oracle(fields, h, w, point_step, row_step, big, data):
    """Each field's values, unpacked with struct point by point."""
    out = {}
    order = ">" if big else "<"
    for name, off, dt, count in fields:
        vals = []
        for r in range(h):
            for c in range(w):
                base = r * row_step + c * point_step + off
                vals.append(struct.unpack_from(order + _STRUCT[dt] * count, data, base))
        arr = np.array(vals, dtype=np.dtype(DATATYPES[dt])).reshape(h * w, count)
        out[name] = arr[:, 0] if count == 1 else arr
    return out


@given(layouts())
@settings(max_examples=80)
def test_values_match_struct_unpacking_and_bytes_round_trip(layout):
    fields, h, w, point_step, row_step, big, data = layout
    msg = _cloud(fields, h=h, w=w, point_step=point_step, row_step=row_step, big=big, data=data)
    frame = from_pointcloud2(msg)
    assert frame.n == h * w
    assert frame.shape == ((h, w) if h > 1 else None)
    expect = _oracle(fields, h, w, point_step, row_step, big, data)
    for name, _, dt, count in fields:
        assert frame.schema[name].np_dtype == np.dtype(DATATYPES[dt])
        assert frame.schema[name].count == count
        # Compare bit patterns: random bytes make NaNs, which compare unequal as numbers.
        assert frame[name].tobytes() == np.ascontiguousarray(expect[name]).tobytes()
    back = to_pointcloud2(frame)
    assert bytes(back.data) == bytes(data)
    assert (back.height, back.width, back.point_step, back.row_step, bool(back.is_bigendian)) == \
        (h, w, point_step, row_step, big)
    assert [(f.name, f.offset, f.datatype, f.count) for f in back.fields] == list(fields)


@given(layouts())
@settings(max_examples=40)
def test_layout_alone_rewrites_every_field_byte(layout):
    """Without the original buffer, the field bytes are written from the frame's values (padding is zero)."""
    fields, h, w, point_step, row_step, big, data = layout
    frame = from_pointcloud2(_cloud(fields, h=h, w=w, point_step=point_step, row_step=row_step, big=big,
                                    data=data))
    meta = {k: v for k, v in frame.meta.items() if k != "pointcloud2_data"}
    back = to_pointcloud2(frame.with_meta(meta=meta))
    mask = np.zeros(h * row_step, dtype=bool)
    for _, off, dt, count in fields:
        size = np.dtype(DATATYPES[dt]).itemsize * count
        for r in range(h):
            for c in range(w):
                base = r * row_step + c * point_step + off
                mask[base:base + size] = True
    got = np.asarray(back.data)
    orig = np.frombuffer(data, dtype=np.uint8)
    assert np.array_equal(got[mask], orig[mask])
    assert not got[~mask].any()


@given(layouts(), st.data())
@settings(max_examples=40)
def test_selection_keeps_each_rows_bytes(layout, data_st):
    fields, h, w, point_step, row_step, big, data = layout
    frame = from_pointcloud2(_cloud(fields, h=h, w=w, point_step=point_step, row_step=row_step, big=big,
                                    data=data))
    keep = np.array(data_st.draw(st.lists(st.booleans(), min_size=frame.n, max_size=frame.n)), dtype=bool)
    sel = frame.select(keep)
    back = to_pointcloud2(sel)
    assert (back.height, back.width) == (1, int(keep.sum()))
    orig = np.frombuffer(data, dtype=np.uint8)
    rows = [orig[(i // w) * row_step + (i % w) * point_step:][:point_step] for i in np.flatnonzero(keep)]
    if h == 1 and keep.all():
        assert bytes(back.data) == bytes(data)  # all of a one-row cloud: the message itself, row padding too
    else:
        assert bytes(back.data) == b"".join(r.tobytes() for r in rows)


@given(st.integers(0, 50), st.booleans(), st.integers(0, 2**32 - 1))
def test_frame_to_message_to_frame(n, organized, seed):
    rng = np.random.default_rng(seed)
    fields = {
        "x": rng.normal(size=n).astype(np.float32), "y": rng.normal(size=n).astype(np.float32),
        "z": rng.normal(size=n), "segment": rng.integers(-1, 5, size=n).astype(np.int32),
        "hist": rng.integers(0, 255, size=(n, 4)).astype(np.uint8),
        "rgb": rng.integers(0, 256, size=(n, 3)).astype(np.uint8),
        "t": rng.integers(-(2**31), 2**31, size=n),  # int64 that fits int32
    }
    shape = (2, n // 2) if organized and n % 2 == 0 and n else None
    frame = Frame(fields, shape=shape, frame_id="base_link", stamp=12.5)
    raw = serialize_pointcloud2(frame)
    msg = typestore().deserialize_cdr(raw, MSGTYPE)  # rosbags' own decoder
    assert msg.header.frame_id == "base_link"
    assert msg.header.stamp.sec == 12 and msg.header.stamp.nanosec == 500_000_000
    assert (msg.height, msg.width) == ((2, n // 2) if shape else (1, n))
    rgb_field = [f for f in msg.fields if f.name == "rgb"][0]
    assert rgb_field.datatype == FLOAT32 and rgb_field.count == 1
    back = deserialize_pointcloud2(raw)
    assert back.shape == shape
    for name in ("x", "y", "z", "segment", "hist", "rgb"):
        assert np.array_equal(back[name], fields[name]), name
    assert back.schema["z"].dtype == "float64"
    assert np.array_equal(back["t"], fields["t"]) and back.schema["t"].dtype == "int32"
    # and back again: the same bytes
    assert serialize_pointcloud2(back) == raw


def test_pcl_packed_rgb_and_rgba():
    # PCL packs colour as (a << 24) | (r << 16) | (g << 8) | b in a 4-byte field, little-endian bytes b g r a.
    pts = [(1.0, 10, 20, 30, 255), (2.0, 200, 0, 7, 128)]
    data = b"".join(struct.pack("<f", x) + bytes([b, g, r, a]) for x, r, g, b, a in pts)
    msg = _cloud([("x", 0, FLOAT32, 1), ("rgb", 4, FLOAT32, 1)], h=1, w=2, point_step=8, row_step=16, big=False,
                 data=data)
    frame = from_pointcloud2(msg)
    assert frame["rgb"].tolist() == [[10, 20, 30], [200, 0, 7]]
    assert "alpha" not in frame
    assert bytes(to_pointcloud2(frame).data) == data  # the byte above r g b survives
    msg = _cloud([("x", 0, FLOAT32, 1), ("rgba", 4, UINT32, 1)], h=1, w=2, point_step=8, row_step=16, big=False,
                 data=data)
    frame = from_pointcloud2(msg)
    assert frame["alpha"].tolist() == [255, 128]
    changed = frame.with_fields(alpha=np.array([1, 2], dtype=np.uint8))
    out = np.asarray(to_pointcloud2(changed).data)
    assert out[7] == 1 and out[15] == 2
    big = b"".join(struct.pack(">f", x) + bytes([a, r, g, b]) for x, r, g, b, a in pts)
    frame = from_pointcloud2(_cloud([("x", 0, FLOAT32, 1), ("rgb", 4, FLOAT32, 1)], h=1, w=2, point_step=8,
                                    row_step=16, big=True, data=big))
    assert frame["rgb"].tolist() == [[10, 20, 30], [200, 0, 7]]
    assert bytes(to_pointcloud2(frame).data) == big


def test_organized_not_dense_keeps_nan_and_shape():
    xyz = np.arange(2 * 3 * 3, dtype=np.float32).reshape(6, 3)
    xyz[4] = np.nan
    msg = _cloud([("x", 0, FLOAT32, 1), ("y", 4, FLOAT32, 1), ("z", 8, FLOAT32, 1)], h=2, w=3, point_step=16,
                 row_step=48, big=False, dense=False,
                 data=np.hstack([xyz, np.zeros((6, 1), np.float32)]).tobytes())
    frame = from_pointcloud2(msg)
    assert frame.shape == (2, 3)
    assert np.isnan(frame.xyz[4]).all() and np.array_equal(frame.xyz[:4], xyz[:4])
    back = to_pointcloud2(frame)
    assert back.is_dense is False and (back.height, back.width) == (2, 3)
    assert to_pointcloud2(frame.finite()).is_dense is True


def test_empty_cloud_is_an_empty_frame():
    msg = _cloud([("x", 0, FLOAT32, 1), ("y", 4, FLOAT32, 1), ("z", 8, FLOAT32, 1)], h=1, w=0, point_step=16,
                 row_step=0, big=False, data=b"")
    frame = from_pointcloud2(msg)
    assert frame.n == 0 and frame.names == ["x", "y", "z"] and frame.schema["x"].dtype == "float32"
    raw = serialize_pointcloud2(frame)
    assert deserialize_pointcloud2(raw).n == 0


@pytest.mark.parametrize("fields, step, data, words", [
    ([("x", 0, 9, 1)], 4, b"\0" * 4, "unknown PointField datatype 9"),
    ([("x", 2, FLOAT32, 1)], 4, b"\0" * 4, "does not fit point_step"),
    ([("x", 0, FLOAT32, 1)], 4, b"\0" * 3, "data holds 3 bytes"),
    ([("x", 0, FLOAT32, 1), ("x", 0, UINT8, 1)], 4, b"\0" * 4, "appears twice"),
])
def test_malformed_messages_name_the_problem(fields, step, data, words):
    msg = _cloud(fields, h=1, w=1, point_step=step, row_step=step, big=False, data=data)
    with pytest.raises(InputError, match=words):
        from_pointcloud2(msg, source="bag.bag /points #3")


def test_int64_beyond_int32_is_refused():
    frame = Frame({"x": np.zeros(2, np.float32), "id": np.array([0, 2**40])})
    with pytest.raises(Exception, match="64-bit"):
        to_pointcloud2(frame)


def test_real_luminar_cloud_is_a_view_and_round_trips(shared_data):
    from rosbags.highlevel import AnyReader

    path = Path(shared_data) / "bags" / "luminar" / "test.bag"
    with AnyReader([path]) as reader:
        conn = [c for c in reader.connections if c.topic == "/luminar_pointcloud"]
        for i, (c, t, raw) in enumerate(reader.messages(connections=conn)):
            msg = reader.deserialize(raw, c.msgtype)
            frame = from_pointcloud2(msg)
            assert frame.n == msg.width * msg.height and 35_000 < frame.n < 37_000
            assert frame.names == ["x", "y", "z", "intensity", "time_sec", "time_nsec", "laser_id"]
            assert frame.schema["laser_id"].dtype == "uint16"
            assert np.shares_memory(frame["x"], msg.data)  # a view, not a copy
            buf = np.asarray(msg.data)
            x = buf.reshape(-1, 32)[:, 0:4].copy().view("<f4")[:, 0]
            lid = buf.reshape(-1, 32)[:, 28:30].copy().view("<u2")[:, 0]
            assert np.array_equal(frame["x"], x) and np.array_equal(frame["laser_id"], lid)
            assert frame.frame_id == "luminar_lidar"
            assert frame.meta["stamp_ns"] == msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            back = to_pointcloud2(frame)
            assert bytes(back.data) == bytes(msg.data)
            assert (back.point_step, back.row_step, back.is_dense) == (msg.point_step, msg.row_step, msg.is_dense)
            # rosbags' serialization of our message equals its serialization of the original (as ROS 2)
            assert bytes(typestore().serialize_cdr(back, MSGTYPE)) == bytes(
                typestore().serialize_cdr(_as_ros2(msg), MSGTYPE))
            if i == 1:
                break


def _as_ros2(msg):
    pf = msg_type("sensor_msgs/msg/PointField")
    return msg_type(MSGTYPE)(
        header=make_header(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec, msg.header.frame_id),
        height=msg.height, width=msg.width,
        fields=[pf(name=f.name, offset=f.offset, datatype=f.datatype, count=f.count) for f in msg.fields],
        is_bigendian=msg.is_bigendian, point_step=msg.point_step, row_step=msg.row_step, data=msg.data,
        is_dense=msg.is_dense)
