"""Hints where users go wrong: units, model suffixes, one cloud per class, keywords vs flags, --task, quiet
third-party logs, outputs never replaced without --force, relative paths."""
from __future__ import annotations

import logging
import types
from pathlib import Path

import numpy as np
import pytest

from mks.cli import _describe, _third_party_logs, main
from mks.cli._models import scale_hint
from mks.errors import ConfigError, InputError

DATA = Path(__file__).parent / "data" / "pcl"


@pytest.mark.parametrize("model, scene, expect", [
    (266.0, 2.9, "--model-scale 0.001 (centimetres: 0.01)"),  # the milk carton in mm, the Kinect scene in m
    (26.6, 2.9, "--model-scale 0.01 (millimetres: 0.001)"),
    (0.27, 2900.0, "--model-scale 1000"),
    (0.27, 2.9, None),
    (2.0, 2.9, None),
])
def test_scale_hint(model, scene, expect):
    hint = scale_hint(model, scene)
    assert (hint is None) if expect is None else (expect in hint)


def test_detect_warns_about_a_model_in_millimetres(tmp_path, capsys):
    import mks.io
    from mks import Frame

    milk = mks.io.read(DATA / "milk.pcd")
    mm = tmp_path / "milk_mm.pcd"
    mks.io.write(Frame.from_numpy(milk.xyz.astype(np.float64) * 1000), mm)
    main(["detect", "--model", str(mm), "--scene", str(DATA / "milk_cartoon_all_small_clorox.pcd")])
    err = capsys.readouterr().err
    assert "pass --model-scale 0.001" in err


@pytest.mark.parametrize("argv, right", [(["train", str(DATA / "bun4.pcd")], ".ppf.npz"),
                                         (["classify", "train", f"a={DATA / 'bun4.pcd'}", f"b={DATA / 'bun0.pcd'}"],
                                          ".skops")])
