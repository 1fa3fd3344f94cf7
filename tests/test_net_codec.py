"""The wire format of stations (payload + JSON header), acquisition requests and the session defaults.

Oracles: rosbags' own CDR deserialization of the payload, read field by field through the PointField offsets
(independent of mks.ros.pointcloud2's reader); exact equality of arrays, schemas and poses; Zenoh's own view of
the configs it is given.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import example, given
from hypothesis import strategies as st

from mks.errors import ConfigError, SchemaError
from mks.frame import Frame
from mks.net import (
    AttachmentError,
    PayloadTooLarge,
    SessionSettings,
    decode_frame,
    decode_header,
    decode_request,
    encode_frame,
    encode_request,
    frame_key,
    make_config,
    split_key,
)
from mks.net.session import DEFAULT_STATION_LISTEN, listen_endpoints
from mks.schema import FieldSchema

T_WS = np.array([[0.0, -1.0, 0.0, 1.25], [1.0, 0.0, 0.0, -0.5], [0.0, 0.0, 1.0, 1.75], [0, 0, 0, 1]])


def _frame(n=50, *, organized=None, seed=0):
    rng = np.random.default_rng(seed)
    xyz = rng.uniform(-3, 3, size=(n, 3)).astype(np.float32)
    xyz[::7] = np.nan
    fields = {"rgb": rng.integers(0, 256, (n, 3)).astype(np.uint8), "object": rng.integers(-1, 9, n).astype(np.int32),
              "range": rng.uniform(0.1, 30, n)}
    schema = [FieldSchema("x", "float32", unit="m", resolution=0.001), FieldSchema("y", "float32", unit="m"),
              FieldSchema("z", "float32", unit="m", valid_min=-5.0, valid_max=5.0),
              FieldSchema("range", "float64", unit="m", valid_min=0.0, valid_max=60.0, resolution=0.005)]
    return Frame.from_xyz(xyz, fields=fields, schema=schema, shape=organized, frame_id="laser",
                          T_frame_sensor=np.eye(4))


def _encode(frame, **kw):
    args = dict(station="head", sensor="laser", seq=7, stamp_ns=1_700_000_000_123_456_789, T_world_sensor=T_WS)
    args.update(kw)
    return encode_frame(frame, **args)


def _assert_same(a: Frame, b: Frame):
    assert a.names == b.names
    assert a.schema == b.schema
    assert a.shape == b.shape
    for name in a.names:
        x, y = a[name], b[name]
        assert x.dtype == y.dtype and x.shape == y.shape
        assert x.tobytes() == y.tobytes(), name  # bit for bit, NaN included


@pytest.mark.parametrize("organized", [None, (5, 10), (1, 50)])
def test_round_trip_is_bit_exact_with_schema_pose_and_shape(organized):
    fr = _frame(organized=organized)
    payload, att = _encode(fr)
    got, header = decode_frame(payload, att)
    _assert_same(fr, got)
    assert header.seq == 7 and header.stamp_ns == 1_700_000_000_123_456_789
    assert np.array_equal(header.T_world_sensor, T_WS) and np.array_equal(got.meta["T_world_sensor"], T_WS)
    assert got.frame_id == "laser" and header.output["range"].resolution == 0.005
    assert header.output["x"].valid_min == -math.inf  # infinite bounds survive JSON (as null)


def test_payload_is_a_ros2_pointcloud2_that_rosbags_reads():
    """Oracle: rosbags deserializes the payload; each field read at its PointField offset equals the frame's."""
    from rosbags.typesys import Stores, get_typestore

    fr = _frame(n=40, organized=(4, 10))
    payload, _ = _encode(fr)
    msg = get_typestore(Stores.ROS2_HUMBLE).deserialize_cdr(payload, "sensor_msgs/msg/PointCloud2")
    assert (msg.height, msg.width) == (4, 10)
    assert msg.header.frame_id == "laser"
    assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == 1_700_000_000_123_456_789
    codes = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
    data = np.asarray(msg.data, dtype=np.uint8).reshape(msg.height * msg.width, msg.point_step)
    by_name = {f.name: f for f in msg.fields}
    for name in ("x", "y", "z", "object", "range"):
        f = by_name[name]
        dt = np.dtype("<" + codes[f.datatype])
        col = data[:, f.offset:f.offset + dt.itemsize].copy().view(dt).ravel()
        assert col.tobytes() == fr[name].astype(dt).tobytes(), name
    # rgb is packed PCL-style into one 4-byte field: 0x00RRGGBB
    f = by_name["rgb"]
    packed = data[:, f.offset:f.offset + 4].copy().view("<u4").ravel()
    rgb = fr["rgb"].astype(np.uint32)
    assert np.array_equal(packed & 0xFFFFFF, (rgb[:, 0] << 16) | (rgb[:, 1] << 8) | rgb[:, 2])


