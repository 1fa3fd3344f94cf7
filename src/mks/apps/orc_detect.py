"""The ORC demo's detection: the target's pose by point pair features on the segments classified as the target,
then on every segment under a stricter test, with occlusion-aware verification inside the detector."""
from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["DetectOutcome", "cluster_coverage", "detect_object", "detect_target"]


@dataclasses.dataclass(frozen=True)
class DetectOutcome:
    """The detections that passed (best first, at most one), where they were found (``"drill clusters"``-style
    label, ``"all clusters"`` or ``"none"``), and the detector's seconds summed over the searches (``match``,
    ``refine``)."""

    detections: list
    searched: str
    seconds: dict
    best_rejected: object = None


def detect_target(detector, acquired, segments: list[dict], settings) -> DetectOutcome:
    """Search the target among the segments.

    First the segments classified as the target: the best of a few hypotheses whose occlusion-aware score
    reaches ``settings.min_score``. When that finds nothing (a misclassified target), every segment: the
    detector's best hypothesis only, which must reach ``fallback_min_score`` and, on the plain score,
    ``fallback_min_detector_score``. Verification is against the whole filtered scene, so that points hidden by
    other objects do not count against a pose.

    Parameters
    ----------
    detector : mks.models.ppf.PPFDetector
        Fitted on the target.
    acquired : Acquired
        The kernel's frames.
    segments : list of dict
        :func:`~mks.apps.orc_evaluate.describe_segments` of the classified frame.
    settings : DemoSettings

    Returns
    -------
    DetectOutcome
    """
    return detect_object(detector, acquired, segments, settings, cls=settings.target)


def cluster_coverage(d, detector, points: np.ndarray, seg: np.ndarray, distance: float = 0.01) -> float:
    """The fraction of the cluster a pose lies on (the segment most of the moved model's near points belong to)
    that the moved model explains within ``distance`` metres: the two-sided check that an object found on a
    larger one (a nozzle along a bottle) fails."""
    from scipy.spatial import cKDTree

    from mks.transform import transform_points

    model = transform_points(np.asarray(d.T_scene_model), np.asarray(detector.model_.dense_points))
    dist, _ = cKDTree(model).query(points, distance_upper_bound=distance)
    near = np.isfinite(dist) & (seg >= 0)
    if not near.any():
        return 0.0
    host = np.bincount(seg[near]).argmax()
    return float(near[seg == host].mean())


def detect_object(detector, acquired, segments: list[dict], settings, *, cls: str,
                  min_coverage: float = 0.0) -> DetectOutcome:
    """Search one object as :func:`detect_target` does for the class ``cls``; ``min_coverage`` keeps only poses
    that explain at least that fraction of the cluster they lie on (:func:`cluster_coverage`). The outcome's
    ``best_rejected`` is the best hypothesis that failed when none passed."""
    classified = acquired.classified
    seg = np.asarray(classified["segment"])
    whole = np.asarray(acquired.filtered.transformed(acquired.T_frame_filtered).xyz, dtype=np.float64)
    class_segments = [o["segment"] for o in segments if o["class"] == cls]
    all_segments = [o["segment"] for o in segments]
    seconds = {"match": 0.0, "refine": 0.0}
    searches = [(f"{cls} clusters", class_segments, settings.min_score, 0.0, 3),
                ("all clusters", all_segments, settings.fallback_min_score, settings.fallback_min_detector_score, 1)]
    rejected = None
    for label, candidates, need, need_plain, instances in searches:
        rows = np.isin(seg, candidates)
        if not candidates or not rows.any():
            continue
        points = classified.select(rows).xyz
        res = detector.detect(points, viewpoint=acquired.viewpoint, instances=instances,
                              verify="occlusion" if acquired.viewpoint is not None else "plain",
                              min_score=need, min_plain_score=need_plain, occluders=whole)
        for k in seconds:
            seconds[k] += res.seconds[k]
        found = list(res.instances)
        if min_coverage > 0:
            xyz = np.asarray(classified.xyz, dtype=np.float64)
            found = [d for d in found if cluster_coverage(d, detector, xyz, seg) >= min_coverage]
        if found:
            return DetectOutcome(found[:1], label, seconds)
        for d in res.instances:  # poses that passed but explain too little of their cluster
            if rejected is None or d.score > rejected.score:
                rejected = d
        if res.best_rejected is not None and (rejected is None or res.best_rejected.score > rejected.score):
            rejected = res.best_rejected
    return DetectOutcome([], "none", seconds, rejected)
