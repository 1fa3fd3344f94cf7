"""``mks segment`` and ``mks ground`` in-process (and one subprocess smoke test).

Oracles: the library functions the commands wrap, the hand labels of an mOSD scene (object = label // 10), the
ISPRS reference ground points, and the input files themselves (every point, in order).
"""
from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import mks.io
from _organized_scene import tabletop
from mks.cli import main
from mks.frame import Frame
from mks.geometry.clustering import euclidean_clusters
from mks.geometry.ground import classify_ground, filter_errors, membership_mask
from mks.geometry.segments import score_segmentation


@pytest.fixture
def scene(tmp_path):
    fr, ids = tabletop(240, 320, 260.0, noise=0.001, seed=4)
    path = tmp_path / "scene.pcd"
    mks.io.write(fr, path)
    return path, ids


def _same_points(a, b):
    np.testing.assert_array_equal(np.asarray(a.xyz), np.asarray(b.xyz))


def test_segment_tabletop_organized_writes_every_point(scene, tmp_path, capsys):
    path, ids = scene
    out = tmp_path / "seg.pcd"
    assert main(["segment", str(path), str(out), "--min-inliers", "200", "--min-size", "50"]) == 0
    summary = json.loads(capsys.readouterr().out)
    got = mks.io.read(out)
    src = mks.io.read(path)
    assert got.n == src.n and got.shape == src.shape and got.schema["segment"].dtype == "int32"
    _same_points(got, src)
    seg = np.asarray(got["segment"])
    assert (seg[~src.finite_mask()] == -1).all()
    assert summary["method"] == "tabletop" and summary["points"] == src.n
    kinds = [s["kind"] for s in summary["segments"]]
    assert kinds == ["plane", "cluster", "cluster", "cluster"]
    first = summary["segments"][0]
    assert len(first["plane"]) == 4 and first["size"] == int((seg == 0).sum())
    assert set(summary["segments"][1]) >= {"id", "kind", "size", "centroid", "extent"}
    sc = score_segmentation(seg, np.where(ids >= 1, ids, -1))
    assert sc.recall == 1.0


def test_segment_unorganized_methods_and_json(scene, tmp_path, capsys):
    path, ids = scene
    src = Frame.from_xyz(np.asarray(mks.io.read(path).finite().xyz))
    upath = tmp_path / "u.ply"
    mks.io.write(src, upath)
    out = tmp_path / "e.ply"
    js = tmp_path / "e.json"
    assert main(["segment", str(upath), str(out), "--method", "euclidean", "--tolerance", "0.02",
                 "--json", str(js)]) == 0
    got = mks.io.read(out)
    ref = euclidean_clusters(np.asarray(src.xyz, float), tolerance=0.02)
    np.testing.assert_array_equal(got["segment"], ref)
    summary = json.loads(js.read_text())
    assert summary["method"] == "euclidean" and len(summary["segments"]) == ref.max() + 1
    # The tabletop also works on the unorganized cloud.
    out2 = tmp_path / "t.ply"
    assert main(["segment", str(upath), str(out2), "--min-inliers", "200", "--min-size", "50"]) == 0
    seg = np.asarray(mks.io.read(out2)["segment"])
    truth = np.where(ids >= 1, ids, -1)[mks.io.read(path).finite_mask()]
    assert score_segmentation(seg, truth).recall == 1.0
    capsys.readouterr()
    # planes on the unorganized cloud (RANSAC), DBSCAN.
    assert main(["segment", str(upath), str(tmp_path / "p.ply"), "--method", "planes", "--min-inliers", "200",
                 "--json", "-"]) == 0
    planes = json.loads(capsys.readouterr().out)
    assert planes["segments"][0]["kind"] == "plane" and planes["segments"][0]["size"] > 30000
    assert main(["segment", str(upath), str(tmp_path / "d.ply"), "--method", "euclidean", "--dbscan", "5",
                 "--tolerance", "0.01", "--json", str(tmp_path / "d.json")]) == 0


