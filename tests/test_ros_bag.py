"""Bags in and out: ``mks bag info``/``export`` on the shared real bags, crafted bad bags (written with rosbags'
writers into tmp_path, then damaged), and the mcap recorder. Oracles: rosbags' own reader and deserialization,
the counts in the shared data's README, and TF chains composed by hand."""
from __future__ import annotations

import json
import shutil
import sqlite3
import struct
from pathlib import Path

import numpy as np
import pytest

from mks.cli import main
from mks.errors import FormatError
from mks.frame import Frame
from mks.ros.bag import open_bag
from mks.ros.pointcloud2 import to_pointcloud2
from mks.ros.record import BoxDetection, McapRecorder
from mks.ros.typestore import make_header, msg_type, ros1_typestore, typestore

JACKAL = "jackal/test_2026-02-19-11-53-31.bag"


def _cli(capsys, *argv):
    code = main(list(map(str, argv)))
    out, err = capsys.readouterr()
    return code, out, err


# ----------------------------------------------------------------------------------------------- real bags
@pytest.mark.parametrize("rel, fmt, counts, tf_frames", [
    ("turtlebot4", "rosbag2-sqlite3", {"/scan": 357, "/odom": 920, "/tf": 953, "/tf_static": 2}, 37),
    (JACKAL, "rosbag1", {"/scan": 189, "/vrpn_client_node/jackal/pose": 2283}, 0),
    ("luminar/test.bag", "rosbag1", {"/luminar_pointcloud": 5, "/base_scan": 5, "/base_pose_ground_truth": 5}, 0),
])
def test_info_json_on_shared_bags(shared_data, capsys, rel, fmt, counts, tf_frames):
    from rosbags.highlevel import AnyReader

    path = Path(shared_data) / "bags" / rel
    code, out, err = _cli(capsys, "bag", "info", path, "--json")
    assert code == 0, err
    d = json.loads(out)
    assert d["format"] == fmt
    got = {t["name"]: t["count"] for t in d["topics"]}
    assert {k: got[k] for k in counts} == counts
    assert len(d["tf_frames"]) == tf_frames
    with AnyReader([path], default_typestore=typestore()) as reader:
        assert d["duration_s"] == pytest.approx((reader.end_time - 1 - reader.start_time) * 1e-9, abs=1e-9)
        assert {t["name"]: t["type"] for t in d["topics"]} == {c.topic: c.msgtype for c in reader.connections}
    if tf_frames:
        assert d["tf_frames"]["rplidar_link"] == "base_link" and d["tf_frames"]["base_link"] == "odom"
        assert len(d["tf_static"]) == 35
    code, out, _ = _cli(capsys, "bag", "info", path)
    assert code == 0 and fmt in out.splitlines()[0]


def test_export_scans_into_odom_matches_hand_transform(shared_data, tmp_path, capsys):
    import mks.io
    from mks.ros.laserscan import from_laserscan

    path = Path(shared_data) / "bags" / "turtlebot4"
    out = tmp_path / "scans"
    code, _, err = _cli(capsys, "bag", "export", path, "--topic", "/scan", "--out", out, "--frame", "odom",
                        "--every", "100", "--format", "npz")
    assert code == 0, err
    index = json.loads((out / "index.json").read_text())
    assert index["topic"] == "/scan" and index["type"] == "sensor_msgs/msg/LaserScan" and index["frame"] == "odom"
    assert len(index["messages"]) == 4  # 357 scans, every 100th
    with open_bag(path) as bag:
        tf = bag.tf()
        scans = [m for m in bag.messages("/scan")][::100]
    for entry, m in zip(index["messages"], scans):
        assert entry["file"] == f"{scans.index(m) * 100:06d}_{m.stamp_ns}.npz"
        assert entry["stamp_ns"] == m.stamp_ns
        # hand composition odom <- base_link <- rplidar_link at the stamp
        T = tf.T_target_source("odom", "base_link", m.stamp_ns) @ tf.T_target_source("base_link", "rplidar_link")
        assert np.allclose(entry["T_target_sensor"], T, atol=1e-9)
        scan = from_laserscan(m.msg)
        want = scan.xyz.astype(np.float64) @ T[:3, :3].T + T[:3, 3]
        got = mks.io.read(out / entry["file"])
        assert entry["points"] == got.n == scan.n
        assert np.allclose(got.xyz, want, atol=1e-5)
    # not overwritten without --force
    code, _, err = _cli(capsys, "bag", "export", path, "--topic", "/scan", "--out", out)
    assert code == 2 and "--force" in err and len(err.strip().splitlines()) == 1


