"""Spindle assembly. Oracle: a spinning 2-D laser simulated in the test inside an axis-aligned box room (each
beam ray-cast analytically at its own time); every assembled point must lie on the room's walls, which fails if
beams are posed at the scan's stamp instead of their own time."""
from __future__ import annotations

import numpy as np
import pytest

from mks.errors import ConfigError, InputError
from mks.ros.spindle import AngleSeries, SpindleSettings, assemble_spindle, joint_pose, tf_pose
from mks.ros.tf import TfBuffer, matrix_to_quaternion
from mks.ros.typestore import make_header, msg_type

ROOM_LO, ROOM_HI = np.array([-4.0, -5.0, -1.0]), np.array([4.0, 5.0, 2.0])
OMEGA = np.pi  # rad/s: half a turn per second
# The laser scans in its x-y plane; its y axis is the spindle (base x) axis, so the scan plane holds the axis.
T_SPINDLE_LASER = np.array([[0, 1, 0, 0], [1, 0, 0, 0], [0, 0, -1, 0], [0, 0, 0, 1.0]])
T_SPINDLE_LASER[:3, 3] = (0.0, 0.05, 0.0)


def _rot_x(theta):
    c, s = np.cos(theta), np.sin(theta)
    R = np.eye(4)
    R[1:3, 1:3] = [[c, -s], [s, c]]
    return R


def _cast(origin, d):
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.concatenate([(ROOM_LO - origin) / d, (ROOM_HI - origin) / d])
    return np.min(s[s > 1e-9])


def _scans(duration_s=3.6, rate=40.0, beams=181):
    ls = msg_type("sensor_msgs/msg/LaserScan")
    out = []
    tinc = 1.0 / rate / beams
    for k in range(int(duration_s * rate)):
        stamp = 1_000_000_000 + int(k / rate * 1e9)
        angles = -np.pi / 2 + np.arange(beams) * (np.pi / (beams - 1))
        ranges = []
        for i, a in enumerate(angles):
            t = (stamp - 1_000_000_000) * 1e-9 + i * tinc
            T = _rot_x(OMEGA * t) @ T_SPINDLE_LASER
            ranges.append(_cast(T[:3, 3], T[:3, :3] @ [np.cos(a), np.sin(a), 0.0]))
        out.append(ls(header=make_header(stamp, "laser"), angle_min=-np.pi / 2, angle_max=np.pi / 2,
                      angle_increment=np.pi / (beams - 1), time_increment=tinc, scan_time=1 / rate, range_min=0.1,
                      range_max=30.0, ranges=np.array(ranges, np.float32), intensities=np.zeros(0, np.float32)))
    return out


def _joint_states(duration_s=3.7, rate=50.0):
    js = msg_type("sensor_msgs/msg/JointState")
    out = []
    for k in range(int(duration_s * rate) + 1):
        t = k / rate
        wrapped = (OMEGA * t + np.pi) % (2 * np.pi) - np.pi  # as a driver reports it
        out.append(js(header=make_header(1_000_000_000 + int(round(t * 1e9)), ""), name=["other", "motor_joint"],
                      position=np.array([0.0, wrapped]), velocity=np.zeros(2), effort=np.zeros(2)))
    return out


def _on_walls(xyz, tol=2e-3):
    d = np.minimum(np.abs(xyz - ROOM_LO), np.abs(xyz - ROOM_HI)).min(axis=1)
    return d < tol


@pytest.fixture(scope="module")
def scans():
    return _scans()


def test_joint_state_assembly_puts_every_beam_on_the_walls(scans):
    angle = AngleSeries.from_joint_states(_joint_states(), "motor_joint")
    clouds = assemble_spindle(scans, angle=angle, target_frame="base",
                              pose=joint_pose(angle, axis=(1, 0, 0), T_spindle_laser=T_SPINDLE_LASER),
                              include_partial=True)
    assert len(clouds) == 4  # 3.6 s at half a turn per second: three complete half turns and a partial
    assert [c.meta["complete"] for c in clouds] == [True, True, True, False]
    for c in clouds[:3]:
        assert 0.97 * 40 * 181 < c.n <= 40 * 181 + 181
        span = c["spindle_angle"].max() - c["spindle_angle"].min()
        assert np.pi - 0.05 < span <= np.pi + 1e-6
        assert _on_walls(c.xyz.astype(np.float64)).all()
        assert c.frame_id == "base"
    # the same beams posed at their scan's stamp are not on the walls: the test can fail
    one = assemble_spindle(scans[:1], angle=angle, pose=lambda t: joint_pose(
        angle, axis=(1, 0, 0), T_spindle_laser=T_SPINDLE_LASER)(np.full_like(t, t[0])), target_frame="base",
        include_partial=True)[0]
    assert not _on_walls(one.xyz.astype(np.float64)).all()


