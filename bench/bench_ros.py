"""ROS data in: PointCloud2 conversion, decoding a whole bag, and TF lookups.

Cases:

1. ``PointCloud2 -> Frame`` of 307,200 points (a 640 x 480 organized cloud) of 32 bytes each (x y z float32, a gap,
   intensity float32, rgb, ring uint16, time float64): ``mks.ros.pointcloud2.from_pointcloud2`` (strided views on
   the buffer, no copy; target <= 5 ms) against numpy alone (a structured ``frombuffer`` view, the floor) and
   against copying every field out (what a converter that copies does). And ``Frame -> PointCloud2`` back.
2. A whole bag of 100 clouds of 36k points (the shared Luminar cloud when present, else a synthetic one of the same
   layout), written as a ROS 2 mcap bag: ``mks.ros.bag`` reading every message and converting it to a frame,
   against rosbags' reading and deserialization alone (target <= 1.5 x).
3. TF lookups with interpolation: ``TfBuffer.T_target_source`` through a chain of two moving edges and one static
   edge (1000 samples each) at random stamps (target >= 50k lookups/s), and the vectorized
   ``T_target_source_many`` at the same stamps; the peer is scipy's ``Slerp`` (built once per edge, called per
   lookup) composing the same chain.
"""
from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

import numpy as np

from bench.harness import Measurement, measure, optional_import
from mks.frame import Frame

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "bags" / "luminar" / "test.bag"


def _cloud_msg(h: int, w: int, seed: int = 0):
    from mks.ros.pointcloud2 import FLOAT32, FLOAT64, UINT16, UINT32
    from mks.ros.typestore import make_header, msg_type

    rng = np.random.default_rng(seed)
    n = h * w
    dt = np.dtype({"names": ["x", "y", "z", "intensity", "rgb", "ring", "time"],
                   "formats": ["<f4", "<f4", "<f4", "<f4", "<u4", "<u2", "<f8"],
                   "offsets": [0, 4, 8, 16, 12, 20, 24], "itemsize": 32})
    arr = np.zeros(n, dt)
    for c in ("x", "y", "z", "intensity"):
        arr[c] = rng.normal(size=n)
    arr["rgb"] = rng.integers(0, 2**24, n)
    arr["ring"] = rng.integers(0, 64, n)
    arr["time"] = rng.random(n)
    pf = msg_type("sensor_msgs/msg/PointField")
    fields = [pf(name="x", offset=0, datatype=FLOAT32, count=1), pf(name="y", offset=4, datatype=FLOAT32, count=1),
              pf(name="z", offset=8, datatype=FLOAT32, count=1), pf(name="rgb", offset=12, datatype=UINT32, count=1),
              pf(name="intensity", offset=16, datatype=FLOAT32, count=1),
              pf(name="ring", offset=20, datatype=UINT16, count=1), pf(name="time", offset=24, datatype=FLOAT64,
                                                                       count=1)]
    return msg_type("sensor_msgs/msg/PointCloud2")(
        header=make_header(1, "lidar"), height=h, width=w, fields=fields, is_bigendian=False, point_step=32,
        row_step=32 * w, data=arr.view(np.uint8), is_dense=True), dt


def _luminar_like(n_target: int = 36_000):
    """The first shared Luminar cloud (ROS 1) as a ROS 2 message, or a synthetic cloud of its layout."""
    from mks.ros.pointcloud2 import from_pointcloud2, to_pointcloud2

    if SHARED.is_file():
        from rosbags.highlevel import AnyReader

        with AnyReader([SHARED]) as reader:
            conns = [c for c in reader.connections if c.topic == "/luminar_pointcloud"]
            for c, _, raw in reader.messages(connections=conns):
                return to_pointcloud2(from_pointcloud2(reader.deserialize(raw, c.msgtype))), "shared Luminar cloud"
    msg, _ = _cloud_msg(1, n_target, seed=3)
    return msg, "synthetic (shared data absent)"