def test_a_model_file_gets_its_own_suffix(tmp_path, capsys, argv, right):
    out = tmp_path / "m.pcd"
    assert main([*argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f"saved as a {right} file, e.g. {tmp_path / ('m' + right)}" in err
    assert not out.exists()


def _blob(rng, kind, n=400):
    p = rng.normal(size=(n, 3))
    if kind == "ball":
        return p / np.linalg.norm(p, axis=1, keepdims=True) * 0.05
    return rng.uniform(-1, 1, (n, 3)) * [0.08, 0.03, 0.02]


def test_classify_train_with_one_cloud_per_class_uses_partial_views(tmp_path, rng, capsys):
    import mks.io
    from mks import Frame

    files = {}
    for kind in ("ball", "bar"):
        files[kind] = tmp_path / f"{kind}.pcd"
        mks.io.write(Frame.from_numpy(_blob(rng, kind)), files[kind])
    out = tmp_path / "m.skops"
    assert main(["classify", "train", f"ball={files['ball']}", f"bar={files['bar']}", "--out", str(out),
                 "--descriptor", "csh", "--views", "4"]) == 0
    captured = capsys.readouterr()
    assert "training on 4 partial views sampled from each" in captured.err
    assert "on 8 segments (ball 4, bar 4)" in captured.out and out.exists()
    assert main(["classify", "train", f"ball={files['ball']}", f"bar={files['bar']}", "--out",
                 str(tmp_path / "n.skops"), "--views", "1"]) == 2
    assert "give at least 2 segments per class" in capsys.readouterr().err


def test_partial_views_are_one_sided_crops(rng):
    from mks.cli.classify import partial_views

    pts = _blob(rng, "ball", 1000)
    views = partial_views(pts, 5, seed=1)
    assert len(views) == 5 and all(550 <= len(v) <= 650 for v in views)
    assert len({tuple(np.round(v.mean(axis=0), 6)) for v in views}) == 5  # each seen from elsewhere


def test_library_messages_carry_no_numpy_repr():
    from mks.models.classifier import ShapeClassifier

    F = np.random.default_rng(0).normal(size=(3, 4))
    with pytest.raises(InputError) as info:
        ShapeClassifier(descriptor="precomputed").fit(F, np.array(["cat", "dog", "dog"]))
    assert "'cat'" in str(info.value) and "np." not in str(info.value)


def test_library_names_keywords_and_the_cli_names_flags(tmp_path, capsys):
    import mks.io

    out = tmp_path / "x.pcd"
    out.write_text("keep")
    frame = mks.io.read(DATA / "bun4.pcd")
    with pytest.raises(InputError, match="pass force=True"):
        mks.io.write(frame, out)
    assert main(["convert", str(DATA / "bun4.pcd"), str(out)]) == 2
    assert "pass --force" in capsys.readouterr().err and out.read_text() == "keep"


def test_run_names_the_task_option():
    from mks.sensors.task import run_task

    with pytest.raises(ConfigError) as info:
        run_task(types.SimpleNamespace(tasks={"a": None, "b": None}), None)
    assert "pass name=TASK" in str(info.value)
    assert "pass --task TASK" in _describe(info.value)


def test_third_party_logs_become_one_line(capsys):
    _third_party_logs(debug=False)
    try:
        raise ValueError("bad texture")
    except ValueError:
        logging.getLogger("trimesh.exchange").warning("failed to load\n image", exc_info=True)
    err = capsys.readouterr().err
    assert err == "mks: warning: trimesh: failed to load image\n"


def test_demo_refuses_to_replace_its_outputs(tmp_path, capsys, monkeypatch):
    out = tmp_path / "demo"
    out.mkdir()
    (out / "scene.png").write_bytes(b"old")
    monkeypatch.setattr("mks.apps.orc.run_demo", lambda *a, **k: pytest.fail("the demo ran"))
    assert main(["demo", "--out", str(out)]) == 2
    assert "scene.png: already exists; pass --force" in capsys.readouterr().err


def test_demo_scene_path_is_relative_to_the_working_folder(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "mydrill.toml").write_text("")
    seen = {}

    def fake(out_dir, settings, **kw):
        seen["scene"] = settings.scene
        raise ConfigError("stop here")

    monkeypatch.setattr("mks.apps.orc.run_demo", fake)
    assert main(["demo", "--out", str(tmp_path / "o"), "--scene", "./mydrill.toml"]) == 2
    assert seen["scene"] == str(tmp_path / "mydrill.toml")


def test_demo_recording_logs_every_stage(tmp_path):
    pytest.importorskip("rerun")
    import rerun.chunk as chunk

    from mks import Frame
    from mks.apps.orc import DemoResult
    from mks.cli._rrd import record_demo_rrd

    rng = np.random.default_rng(0)
    xyz = np.r_[rng.uniform(-1, 1, (200, 3)) * [1, 1, 0], rng.normal(0.5, 0.02, (50, 3))]
    seg = np.r_[np.full(200, -1), np.zeros(50)].astype(np.int32)
    frame = Frame.from_numpy(xyz, segment=seg, frame_id="world")
    T = np.eye(4)
    T[:3, 3] = 0.5
    report = {"objects": [{"segment": 0, "class": "drill"}],
              "detections": [{"name": "drill", "class": "drill", "T_world_object": T.tolist(), "score": 0.9},
                             {"name": "door", "found": False}], "seconds": {"detect": 1.5}}
    out = tmp_path / "d.rrd"
    record_demo_rrd(out, DemoResult(report, frame, seg, xyz[200:]))
    entities = {c.entity_path for c in chunk.RrdReader(str(out)).stream()}
    assert {"/world/cloud/points", "/world/objects/0/box", "/world/detections/0/box",
            "/world/detections/0/axes", "/world/model_in_found_pose", "/stages"} <= entities
    with pytest.raises(InputError, match="already exists"):
        record_demo_rrd(out, DemoResult(report, frame, seg, None))


def test_schema_range_errors_show_plain_numbers():
    from mks import Frame
    from mks.errors import SchemaError

    with pytest.raises(SchemaError) as info:
        Frame({"normal_x": np.array([0.5, 2.0], dtype=np.float32)})
    assert "(first at row 1: 2.0)" in str(info.value) and "np." not in str(info.value)


@pytest.mark.slow
def test_run_recording_logs_each_sensor_and_the_matches(tmp_path, capsys):
    pytest.importorskip("rerun")
    import rerun.chunk as chunk

    out = tmp_path / "run.rrd"
    assert main(["run", "--example", "paper-curvature", "--rrd", str(out)]) == 0
    entities = {c.entity_path for c in chunk.RrdReader(str(out)).stream()}
    assert {"/world/surface_curvature/points", "/world/matches/planar/points", "/world/matches/curved/points",
            "/stages"} <= entities
    assert main(["run", "--example", "paper-curvature", "--rrd", str(out)]) == 2  # not replaced without --force
    assert "already exists" in capsys.readouterr().err