@given(n=st.integers(0, 60), seed=st.integers(0, 2**16), seq=st.integers(0, 2**40), organized=st.booleans())
def test_round_trip_property(n, seed, seq, organized):
    from mks.net.codec import serialize_cloud
    from mks.ros.pointcloud2 import serialize_pointcloud2

    fr = _frame(n=n, seed=seed, organized=(1, n) if organized else None)
    payload, att = _encode(fr, seq=seq)
    # The one-copy payload is byte for byte what rosbags' serializer makes of the whole message.
    assert bytes(payload) == serialize_pointcloud2(fr, stamp_ns=1_700_000_000_123_456_789, frame_id="laser")
    assert bytes(serialize_cloud(fr, stamp_ns=3, frame_id="other-frame-id")) == \
        serialize_pointcloud2(fr, stamp_ns=3, frame_id="other-frame-id")
    got, header = decode_frame(payload, att)
    _assert_same(fr, got)
    assert header.seq == seq and header.points == n


def test_payload_limit_refuses_on_both_ends():
    fr = _frame(n=100)
    payload, att = _encode(fr)
    with pytest.raises(PayloadTooLarge, match="above the limit"):
        _encode(fr, max_payload=len(payload) - 1)
    with pytest.raises(PayloadTooLarge, match=f"{len(payload)} bytes"):
        decode_frame(payload, att, max_payload=len(payload) - 1)
    decode_frame(payload, att, max_payload=len(payload))


@pytest.mark.parametrize("mutate, match", [
    (lambda d: b"not json {", "not JSON"),
    (lambda d: json.dumps([1, 2]).encode(), "expected a JSON object"),
    (lambda d: json.dumps({k: v for k, v in d.items() if k != "seq"}).encode(), r"missing key\(s\) \['seq'\]"),
    (lambda d: json.dumps({**d, "seq": -1}).encode(), "'seq' must be an integer"),
    (lambda d: json.dumps({**d, "T_world_sensor": [[1, 2], [3, 4]]}).encode(), "T_world_sensor"),
    (lambda d: json.dumps({**d, "version": 99}).encode(), "version 99"),
    (lambda d: json.dumps({**d, "output": [{"name": "x", "dtype": "text"}]}).encode(), r"output\[0\]"),
    (lambda d: json.dumps({**d, "shape": [3, 3]}).encode(), "does not hold"),
])
def test_bad_headers_are_refused_naming_the_key(mutate, match):
    payload, att = _encode(_frame(n=20))
    bad = mutate(json.loads(att))
    with pytest.raises(AttachmentError, match=match):
        decode_frame(payload, bad)
    with pytest.raises(AttachmentError, match="no attachment"):
        decode_header(None)


def test_payload_that_disagrees_with_the_header_is_refused():
    a, _ = _encode(_frame(n=20))
    _, att = _encode(_frame(n=21))
    with pytest.raises(SchemaError, match="21"):
        decode_frame(a, att)
    d = json.loads(_encode(_frame(n=20))[1])
    d["output"][2]["valid_max"] = 0.5  # z values up to 3 break the declared range
    with pytest.raises(SchemaError, match="output vector"):
        decode_frame(a, json.dumps(d).encode())
    with pytest.raises(Exception, match="PointCloud2"):
        decode_frame(b"\x00\x01garbage", _encode(_frame(n=20))[1])


def test_requests_round_trip_and_bad_bodies_name_the_key():
    roi, res = decode_request(encode_request(roi=([0, -1, 0.5], [2, 1, 1.5]), resolution=0.5))
    assert np.array_equal(roi[0], [0, -1, 0.5]) and np.array_equal(roi[1], [2, 1, 1.5]) and res == 0.5
    assert decode_request(b"") == (None, 1.0)
    assert decode_request(encode_request()) == (None, 1.0)
    for body, match in [(b"{", "not JSON"), (b'{"box": 1}', "unknown key"), (b'{"resolution": 0}', "resolution"),
                        (b'{"roi": {"min": [1, 1, 1], "max": [0, 0, 0]}}', "above max"),
                        (b'{"roi": {"min": [1, 1], "max": [0, 0, 0]}}', "3 finite"),
                        (b'{"roi": [1, 2]}', "'roi' must be")]:
        with pytest.raises(AttachmentError, match=match):
            decode_request(body)