def test_tf_assembly_matches_joint_assembly(scans):
    tf = TfBuffer()
    for k in range(0, 186):
        t = k / 50
        T = _rot_x(OMEGA * t)
        tf.add("base", "spindle", 1_000_000_000 + int(round(t * 1e9)), T[:3, 3], matrix_to_quaternion(T[:3, :3]))
    tf.add_matrix("spindle", "laser", 0, T_SPINDLE_LASER, static=True)
    angle_tf = AngleSeries.from_tf(tf, "spindle")
    by_tf = assemble_spindle(scans, angle=angle_tf, pose=tf_pose(tf, "base", "laser"), target_frame="base")
    angle = AngleSeries.from_joint_states(_joint_states(), "motor_joint")
    by_joint = assemble_spindle(scans, angle=angle, target_frame="base",
                                pose=joint_pose(angle, axis=(1, 0, 0), T_spindle_laser=T_SPINDLE_LASER))
    assert len(by_tf) == len(by_joint) == 3
    for a, b in zip(by_tf, by_joint):
        assert a.n == b.n
        assert np.allclose(a.xyz, b.xyz, atol=1e-4)


def test_full_turns_and_settings():
    with pytest.raises(ConfigError, match="half"):
        SpindleSettings(per="quarter")
    with pytest.raises(InputError, match="motor"):
        AngleSeries.from_joint_states(_joint_states(0.1), "motor")
    angle = AngleSeries.from_joint_states(_joint_states(), "motor_joint")
    with pytest.raises(InputError, match="outside the angle samples"):
        angle([0])
    scans = _scans(duration_s=2.2, beams=31)
    clouds = assemble_spindle(scans, angle=angle, pose=joint_pose(angle, T_spindle_laser=T_SPINDLE_LASER),
                              target_frame="base", settings=SpindleSettings(per="full"))
    assert len(clouds) == 1
    assert 2 * np.pi - 0.1 < np.ptp(clouds[0]["spindle_angle"]) <= 2 * np.pi + 1e-6


def test_cli_export_assembles_a_spindle_bag(tmp_path, capsys):
    """``mks bag export --assemble-spindle``: angle from JointState, each beam posed by TF at its own time."""
    import json

    import mks.io
    from mks.cli import main
    from mks.ros.record import McapRecorder

    scans = _scans(duration_s=2.3, beams=61)
    bag = tmp_path / "spin.mcap"
    with McapRecorder(bag) as rec:
        rec.transforms([("spindle", "laser", T_SPINDLE_LASER)], stamp_ns=1_000_000_000)
        for js in _joint_states(2.4):
            stamp = js.header.stamp.sec * 10**9 + js.header.stamp.nanosec
            rec.write("/joint_states", "sensor_msgs/msg/JointState", js, stamp)
            t = (stamp - 1_000_000_000) * 1e-9
            rec.transforms([("base", "spindle", _rot_x(OMEGA * t))], stamp_ns=stamp, static=False)
        for s in scans:
            rec.write("/scan", "sensor_msgs/msg/LaserScan", s, s.header.stamp.sec * 10**9 + s.header.stamp.nanosec)
    out = tmp_path / "clouds"
    code = main(["bag", "export", str(bag), "--topic", "/scan", "--out", str(out), "--assemble-spindle",
                 "motor_joint", "--frame", "base", "--format", "npz"])
    assert code == 0, capsys.readouterr().err
    index = json.loads((out / "index.json").read_text())
    assert index["frame"] == "base" and index["assembled"] == {"joint": "motor_joint", "per": "half"}
    assert len(index["messages"]) == 3  # two complete half turns and the turn in progress
    for entry in index["messages"]:
        cloud = mks.io.read(out / entry["file"])
        assert cloud.n == entry["points"] > 0
        assert _on_walls(cloud.xyz.astype(np.float64)).all()
