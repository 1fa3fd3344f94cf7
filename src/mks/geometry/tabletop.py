"""The tabletop pipeline: support planes, then the objects standing on them as clusters.

1. Normals (image windows for organized frames, k nearest neighbours otherwise) and multi-plane segmentation
   (:func:`~mks.geometry.planes.segment_planes`).
2. The *support planes* are the dominant ones: at least ``support_fraction`` of the valid points.
3. The *object candidates* are the valid points off the support planes that lie above one of them (on the
   sensor's side, between ``min_height`` and ``max_height``) and project inside its convex hull: PCL's
   polygonal-prism extraction.
4. The candidates are clustered: on organized frames by connected components of the depth-adaptive
   :class:`~mks.geometry.organized.EuclideanComparator`, on unorganized ones by Euclidean clustering through
   the k-d tree.

Objects stacked on other objects touch them, so Euclidean clustering alone merges them. The top face of the
object below is a smaller plane parallel to the support plane, a *stack plane*; near it (its hull grown by
``stack_margin``) the connections between points at or below its level and points more than ``stack_tolerance``
above it are cut. What stands on the stack plane then separates from the object that carries it, while an object
that merely has a flat top keeps it (nothing of it lies above its own top).

Segments ``0 .. P-1`` are the support planes, then the object clusters by decreasing size.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from mks.errors import InputError
from mks.frame import Frame
from mks.geometry._rows import finite_rows
from mks.geometry.clustering import EuclideanClustering
from mks.geometry.joining import JoinSettings, join_segments
from mks.geometry import _organized_kernels as _ok
from mks.geometry.organized import (ConvexityComparator, EuclideanComparator, OrganizedView, connected_components,
                                    neighbour_pairs, relabel_by_size, segment_organized)
from mks.geometry.planes import PlaneRegion, PlaneSettings, segment_planes, with_normals
from mks.geometry.segments import Segmentation, describe


@dataclasses.dataclass(frozen=True)
class TabletopSettings:
    """Settings of :func:`segment_tabletop`.

    Parameters
    ----------
    planes : PlaneSettings
        Multi-plane segmentation.
    support_fraction : float
        A plane supports objects when it holds at least this fraction of the valid points.
    min_height, max_height : float
        Metres above a support plane where object points lie (the lowest centimetre is the plane's noise).
    hull_margin : float
        Metres by which a support plane's hull is grown for the inside test.
    cluster_tolerance : float
        Largest gap between neighbouring points of one object: metres at 1 m range on organized frames (scaled
        by the range), metres on unorganized ones.
    stack_angle : float
        Radians: a plane within this angle of a support plane's orientation, and at least ``stack_height``
        above it, is a stack plane (the top of an object that may carry another).
    stack_height : float
        Metres.
    stack_tolerance : float
        Metres above a stack plane beyond which points belong to what stands on it (about 3 sigma of Kinect
        depth noise at 1 m).
    stack_margin : float
        Metres by which a stack plane's hull is grown for the cut (the visible top face ends where the object on
        it hides the rest).
    concave_threshold : float, optional
        Also cut concave creases with a :class:`~mks.geometry.organized.ConvexityComparator` of this threshold
        (organized frames; off by default).
    min_cluster_size, max_cluster_size : int
        Objects with fewer or more points are dropped.
    joining : JoinSettings, optional
        Join the clusters that are pieces of one object (unsupported pieces, gaps in a third object's shadow as
        seen from the frame's ``T_frame_sensor``) and drop flat leftovers of the support planes
        (:func:`mks.geometry.joining.join_segments`); None (default) keeps the clusters as they are.
    """

    planes: PlaneSettings = PlaneSettings()
    support_fraction: float = 0.1
    min_height: float = 0.01
    max_height: float = 1.0
    hull_margin: float = 0.0
    cluster_tolerance: float = 0.01
    stack_angle: float = np.deg2rad(10.0)
    stack_height: float = 0.02
    stack_tolerance: float = 0.005
    stack_margin: float = 0.05
    concave_threshold: float | None = None
    min_cluster_size: int = 300
    max_cluster_size: int | None = None
    joining: JoinSettings | None = None

    def __post_init__(self):
        if not 0 < self.support_fraction <= 1:
            raise InputError(f"support_fraction must be in (0, 1], got {self.support_fraction!r}")
        if not (0 <= self.min_height < self.max_height):
            raise InputError(f"heights must satisfy 0 <= min_height < max_height, got {self.min_height}, "
                             f"{self.max_height}")
        for name in ("cluster_tolerance", "stack_angle", "stack_tolerance"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"{name} must be a positive number, got {v!r}")
        for name in ("hull_margin", "stack_height", "stack_margin"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise InputError(f"{name} must be a non-negative number, got {v!r}")
        if self.min_cluster_size < 1:
            raise InputError(f"min_cluster_size must be >= 1, got {self.min_cluster_size!r}")


def segment_tabletop(frame: Frame, settings: TabletopSettings | None = None, *,
                     normals: np.ndarray | None = None) -> Segmentation:
    """Support planes and the object clusters above them.

    Parameters
    ----------
    frame : Frame
        Organized or unorganized, with ``x y z``; NaN points are unassigned.
    settings : TabletopSettings, optional
    normals : ndarray, shape (N, 3), optional
        Normals if the frame has none (estimated otherwise).

    Returns
    -------
    Segmentation
        ``labels`` (N,) with support planes ``0 .. P-1`` then clusters; -1 elsewhere.
    """
    s = settings or TabletopSettings()
    if not isinstance(frame, Frame):
        raise InputError(f"segment_tabletop needs an mks Frame, got {type(frame).__name__}")
    finite = frame.finite_mask()
    n_valid = int(finite.sum())
    if n_valid < s.planes.min_inliers:
        raise InputError(f"tabletop segmentation needs at least {s.planes.min_inliers} finite points "
                         f"(planes.min_inliers); the frame has {n_valid}")
    frame, normals = with_normals(frame, normals)
    plane_labels, planes = segment_planes(frame, s.planes, normals=normals)
    n_support = sum(p.size >= s.support_fraction * n_valid for p in planes)
    support, others = planes[:n_support], planes[n_support:]
    pts = np.asarray(frame.xyz, dtype=np.float64)
    on_support = (plane_labels >= 0) & (plane_labels < n_support)
    cand = finite & ~on_support
    heights = np.full(frame.n, np.nan)
    if support:
        above = np.zeros(frame.n, dtype=bool)
        idx = np.flatnonzero(cand)
        for p in support:
            h = p.distance(pts[idx])
            ok = (h > s.min_height) & (h <= s.max_height)
            ok[ok] = p.contains(pts[idx[ok]], margin=s.hull_margin)
            above[idx[ok]] = True
            heights[idx[ok]] = np.fmin(heights[idx[ok]], h[ok])
        cand = above
    # Only candidate points take part in the clustering: the stack levels are needed for them alone.
    levels = _stack_levels(pts, support, others, s, cand)
    clusters = _cluster(frame, cand, normals, levels, s)
    if s.joining is not None and support:
        # What hides a gap may be any observed point: the support planes and the other clusters included.
        clusters = join_segments(pts, clusters, heights=heights, support_normals=[p.normal for p in support],
                                 viewpoint=np.asarray(frame.T_frame_sensor)[:3, 3], scene_points=pts[finite],
                                 scene_owners=clusters[finite], min_size=s.min_cluster_size, settings=s.joining)
    labels = np.full(frame.n, -1, dtype=np.int32)
    labels[on_support] = plane_labels[on_support]
    sel = clusters >= 0
    labels[sel] = clusters[sel] + n_support
    n_clusters = int(clusters.max()) + 1 if sel.any() else 0
    kinds = ["plane"] * n_support + ["cluster"] * n_clusters
    models = [p.model for p in support] + [None] * n_clusters
    return Segmentation(labels, describe(pts, labels, kinds, models), method="tabletop")


def stack_planes(support: list[PlaneRegion], others: list[PlaneRegion], settings: TabletopSettings
                 ) -> list[PlaneRegion]:
    """The planes parallel to a support plane and above it: tops of objects that may carry others."""
    cos_t = np.cos(settings.stack_angle)
    out = []
    for p in others:
        for q in support:
            if p.normal @ q.normal > cos_t and q.distance(p.centroid[None])[0] >= settings.stack_height:
                out.append(p)
                break
    return out


def _stack_levels(pts: np.ndarray, support, others, s: TabletopSettings, where: np.ndarray | None = None
                  ) -> np.ndarray:
    """Per stack plane and point: 0 away from it, 1 at or below its level, 2 above it; shape (S, N), int8.

    Only the points of ``where`` (N,) bool, finite ones (default: all finite ones) are coded; the others are 0.
    """
    stacks = stack_planes(support, others, s)
    levels = np.zeros((len(stacks), len(pts)), dtype=np.int8)
    if not stacks:
        return levels
    idx = np.flatnonzero(finite_rows(pts) if where is None else where)
    sub = pts[idx]
    for k, p in enumerate(stacks):
        near = p.contains(sub, margin=s.stack_margin)
        h = p.distance(sub[near])
        levels[k, idx[near]] = np.where(h > s.stack_tolerance, 2, 1)
    return levels


@dataclasses.dataclass(frozen=True)
class _StackComparator:
    """Disconnect pixel pairs on two sides of a stack plane's level (codes from :func:`_stack_levels`)."""

    levels: np.ndarray

    def connect(self, view: OrganizedView):
        h, w = view.shape
        right = np.ones((h, w - 1), dtype=bool)
        down = np.ones((h - 1, w), dtype=bool)
        for code in self.levels:
            (a, b), (c, d) = neighbour_pairs(code.reshape(h, w))
            right &= ~((a * b) == 2)
            down &= ~((c * d) == 2)
        return right, down


def _cluster(frame: Frame, cand: np.ndarray, normals: np.ndarray, levels: np.ndarray, s: TabletopSettings
             ) -> np.ndarray:
    if frame.is_organized and s.concave_threshold is None:
        # The Euclidean and stack comparators and their components in numba passes (float32, as the
        # comparators compute them); only candidate pixels take part.
        h, w = frame.shape
        xyz, r2, valid = _ok.centred_planes(*(np.asarray(frame[c], dtype=np.float32) for c in ("x", "y", "z")),
                                            np.asarray(frame.sensor_origin, dtype=np.float64), h, w)
        take = valid & cand.reshape(h, w)
        right, down = _ok.euclid_graph(xyz, r2, take, np.float32(s.cluster_tolerance), True,
                                       np.ascontiguousarray(levels, dtype=np.int8))
        lab = connected_components(take, right[:, :max(w - 1, 0)], down[:max(h - 1, 0)]).reshape(-1)
        return relabel_by_size(lab, min_size=s.min_cluster_size, max_size=s.max_cluster_size)
    if frame.is_organized:
        comps = [EuclideanComparator(distance_threshold=s.cluster_tolerance)]
        if len(levels):
            comps.append(_StackComparator(levels))
        if s.concave_threshold is not None:
            comps.append(ConvexityComparator(concave_threshold=s.concave_threshold))
        return segment_organized(frame, comps, mask=cand, normals=normals, min_size=s.min_cluster_size,
                                 max_size=s.max_cluster_size)
    idx = np.flatnonzero(cand)
    out = np.full(frame.n, -1, dtype=np.int32)
    if idx.size == 0:
        return out
    pts = np.asarray(frame.xyz, dtype=np.float64)[idx]
    lv = levels[:, idx]
    condition = None
    if len(lv):
        def condition(i, j):
            # Codes 1 (at or below) and 2 (above) multiply to 2 only across a stack plane's level.
            return ~((lv[:, i] * lv[:, j]) == 2).any(axis=0)
    clus = EuclideanClustering(tolerance=s.cluster_tolerance, min_size=s.min_cluster_size,
                               max_size=s.max_cluster_size, condition=condition)
    out[idx] = clus.fit_predict(pts)
    return out
