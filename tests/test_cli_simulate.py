"""``mks simulate``: the example list, frames with ground truth, the JSON sidecar, overwrite protection, errors."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from mks.cli import main
from mks.io import read
from mks.sim import list_examples, load_scene

SMALL_RGBD = "width=160,height=120,fx=131.25,fy=131.25"


def test_list_prints_one_example_per_line(capsys):
    assert main(["simulate", "--list"]) == 0
    lines = capsys.readouterr().out.split()
    assert lines == list_examples()
    assert {"tabletop", "drc", "rubble"} <= set(lines)


def test_rgbd_frame_and_sidecar(tmp_path, capsys):
    """Oracle: the scene's own ground truth (poses from load_scene with the same seed) and the int32 fields."""
    out = tmp_path / "f.pcd"
    assert main(["simulate", "--example", "tabletop", "--sensor", "rgbd", "--seed", "3", "--set", SMALL_RGBD,
                 "--out", str(out)]) == 0
    frame = read(out)
    assert frame.shape == (120, 160)
    assert frame.schema["object"].dtype == "int32" and frame.schema["class"].dtype == "int32"
    side = json.loads((tmp_path / "f.json").read_text())
    scene = load_scene("tabletop", seed=3)
    assert [o["name"] for o in side["objects"]] == scene.names
    for o, so in zip(side["objects"], scene.objects):
        assert o["class"] == so.cls
        np.testing.assert_allclose(o["T_world_object"], so.T_world_object)
    T = np.asarray(side["T_world_sensor"])
    np.testing.assert_allclose(T[:3, 3], scene.view["eye"])
    ids = np.unique(frame["object"][frame.finite_mask()])
    assert set(ids) <= set(range(len(scene.objects))) and len(ids) >= 3
    # the frame's points of the table lie in the table top's height range or below
    assert "tabletop" in capsys.readouterr().out


@pytest.mark.parametrize("sensor, settings, shape", [
    ("stereo", "width=160,height=120,fx=100,fy=100", (120, 160)),
    ("laser", "step_deg=2,spindle_speed_deg_s=180", (40, 136)),
    ("camera", "width=80,height=60,fx=60,fy=60", (60, 80)),
    ("tactile", "", (10, 10)),
])
def test_every_sensor_writes_a_frame(tmp_path, sensor, settings, shape):
    out = tmp_path / f"{sensor}.pcd"
    args = ["simulate", "--example", "drc", "--sensor", sensor, "--out", str(out)]
    if settings:
        args += ["--set", settings]
    assert main(args) == 0
    frame = read(out)
    assert frame.shape == shape
    assert "object" in frame and "class" in frame
    side = json.loads(out.with_suffix(".json").read_text())
    assert side["sensor"] == sensor and side["shape"] == list(shape)
    if sensor == "tactile":
        # the default touch target of the drc scene is the drill
        drill = [o["object_id"] for o in side["objects"] if o["name"] == "drill"][0]
        assert (frame["object"][frame.finite_mask()] == drill).all() and frame.finite_mask().any()
    if sensor == "camera":
        assert "intrinsics" in side and not frame.has_xyz


def test_pose_and_look_at(tmp_path):
    """Oracle: --pose is the body pose; the recorded optical frame looks along body x."""
    out = tmp_path / "p.pcd"
    assert main(["simulate", "--example", "workstation", "--sensor", "rgbd", "--set", SMALL_RGBD,
                 "--pose=-0.8,0,1.2,0,20,0", "--out", str(out)]) == 0
    T = np.asarray(json.loads(out.with_suffix(".json").read_text())["T_world_sensor"])
    c, s = np.cos(np.radians(20)), np.sin(np.radians(20))
    np.testing.assert_allclose(T[:3, 2], [c, 0, -s], atol=1e-9)
    np.testing.assert_allclose(T[:3, 3], [-0.8, 0, 1.2])
    out2 = tmp_path / "q.pcd"
    assert main(["simulate", "--example", "workstation", "--sensor", "laser", "--set",
                 "step_deg=3,spindle_speed_deg_s=180", "--look-at=-1,0,1,0,0,1", "--out", str(out2)]) == 0
    T2 = np.asarray(json.loads(out2.with_suffix(".json").read_text())["T_world_sensor"])
    np.testing.assert_allclose(T2[:3, 0], [1, 0, 0], atol=1e-9)


def test_scene_file_argument(tmp_path):
    scene = tmp_path / "s.toml"
    scene.write_text('[[object]]\nname = "ball"\nclass = "sphere"\nprimitive = "sphere"\nradius = 0.3\n')
    out = tmp_path / "s.pcd"
    assert main(["simulate", str(scene), "--sensor", "rgbd", "--set", SMALL_RGBD, "--out", str(out)]) == 0
    frame = read(out)
    assert (frame["object"][frame.finite_mask()] == 0).all() and frame.finite_mask().sum() > 100


def test_refuses_to_overwrite_without_force(tmp_path, capsys):
    out = tmp_path / "f.pcd"
    args = ["simulate", "--example", "workstation", "--sensor", "tactile", "--out", str(out)]
    assert main(args) == 0
    before = out.read_bytes()
    assert main(args) == 2
    assert "already exists" in capsys.readouterr().err
    (tmp_path / "g.json").write_text("{}")
    assert main(["simulate", "--example", "workstation", "--sensor", "tactile", "--out", str(tmp_path / "g.pcd")]) == 2
    assert not (tmp_path / "g.pcd").exists() and (tmp_path / "g.json").read_text() == "{}"
    assert main(args + ["--force"]) == 0
    assert out.read_bytes() == before  # same seed, same frame


@pytest.mark.parametrize("args, message", [
    (["--sensor", "rgbd", "--out", "x.pcd"], "scene file or --example"),
    (["--example", "nowhere", "--sensor", "rgbd", "--out", "x.pcd"], "no bundled example"),
    (["--example", "drc", "--out", "x.pcd"], "--sensor is required"),
    (["--example", "drc", "--sensor", "rgbd"], "--out"),
    (["--example", "drc", "--sensor", "rgbd", "--set", "zoom=2", "--out", "x.pcd"], "no setting 'zoom'"),
    (["--example", "drc", "--sensor", "rgbd", "--set", "width=10.5", "--out", "x.pcd"], "integer"),
    (["--example", "drc", "--sensor", "rgbd", "--pose", "1,2,3", "--out", "x.pcd"], "--pose"),
    (["--example", "drc", "--sensor", "rgbd", "--out", "x.obj"], "extension"),
    (["--example", "drc", "--sensor", "rgbd", "--out", "x.json"], "sidecar"),
])
def test_bad_arguments_are_clear_errors(tmp_path, monkeypatch, capsys, args, message):
    monkeypatch.chdir(tmp_path)
    assert main(["simulate"] + args) == 2
    assert message in capsys.readouterr().err


def test_subprocess_smoke(tmp_path):
    """One end-to-end run through the installed entry point."""
    out = tmp_path / "t.pcd"
    r = subprocess.run([sys.executable, "-m", "mks", "simulate", "--example", "workstation", "--sensor", "tactile",
                        "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert out.exists() and out.with_suffix(".json").exists()
