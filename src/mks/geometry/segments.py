"""Segmentation results and their evaluation against ground-truth objects.

A :class:`Segmentation` is a label per point (int32, -1 = unassigned or invalid) and a description of each
segment: a plane (with its model) or a cluster (with its centroid and extent). :func:`score_segmentation` matches
segments to ground-truth objects by intersection over union (IoU), as the evaluations of the Object Segmentation
Database (Richtsfeld et al. 2012) and of Trevor et al. (2013) do.
"""
from __future__ import annotations

import dataclasses
import warnings

import numba
import numpy as np

from mks.errors import InputError


@numba.njit(cache=True)
def _label_moments(pts, labels, k, centre):
    cnt = np.zeros(k)
    s1 = np.zeros((k, 3))
    s2 = np.zeros((k, 6))
    lo = np.full((k, 3), np.inf)
    hi = np.full((k, 3), -np.inf)
    for i in range(pts.shape[0]):
        lab = labels[i]
        if lab < 0 or lab >= k:
            continue
        x = pts[i, 0] - centre[0]
        y = pts[i, 1] - centre[1]
        z = pts[i, 2] - centre[2]
        if not (np.isfinite(x) and np.isfinite(y) and np.isfinite(z)):
            continue
        cnt[lab] += 1
        s1[lab, 0] += x
        s1[lab, 1] += y
        s1[lab, 2] += z
        s2[lab, 0] += x * x
        s2[lab, 1] += x * y
        s2[lab, 2] += x * z
        s2[lab, 3] += y * y
        s2[lab, 4] += y * z
        s2[lab, 5] += z * z
        for c in range(3):
            v = pts[i, c]
            if v < lo[lab, c]:
                lo[lab, c] = v
            if v > hi[lab, c]:
                hi[lab, c] = v
    return cnt, s1, s2, lo, hi


