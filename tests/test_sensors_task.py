"""Tasks: which sensors the kernel resolves, what the passes report, and PPF models given by file.

Oracles: synthetic frames with known values (the rows that must match), and a known rigid transform of the
sampled model mesh (the PPF pose).
"""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

import mks.io
from mks.errors import ConfigError
from mks.frame import Frame
from mks.sensors.kernel import Kernel
from mks.sensors.spec import parse_spec
from mks.sim.poses import look_at


@pytest.fixture
def coloured(tmp_path, rng):
    """A laser (x y z), a camera image (rgb) and a logical sensor that colours the laser points."""
    h, w = 30, 40
    rgb = np.zeros((h * w, 3), dtype=np.uint8)
    rgb[:, 0] = 200
    mks.io.write(Frame({"rgb": rgb}, shape=(h, w)), tmp_path / "cam.npz")
    pts = np.column_stack([rng.uniform(-0.3, 0.3, 50), rng.uniform(-0.2, 0.2, 50), np.zeros(50)])
    mks.io.write(Frame.from_xyz(pts.astype(np.float32), fields={"intensity": np.arange(50, dtype=np.float32)}),
                 tmp_path / "laser.npz")
    doc = {
        "physical": {
            "laser": {"driver": "file", "params": {"path": "laser.npz"}, "output": ["x", "y", "z", "intensity"]},
            "camera": {"driver": "file", "params": {"path": "cam.npz"}, "output": ["rgb"],
                       "pose": {"matrix": look_at([0, 0, 1.0], [0, 0, 0], up=[0, 1, 0]).tolist()}},
        },
        "logical": {
            "laser_base": {"inputs": ["laser"], "program": "to_base"},
            "coloured": {"inputs": {"cloud": "laser_base", "image": "camera"}, "program": "project",
                         "params": {"K": [40.0, 40.0, 19.5, 14.5], "occlusion_tolerance": None}},
        },
        "models": {
            "seven": {"reference": {"intensity": 7.0}, "tolerance": 0.5},
            "red": {"reference": {"rgb": 1.0, "intensity": 3.0}, "tolerance": 0.5},
        },
        "tasks": {
            "colours": {"features": ["rgb"], "action": "report"},
            "seven": {"models": ["seven"], "action": "count", "iterations": 2},
        },
    }
    return doc, tmp_path


def test_missing_feature_activates_the_camera(coloured):
    """A task needing rgb resolves to the sensor that provides it: the camera is activated with the laser."""
    doc, base = coloured
    del doc["models"]["red"]
    k = Kernel.load(parse_spec(doc, base_dir=base))
    res = k.run_task("colours")
    assert res.sensors == {"features": "coloured"}
    assert res.plan == ["laser", "laser_base", "camera", "coloured"]
    assert res.passes[0].answer["features"]["fields"] == ["rgb"]
    assert 0 < res.passes[0].answer["features"]["rows"] <= 50


def test_model_sensor_resolved_by_fields_and_passes(coloured):
    """'seven' defines only intensity: the most derived sensor that has it (coloured) is chosen; intensity 7 is
    laser row 7, which the camera sees; two passes, each a new frame, count 1."""
    doc, base = coloured
    del doc["models"]["red"]
    k = Kernel.load(parse_spec(doc, base_dir=base))
    res = k.run_task("seven")
    assert res.sensors == {"seven": "coloured"}
    assert [p.answer["seven"]["count"] for p in res.passes] == [1, 1]
    assert res.to_dict(action="count")["matches"] == {"seven": 1}
    assert res.acquired_points == [50 + 1200, 50 + 1200]
    assert k.counts["laser"] == 2  # a new frame per pass
    coloured_frame = k.acquire("coloured")
    assert coloured_frame["intensity"][res.matches["seven"][0]["row"]] == 7.0


def test_model_fields_no_sensor_provides(coloured):
    doc, base = coloured
    doc["models"]["red"]["reference"] = {"temperature": 1.0}
    doc["tasks"]["colours"] = {"models": ["red"]}
    k = Kernel.load(parse_spec(doc, base_dir=base))
    with pytest.raises(ConfigError, match=r"no sensor's output vector holds the model's fields \['temperature'\]"):
        k.run_task("colours")
    with pytest.raises(ConfigError, match="unknown task 'nope'"):
        k.run_task("nope")
    with pytest.raises(ConfigError, match="name one"):
        k.run_task()


def test_ambiguous_model_sensor_is_an_error(tmp_path):
    mks.io.write(Frame.from_xyz(np.zeros((2, 3), dtype=np.float32)), tmp_path / "a.npz")
    doc = {"physical": {"a": {"driver": "file", "params": {"path": "a.npz"}, "output": ["x", "y", "z"]}},
           "logical": {"p": {"inputs": ["a"], "program": "to_base"}, "q": {"inputs": ["a"], "program": "to_base"}},
           "models": {"m": {"reference": {"z": 0.0}, "tolerance": 0.1}},
           "tasks": {"t": {"models": ["m"]}}}
    k = Kernel.load(parse_spec(doc, base_dir=tmp_path))
    with pytest.raises(ConfigError, match=r"sensors \['p', 'q'\] all provide the fields \['z'\]; name one"):
        k.run_task()


@pytest.mark.slow
def test_ppf_model_by_file(tmp_path):
    """A PPF model given by a mesh file finds its instance; the pose comes back in the base frame."""
    mesh = trimesh.creation.box(extents=[0.12, 0.08, 0.05])
    mesh.export(tmp_path / "box.ply")
    samples = mks.io.sample_mesh(mesh, 1500, seed=0)
    T = np.eye(4)
    T[:3, 3] = [0.5, 0.2, 0.3]
    scene = samples.transformed(T)
    mks.io.write(Frame.from_xyz(np.asarray(scene.xyz, np.float32), normals=np.asarray(scene.normals, np.float32)),
                 tmp_path / "scene.npz")
    doc = {"physical": {"cloud": {"driver": "file", "params": {"path": "scene.npz"}, "pose": {"translation": [0, 0, 1]},
                                  "output": ["x", "y", "z", "normal_x", "normal_y", "normal_z"]}},
           "models": {"box": {"kind": "ppf", "file": "box.ply", "sensor": "cloud"}},
           "tasks": {"find": {"models": ["box"], "action": "locate"}}}
    res = Kernel.load(parse_spec(doc, base_dir=tmp_path)).run_task()
    best = res.matches["box"][0]
    # The box is symmetric: only the translation is unique.
    np.testing.assert_allclose(np.asarray(best["T_base_model"])[:3, 3], [0.5, 0.2, 1.3], atol=0.005)
    assert best["score"] > 0.5
