"""The bundled examples end with the matches the MKS paper reports, and the kernel's claims hold on them.

Oracles: the paper's Tables I and III (scene 1 vectors) and its stated matches (object 5 for the circle model,
object 8 for the nut model); the simulator's per-point ground-truth object ids and object poses.
"""
from __future__ import annotations

import numpy as np
import pytest

from mks.sensors.kernel import Kernel
from mks.sensors.spec import example_path

# Table I (circle detector: x, y, radius) and Table III (corners, holes) of the paper, objects 1..11.
TABLE_I = [(256, 86, 0), (371, 137, 0), (269, 171, 0), (397, 223, 1), (320, 224, 2), (128, 240, 3),
           (230, 257, 5), (358, 309, 0.5), (333, 343, 0.5), (256, 429, 0), (384, 429, 0.5)]
TABLE_III = [(6, 0), (4, 0), (8, 0), (0, 0), (0, 0), (0, 0), (0, 0), (4, 1), (6, 1), (8, 0), (6, 1)]


def _load(name):
    return Kernel.load(example_path(name))


def test_paper_circles_table_i_and_match():
    """The circle detector's vectors are Table I; the model (*, *, 2) matches object 5 only."""
    k = _load("paper-circles")
    vec = k.acquire("circle_detector")
    got = np.column_stack([vec["x"], vec["y"], vec["radius"]])
    np.testing.assert_allclose(got[:, :2], np.array(TABLE_I)[:, :2], atol=0.5)
    np.testing.assert_allclose(got[:, 2], np.array(TABLE_I)[:, 2], atol=0.05)
    assert vec["object"].tolist() == list(range(1, 12))
    res = k.run_task()
    assert [m["object"] for m in res.matches["circle"]] == [5]
    assert res.acquired_points == [1024 * 1024]


def test_paper_nut_table_iii_and_match():
    """The corners-holes detector's vectors are Table III; the model (*, *, 4, 1) matches object 8 only."""
    k = _load("paper-nut")
    vec = k.acquire("corners_holes_detector")
    assert list(zip(vec["corners"].tolist(), vec["holes"].tolist())) == TABLE_III
    res = k.run_task("find_nut")
    assert [m["object"] for m in res.matches["nut"]] == [8]
    assert res.passes[0].answer["nut"]["objects"] == [8]


def _gt_objects_of_matches(k, sensor, raw, items, request):
    """Ground-truth object id of each matched row, through the frames' source indices."""
    frame = k.acquire(sensor, request=request)
    raw_frame = k.acquire(raw, request=request)
    rows = np.array([it["row"] for it in items], dtype=np.int64)
    return np.asarray(raw_frame["object"])[frame.source_index[rows]]


def _object_id(frame, name):
    return next(o["object_id"] for o in frame.meta["objects"] if o["name"] == name)


def test_paper_curvature_planar_and_curved_models():
    """Planar model (*, *, *, -1): the cube's points; curved model (*, *, *, +1): the sphere's (Table VI)."""
    k = _load("paper-curvature")
    res = k.run_task("surfaces")
    raw = k.acquire("range_finder")
    cube, sphere = _object_id(raw, "cube"), _object_id(raw, "sphere")
    planar = _gt_objects_of_matches(k, "surface_curvature", "range_finder", res.matches["planar"], res.passes[-1].request)
    curved = _gt_objects_of_matches(k, "surface_curvature", "range_finder", res.matches["curved"], res.passes[-1].request)
    truth = np.asarray(raw["object"])
    assert np.mean(planar == cube) >= 0.98          # planar matches are cube points
    assert np.mean(curved == sphere) >= 0.85        # curved matches are sphere points (cube creases aside)
    assert np.sum(planar == cube) >= 0.9 * np.sum(truth == cube)      # most of the cube is matched planar
    assert np.sum(curved == sphere) >= 0.95 * np.sum(truth == sphere)  # and nearly all the sphere curved
    # The located curved surface is the sphere's visible cap: within its radius of the sphere's centre.
    c = np.array(res.passes[-1].answer["curved"]["centroid"])
    T = np.array(next(o["T_world_object"] for o in raw.meta["objects"] if o["name"] == "sphere"))
    assert np.linalg.norm(c - T[:3, 3]) < 0.08


@pytest.fixture(scope="module")
def drc():
    return _load("drc-head")


def _check_toolbox(k, res):
    items = res.matches["toolbox"]
    assert len(items) == 1
    raw = k.acquire("stereo") if k.sensors["stereo"].operational else k.acquire("laser")
    T = np.array(next(o["T_world_object"] for o in raw.meta["objects"] if o["name"] == "toolbox"))
    assert items[0]["object"] == _object_id(raw, "toolbox")
    assert np.linalg.norm(np.array([items[0][c] for c in "xyz"]) - T[:3, 3]) < 0.1


def test_drc_head_fused_and_with_laser_disabled(drc):
    """Fused laser + stereo finds the toolbox; with the laser disabled the stereo alternate still does."""
    res = drc.run_task()
    _check_toolbox(drc, res)
    assert drc.plan("head_cloud") == ["laser", "stereo", "head_cloud"]
    assert not any(e.kind == "alternate" for e in res.events)
    drc.set_operational("laser", False, reason="test")
    drc.tick()
    res2 = drc.run_task()
    _check_toolbox(drc, res2)
    alt = [e for e in res2.events if e.kind == "alternate"]
    assert len(alt) == 1 and alt[0].sensor == "head_cloud" and "alternate" in alt[0].message
    assert drc.output_vector("head_cloud") == drc.acquire("head_cloud").schema
    assert res2.acquired_points[0] < res.acquired_points[0]  # the laser no longer acquires


def test_active_search_acquires_less_each_pass():
    """Points acquired strictly decrease over >= 3 passes; the located ball stays where it is, and the target
    group's points are the ball's (ground truth)."""
    k = _load("active-search")
    res = k.run_task("find_ball")
    pts = res.acquired_points
    assert len(pts) >= 4 and all(a > b for a, b in zip(pts, pts[1:])), pts
    assert pts[-1] < 0.2 * pts[0]
    assert res.stable
    centroids = np.array([a["curved"]["centroid"] for a in res.answers])
    assert np.ptp(centroids, axis=0).max() < 0.005
    last = res.passes[-1]
    raw = k.acquire("range_finder", request=last.request)
    ball = _object_id(raw, "ball")
    T = np.array(next(o["T_world_object"] for o in raw.meta["objects"] if o["name"] == "ball"))
    assert np.linalg.norm(centroids[-1] - T[:3, 3]) < 0.07  # the visible cap of a 7 cm ball
    gt = _gt_objects_of_matches(k, "surface_curvature", "range_finder", res.matches["curved"], last.request)
    assert np.mean(gt == ball) >= 0.9
    # Each later pass asked for a region no larger than the one before.
    boxes = [p.request.roi for p in res.passes[1:]]
    for (lo0, hi0), (lo1, hi1) in zip(boxes, boxes[1:]):
        assert np.all(lo1 >= lo0 - 1e-12) and np.all(hi1 <= hi0 + 1e-12)