def test_segment_organized_comparators(scene, tmp_path, capsys):
    path, _ = scene
    out = tmp_path / "o.pcd"
    assert main(["segment", str(path), str(out), "--method", "organized", "--comparator", "euclidean",
                 "--comparator", "plane", "--min-size", "100", "--json", "-"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["method"] == "organized:euclidean+plane" and summary["segments"]
    assert mks.io.read(out).n == mks.io.read(path).n


def test_segment_errors(scene, tmp_path, capsys):
    path, _ = scene
    upath = tmp_path / "u.pcd"
    mks.io.write(Frame.from_xyz(np.asarray(mks.io.read(path).finite().xyz)), upath)
    assert main(["segment", str(upath), str(tmp_path / "x.pcd"), "--method", "organized"]) == 2
    assert "--method organized needs an organized frame" in capsys.readouterr().err
    out = tmp_path / "exists.pcd"
    out.write_text("keep")
    assert main(["segment", str(path), str(out)]) == 2
    assert "already exists" in capsys.readouterr().err and out.read_text() == "keep"
    nan = tmp_path / "nan.pcd"
    mks.io.write(Frame.from_xyz(np.full((10, 12, 3), np.nan, np.float32)), nan)
    assert main(["segment", str(nan), str(tmp_path / "n.pcd")]) == 2
    assert "finite points" in capsys.readouterr().err
    assert main(["segment", str(nan), str(tmp_path / "n.pcd"), "--method", "euclidean"]) == 2
    assert "NaN" in capsys.readouterr().err
    assert main(["segment", str(path), str(tmp_path / "y.pcd"), "--tolerance", "-1"]) == 2
    assert "--tolerance must be a positive" in capsys.readouterr().err
    assert main(["segment", str(path), str(tmp_path / "y.pcd"), "--dbscan", "3"]) == 2
    assert "--dbscan applies only" in capsys.readouterr().err


def test_segment_mosd_stacked_boxes_default(shared_data, tmp_path, capsys):
    """Default ``mks segment`` on learn17 (a box on a box): each object one segment with IoU >= 0.5."""
    src = shared_data / "mosd" / "learn17.pcd"
    out = tmp_path / "l17.pcd"
    assert main(["segment", str(src), str(out)]) == 0
    capsys.readouterr()
    got = mks.io.read(out)
    lab = np.asarray(got["label"]).astype(np.int64)
    sc = score_segmentation(np.asarray(got["segment"]), np.where(lab >= 20, lab // 10, -1))
    # Measured IoU 0.91 and 0.97.
    assert sc.recall == 1.0 and sc.iou.min() > 0.8, sc.to_dict()


def test_ground_cli_with_truth(shared_data, tmp_path, capsys):
    src = shared_data / "terrain" / "samp21-utm.pcd"
    truth = shared_data / "terrain" / "samp21-utm-ground.pcd"
    out = tmp_path / "g.pcd"
    assert main(["ground", str(src), str(out), "--truth", str(truth), "--json", "-"]) == 0
    summary = json.loads(capsys.readouterr().out)
    got = mks.io.read(out)
    full = mks.io.read(src)
    assert got.n == full.n and got.schema["ground"].dtype == "uint8"
    _same_points(got, full)
    ref = classify_ground(full)
    np.testing.assert_array_equal(got["ground"], ref.astype(np.uint8))
    e = filter_errors(ref, membership_mask(full, mks.io.read(truth)))
    assert summary["errors"]["total"] == pytest.approx(e["total"]) and e["total"] < 0.05
    assert summary["ground"] == int(ref.sum())
    assert main(["ground", str(src), str(out)]) == 2
    assert "already exists" in capsys.readouterr().err
    assert main(["ground", str(src), str(tmp_path / "h.pcd"), "--cell", "0"]) == 2
    assert "cell must be a positive" in capsys.readouterr().err


def test_subprocess_smoke(tmp_path):
    pts = np.random.default_rng(0).normal(0, 1, (500, 3)).astype(np.float32)
    src = tmp_path / "c.ply"
    mks.io.write(Frame.from_xyz(pts), src)
    r = subprocess.run([sys.executable, "-m", "mks", "segment", str(src), str(tmp_path / "o.ply"), "--method",
                        "euclidean", "--tolerance", "0.5"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["points"] == 500
    assert mks.io.read(tmp_path / "o.ply")["segment"].shape == (500,)
