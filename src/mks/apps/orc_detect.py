"""The ORC demo's detection: the target's pose by point pair features on the segments classified as the target,
then on every segment under a stricter test, with occlusion-aware verification inside the detector."""
from __future__ import annotations

import dataclasses

import numpy as np

from mks.models.ppf.detector import REJECTIONS

__all__ = ["DetectOutcome", "SEARCH_REJECTIONS", "host_cluster", "detect_object", "detect_target"]

#: Why the demo's search refused a pose the detector reported: the detector's reasons
#: (:data:`mks.models.ppf.detector.REJECTIONS`), and two of the search's own.
SEARCH_REJECTIONS = {**REJECTIONS,
                     "coverage": "it explains too little of the cluster it lies on",
                     "other_class": "it lies on a cluster confidently classified as another object"}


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


def host_cluster(d, detector, points: np.ndarray, seg: np.ndarray,
                 distance: float = 0.01) -> tuple[int | None, float]:
    """The cluster a pose lies on (the segment most of the moved model's near points belong to; None when no
    clustered point is near) and the fraction of it that the moved model explains within ``distance`` metres:
    the two-sided check that an object found on a larger one (a nozzle along a bottle) fails."""
    from scipy.spatial import cKDTree

    from mks.transform import transform_points

    model = transform_points(np.asarray(d.T_scene_model), np.asarray(detector.model_.dense_points))
    dist, _ = cKDTree(model).query(points, distance_upper_bound=distance)
    near = np.isfinite(dist) & (seg >= 0)
    if not near.any():
        return None, 0.0
    host = int(np.bincount(seg[near]).argmax())
    return host, float(near[seg == host].mean())


def detect_object(detector, acquired, segments: list[dict], settings, *, cls: str,
                  min_coverage: float = 0.0) -> DetectOutcome:
    """Search one object as :func:`detect_target` does for the class ``cls`` (its lenient search over the clusters
    classified as ``cls`` with at least ``settings.min_class_confidence``); ``min_coverage`` keeps only poses
    that explain at least that fraction of the cluster they lie on (:func:`host_cluster`). In the search of
    every cluster, a pose on a cluster classified as another class with at least
    ``settings.fallback_max_other_confidence`` is refused: that search is for a target the classifier missed, not
    for a likeness of it on another object (a nozzle standing on a bottle). The outcome's ``best_rejected`` is the
    best hypothesis that failed when none passed, its ``reason`` one of :data:`SEARCH_REJECTIONS`."""
    classified = acquired.classified
    seg = np.asarray(classified["segment"])
    whole = np.asarray(acquired.filtered.transformed(acquired.T_frame_filtered).xyz, dtype=np.float64)
    # A cluster the classifier is unsure of gets no lenient search of its own: it is searched as any cluster.
    class_segments = [o["segment"] for o in segments
                      if o["class"] == cls and o["confidence"] >= settings.min_class_confidence]
    all_segments = [o["segment"] for o in segments]
    seconds = {"match": 0.0, "refine": 0.0}
    searches = [(f"{cls} clusters", class_segments, settings.min_score, 0.0, 3),
                ("all clusters", all_segments, settings.fallback_min_score, settings.fallback_min_detector_score, 1)]
    by_segment = {o["segment"]: o for o in segments}
    xyz = np.asarray(classified.xyz, dtype=np.float64)

    def refusal(d, fallback: bool) -> str:
        if not (min_coverage > 0 or fallback):
            return ""
        host, coverage = host_cluster(d, detector, xyz, seg)
        if coverage < min_coverage:
            return "coverage"
        other = by_segment.get(host)
        if fallback and other is not None and other["class"] not in (cls, None) and \
                other["confidence"] >= settings.fallback_max_other_confidence:
            return "other_class"
        return ""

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
        found = []
        for d in res.instances:
            why = refusal(d, label == "all clusters")
            if not why:
                found.append(d)
            elif rejected is None or d.score > rejected.score:  # passed the detector, refused by the search
                rejected = dataclasses.replace(d, reason=why)
        if found:
            return DetectOutcome(found[:1], label, seconds)
        if res.best_rejected is not None and (rejected is None or res.best_rejected.score > rejected.score):
            rejected = res.best_rejected
    return DetectOutcome([], "none", seconds, rejected)
