"""``mks train`` and ``mks detect`` in-process (one subprocess smoke test), on the PCL data of ../shared/data."""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import mks.io
from mks.cli import main
from mks.frame import Frame
from mks.transform import rotation_angle_deg

T_BUN4_BUN0 = np.array([[0.825336, 0, -0.564642, 0.037267], [0, 1, 0, 0],
                        [0.564642, 0, 0.825336, 0.038325], [0, 0, 0, 1]])


@pytest.fixture(scope="module")
def pcl(shared_data):
    return shared_data / "pcl"


def test_train_then_detect_json(tmp_path, pcl, capsys):
    """Oracle: the data README (milk's pose in the scene is the identity, exactly one instance) and the JSON
    layout the issue specifies."""
    model = tmp_path / "milk.ppf.npz"
    assert main(["train", str(pcl / "milk.pcd"), "--out", str(model)]) == 0
    assert "model points" in capsys.readouterr().out
    assert main(["detect", "--model", str(model), "--scene", str(pcl / "milk_cartoon_all_small_clorox.pcd"),
                 "--json", "-"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"instances", "seconds", "verification"} and set(out["seconds"]) == {"train", "match",
                                                                                           "refine"}
    assert out["verification"] == "occlusion"  # the organized scene has its sensor: occlusion-aware by default
    assert len(out["instances"]) == 1
    inst = out["instances"][0]
    assert set(inst) == {"T_scene_model", "score", "inlier_fraction", "plain_score", "occlusion"}
    T = np.array(inst["T_scene_model"])
    assert T.shape == (4, 4) and np.allclose(T[3], [0, 0, 0, 1])
    assert rotation_angle_deg(T, np.eye(4)) < 5 and np.linalg.norm(T[:3, 3]) < 0.01
    assert 0.5 <= inst["score"] <= 1 and 0 <= inst["inlier_fraction"] <= 1


def test_model_scale_json_file_and_refusals(tmp_path, pcl, capsys):
    """Oracle: PCL's T(bun0 -> bun4). The model, stored in millimetres, is brought to metres by --model-scale;
    existing outputs are refused without --force."""
    b0 = mks.io.read(pcl / "bun0.pcd")
    mm = tmp_path / "bun0_mm.pcd"
    mks.io.write(Frame.from_xyz(b0.xyz * 1000.0, normals=b0.normals), mm)
    out = tmp_path / "poses.json"
    args = ["detect", "--model", str(mm), "--scene", str(pcl / "bun4.pcd"), "--model-scale", "0.001",
            "--json", str(out)]
    assert main(args) == 0
    T = np.array(json.loads(out.read_text())["instances"][0]["T_scene_model"])
    assert rotation_angle_deg(T, T_BUN4_BUN0) < 5
    capsys.readouterr()
    assert main(args) == 2
    assert "already exists" in capsys.readouterr().err
    assert main(args + ["--force"]) == 0
    trained = tmp_path / "m.ppf.npz"
    assert main(["train", str(mm), "--out", str(trained), "--model-scale", "0.001"]) == 0
    assert main(["train", str(mm), "--out", str(trained)]) == 2
    assert "already exists" in capsys.readouterr().err
    # A saved model detects like the cloud it came from; plain output lists the instance.
    assert main(["detect", "--model", str(trained), "--scene", str(pcl / "bun4.pcd")]) == 0
    text = capsys.readouterr().out
    assert "instance 1: score" in text and "seconds: train" in text


def test_bad_inputs(tmp_path, pcl, capsys):
    """Oracle: the CLI contract: bad input exits 2 with one 'mks: error:' line naming the problem."""
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"PK\x03\x04 not really")
    scene = str(pcl / "bun4.pcd")
    assert main(["detect", "--model", str(junk), "--scene", scene]) == 2
    assert "junk.npz" in capsys.readouterr().err
    assert main(["detect", "--model", str(tmp_path / "missing.ply"), "--scene", scene]) == 2
    assert "mks: error:" in capsys.readouterr().err
    assert main(["detect", "--model", str(pcl / "bun0.pcd"), "--scene", scene, "--model-scale", "-1"]) == 2
    assert "--model-scale" in capsys.readouterr().err
    assert main(["detect", "--model", str(pcl / "bun0.pcd"), "--scene", scene, "--viewpoint", "1,2"]) == 2
    assert "--viewpoint" in capsys.readouterr().err


def test_the_segment_test_flag(tmp_path, pcl, capsys):
    """Oracle: the data README (the milk carton stands on the table of the PCL tabletop scene). The table and
    the carton are one Euclidean cluster, so the segment test refuses the right pose, naming its reason; bad
    values and the correspondence-grouping method are refused naming the flag."""
    args = ["detect", "--model", str(pcl / "milk.pcd"), "--scene", str(pcl / "milk_cartoon_all_small_clorox.pcd")]
    assert main(args + ["--min-segment-explained", "0.85", "--json", "-"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["instances"] == []
    best = out["best_rejected"]
    assert best["reason"] == "segment" and 0 <= best["segment_explained"] < 0.85
    T = np.array(best["T_scene_model"])
    assert rotation_angle_deg(T, np.eye(4)) < 5 and np.linalg.norm(T[:3, 3]) < 0.01  # right, and refused
    assert main(args + ["--min-segment-explained", "0.85"]) == 0
    assert "rejected: it leaves most of the scene segments it lies on unexplained" in capsys.readouterr().out
    for bad in (["--min-segment-explained", "1.5"], ["--min-segment-explained", "0.5", "--method", "cg"]):
        assert main(args + bad) == 2
        err = capsys.readouterr().err
        assert "mks: error: --min-segment-explained" in err and "milk.pcd" not in err


def test_help_subprocess():
    """Oracle: the installed entry point runs and documents the JSON output."""
    out = subprocess.run([sys.executable, "-m", "mks", "detect", "--help"], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0 and "T_scene_model" in out.stdout and "--model-scale" in out.stdout