def test_keys():
    assert frame_key("head-laser", "laser") == "mks/head-laser/laser"
    assert split_key("mks/head-laser/laser") == ("head-laser", "laser")
    for bad in ("mks/a", "ros/a/b", "mks/*/b", "mks/a/b/c"):
        with pytest.raises(ConfigError):
            split_key(bad)
    with pytest.raises(ConfigError, match="key chunk"):
        frame_key("a/b", "c")


def test_session_defaults_are_loopback_and_no_multicast(tmp_path):
    conf = make_config(SessionSettings(), default_listen=(DEFAULT_STATION_LISTEN,))
    assert listen_endpoints(conf) == ["tcp/127.0.0.1:7447"]
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    # A driver listens nowhere: Zenoh's own default would be every interface (tcp/[::]:0).
    assert listen_endpoints(make_config(SessionSettings(connect=("tcp/127.0.0.1:7461",)))) == []
    assert listen_endpoints(make_config(SessionSettings(listen=("tcp/0.0.0.0:7000",)))) == ["tcp/0.0.0.0:7000"]
    conf = make_config(SessionSettings(max_message=1000))
    assert json.loads(conf.get_json("transport/link/rx/max_message_size")) == 1000 + (1 << 20)
    # A config file's own choices are kept; only what it leaves unset gets the defaults.
    f = tmp_path / "z.json5"
    f.write_text('{ listen: { endpoints: ["tcp/127.0.0.1:7555"] }, scouting: { multicast: { enabled: true } } }')
    conf = make_config(SessionSettings(config=str(f)), default_listen=(DEFAULT_STATION_LISTEN,))
    assert listen_endpoints(conf) == ["tcp/127.0.0.1:7555"]
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is True
    conf = make_config(SessionSettings(config=str(f), listen=("tcp/127.0.0.1:7556",)))
    assert listen_endpoints(conf) == ["tcp/127.0.0.1:7556"]