def test_export_luminar_clouds_match_rosbags(shared_data, tmp_path, capsys):
    from rosbags.highlevel import AnyReader

    import mks.io

    path = Path(shared_data) / "bags" / "luminar" / "test.bag"
    out = tmp_path / "clouds"
    code, _, err = _cli(capsys, "bag", "export", path, "--topic", "/luminar_pointcloud", "--out", out,
                        "--start", "0", "--end", "100")
    assert code == 0, err
    index = json.loads((out / "index.json").read_text())
    assert index["frame"] == "luminar_lidar" and len(index["messages"]) == 5
    with AnyReader([path]) as reader:
        conns = [c for c in reader.connections if c.topic == "/luminar_pointcloud"]
        for entry, (c, _, raw) in zip(index["messages"], reader.messages(connections=conns)):
            msg = reader.deserialize(raw, c.msgtype)
            rows = np.asarray(msg.data).reshape(-1, msg.point_step)
            got = mks.io.read(out / entry["file"])
            assert got.n == entry["points"] == msg.width
            assert np.array_equal(got["x"], rows[:, 0:4].copy().view("<f4")[:, 0])
            assert np.array_equal(got["time_nsec"], rows[:, 24:28].copy().view("<u4")[:, 0])
            assert np.array_equal(entry["T_target_sensor"], np.eye(4))


def test_export_rejects_a_topic_that_is_no_cloud(shared_data, tmp_path, capsys):
    path = Path(shared_data) / "bags" / "turtlebot4"
    code, _, err = _cli(capsys, "bag", "export", path, "--topic", "/odom", "--out", tmp_path / "o")
    assert code == 2 and "nav_msgs/msg/Odometry" in err
    code, _, err = _cli(capsys, "bag", "export", path, "--topic", "/nope", "--out", tmp_path / "o")
    assert code == 2 and "no topic '/nope'" in err


# ----------------------------------------------------------------------------------------- crafted bags
def _scan_ros1(stamp_ns):
    ts = ros1_typestore()
    sec, ns = divmod(stamp_ns, 10**9)
    hdr = ts.types["std_msgs/msg/Header"](seq=0, stamp=ts.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=ns),
                                          frame_id="/laser")
    return ts.types["sensor_msgs/msg/LaserScan"](
        header=hdr, angle_min=-1.0, angle_max=1.0, angle_increment=0.5, time_increment=0.0, scan_time=0.1,
        range_min=0.1, range_max=10.0, ranges=np.array([1, 2, 3, 4, 5], np.float32),
        intensities=np.zeros(0, np.float32))


def _ros1_bag(path, *, n=20, compression=None):
    from rosbags.rosbag1 import Writer

    ts = ros1_typestore()
    w = Writer(path)
    if compression:
        w.set_compression(getattr(Writer.CompressionFormat, compression))
    with w:
        conn = w.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=ts)
        for i in range(n):
            stamp = 1_000_000_000 + i * 100_000_000
            w.write(conn, stamp, ts.serialize_ros1(_scan_ros1(stamp), "sensor_msgs/msg/LaserScan"))
    return path


def _records(data: bytes):
    """(offset, header fields, data offset, data length) of each top-level record of a ROS 1 bag."""
    pos = data.index(b"\n") + 1
    while pos + 4 <= len(data):
        (hlen,) = struct.unpack_from("<I", data, pos)
        fields, p = {}, pos + 4
        while p < pos + 4 + hlen:
            (flen,) = struct.unpack_from("<I", data, p)
            name, _, value = data[p + 4:p + 4 + flen].partition(b"=")
            fields[name] = value
            p += 4 + flen
        (dlen,) = struct.unpack_from("<I", data, p)
        yield pos, fields, p, dlen
        pos = p + 4 + dlen


