"""The ``bag`` driver and ``mks run`` on bags. Oracles: the messages written into a crafted bag (their order,
stamps and points), hand-composed TF, rosbags reading the recorded mcap back, and rosbags' read of the shared
TurtleBot 4 bag for the bundled ``bag-scan`` example."""
from __future__ import annotations

import json
import types
from pathlib import Path

import numpy as np
import pytest

from mks.cli import main
from mks.errors import ConfigError
from mks.frame import Frame
from mks.ros.record import McapRecorder
from mks.sensors.driver import Acquisition, EndOfStream
from mks.sensors.drivers.bag import BagDriver, BagSettings

STAMPS = [1_000_000_000 + k * 250_000_000 for k in range(5)]


def _T(x, y=0.0, z=0.0):
    T = np.eye(4)
    T[:3, 3] = (x, y, z)
    return T


def _cloud(k: int) -> Frame:
    rng = np.random.default_rng(k)
    # Two blobs: a 0.3 m one at x = 2 and, from message 2 on, a 1.0 m long bar at y = 3.
    a = rng.uniform(-0.15, 0.15, size=(60, 3)) + [2.0, 0.0, 0.0]
    parts = [a]
    if k >= 2:
        bar = np.column_stack([np.linspace(-0.5, 0.5, 80), np.full(80, 3.0), np.zeros(80)])
        parts.append(bar)
    xyz = np.vstack(parts).astype(np.float32)
    return Frame.from_xyz(xyz, frame_id="lidar", stamp=STAMPS[k] * 1e-9)


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("bags") / "drive.mcap"
    with McapRecorder(path) as rec:
        rec.transforms([("base_link", "lidar", _T(0.5, 0.0, 0.2))], stamp_ns=STAMPS[0])
        for k, s in enumerate(STAMPS):
            rec.transforms([("odom", "base_link", _T(0.1 * k))], stamp_ns=s, static=False)
            rec.cloud("/points", _cloud(k), stamp_ns=s)
    return path


def _read(driver, k):
    return driver.read(Acquisition(k, k * 0.1))


def test_frames_in_order_with_their_stamps_then_end_of_stream(bag):
    d = BagDriver(bag, BagSettings(path=str(bag), topic="/points"))
    for k in range(5):
        f = _read(d, k)
        assert f.meta["stamp_ns"] == STAMPS[k] == d.last_stamp_ns
        assert np.array_equal(f.xyz, _cloud(k).xyz)
    assert _read(d, 4) is _read(d, 4)  # the same acquisition index: the same frame
    with pytest.raises(EndOfStream):
        _read(d, 5)
    assert np.array_equal(_read(d, 1).xyz, _cloud(1).xyz)  # going back restarts
    d.close()


def test_target_frame_every_window_and_loop(bag):
    d = BagDriver(bag, BagSettings(path=str(bag), topic="/points", frame="odom", every=2, start=0.2, loop=True))
    # window from 0.2 s after the bag's first message: messages 1..4; every 2nd: messages 1 and 3, then loop
    got = [_read(d, k).meta["stamp_ns"] for k in range(5)]
    assert got == [STAMPS[1], STAMPS[3], STAMPS[1], STAMPS[3], STAMPS[1]]
    f = _read(d, 1)
    T = _T(0.1 * 3) @ _T(0.5, 0.0, 0.2)  # odom <- base_link (message 3) <- lidar, composed by hand
    assert np.allclose(f.xyz, _cloud(3).xyz @ T[:3, :3].T + T[:3, 3], atol=1e-5)
    assert np.allclose(f.T_frame_sensor, T)
    d.close()


def test_rate_waits_for_the_recorded_pace(bag, monkeypatch):
    import mks.sensors.drivers.bag as mod

    clock = {"t": 100.0}
    sleeps = []
    monkeypatch.setattr(mod.time, "monotonic", lambda: clock["t"])
    monkeypatch.setattr(mod.time, "sleep", lambda s: sleeps.append(round(s, 6)))
    d = BagDriver(bag, BagSettings(path=str(bag), topic="/points", rate="recorded"))
    for k in range(3):
        _read(d, k)
    assert sleeps == [0.25, 0.5]  # due at 0.25 s and 0.5 s after the first message; the clock stood still
    sleeps.clear()
    d = BagDriver(bag, BagSettings(path=str(bag), topic="/points", rate=10.0))
    for k in range(3):
        _read(d, k)
    assert sleeps == [0.1, 0.2]


@pytest.mark.parametrize("params, words", [
    ({"rate": "slow"}, "'fast', 'recorded'"), ({"rate": -1.0}, "> 0 Hz"), ({"every": 0}, "every"),
    ({"start": 2.0, "end": 1.0}, "start <= end"),
])
def test_bad_settings(params, words):
    with pytest.raises(ConfigError, match=words):
        BagSettings(path="x.bag", topic="/p", **params)