def label_moments(points: np.ndarray, labels: np.ndarray, k: int):
    """Per label ``0 .. k-1``, in one pass: counts, centroids, covariances and bounding boxes of the points.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
    labels : ndarray, shape (N,), int
        Negative labels and non-finite points are ignored.
    k : int

    Returns
    -------
    count : ndarray (k,)
    centroid : ndarray (k, 3)
        NaN for empty labels.
    covariance : ndarray (k, 3, 3)
        Population covariance; NaN for empty labels.
    lo, hi : ndarray (k, 3)
        Bounding box corners (NaN for empty labels).
    """
    pts = np.ascontiguousarray(points, dtype=np.float64)
    lab = np.ascontiguousarray(labels, dtype=np.int64)
    # Moments about a point near the data keep the float64 sums accurate (UTM-sized coordinates).
    sample = pts[np.flatnonzero(lab >= 0)[:: max(1, len(pts) // 1000)]]
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        centre = np.nan_to_num(np.nanmean(sample, axis=0)) if len(sample) else np.zeros(3)
    cnt, s1, s2, lo, hi = _label_moments(pts, lab, int(k), centre)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = s1 / cnt[:, None]
        m2 = s2 / cnt[:, None]
    cov = np.empty((int(k), 3, 3))
    for c, (i, j) in enumerate(((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))):
        cov[:, i, j] = cov[:, j, i] = m2[:, c] - mean[:, i] * mean[:, j]
    empty = cnt == 0
    lo[empty] = np.nan
    hi[empty] = np.nan
    return cnt, mean + centre, cov, lo, hi


@dataclasses.dataclass
class Segment:
    """One segment.

    Attributes
    ----------
    id : int
        Its label in :attr:`Segmentation.labels`.
    kind : {"plane", "cluster"}
    size : int
        Number of points.
    centroid : ndarray, shape (3,)
        Mean location, metres.
    extent : ndarray, shape (2, 3)
        Axis-aligned bounding box: minimum and maximum corners, metres.
    model : ndarray, shape (4,), optional
        Plane coefficients ``(a, b, c, d)`` (unit normal toward the sensor) for planes.
    """

    id: int
    kind: str
    size: int
    centroid: np.ndarray
    extent: np.ndarray
    model: np.ndarray | None = None

    def to_dict(self) -> dict:
        out = {"id": int(self.id), "kind": self.kind, "size": int(self.size),
               "centroid": [float(v) for v in self.centroid]}
        if self.model is not None:
            out["plane"] = [float(v) for v in self.model]
        out["extent"] = {"min": [float(v) for v in self.extent[0]], "max": [float(v) for v in self.extent[1]]}
        return out


@dataclasses.dataclass
class Segmentation:
    """Labels of every point and a description of each segment.

    Attributes
    ----------
    labels : ndarray, shape (N,), int32
        Segment id per point (the input's rows, in order); -1 = unassigned or invalid.
    segments : list of Segment
        Indexed by id.
    method : str
        The method that produced it.
    """

    labels: np.ndarray
    segments: list[Segment]
    method: str = ""

    @property
    def n_segments(self) -> int:
        return len(self.segments)

    def summary(self) -> dict:
        """JSON-ready summary: method, point counts and one entry per segment."""
        return {
            "method": self.method,
            "points": int(self.labels.size),
            "assigned": int((self.labels >= 0).sum()),
            "segments": [s.to_dict() for s in self.segments],
        }


def describe(points: np.ndarray, labels: np.ndarray, kinds: list[str], models: list | None = None
             ) -> list[Segment]:
    """Segment descriptions from points (N, 3) and labels (N,) with ids ``0 .. len(kinds) - 1``."""
    pts = np.asarray(points, dtype=np.float64)
    lab = np.asarray(labels)
    k = len(kinds)
    if k == 0:
        return []
    cnt, cen, _, lo, hi = label_moments(pts, lab, k)
    out = []
    for i in range(k):
        model = None if models is None or models[i] is None else np.asarray(models[i], dtype=np.float64)
        out.append(Segment(i, kinds[i], int(cnt[i]), cen[i], np.stack([lo[i], hi[i]]), model))
    return out


@dataclasses.dataclass
class SegmentationScores:
    """Per-object match of a segmentation against ground truth.

    Attributes
    ----------
    objects : list of int
        Ground-truth object ids.
    iou : ndarray (M,)
        IoU of each object with its best segment.
    best : ndarray (M,)
        Id of that segment (-1 if none overlaps).
    recall : float
        Fraction of objects with ``iou >= iou_threshold``.
    over_segmented : int
        Objects split into several segments: more than one segment has at least ``part_fraction`` of its
        points in the object and covers at least ``part_fraction`` of the object.
    under_segmented : int
        Segments that cover at least ``part_fraction`` of two or more objects.
    over_error : ndarray (M,)
        Fraction of each object's points outside its best segment (Richtsfeld's over-segmentation rate).
    under_error : ndarray (M,)
        Points of the best segment outside the object, as a fraction of the object's size.
    """

    objects: list[int]
    iou: np.ndarray
    best: np.ndarray
    recall: float
    over_segmented: int
    under_segmented: int
    over_error: np.ndarray
    under_error: np.ndarray
    iou_threshold: float = 0.5

    def to_dict(self) -> dict:
        return {
            "objects": len(self.objects),
            "recall": float(self.recall),
            "recovered": int((self.iou >= self.iou_threshold).sum()),
            "mean_iou": float(self.iou.mean()) if self.iou.size else float("nan"),
            "over_segmented": int(self.over_segmented),
            "under_segmented": int(self.under_segmented),
            "mean_over_error": float(self.over_error.mean()) if self.iou.size else float("nan"),
            "mean_under_error": float(self.under_error.mean()) if self.iou.size else float("nan"),
            "iou": [float(v) for v in self.iou],
        }


def score_segmentation(labels: np.ndarray, truth: np.ndarray, *, iou_threshold: float = 0.5,
                       part_fraction: float = 0.1) -> SegmentationScores:
    """Match segments to ground-truth objects by IoU.

    Parameters
    ----------
    labels : ndarray, shape (N,)
        Predicted segment per point; negative = none.
    truth : ndarray, shape (N,)
        Ground-truth object per point; negative = not an object (background, table, no return).
    iou_threshold : float
        An object is recovered when one segment has at least this IoU with it.
    part_fraction : float
        Overlap that counts as a part, for the over- and under-segmentation counts.
    """
    lab = np.asarray(labels).astype(np.int64).reshape(-1)
    gt = np.asarray(truth).astype(np.int64).reshape(-1)
    if lab.shape != gt.shape:
        raise InputError(f"labels and truth differ in length: {lab.size} and {gt.size}")
    objects = sorted(int(o) for o in np.unique(gt[gt >= 0]))
    if not objects:
        raise InputError("the ground truth holds no object (all labels are negative)")
    seg_ids = np.unique(lab[lab >= 0])
    oi = np.searchsorted(objects, gt[gt >= 0])
    obj_size = np.bincount(oi, minlength=len(objects))
    seg_index = np.searchsorted(seg_ids, lab[lab >= 0]) if seg_ids.size else np.zeros(0, dtype=np.int64)
    seg_size = np.bincount(seg_index, minlength=seg_ids.size)
    both = (gt >= 0) & (lab >= 0)
    inter = np.zeros((len(objects), seg_ids.size), dtype=np.int64)
    if both.any():
        np.add.at(inter, (np.searchsorted(objects, gt[both]), np.searchsorted(seg_ids, lab[both])), 1)
    union = obj_size[:, None] + seg_size[None, :] - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        iou = np.where(union > 0, inter / union, 0.0)
    if seg_ids.size:
        j = iou.argmax(axis=1)
        best_iou = iou[np.arange(len(objects)), j]
        best = np.where(best_iou > 0, seg_ids[j], -1)
        best_inter = inter[np.arange(len(objects)), j]
        best_size = seg_size[j]
    else:
        best_iou = np.zeros(len(objects))
        best = np.full(len(objects), -1)
        best_inter = np.zeros(len(objects), dtype=np.int64)
        best_size = np.zeros(len(objects), dtype=np.int64)
    over_err = 1.0 - best_inter / obj_size
    under_err = np.where(best >= 0, (best_size - best_inter) / obj_size, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        part = (inter >= part_fraction * seg_size[None, :]) & (inter >= part_fraction * obj_size[:, None])
    over = int((part.sum(axis=1) > 1).sum())
    cover = inter >= part_fraction * obj_size[:, None]
    under = int((cover.sum(axis=0) > 1).sum())
    return SegmentationScores(objects, best_iou, best, float((best_iou >= iou_threshold).mean()), over, under,
                              over_err, under_err, iou_threshold)
