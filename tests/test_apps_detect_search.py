"""The demo's search for an object among the classified clusters (mks.apps.orc_detect): which poses the detector
reports it keeps, and why it refuses the others. Oracle: scenes of two clusters built by hand and a detector
whose answers are fixed by the test (the search's logic is under test here, not the detector's)."""
from __future__ import annotations

import types

import numpy as np
import pytest

from mks.apps.orc import DemoSettings
from mks.apps.orc_detect import SEARCH_REJECTIONS, detect_object, host_cluster
from mks.frame import Frame
from mks.models.ppf import Detection, DetectionResult


def _cube(centre, n=10, size=0.1):
    g = (np.arange(n) + 0.5) / n * size - size / 2
    x, y, z = np.meshgrid(g, g, g)
    return np.column_stack([x.ravel(), y.ravel(), z.ravel()]) + centre


class _Answers:
    """Reports a pose at the origin (on cluster 0) whenever the scene holds cluster 0's points."""

    def __init__(self, model_points):
        self.model_ = types.SimpleNamespace(dense_points=model_points)
        self.calls = []

    def detect(self, points, **kw):
        self.calls.append((len(points), kw["min_score"], kw["min_plain_score"], kw["instances"]))
        on_zero = bool((np.linalg.norm(points, axis=1) < 0.2).any())
        found = [Detection(np.eye(4), 0.95, 0.9, 10)] if on_zero else []
        return DetectionResult(found, {"train": 0.0, "match": 0.0, "refine": 0.0}, verification="occlusion")


def _scene(classes, confidences):
    pts = np.vstack([_cube([0.0, 0.0, 0.0]), _cube([1.0, 0.0, 0.0])])
    seg = np.repeat([0, 1], 1000).astype(np.int32)
    classified = Frame.from_xyz(pts, fields={"segment": seg})
    acquired = types.SimpleNamespace(classified=classified, filtered=classified, T_frame_filtered=np.eye(4),
                                     viewpoint=np.array([0.0, 0.0, 3.0]))
    segments = [{"segment": k, "class": c, "confidence": p} for k, (c, p) in enumerate(zip(classes, confidences))]
    return acquired, segments, pts[:1000]


@pytest.mark.parametrize("confidence, found", [(0.9, False), (0.79, True)])
def test_the_search_of_every_cluster_refuses_a_pose_on_a_cluster_confidently_of_another_class(confidence, found):
    """The nozzle's own cluster (1) gives nothing; the search of every cluster finds a pose lying on cluster 0.
    Classified as a cylinder with confidence 0.9 (above ``fallback_max_other_confidence``, 0.8), it is a
    likeness on another object: refused, with the reason. Less confident, the cluster may be a misclassified
    nozzle: the pose is reported, found by that search."""
    acquired, segments, cube = _scene(["cylinder", "hose_nozzle"], [confidence, 0.9])
    det = _Answers(cube)
    s = DemoSettings()
    out = detect_object(det, acquired, segments, s, cls="hose_nozzle", min_coverage=0.6)
    assert [c[1:] for c in det.calls] == [(s.min_score, 0.0, 3),
                                          (s.fallback_min_score, s.fallback_min_detector_score, 1)]
    assert [c[0] for c in det.calls] == [1000, 2000]  # its class's cluster, then every cluster
    if found:
        assert out.searched == "all clusters" and len(out.detections) == 1
    else:
        assert out.detections == [] and out.searched == "none"
        assert out.best_rejected.reason == "other_class" and out.best_rejected.score == 0.95
        assert SEARCH_REJECTIONS["other_class"].startswith("it lies on a cluster")


