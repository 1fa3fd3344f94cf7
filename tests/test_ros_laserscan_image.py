"""LaserScan and Image -> Frame. Oracles: the projection computed in the test from the message fields (per beam,
in Python floats), real scans of the shared TurtleBot 4 and Jackal bags decoded by rosbags, and pinhole
projection written out per pixel."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from mks.errors import InputError
from mks.ros.image import from_color_image, from_depth_image
from mks.ros.laserscan import from_laserscan
from mks.ros.typestore import make_header, msg_type


def _scan(ranges, intensities=(), *, amin=-1.0, inc=0.5, tinc=0.01, rmin=0.2, rmax=10.0):
    return msg_type("sensor_msgs/msg/LaserScan")(
        header=make_header(5_000_000_000, "laser"), angle_min=amin, angle_max=amin + inc * (len(ranges) - 1),
        angle_increment=inc, time_increment=tinc, scan_time=0.1, range_min=rmin, range_max=rmax,
        ranges=np.asarray(ranges, dtype=np.float32), intensities=np.asarray(intensities, dtype=np.float32))


def _oracle(msg):
    """Per beam, in Python floats: (beam, x, y, time) of the beams with a valid return."""
    out = []
    for i, r in enumerate(np.asarray(msg.ranges, dtype=np.float64)):
        if math.isfinite(r) and np.float32(msg.range_min) <= r <= np.float32(msg.range_max):
            a = msg.angle_min + i * msg.angle_increment
            out.append((i, r * math.cos(a), r * math.sin(a), i * msg.time_increment))
    return out


def test_projection_drops_invalid_and_keeps_intensity_and_time():
    msg = _scan([1.0, np.inf, 0.1, 2.0, np.nan, 11.0, 10.0], intensities=[1, 2, 3, 4, 5, 6, 7])
    f = from_laserscan(msg)
    want = _oracle(msg)
    assert f.source_index.tolist() == [w[0] for w in want] == [0, 3, 6]
    assert np.allclose(f["x"], [w[1] for w in want], atol=1e-6)
    assert np.allclose(f["y"], [w[2] for w in want], atol=1e-6)
    assert np.allclose(f["time"], [w[3] for w in want])
    assert f["intensity"].tolist() == [1, 4, 7]
    assert not np.any(f["z"]) and f.frame_id == "laser" and f.meta["stamp_ns"] == 5_000_000_000


def test_keep_invalid_stays_organized_1_by_n():
    msg = _scan([1.0, np.inf, 0.1, 2.0])
    f = from_laserscan(msg, keep_invalid=True)
    assert f.shape == (1, 4)
    assert np.isnan(f.xyz[[1, 2]]).all() and np.isfinite(f.xyz[[0, 3]]).all()
    assert np.isinf(f["range"][1])  # the recorded value is kept


def test_intensity_count_mismatch_is_an_error():
    with pytest.raises(InputError, match="2 intensities for 3 ranges"):
        from_laserscan(_scan([1, 2, 3], intensities=[1, 2]))


@pytest.mark.parametrize("rel, topic", [("turtlebot4", "/scan"), ("jackal/test_2026-02-19-11-53-31.bag", "/scan")])
def test_real_scans_match_the_projection(shared_data, rel, topic):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    path = Path(shared_data) / "bags" / rel
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        conns = [c for c in reader.connections if c.topic == topic]
        for k, (c, _, raw) in enumerate(reader.messages(connections=conns)):
            msg = reader.deserialize(raw, c.msgtype)
            f = from_laserscan(msg)
            want = _oracle(msg)
            assert f.n == len(want) > 100
            assert f.source_index.tolist() == [w[0] for w in want]
            # float32 storage: relative error ~1e-7 of ranges up to 200 m
            assert np.allclose(f["x"], [w[1] for w in want], atol=2e-5 * max(1, msg.range_max / 10))
            assert np.allclose(f["y"], [w[2] for w in want], atol=2e-5 * max(1, msg.range_max / 10))
            assert f.frame_id == msg.header.frame_id
            if len(msg.intensities):
                assert np.array_equal(f["intensity"], np.asarray(msg.intensities)[f.source_index])
            if k == 3:
                break


def _image(arr, encoding, *, big=False, pad=0):
    arr = np.asarray(arr)
    h, w = arr.shape[:2]
    row = arr.reshape(h, -1).view(np.uint8) if not big else arr.astype(arr.dtype.newbyteorder(">")).reshape(h, -1).view(np.uint8)
    step = row.shape[1] + pad
    data = np.zeros((h, step), np.uint8)
    data[:, :row.shape[1]] = row
    return msg_type("sensor_msgs/msg/Image")(header=make_header(7, "cam_optical"), height=h, width=w,
                                              encoding=encoding, is_bigendian=big, step=step,
                                              data=data.reshape(-1))


def _info(h, w, fx=500.0, fy=510.0, cx=3.2, cy=2.1):
    return msg_type("sensor_msgs/msg/CameraInfo")(
        header=make_header(7, "cam_optical"), height=h, width=w, distortion_model="plumb_bob",
        d=np.zeros(5), k=np.array([fx, 0, cx, 0, fy, cy, 0, 0, 1.0]), r=np.eye(3).reshape(-1),
        p=np.zeros(12), binning_x=0, binning_y=0,
        roi=msg_type("sensor_msgs/msg/RegionOfInterest")(x_offset=0, y_offset=0, height=0, width=0,
                                                          do_rectify=False))


@pytest.mark.parametrize("encoding, big, pad", [("16UC1", False, 0), ("16UC1", True, 2), ("32FC1", False, 4)])
def test_depth_image_pinhole_projection(encoding, big, pad, rng):
    h, w = 5, 7
    mm = rng.integers(0, 5000, size=(h, w)).astype(np.uint16)
    mm[1, 2] = 0
    depth = mm if encoding == "16UC1" else (mm / 1000.0).astype(np.float32)
    if encoding == "32FC1":
        depth[3, 3] = np.nan
    f = from_depth_image(_image(depth, encoding, big=big, pad=pad), _info(h, w))
    assert f.shape == (h, w) and f.frame_id == "cam_optical"
    for v in range(h):
        for u in range(w):
            z = float(mm[v, u]) / 1000.0
            p = f.xyz[v * w + u]
            if z == 0 or (encoding == "32FC1" and (v, u) == (3, 3)):
                assert np.isnan(p).all()
            else:
                assert p == pytest.approx([(u - 3.2) * z / 500.0, (v - 2.1) * z / 510.0, z], rel=1e-5, abs=1e-6)


def test_colour_images():
    px = np.arange(2 * 3 * 3, dtype=np.uint8).reshape(2, 3, 3)
    assert from_color_image(_image(px, "rgb8")).image("rgb").tolist() == px.tolist()
    assert from_color_image(_image(px, "bgr8")).image("rgb").tolist() == px[..., ::-1].tolist()
    mono = px[..., 0]
    f = from_color_image(_image(mono, "mono8", pad=1))
    assert f["rgb"].tolist() == [[v, v, v] for v in mono.reshape(-1).tolist()]
    depth = _image(np.full((2, 3), 1000, np.uint16), "16UC1")
    f = from_depth_image(depth, _info(2, 3), color=_image(px, "rgb8"))
    assert f.image("rgb").tolist() == px.tolist() and np.allclose(f["z"], 1.0)


def test_image_errors():
    with pytest.raises(InputError, match="encoding 'yuv422'"):
        from_color_image(_image(np.zeros((2, 2, 2), np.uint8), "yuv422"))
    with pytest.raises(InputError, match="CameraInfo is 4x4"):
        from_depth_image(_image(np.zeros((2, 3), np.uint16), "16UC1"), _info(4, 4))
    short = _image(np.zeros((2, 3), np.uint16), "16UC1")
    short.data = short.data[:5]
    with pytest.raises(InputError, match="data holds 5 bytes"):
        from_depth_image(short, _info(2, 3))
