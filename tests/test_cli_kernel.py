"""The kernel's commands: ``mks sensors``, ``mks acquire``, ``mks run``.

Oracles: synthetic frames written by the test (known rows and values), the paper's stated matches, and the
documented JSON layout.
"""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import mks.io
from mks.cli import main
from mks.frame import Frame

SPEC = """
[spec]
name = "cli-test"

[physical.laser]
driver = "file"
params = { path = "laser.npz" }
output = ["x", "y", "z", "intensity"]

[physical.stereo]
driver = "file"
params = { path = "stereo.npz" }
pose = { translation = [0.0, 0.0, 1.0] }
output = ["x", "y", "z", "intensity"]

[logical.cloud]
inputs = ["laser", "stereo"]
program = "fuse"
[[logical.cloud.alternates]]
inputs = ["stereo"]
program = "to_base"

[representation]
key = ["x", "y", "z"]
m = 4
threshold = 0.5

[models.bright]
sensor = "cloud"
reference = { x = "*", y = "*", z = "*", intensity = 10.0 }
tolerance = 0.5

[tasks.find_bright]
models = ["bright"]
action = "report"
"""


@pytest.fixture
def spec(tmp_path):
    pts = np.arange(12, dtype=np.float32).reshape(4, 3) / 10
    mks.io.write(Frame.from_xyz(pts, fields={"intensity": np.array([1, 10, 3, 10], dtype=np.float32)}),
                 tmp_path / "laser.npz")
    mks.io.write(Frame.from_xyz(pts[:3], fields={"intensity": np.array([10, 2, 2], dtype=np.float32)}),
                 tmp_path / "stereo.npz")
    path = tmp_path / "robot.toml"
    path.write_text(SPEC)
    return path


def test_sensors_lists_and_draws(spec, tmp_path, capsys):
    assert main(["sensors", str(spec)]) == 0
    out = capsys.readouterr().out
    assert "spec 'cli-test': valid" in out and "logical cloud: fuse(laser, stereo); alternate 1" in out
    assert main(["sensors", str(spec), "--dot", "-"]) == 0
    dot = capsys.readouterr().out
    assert dot.startswith("digraph mks {") and '"stereo" -> "cloud" [style=dashed, label="alt 1"];' in dot
    png = tmp_path / "graph.png"
    assert main(["sensors", str(spec), "--png", str(png)]) == 0
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert main(["sensors", str(spec), "--png", str(png)]) == 2  # refuses to overwrite
    assert "already exists" in capsys.readouterr().err
    assert main(["sensors", str(spec), "--json"]) == 0
    listing = json.loads(capsys.readouterr().out)
    assert [s["name"] for s in listing["sensors"]] == ["laser", "stereo", "cloud"]
    assert listing["models"][0]["reference"] == {"x": "*", "y": "*", "z": "*", "intensity": 10.0}


def test_sensors_examples_and_programs(capsys):
    assert main(["sensors", "--list-examples"]) == 0
    names = capsys.readouterr().out.split()
    assert {"paper-circles", "paper-nut", "paper-curvature", "drc-head", "active-search"} <= set(names)
    assert main(["sensors", "--programs"]) == 0
    out = capsys.readouterr().out
    assert "fuse (any inputs)" in out and "project (cloud, image)" in out and "sim:" in out


def test_acquire_writes_a_frame(spec, tmp_path, capsys):
    out = tmp_path / "cloud.npz"
    assert main(["acquire", str(spec), "cloud", "--out", str(out)]) == 0
    fr = mks.io.read(out)
    assert fr.n == 7 and fr.frame_id == "base"
    np.testing.assert_allclose(np.sort(fr["z"])[-3:], np.sort(np.arange(12).reshape(4, 3)[:3, 2] / 10 + 1.0),
                               atol=1e-6)
    assert main(["acquire", str(spec), "cloud", "--out", str(out)]) == 2
    assert main(["acquire", str(spec), "cloud", "--out", str(out), "--force", "--disable", "laser"]) == 0
    assert mks.io.read(out).n == 3
    assert "alternate" in capsys.readouterr().err
    assert main(["acquire", str(spec), "nope", "--out", str(tmp_path / "x.npz")]) == 2
    assert "unknown sensor 'nope'" in capsys.readouterr().err


def test_run_json_with_disable(spec, capsys):
    """Fused: laser rows 1 and 3 and stereo row 0 have intensity 10; with the laser disabled only stereo row 0."""
    assert main(["run", str(spec), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [m["row"] for m in out["matches"]["bright"]] == [1, 3, 4]
    assert out["events"] == [] and out["acquired_points"] == [7]
    assert main(["run", str(spec), "--task", "find_bright", "--disable", "laser", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert [m["row"] for m in out["matches"]["bright"]] == [0]
    kinds = [e["kind"] for e in out["events"]]
    assert kinds == ["disabled", "alternate"] and "alternate" in out["events"][1]["message"]
    assert out["acquired_points"] == [3]


def test_run_errors_are_one_line(spec, tmp_path, capsys):
    assert main(["run", str(spec), "--task", "nope"]) == 2
    assert "unknown task 'nope'" in capsys.readouterr().err
    assert main(["run", str(spec), "--disable", "lidar"]) == 2
    assert "unknown sensor 'lidar'" in capsys.readouterr().err
    bad = tmp_path / "bad.toml"
    bad.write_text(SPEC.replace('program = "fuse"', 'program = "fusion"'))
    assert main(["run", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("mks: error: ") and "[logical.cloud] program: unknown program 'fusion'" in err
    assert main(["run"]) == 2
    assert main(["run", "--example", "nope"]) == 2
    assert "unknown example 'nope'" in capsys.readouterr().err
    (tmp_path / "laser.npz").unlink()  # the primary's driver fails: the run still completes on the alternate
    assert main(["run", str(spec)]) == 0
    assert "failure laser" in capsys.readouterr().out


def test_run_example_subprocess_smoke():
    """One real process: the paper's nut example prints its JSON with object 8."""
    proc = subprocess.run([sys.executable, "-m", "mks", "run", "--example", "paper-nut", "--json"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert [m["object"] for m in out["matches"]["nut"]] == [8]
    assert set(out) >= {"matches", "events", "acquired_points"}