def test_a_pose_on_its_own_class_is_kept_and_one_explaining_too_little_is_refused():
    """Cluster 0 is classified as the object itself, confidently: found by the first search. A model
    half the cube's size explains too little of it (coverage below 0.6): refused as ``coverage``."""
    acquired, segments, cube = _scene(["hose_nozzle", "cylinder"], [0.99, 0.99])
    out = detect_object(_Answers(cube), acquired, segments, DemoSettings(), cls="hose_nozzle", min_coverage=0.6)
    assert out.searched == "hose_nozzle clusters" and len(out.detections) == 1
    half = cube[np.all(cube[:, :2] < 0.0, axis=1)]  # a quarter of the cube's columns
    host, coverage = host_cluster(Detection(np.eye(4), 1.0, 1.0, 1), types.SimpleNamespace(
        model_=types.SimpleNamespace(dense_points=half)), acquired.classified.xyz, np.repeat([0, 1], 1000))
    assert host == 0 and coverage == pytest.approx(0.25)  # the quarter (the next column is 1 cm off: not within)
    out = detect_object(_Answers(half), acquired, segments, DemoSettings(), cls="hose_nozzle", min_coverage=0.6)
    assert out.detections == [] and out.best_rejected.reason == "coverage"


def test_a_bad_fallback_confidence_is_refused():
    from mks.errors import ConfigError

    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ConfigError, match="fallback_max_other_confidence"):
            DemoSettings(fallback_max_other_confidence=bad)


@pytest.mark.parametrize("confidence, searched", [(0.8, "hose_nozzle clusters"), (0.7, "all clusters")])
def test_a_cluster_the_classifier_is_unsure_of_gets_only_the_strict_search(confidence, searched):
    """Cluster 0 is classified as the object with a confidence below ``min_class_confidence`` (0.75): it is no
    candidate of the lenient search of its class, only of the search of every cluster, with that search's
    thresholds (a brick taken for a nozzle with confidence 0.70 in the demo)."""
    acquired, segments, cube = _scene(["hose_nozzle", "cylinder"], [confidence, 0.5])
    det = _Answers(cube)
    s = DemoSettings()
    out = detect_object(det, acquired, segments, s, cls="hose_nozzle", min_coverage=0.6)
    assert out.searched == searched and len(out.detections) == 1
    want = [(s.min_score, 0.0, 3)] if confidence >= s.min_class_confidence else []
    assert [c[1:] for c in det.calls] == want + ([] if want else [(s.fallback_min_score,
                                                                  s.fallback_min_detector_score, 1)])


@pytest.mark.parametrize("value", [-0.1, 1.5, float("nan")])
def test_a_bad_min_class_confidence_names_the_field(value):
    from mks.errors import ConfigError

    with pytest.raises(ConfigError, match="min_class_confidence"):
        DemoSettings(min_class_confidence=value)


def test_the_demo_s_detectors_take_its_segment_test_over_the_object_settings():
    """The demo's fused head cloud keeps a halo of stereo noise about each surface: its detectors take
    ``DemoSettings.min_segment_explained`` in place of the object's own, and keep the object's other settings."""
    import trimesh

    from mks.apps.orc import demo_detector
    from mks.apps.orc_models import DETECTOR_SETTINGS

    mesh = trimesh.creation.box(extents=(0.2, 0.1, 0.05))
    s = DemoSettings(min_segment_explained=0.42)
    for name in ("drill", "nozzle", "valve"):
        ms = demo_detector(name, mesh, s).match_settings
        assert ms.min_segment_explained == 0.42
        for key, value in DETECTOR_SETTINGS.get(name, {}).get("match", {}).items():
            if key != "min_segment_explained":
                assert getattr(ms, key) == value, (name, key)
    assert DETECTOR_SETTINGS["drill"]["match"]["min_segment_explained"] > DemoSettings().min_segment_explained


@pytest.mark.parametrize("value", [-0.1, 1.5, float("nan")])
def test_a_bad_demo_segment_test_names_the_field(value):
    from mks.errors import ConfigError

    with pytest.raises(ConfigError, match="min_segment_explained"):
        DemoSettings(min_segment_explained=value)