def test_ros1_bag_reads_and_keeps_frame_names(tmp_path, capsys):
    bag = _ros1_bag(tmp_path / "ok.bag")
    with open_bag(bag) as b:
        frames = list(b.frames("/scan"))
    assert len(frames) == 20 and frames[0][1].frame_id == "/laser"  # the message's own name
    code, out, _ = _cli(capsys, "bag", "info", bag, "--json")
    assert code == 0 and json.loads(out)["topics"] == [
        {"name": "/scan", "type": "sensor_msgs/msg/LaserScan", "count": 20}]


@pytest.mark.parametrize("damage, words", [
    ("truncate", None),
    ("chunk", None),
    ("index_length", "data length disagrees"),
    ("v12", "format V1.2"),
    ("garbage", "not a bag"),
])
def test_damaged_ros1_bags_fail_in_one_line(tmp_path, capsys, damage, words):
    bag = _ros1_bag(tmp_path / "b.bag", compression="BZ2" if damage == "chunk" else None)
    data = bytearray(bag.read_bytes())
    if damage == "truncate":
        data = data[: len(data) // 2]
    elif damage == "chunk":
        _, _, dpos, dlen = next(r for r in _records(bytes(data)) if r[1].get(b"op") == b"\x05")
        data[dpos + 4 + dlen // 3: dpos + 4 + dlen // 3 + 40] = b"\xff" * 40
    elif damage == "index_length":
        _, _, dpos, dlen = next(r for r in _records(bytes(data)) if r[1].get(b"op") == b"\x04")
        struct.pack_into("<I", data, dpos, dlen + 12)
    elif damage == "v12":
        data = bytearray(b"#ROSBAG V1.2\n" + bytes(data[13:]))
    else:
        data = bytearray(b"hello, not a bag\n" * 10)
    bag.write_bytes(bytes(data))
    code, out, err = _cli(capsys, "bag", "export", bag, "--topic", "/scan", "--out", tmp_path / "out")
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mks: error: ") and str(bag) in lines[0], err
    assert "Traceback" not in err
    if words:
        assert words in lines[0]


def test_wrong_paths_fail_in_one_line(tmp_path, capsys):
    for path, words in ((tmp_path / "missing.bag", "no such bag"), (tmp_path, "no metadata.yaml")):
        code, _, err = _cli(capsys, "bag", "info", path)
        assert code == 2 and words in err and len(err.strip().splitlines()) == 1
    with pytest.raises(FormatError, match="no metadata.yaml"):
        open_bag(tmp_path)


def _ros2_bag_with_custom_type(path, storage="SQLITE3"):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    ts.register(get_types_from_msg("float64 level\nstring note", "my_robot/msg/Battery"))
    with Writer(path, version=9, storage_plugin=getattr(StoragePlugin, storage)) as w:
        scan_c = w.add_connection("/scan", "sensor_msgs/msg/LaserScan", typestore=ts)
        bat_c = w.add_connection("/battery", "my_robot/msg/Battery", typestore=ts)
        pc_c = w.add_connection("/points", "sensor_msgs/msg/PointCloud2", typestore=ts)
        scan = typestore().types["sensor_msgs/msg/LaserScan"](
            header=make_header(5, "laser"), angle_min=0.0, angle_max=1.0, angle_increment=0.5, time_increment=0.0,
            scan_time=0.0, range_min=0.1, range_max=9.0, ranges=np.array([1.0, 2.0, 3.0], np.float32),
            intensities=np.zeros(0, np.float32))
        w.write(scan_c, 5, ts.serialize_cdr(scan, "sensor_msgs/msg/LaserScan"))
        bat = ts.types["my_robot/msg/Battery"](level=0.5, note="ok")
        w.write(bat_c, 6, ts.serialize_cdr(bat, "my_robot/msg/Battery"))
        empty = to_pointcloud2(Frame({"x": np.zeros(0, np.float32), "y": np.zeros(0, np.float32),
                                      "z": np.zeros(0, np.float32)}), stamp_ns=7)
        w.write(pc_c, 7, ts.serialize_cdr(empty, "sensor_msgs/msg/PointCloud2"))
    return path


def test_topic_without_definition_is_skipped_with_one_warning(tmp_path, capsys):
    bag = _ros2_bag_with_custom_type(tmp_path / "custom")
    db = next(bag.glob("*.db3"))
    with sqlite3.connect(db) as con:  # drop the custom definition, as bags of metadata version <= 5 store none
        con.execute("DELETE FROM message_definitions WHERE topic_type = 'my_robot/msg/Battery'")
    with pytest.warns(UserWarning, match="topic /battery has type my_robot/msg/Battery") as rec:
        with open_bag(bag) as b:
            msgs = list(b.messages())
            assert b.skipped == {"/battery": "my_robot/msg/Battery"}
    assert len([w for w in rec if "/battery" in str(w.message)]) == 1
    assert [m.topic for m in msgs] == ["/scan", "/points"]
    code, out, err = _cli(capsys, "bag", "info", bag, "--json")
    assert code == 0 and json.loads(out)["skipped"] == {"/battery": "my_robot/msg/Battery"}
    assert err.count("warning") == 1 and "/battery" in err


def test_empty_cloud_exports_an_empty_frame(tmp_path, capsys):
    import mks.io

    bag = _ros2_bag_with_custom_type(tmp_path / "custom", storage="MCAP")
    code, _, err = _cli(capsys, "bag", "export", bag, "--topic", "/points", "--out", tmp_path / "o",
                        "--format", "npz")
    assert code == 0, err
    index = json.loads((tmp_path / "o" / "index.json").read_text())
    assert index["messages"][0]["points"] == 0
    assert mks.io.read(tmp_path / "o" / index["messages"][0]["file"]).n == 0


def test_directory_of_a_bag_without_metadata(tmp_path, capsys):
    bag = _ros2_bag_with_custom_type(tmp_path / "b")
    (bag / "metadata.yaml").unlink()
    code, _, err = _cli(capsys, "bag", "info", bag)
    assert code == 2 and "metadata.yaml" in err and len(err.strip().splitlines()) == 1
    # its storage file alone still opens
    code, out, err = _cli(capsys, "bag", "info", next(bag.glob("*.db3")), "--json")
    assert code == 0, err
    assert json.loads(out)["format"] == "rosbag2-sqlite3"


# --------------------------------------------------------------------------------------------- recording
def test_recorder_writes_every_topic_rosbags_reads_back(tmp_path):
    from rosbags.highlevel import AnyReader

    rng = np.random.default_rng(0)
    cloud = Frame({"x": rng.normal(size=50).astype(np.float32), "y": rng.normal(size=50).astype(np.float32),
                   "z": rng.normal(size=50).astype(np.float32), "segment": rng.integers(-1, 4, 50).astype(np.int32),
                   "class": rng.integers(-1, 2, 50).astype(np.int32)}, frame_id="base_link", stamp=2.5)
    T = np.eye(4)
    T[:3, 3] = (1.0, 2.0, 0.5)
    boxes = [BoxDetection("drill", T, (0.1, 0.2, 0.3), 0.87, 0), BoxDetection("valve", np.eye(4), id=1)]
    out = tmp_path / "run.mcap"
    with McapRecorder(out) as rec:
        rec.transforms([("world", "base_link", T)])
        rec.cloud("/mks/segments", cloud)
        rec.detections("/mks/detections", boxes, frame_id="base_link", stamp_ns=2_500_000_000)
    assert out.is_file() and not (tmp_path / "run.mcap.part").exists()
    with pytest.raises(Exception, match="exists"):
        McapRecorder(out)
    with AnyReader([out]) as reader:  # rosbags alone, from the definitions the mcap file carries
        topics = {c.topic: c.msgtype for c in reader.connections}
        assert topics == {"/tf_static": "tf2_msgs/msg/TFMessage", "/mks/segments": "sensor_msgs/msg/PointCloud2",
                          "/mks/detections/poses": "geometry_msgs/msg/PoseStamped",
                          "/mks/detections/markers": "visualization_msgs/msg/MarkerArray"}
        got = {}
        for c, _, raw in reader.messages():
            got.setdefault(c.topic, []).append(reader.deserialize(raw, c.msgtype))
    pc = got["/mks/segments"][0]
    assert [f.name for f in pc.fields] == ["x", "y", "z", "segment", "class"]
    assert np.array_equal(np.asarray(pc.data).reshape(50, -1)[:, 12:16].copy().view("<i4")[:, 0], cloud["segment"])
    poses = got["/mks/detections/poses"]
    assert len(poses) == 2 and poses[0].pose.position.x == 1.0 and poses[0].header.frame_id == "base_link"
    markers = got["/mks/detections/markers"][0].markers
    cubes = [m for m in markers if m.type == 1 and m.action == 0]
    texts = [m.text for m in markers if m.type == 9]
    assert len(cubes) == 2 and (cubes[0].scale.x, cubes[0].scale.y, cubes[0].scale.z) == (0.1, 0.2, 0.3)
    assert texts == ["drill 0.87", "valve"]
    tfm = got["/tf_static"][0].transforms[0]
    assert (tfm.header.frame_id, tfm.child_frame_id, tfm.transform.translation.y) == ("world", "base_link", 2.0)
    # and mks reads it back as a bag with a TF tree
    with open_bag(out) as bag:
        assert bag.format == "rosbag2-mcap" and bag.tf().frames == {"base_link": "world"}
        (m, frame), = bag.frames("/mks/segments")
        assert np.array_equal(frame["class"], cloud["class"])


def test_export_depth_images_with_their_camera_info(tmp_path, capsys):
    import mks.io

    h, w = 4, 5
    mm = (np.arange(h * w, dtype=np.uint16).reshape(h, w) + 1) * 100
    info = msg_type("sensor_msgs/msg/CameraInfo")(
        header=make_header(10, "cam"), height=h, width=w, distortion_model="plumb_bob", d=np.zeros(5),
        k=np.array([100.0, 0, 2.0, 0, 100.0, 1.5, 0, 0, 1]), r=np.eye(3).reshape(-1), p=np.zeros(12), binning_x=0,
        binning_y=0, roi=msg_type("sensor_msgs/msg/RegionOfInterest")(x_offset=0, y_offset=0, height=0, width=0,
                                                                       do_rectify=False))
    img = msg_type("sensor_msgs/msg/Image")(header=make_header(20, "cam"), height=h, width=w, encoding="16UC1",
                                            is_bigendian=False, step=2 * w, data=mm.view(np.uint8).reshape(-1))
    bag = tmp_path / "depth.mcap"
    with McapRecorder(bag) as rec:
        rec.write("/cam/depth", "sensor_msgs/msg/Image", img, 5)  # before any CameraInfo: skipped, with a warning
        rec.write("/cam/camera_info", "sensor_msgs/msg/CameraInfo", info, 10)
        rec.write("/cam/depth", "sensor_msgs/msg/Image", img, 20)
    code, _, err = _cli(capsys, "bag", "export", bag, "--topic", "/cam/depth", "--out", tmp_path / "d",
                        "--format", "npz")
    assert code == 0, err
    assert "before any CameraInfo" in err
    index = json.loads((tmp_path / "d" / "index.json").read_text())
    (entry,) = index["messages"]
    assert entry["file"].startswith("000001_")  # the second image on the topic
    f = mks.io.read(tmp_path / "d" / entry["file"])
    assert f.shape == (h, w)
    v, u = 2, 3
    z = mm[v, u] / 1000.0
    assert f.xyz[v * w + u] == pytest.approx([(u - 2.0) * z / 100.0, (v - 1.5) * z / 100.0, z], rel=1e-6)