SPEC = """
[spec]
name = "crafted-bag"

[physical.lidar]
driver = "bag"
rate = 4.0
output = ["x", "y", "z"]
params = {{ path = "{bag}", topic = "/points", frame = "base_link" }}

[logical.objects]
inputs = ["lidar"]
program = "euclidean_clusters"
params = {{ tolerance = 0.1, min_size = 10 }}

[logical.descriptions]
inputs = ["objects"]
program = "segment_features"
params = {{ min_points = 10 }}

[representation]
key = ["x", "y", "z"]
m = 12
threshold = 0.2

[models.bar]
sensor = "descriptions"
reference = {{ x = "*", y = "*", z = "*", length = 1.0 }}
scales = {{ length = 0.1 }}
tolerance = 1.0

[tasks.find_bar]
models = ["bar"]
"""


def test_run_reports_every_message_and_records_mcap(bag, tmp_path, capsys):
    from rosbags.highlevel import AnyReader

    spec = tmp_path / "spec.toml"
    spec.write_text(SPEC.format(bag=bag.name))
    (tmp_path / bag.name).symlink_to(bag)
    out = tmp_path / "out.mcap"
    code = main(["run", str(spec), "--json", "--record", str(out)])
    captured = capsys.readouterr()
    assert code == 0, captured.err
    d = json.loads(captured.out)
    assert [f["stamp_ns"] for f in d["frames"]] == STAMPS
    # the bar appears from message 2 on, 1.0 m long, at y = 3 in base_link
    assert [len(f["matches"]["bar"]) for f in d["frames"]] == [0, 0, 1, 1, 1]
    m = d["frames"][2]["matches"]["bar"][0]
    assert m["length"] == pytest.approx(1.0, abs=0.02) and m["y"] == pytest.approx(3.0, abs=0.01)
    with AnyReader([out]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        for c, _, raw in reader.messages():
            reader.deserialize(raw, c.msgtype)  # every message decodes
    assert counts["/mks/objects"] == 5 and counts["/mks/bar/poses"] == 3 and counts["/mks/bar/markers"] == 5
    assert counts["/tf_static"] == 1
    # not overwritten without --force
    assert main(["run", str(spec), "--record", str(out)]) == 2
    assert "exists" in capsys.readouterr().err


def test_single_shot_json_is_unchanged_without_a_bag(capsys):
    assert main(["run", "--example", "paper-nut", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert "frames" not in d and d["task"] == "find_nut" and "matches" in d


def test_bundled_bag_scan_on_the_shared_bag(shared_data, capsys):
    from rosbags.highlevel import AnyReader

    from mks.ros.typestore import typestore

    path = Path(shared_data) / "bags" / "turtlebot4"
    assert main(["run", "--example", "bag-scan", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    with AnyReader([path], default_typestore=typestore()) as reader:
        conns = [c for c in reader.connections if c.topic == "/scan"]
        stamps = []
        for c, _, raw in reader.messages(connections=conns):
            h = reader.deserialize(raw, c.msgtype).header.stamp
            stamps.append(h.sec * 10**9 + h.nanosec)
    assert [f["stamp_ns"] for f in d["frames"]] == stamps[::30]
    assert all(set(f) == {"stamp_ns", "matches", "events"} for f in d["frames"])
    assert sum(len(f["matches"]["wall"]) for f in d["frames"]) > 0


def test_bundled_bag_scan_without_the_data_fails_in_one_line(monkeypatch, tmp_path, capsys):
    import mks.sensors.drivers.bag as mod

    monkeypatch.setattr(mod, "data_roots", lambda: [tmp_path])
    assert main(["run", "--example", "bag-scan"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "real data is not here" in err[0] and "mks data fetch bags/turtlebot4" in err[0]


def test_record_demo_result(tmp_path):
    """``mks demo --record`` writes what a demo result holds (a stand-in result: the demo itself is slow)."""
    from rosbags.highlevel import AnyReader

    from mks.cli.bag import record_demo

    rng = np.random.default_rng(0)
    xyz = np.vstack([rng.normal(size=(50, 3)) * 0.05 + [1, 0, 0], rng.normal(size=(40, 3)) * 0.05 + [0, 1, 0]])
    frame = Frame.from_xyz(xyz.astype(np.float32), frame_id="base", fields={
        "segment": np.repeat([0, 1], [50, 40]).astype(np.int32), "class": np.repeat([2, 0], [50, 40]).astype(np.int32)})
    T_det = _T(1.0, 0.0, 0.5)
    result = types.SimpleNamespace(frame=frame, T_world_frame=_T(0, 0, 0.5), report={
        "objects": [{"segment": 0, "class": "drill"}, {"segment": 1, "class": "box"}],
        "detections": [{"class": "drill", "T_world_object": T_det.tolist(), "score": 0.9}]})
    out = tmp_path / "demo.mcap"
    record_demo(out, result)
    with AnyReader([out]) as reader:
        msgs = {}
        for c, _, raw in reader.messages():
            msgs.setdefault(c.topic, []).append(reader.deserialize(raw, c.msgtype))
    assert set(msgs) == {"/tf_static", "/mks/classified", "/mks/objects/poses", "/mks/objects/markers",
                         "/mks/detections/poses", "/mks/detections/markers"}
    texts = sorted(m.text for m in msgs["/mks/objects/markers"][0].markers if m.text)
    assert texts == ["box", "drill"]
    det = msgs["/mks/detections/poses"][0].pose.position
    assert (det.x, det.y, det.z) == (1.0, 0.0, 0.5)