def test_bad_session_settings_name_the_setting(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        make_config(SessionSettings(config=str(tmp_path / "missing.json5")))
    bad = tmp_path / "bad.json5"
    bad.write_text("{ listen: ")
    with pytest.raises(ConfigError, match="bad.json5"):
        make_config(SessionSettings(config=str(bad)))
    with pytest.raises(ConfigError, match="PROTOCOL/ADDRESS"):
        SessionSettings(listen=("127.0.0.1:7447",))
    with pytest.raises(ConfigError, match="mode"):
        SessionSettings(mode="router")


_PLAIN_TYPES = ["int8", "uint8", "int16", "uint16", "int32", "uint32", "float32", "float64"]


@given(n=st.integers(0, 40), seed=st.integers(0, 2**16), organized=st.booleans(), nan=st.booleans(),
       extra=st.lists(st.tuples(st.sampled_from(_PLAIN_TYPES), st.integers(1, 3)), max_size=4))
def test_fresh_layout_payload_equals_rosbags_serialization(n, seed, organized, nan, extra):
    """Frames of plain PointField types take the one-write path; oracle: rosbags' serializer of the message mks.ros.pointcloud2 builds, byte for byte (padding
    and is_dense included: integer words may look like NaN), and the decoded frame bit for bit."""
    from mks.net.codec import _fresh_layout, serialize_cloud
    from mks.ros.pointcloud2 import serialize_pointcloud2

    rng = np.random.default_rng(seed)
    xyz = rng.uniform(-3, 3, size=(n, 3)).astype(np.float32)
    if nan:
        xyz[::5] = np.nan
    fr = Frame.from_xyz(xyz, fields=_random_fields(rng, n, extra), shape=(1, n) if organized else None,
                        frame_id="lidar")
    assert _fresh_layout(fr) is not None
    assert bytes(serialize_cloud(fr, stamp_ns=42, frame_id="lidar")) == \
        serialize_pointcloud2(fr, stamp_ns=42, frame_id="lidar")
    payload, att = _encode(fr)
    got, _ = decode_frame(payload, att)
    _assert_same(fr, got)


def test_decoded_fields_are_views_on_the_payload():
    """No copy on the way in: the frame's arrays share memory with the received bytes."""
    fr = Frame.from_xyz(np.arange(30, dtype=np.float32).reshape(10, 3),
                        fields={"intensity": np.linspace(0, 1, 10).astype(np.float32)})
    payload, att = _encode(fr)
    raw = bytes(payload)
    got, _ = decode_frame(raw, att)
    holder = np.frombuffer(raw, dtype=np.uint8)
    for name in got.names:
        assert np.shares_memory(got[name], holder), name


def _random_fields(rng, n, extra):
    fields = {}
    for k, (dtype, count) in enumerate(extra):
        dt = np.dtype(dtype)
        if dt.kind == "f":
            values = rng.normal(size=(n, count)).astype(dt)
        else:
            info = np.iinfo(dt)
            values = rng.integers(info.min, info.max, size=(n, count), endpoint=True, dtype=dt)
        fields[f"f{k}"] = values[:, 0] if count == 1 else values
    return fields


@given(n=st.integers(0, 40), seed=st.integers(0, 2**16), nan_every=st.sampled_from([0, 1, 3]),
       coord=st.sampled_from(["float32", "float64"]),
       extra=st.lists(st.tuples(st.sampled_from(_PLAIN_TYPES), st.integers(1, 3)), max_size=4),
       dirty=st.booleans())
def test_frames_of_records_take_one_copy_and_equal_rosbags_serialization(n, seed, nan_every, coord, extra, dirty):
    """A frame whose fields are views on one buffer of records (here: decoded from a payload) is written with one
    copy when its layout has no padding; either way the payload is rosbags' serialization byte for byte (is_dense
    included), also when written over a reused buffer full of other bytes, and it decodes bit for bit."""
    from mks.net.codec import _fresh_layout, packed_records, serialize_cloud
    from mks.ros.pointcloud2 import serialize_pointcloud2

    rng = np.random.default_rng(seed)
    xyz = rng.uniform(-3, 3, size=(n, 3)).astype(coord)
    if nan_every:
        xyz[::nan_every, 1] = np.inf if seed % 2 else np.nan
    columns = Frame.from_xyz(xyz, fields=_random_fields(rng, n, extra), frame_id="lidar")
    payload, att = _encode(columns)
    records, _ = decode_frame(bytes(payload), att)
    plan = _fresh_layout(records)
    step = plan[-1][1] if plan else 0
    no_padding = sum(c * size for _, _, _, c, size in plan[:-1]) == step
    assert (packed_records(records, plan) is not None) == (n >= 2 and no_padding)
    # one array per field is not one buffer of records, unless the fields are x y z, columns of one (N, 3) block
    assert (packed_records(columns, plan) is not None) == (n >= 2 and not extra)
    expected = serialize_pointcloud2(columns, stamp_ns=42, frame_id="lidar")
    separate = Frame({k: np.ascontiguousarray(columns[k]) for k in columns.names}, schema=columns.schema,
                     frame_id="lidar")  # one contiguous array per field, as an npz file holds them
    for frame in (columns, records, separate):
        into = bytearray(rng.integers(0, 256, len(expected), dtype=np.uint8).tobytes()) if dirty else None
        out = serialize_cloud(frame, stamp_ns=42, frame_id="lidar", into=into)
        assert bytes(out) == expected
        assert into is None or out is into
    again, _ = decode_frame(*_encode(records))
    _assert_same(columns, again)


def test_a_buffer_of_another_size_is_not_written():
    fr = _frame(n=20)
    spare = bytearray(b"\xff" * 10)
    payload, _ = _encode(fr, buffer=spare)
    assert payload is not spare and spare == bytearray(b"\xff" * 10)


@given(n=st.integers(0, 30), seed=st.integers(0, 2**16), big=st.booleans(),
       extra=st.lists(st.tuples(st.sampled_from(_PLAIN_TYPES), st.integers(1, 2)), max_size=3))
def test_payloads_of_either_byte_order_decode_to_the_frame(n, seed, big, extra):
    """A PointCloud2 payload with big-endian data (as another ROS 2 publisher may send) decodes to the same
    values as a little-endian one; oracle: the frame that was serialized."""
    from mks.net.codec import Header, decode_payload
    from mks.ros.pointcloud2 import MSGTYPE, to_pointcloud2
    from mks.ros.typestore import typestore

    rng = np.random.default_rng(seed)
    xyz = rng.uniform(-3, 3, size=(n, 3)).astype(np.float32)
    fr = Frame.from_xyz(xyz, fields=_random_fields(rng, n, extra), frame_id="lidar")
    msg = to_pointcloud2(fr, stamp_ns=5, is_bigendian=big)
    assert msg.is_bigendian == big
    raw = bytes(typestore().serialize_cdr(msg, MSGTYPE))
    header = Header("s", "lidar", 0, 5, "lidar", np.eye(4), np.eye(4), fr.schema, None, n, n)
    got = decode_payload(raw, header)
    _assert_same(fr, got)


@given(n=st.integers(0, 40), seed=st.integers(0, 2**16), nan_every=st.sampled_from([0, 1, 3]),
       coord=st.sampled_from(["float32", "float64"]),
       extra=st.lists(st.tuples(st.sampled_from(_PLAIN_TYPES), st.integers(1, 3)), max_size=3))
@example(n=12, seed=1, nan_every=0, coord="float32", extra=[("float32", 1)])  # x y z intensity: in pieces
@example(n=12, seed=2, nan_every=3, coord="float64", extra=[])
def test_a_binary_pcd_frame_encodes_in_pieces_that_join_to_the_payload(n, seed, nan_every, coord, extra):
    """A binary PCD file's records are one ``bytes`` object of their own; when they are laid out as PointCloud2
    lays out a fresh frame (no padding), the payload comes in three pieces whose middle one *is* that object and
    whose concatenation is the payload byte for byte (stamp and is_dense included); otherwise no pieces. Frames
    of columns, of a decoded payload (the records sit inside the whole message) and of a bytearray (writable)
    get no pieces either."""
    import tempfile
    from pathlib import Path

    from mks.io import read, write
    from mks.net import encode_frame_parts
    from mks.net.codec import _fresh_layout, packed_records

    rng = np.random.default_rng(seed)
    xyz = rng.uniform(-3, 3, size=(n, 3)).astype(coord)
    if nan_every:
        xyz[::nan_every, 2] = np.nan
    columns = Frame.from_xyz(xyz, fields=_random_fields(rng, n, extra), frame_id="lidar")
    with tempfile.TemporaryDirectory() as tmp:
        write(columns, Path(tmp) / "c.pcd", encoding="binary")
        from_file = read(Path(tmp) / "c.pcd").with_meta(frame_id="lidar")
    args = dict(station="head", sensor="laser", seq=7, stamp_ns=1_700_000_000_123_456_789, T_world_sensor=T_WS)
    want = _encode(from_file)
    plan = _fresh_layout(from_file)
    got = encode_frame_parts(from_file, **args)
    assert (got is not None) == (packed_records(from_file, plan) is not None)
    if got is not None:
        (head, points, tail), att = got
        assert b"".join((head, points, tail)) == bytes(want[0]) and att == want[1]
        assert points is from_file[from_file.names[0]].base.base  # the file's records, not a copy
        assert tail == (b"\x00" if nan_every and n else b"\x01")
    decoded, _ = decode_frame(bytes(want[0]), want[1])
    assert encode_frame_parts(columns, **args) is None and encode_frame_parts(decoded, **args) is None
    if n >= 2:
        rows = np.frombuffer(bytearray(from_file.to_structured().tobytes()), dtype=from_file.to_structured().dtype)
        writable = Frame({k: rows[k] for k in from_file.names}, schema=from_file.schema, frame_id="lidar")
        assert encode_frame_parts(writable, **args) is None


def test_pieces_above_the_payload_limit_are_refused():
    import tempfile
    from pathlib import Path

    from mks.io import read, write
    from mks.net import encode_frame_parts

    with tempfile.TemporaryDirectory() as tmp:
        write(Frame.from_xyz(np.zeros((100, 3), np.float32)), Path(tmp) / "c.pcd", encoding="binary")
        fr = read(Path(tmp) / "c.pcd")
    with pytest.raises(PayloadTooLarge, match="frame 7 of head/laser"):
        encode_frame_parts(fr, station="head", sensor="laser", seq=7, stamp_ns=1, T_world_sensor=T_WS,
                           max_payload=1000)
