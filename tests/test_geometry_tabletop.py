"""The tabletop pipeline and the segmentation scores.

Oracles: the object ids of a ray-cast tabletop (organized and unorganized), and the hand labels of the mOSD
scenes (object = label // 10 for labels >= 20), matched by IoU.
"""
from __future__ import annotations

import numpy as np
import pytest

import mks.io
from _organized_scene import TABLE_UP, tabletop
from mks.errors import InputError
from mks.frame import Frame
from mks.geometry.planes import PlaneSettings
from mks.geometry.segments import score_segmentation
from mks.geometry.tabletop import TabletopSettings, segment_tabletop

# The ray-cast scene is 320x240 with objects of ~700-2500 pixels: smaller planes and clusters than a Kinect's.
SMALL = TabletopSettings(planes=PlaneSettings(min_inliers=200), min_cluster_size=50)


def _truth(ids):
    return np.where(ids >= 1, ids, -1)


def test_score_segmentation_by_hand():
    truth = np.array([-1, 1, 1, 1, 1, 2, 2, 2, 2, -1])
    labels = np.array([0, 0, 0, 0, 1, 1, 1, 1, 1, -1])
    sc = score_segmentation(labels, truth)
    # object 1: best segment 0 = {0,1,2,3}: inter 3, union 5 -> 0.6; object 2: segment 1 = {4..8}: 4/5
    assert sc.iou.tolist() == pytest.approx([0.6, 0.8]) and sc.recall == 1.0
    assert sc.over_error.tolist() == pytest.approx([0.25, 0.0])
    assert sc.under_error.tolist() == pytest.approx([0.25, 0.25])
    assert sc.under_segmented == 1 and sc.over_segmented == 1
    with pytest.raises(InputError, match="no object"):
        score_segmentation(labels, np.full(10, -1))


@pytest.mark.parametrize("organized", [True, False])
def test_ray_cast_tabletop(organized):
    fr, ids = tabletop(240, 320, 260.0, noise=0.001, seed=2)
    if not organized:
        keep = fr.finite_mask()
        fr, ids = fr.finite(), ids[keep]
    seg = segment_tabletop(fr, SMALL)
    planes = [s for s in seg.segments if s.kind == "plane"]
    assert len(planes) == 1 and np.degrees(np.arccos(abs(planes[0].model[:3] @ TABLE_UP))) < 1
    sc = score_segmentation(seg.labels, _truth(ids))
    # Box 3 lies on box 1: the stack plane (box 1's top) separates them.
    assert sc.recall == 1.0 and sc.iou.min() > 0.9 and sc.under_segmented == 0, sc.to_dict()
    clusters = [s for s in seg.segments if s.kind == "cluster"]
    assert len(clusters) == 3 and all(s.size >= 50 for s in clusters)
    assert seg.labels.shape == (fr.n,) and seg.labels.dtype == np.int32


def test_stack_cut_is_needed():
    fr, ids = tabletop(240, 320, 260.0, noise=0.001, seed=2)
    no_stack = TabletopSettings(planes=SMALL.planes, min_cluster_size=50, stack_angle=1e-9)
    sc = score_segmentation(segment_tabletop(fr, no_stack).labels, _truth(ids))
    assert sc.under_segmented == 1  # boxes 1 and 3 merge without the stack planes


def test_no_support_plane_and_bad_input():
    # A sphere shell has no plane of 1000 points within 1 cm: everything is one cluster.
    rng = np.random.default_rng(0)
    d = rng.normal(size=(2000, 3))
    ball = Frame.from_xyz(0.1 * d / np.linalg.norm(d, axis=1, keepdims=True) + [0, 0, 1])
    seg = segment_tabletop(ball, TabletopSettings(min_cluster_size=10, cluster_tolerance=0.03))
    assert [s.kind for s in seg.segments] == ["cluster"] and seg.segments[0].size == 2000
    with pytest.raises(InputError, match="at least 1000 finite points"):
        segment_tabletop(Frame.from_xyz(np.full((20, 30, 3), np.nan, np.float32)))
    with pytest.raises(InputError, match="support_fraction"):
        TabletopSettings(support_fraction=0)


def test_mosd_cylinders_default_settings(shared_data):
    """learn33: five objects (bowl, cookie tin, plastic box, two mugs) on a table, default parameters."""
    fr = mks.io.read(shared_data / "mosd" / "learn33.pcd")
    lab = np.asarray(fr["label"]).astype(np.int64)
    truth = np.where(lab >= 20, lab // 10, -1)
    seg = segment_tabletop(fr)
    sc = score_segmentation(seg.labels, truth)
    # Measured IoU 0.95 0.93 0.66 0.58 0.94 (bowl and mug interiors are disjoint from their outsides in the data).
    assert sc.recall == 1.0 and sc.under_segmented == 0, sc.to_dict()
    table = seg.segments[0]
    assert table.kind == "plane" and (lab[seg.labels == 0] == 1).mean() > 0.99