def run(quick: bool = False):
    from mks.ros.pointcloud2 import MSGTYPE, from_pointcloud2, to_pointcloud2
    from mks.ros.typestore import typestore

    rows: list[Measurement] = []

    # 1. one big cloud
    h, w = (120, 160) if quick else (480, 640)
    msg, dt = _cloud_msg(h, w)
    case = f"PointCloud2 -> Frame, {h * w:,} points x 32 B"
    rows.append(measure(case, "mks from_pointcloud2", lambda: from_pointcloud2(msg), repeat=30, is_mks=True))
    rows.append(measure(case, "numpy frombuffer view (floor)",
                        lambda: np.frombuffer(msg.data, dtype=dt), repeat=30))

    def copy_fields():
        view = np.frombuffer(msg.data, dtype=dt)
        return {name: view[name].copy() for name in dt.names}

    rows.append(measure(case, "numpy: copy every field", copy_fields, repeat=30))
    frame = from_pointcloud2(msg)
    case = f"Frame -> PointCloud2, {h * w:,} points"
    rows.append(measure(case, "mks to_pointcloud2", lambda: to_pointcloud2(frame), repeat=10, is_mks=True))
    rows.append(measure(case, "rosbags serialize_cdr of it",
                        lambda: typestore().serialize_cdr(to_pointcloud2(frame), MSGTYPE), repeat=10))

    # 2. a whole bag
    n_msgs = 20 if quick else 100
    cloud, origin = _luminar_like()
    tmp = Path(tempfile.mkdtemp(prefix="mks-bench-ros-"))
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.rosbag2 import StoragePlugin, Writer

        bag = tmp / "clouds"
        with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as wr:
            conn = wr.add_connection("/points", MSGTYPE, typestore=typestore())
            raw = typestore().serialize_cdr(cloud, MSGTYPE)
            for i in range(n_msgs):
                wr.write(conn, 1_000_000_000 + i * 100_000_000, raw)

        def mks_decode():
            from mks.ros.bag import open_bag

            with open_bag(bag) as b:
                return sum(f.n for _, f in b.frames("/points"))

        def rosbags_decode():
            with AnyReader([bag], default_typestore=typestore()) as reader:
                return sum(reader.deserialize(r, c.msgtype).width for c, _, r in reader.messages())

        case = f"decode a bag of {n_msgs} clouds x {cloud.width:,} points ({origin})"
        rows.append(measure(case, "mks open_bag + frames", mks_decode, repeat=5, is_mks=True))
        rows.append(measure(case, "rosbags AnyReader + deserialize", rosbags_decode, repeat=5))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)

    # 3. TF lookups
    rows += _tf_rows(2_000 if quick else 20_000)
    return rows


def _tf_rows(n_lookups: int) -> list[Measurement]:
    from mks.ros.tf import TfBuffer

    rng = np.random.default_rng(5)
    tf = TfBuffer()
    stamps = np.arange(1000, dtype=np.int64) * 10_000_000  # 100 Hz for 10 s
    spatial = optional_import("scipy.spatial.transform")
    samples = {}
    for parent, child in (("map", "odom"), ("odom", "base_link")):
        q = rng.normal(size=(1000, 4))
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        t = rng.normal(size=(1000, 3))
        for s, qq, tt in zip(stamps, q, t):
            tf.add(parent, child, int(s), tt, qq)
        samples[child] = (q, t)
    tf.add("base_link", "laser", 0, (0.1, 0.0, 0.3), (0.0, 0.0, 0.0, 1.0), static=True)
    query = rng.integers(stamps[0], stamps[-1], size=n_lookups)
    query_list = [int(s) for s in query]

    def scalar():
        for s in query_list:
            tf.T_target_source("map", "laser", s)

    case = f"TF lookup map <- laser (2 moving + 1 static edges), {n_lookups:,} stamps"
    rows = [measure(case, "mks T_target_source (per stamp)", scalar, repeat=5, is_mks=True),
            measure(case, "mks T_target_source_many (vectorized)",
                    lambda: tf.T_target_source_many("map", "laser", query), repeat=5, is_mks=True)]
    rows[0].note = f"{n_lookups / rows[0].median_s:,.0f} lookups/s" if rows[0].median_s else ""
    if spatial is None:
        rows.append(measure(case, "scipy Slerp per stamp", None, note="scipy not installed"))
        return rows
    Rotation, Slerp = spatial.Rotation, spatial.Slerp
    sl = {c: (Slerp(stamps.astype(float), Rotation.from_quat(q)), t) for c, (q, t) in samples.items()}
    T_static = np.eye(4)
    T_static[:3, 3] = (0.1, 0.0, 0.3)

    def edge(child, s):
        slerp, t = sl[child]
        i = min(max(int(np.searchsorted(stamps, s)), 1), len(stamps) - 1)
        a = (s - stamps[i - 1]) / (stamps[i] - stamps[i - 1])
        T = np.eye(4)
        T[:3, :3] = slerp([float(s)]).as_matrix()[0]
        T[:3, 3] = t[i - 1] + a * (t[i] - t[i - 1])
        return T

    def scipy_lookups():
        for s in query_list[: max(1, len(query_list) // 10)]:
            edge("odom", s) @ edge("base_link", s) @ T_static

    m = measure(case + " (scipy: a tenth, scaled x10)", "scipy Slerp per stamp", scipy_lookups, repeat=3)
    if m.median_s is not None:
        m.median_s *= 10
        m.case = case
    rows.append(m)
    return rows
