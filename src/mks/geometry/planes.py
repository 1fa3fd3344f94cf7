"""Multi-plane segmentation: planar regions with a minimum number of inliers, refined, with their boundaries.

On organized frames this is Trevor et al.'s (2013) organized multi-plane segmentation: connected components of
the :class:`~mks.geometry.organized.PlaneComparator` graph, a least-squares plane per large component (rejected
when its surface variation is too high), coplanar pieces merged, and each plane refined by growing it over the
neighbouring pixels that lie on its model (pixels near edges, whose normals are unreliable). On unorganized
frames the planes come from sequential RANSAC (:func:`mks.geometry.ransac.extract_models`), with inliers whose
normals agree with the plane's.
"""
from __future__ import annotations

import dataclasses

import numba
import numpy as np
from scipy import ndimage
from scipy.spatial import ConvexHull, QhullError

from mks.errors import InputError
from mks.frame import Frame
from mks.geometry._rows import column_mean
from mks.geometry.organized import (OrganizedView, PlaneComparator, comparator_graph, connected_components,
                                    relabel_by_size)
from mks.geometry.segments import label_moments


@dataclasses.dataclass(frozen=True)
class PlaneSettings:
    """Settings of :func:`segment_planes`.

    Parameters
    ----------
    min_inliers : int
        Smallest plane, in points.
    angular_threshold : float
        Radians between neighbouring normals within a plane (organized frames).
    distance_threshold : float
        Metres between neighbouring tangent planes at 1 m range (scaled by range²); for unorganized frames the
        RANSAC inlier distance.
    max_curvature : float
        Largest surface variation ``λ0 / (λ0 + λ1 + λ2)`` of a plane's inliers.
    refine : bool
        Grow each plane over the neighbouring points within ``refine_distance`` of its model whose normals are
        within ``refine_angle`` (or unknown).
    refine_distance : float
        Metres from the plane model at 1 m range (scaled by range²).
    refine_angle : float
        Radians between a point's normal and the plane normal during refinement.
    merge : bool
        Merge planes whose models agree within ``merge_angle`` and ``merge_distance`` (one surface split by an
        object in front of it).
    merge_angle, merge_distance : float
        Radians and metres.
    max_planes : int
        Most planes returned (the largest).
    ransac_threshold : float
        Unorganized frames: inlier distance of sequential RANSAC, metres.
    seed : int
        Unorganized frames: seed of the RANSAC sampler.
    """

    min_inliers: int = 1000
    angular_threshold: float = np.deg2rad(3.0)
    distance_threshold: float = 0.02
    max_curvature: float = 0.002
    refine: bool = True
    refine_distance: float = 0.015
    refine_angle: float = np.deg2rad(25.0)
    merge: bool = True
    merge_angle: float = np.deg2rad(3.0)
    merge_distance: float = 0.02
    max_planes: int = 50
    ransac_threshold: float = 0.01
    seed: int = 0

    def __post_init__(self):
        if int(self.min_inliers) != self.min_inliers or self.min_inliers < 3:
            raise InputError(f"min_inliers must be an integer >= 3, got {self.min_inliers!r}")
        for name in ("angular_threshold", "distance_threshold", "max_curvature", "refine_distance",
                     "refine_angle", "merge_angle", "merge_distance", "ransac_threshold"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"{name} must be a positive number, got {v!r}")
        if self.max_planes < 1:
            raise InputError(f"max_planes must be >= 1, got {self.max_planes!r}")


@dataclasses.dataclass
class PlaneRegion:
    """One planar region.

    Attributes
    ----------
    model : ndarray, shape (4,)
        ``(a, b, c, d)`` with unit normal ``(a, b, c)`` toward the sensor: ``a x + b y + c z + d = 0``.
    indices : ndarray of int64
        Rows of the frame on the plane.
    centroid : ndarray, shape (3,)
    curvature : float
        Surface variation of the inliers.
    rms : float
        RMS distance of the inliers to the model, metres.
    boundary : ndarray of int64
        Rows on the region's border: pixels with a 4-neighbour outside the region (organized) or the convex
        hull vertices of the inliers projected on the plane (unorganized).
    hull : ndarray, shape (K, 3)
        Convex polygon of the inliers projected on the plane, in order around the normal.
    """

    model: np.ndarray
    indices: np.ndarray
    centroid: np.ndarray
    curvature: float
    rms: float
    boundary: np.ndarray
    hull: np.ndarray

    @property
    def normal(self) -> np.ndarray:
        return self.model[:3]

    @property
    def size(self) -> int:
        return int(self.indices.size)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distances (M,) of points to the plane, positive on the sensor side."""
        return dot3(np.asarray(points, dtype=np.float64), self.model[:3]) + self.model[3]

    def contains(self, points: np.ndarray, *, margin: float = 0.0) -> np.ndarray:
        """Whether points project inside the hull polygon (grown by ``margin`` metres), shape (M,) bool."""
        return in_convex_polygon(points, self.hull, self.model[:3], margin=margin)


def fit_plane_lsq(points: np.ndarray, viewpoint: np.ndarray | None = None) -> tuple[np.ndarray, float, float]:
    """Least-squares plane through points (PCA): ``(model (4,), curvature, rms)``.

    The normal points toward ``viewpoint`` (default the origin).
    """
    p = np.asarray(points, dtype=np.float64)
    if len(p) < 3:
        raise InputError(f"a plane needs at least 3 points, got {len(p)}")
    # One numba pass (no BLAS on strided columns, which is slow when the cores are busy).
    _, cen, cov, _, _ = label_moments(p, np.zeros(len(p), dtype=np.int64), 1)
    c = cen[0]
    evals, evecs = np.linalg.eigh(cov[0])
    n = evecs[:, 0]
    vp = np.zeros(3) if viewpoint is None else np.asarray(viewpoint, dtype=np.float64)
    if n @ (vp - c) < 0:
        n = -n
    total = evals.sum()
    curv = float(max(evals[0], 0.0) / total) if total > 0 else 0.0
    return np.r_[n, -n @ c], curv, float(np.sqrt(max(evals[0], 0.0)))


def dot3(p: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``p @ v`` for an array of 3-vectors (..., 3), column by column.

    A tall (N, 3) @ (3,) product goes through multithreaded BLAS, which is many times slower than three
    multiply-adds when the cores are busy.
    """
    return p[..., 0] * v[0] + p[..., 1] * v[1] + p[..., 2] * v[2]


def _plane_basis(normal: np.ndarray) -> np.ndarray:
    """Two unit vectors (2, 3) spanning the plane orthogonal to ``normal``."""
    a = np.eye(3)[np.argmin(np.abs(normal))]
    u = np.cross(normal, a)
    u /= np.linalg.norm(u)
    return np.stack([u, np.cross(normal, u)])


def convex_hull_polygon(points: np.ndarray, model: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Convex hull of points projected on a plane: ``(vertices (K, 3), row indices of the vertices (K,))``."""
    p = np.asarray(points, dtype=np.float64)
    n, d = model[:3], model[3]
    proj = p - np.outer(dot3(p, n) + d, n)
    basis = _plane_basis(n)
    uv = np.column_stack([dot3(proj, basis[0]), dot3(proj, basis[1])])
    try:
        hull = ConvexHull(uv)
        verts = hull.vertices  # counter-clockwise in (u, v), i.e. around +n
    except (QhullError, ValueError):
        verts = np.arange(len(p))
    return proj[verts], verts.astype(np.int64)


def in_convex_polygon(points: np.ndarray, polygon: np.ndarray, normal: np.ndarray, *, margin: float = 0.0
                      ) -> np.ndarray:
    """Whether points project inside a convex polygon (vertices counter-clockwise around ``normal``).

    Parameters
    ----------
    points : ndarray, shape (M, 3)
    polygon : ndarray, shape (K, 3)
        Vertices on the plane, in order.
    normal : ndarray, shape (3,)
    margin : float
        Metres by which the polygon is grown: points within this distance of it count as inside.

    Returns
    -------
    ndarray, shape (M,), bool
    """
    p = np.ascontiguousarray(points, dtype=np.float64)
    poly = np.asarray(polygon, dtype=np.float64)
    if len(poly) < 3 or len(p) == 0:
        return np.zeros(len(p), dtype=bool)
    basis = _plane_basis(np.asarray(normal, dtype=np.float64))
    puv = np.ascontiguousarray(poly @ basis.T)
    return _in_convex(p, np.ascontiguousarray(basis), puv, float(margin))


@numba.njit(parallel=True, cache=True)
def _in_convex(p, basis, puv, margin):  # pragma: no cover - compiled
    """Per point: project on the plane basis, then inside every edge's half-plane, or within ``margin`` of the
    nearest edge segment. O(K) per point with an early exit, in parallel; no (M, K) temporaries."""
    m = p.shape[0]
    k = puv.shape[0]
    lo0 = hi0 = puv[0, 0]
    lo1 = hi1 = puv[0, 1]
    for t in range(1, k):
        lo0 = min(lo0, puv[t, 0])
        hi0 = max(hi0, puv[t, 0])
        lo1 = min(lo1, puv[t, 1])
        hi1 = max(hi1, puv[t, 1])
    lo0 -= margin
    lo1 -= margin
    hi0 += margin
    hi1 += margin
    m2 = margin * margin
    out = np.zeros(m, np.bool_)
    for i in numba.prange(m):
        u = p[i, 0] * basis[0, 0] + p[i, 1] * basis[0, 1] + p[i, 2] * basis[0, 2]
        v = p[i, 0] * basis[1, 0] + p[i, 1] * basis[1, 1] + p[i, 2] * basis[1, 2]
        if not (u >= lo0 and u <= hi0 and v >= lo1 and v <= hi1):
            continue
        inside = True
        for t in range(k):
            a0 = puv[t, 0]
            a1 = puv[t, 1]
            b = t + 1 if t + 1 < k else 0
            e0 = puv[b, 0] - a0
            e1 = puv[b, 1] - a1
            if e0 * (v - a1) - e1 * (u - a0) < 0.0:
                inside = False
                break
        if inside:
            out[i] = True
            continue
        if margin > 0.0:
            best = np.inf
            for t in range(k):
                a0 = puv[t, 0]
                a1 = puv[t, 1]
                b = t + 1 if t + 1 < k else 0
                e0 = puv[b, 0] - a0
                e1 = puv[b, 1] - a1
                r0 = u - a0
                r1 = v - a1
                ee = max(e0 * e0 + e1 * e1, 1e-300)
                f = min(max((r0 * e0 + r1 * e1) / ee, 0.0), 1.0)
                d0 = r0 - f * e0
                d1 = r1 - f * e1
                best = min(best, d0 * d0 + d1 * d1)
            out[i] = best <= m2
    return out


def segment_planes(frame: Frame, settings: PlaneSettings | None = None, *, normals: np.ndarray | None = None
                   ) -> tuple[np.ndarray, list[PlaneRegion]]:
    """Find the planes of a frame.

    Parameters
    ----------
    frame : Frame
        Organized (region growing on the image) or unorganized (sequential RANSAC).
    settings : PlaneSettings, optional
    normals : ndarray, shape (N, 3), optional
        Normals, if the frame has none as fields (organized frames get image-neighbourhood normals otherwise).

    Returns
    -------
    labels : ndarray, shape (N,), int32
        Plane of each point, numbered by decreasing size; -1 off every plane.
    planes : list of PlaneRegion
        In label order.
    """
    s = settings or PlaneSettings()
    if not isinstance(frame, Frame):
        raise InputError(f"segment_planes needs an mks Frame, got {type(frame).__name__}")
    finite = frame.finite_mask()
    if finite.sum() < s.min_inliers:
        raise InputError(f"plane segmentation needs at least min_inliers={s.min_inliers} finite points; "
                         f"the frame has {int(finite.sum())}")
    if frame.is_organized:
        return _organized_planes(frame, s, normals)
    return _ransac_planes(frame, s, finite, normals)


def with_normals(frame: Frame, normals: np.ndarray | None = None) -> tuple[Frame, np.ndarray]:
    """The frame with normals (estimated from the image or neighbours when missing) and the (N, 3) normals."""
    if normals is not None:
        return frame, np.asarray(normals)
    if frame.has_normals:
        return frame, frame.normals
    from mks.geometry.normals import estimate_normals

    if frame.is_organized:
        # A wider window than the estimator's default: Kinect-class depth noise makes 9x9-pixel normals scatter
        # by ~6 degrees on a table, twice the angular threshold; 17x17 at 1 m brings that under 3 degrees.
        out = estimate_normals(frame, window=8, max_window=24)
    else:
        out = estimate_normals(frame, k=24)
    return out, out.normals


def _moments(pts: np.ndarray, labels: np.ndarray, n_labels: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per label: counts (L,), centroids (L, 3), covariances (L, 3, 3) of the points, in one pass."""
    cnt, cen, cov, _, _ = label_moments(pts, labels, n_labels)
    return cnt, cen, cov


def _models_from_moments(centroids, covs, origin) -> tuple[np.ndarray, np.ndarray]:
    """Plane models (L, 4) toward ``origin`` and surface variations (L,) from centroids and covariances."""
    evals, evecs = np.linalg.eigh(covs)
    n = evecs[:, :, 0]
    flip = np.einsum("li,li->l", n, origin - centroids) < 0
    n[flip] *= -1
    total = evals.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        curv = np.where(total > 0, np.maximum(evals[:, 0], 0) / total, 0.0)
    return np.column_stack([n, -np.einsum("li,li->l", n, centroids)]), curv


def _organized_planes(frame: Frame, s: PlaneSettings, normals) -> tuple[np.ndarray, list[PlaneRegion]]:
    frame, normals = with_normals(frame, normals)
    view = OrganizedView(frame, normals=normals, method="organized plane segmentation")
    comp = PlaneComparator(angular_threshold=s.angular_threshold, distance_threshold=s.distance_threshold)
    right, down = comparator_graph(view, [comp])
    cc = connected_components(view.valid & np.isfinite(view.normals[0]), right, down).reshape(-1)
    cc = relabel_by_size(cc, min_size=s.min_inliers)
    pts = np.asarray(frame.xyz, dtype=np.float64)
    n_cc = int(cc.max()) + 1
    origin = np.asarray(frame.sensor_origin, dtype=np.float64)
    if n_cc == 0:
        return _finish(frame, cc, s, organized=True)
    _, cents, covs = _moments(pts, cc, n_cc)
    models, curv = _models_from_moments(cents, covs, origin)
    # Components that are not flat enough are not planes; coplanar ones are merged (largest first).
    mapping = np.where(curv <= s.max_curvature, np.arange(n_cc), -1)
    if s.merge:
        cos_t = np.cos(s.merge_angle)
        for k in np.flatnonzero(mapping >= 0):
            for g in range(k):
                if mapping[g] != g:
                    continue
                if models[k, :3] @ models[g, :3] > cos_t and abs(cents[k] @ models[g, :3] + models[g, 3]) \
                        < s.merge_distance:
                    mapping[k] = g
                    break
    labels = np.where(cc >= 0, mapping[np.maximum(cc, 0)], -1).astype(np.int32)
    labels = relabel_by_size(labels, min_size=s.min_inliers)
    if s.refine and (labels >= 0).any():
        n_l = int(labels.max()) + 1
        _, cents, covs = _moments(pts, labels, n_l)
        models, _ = _models_from_moments(cents, covs, origin)
        labels = _refine(view, pts, normals, labels, models, s)
    return _finish(frame, labels, s, organized=True)


def _refine(view: OrganizedView, pts, normals, labels, models, s: PlaneSettings, margin: int = 16) -> np.ndarray:
    """Grow each plane over the connected, unassigned pixels lying on its model, near its bounding box."""
    h, w = view.shape
    lab = labels.reshape(h, w).copy()
    p_img = pts.reshape(h, w, 3)
    n_img = np.asarray(normals, dtype=np.float64).reshape(h, w, 3)
    r2 = np.where(view.valid, view.range2, np.inf)
    cos_t = np.cos(s.refine_angle)
    boxes = ndimage.find_objects(lab + 1)
    with np.errstate(invalid="ignore"):
        for k, model in enumerate(models):
            box = boxes[k]
            if box is None:
                continue
            rs = slice(max(box[0].start - margin, 0), min(box[0].stop + margin, h))
            cs = slice(max(box[1].start - margin, 0), min(box[1].stop + margin, w))
            sub = lab[rs, cs]
            dist = np.abs(dot3(p_img[rs, cs], model[:3]) + model[3])
            cos = dot3(n_img[rs, cs], model[:3])
            ok = (dist < s.refine_distance * r2[rs, cs]) & ~(cos < cos_t)
            mine = sub == k
            comp, _ = ndimage.label((ok & (sub < 0)) | mine)
            touched = np.zeros(int(comp.max()) + 1, dtype=bool)
            touched[comp[mine]] = True
            touched[0] = False
            sub[touched[comp] & (sub < 0)] = k
    return lab.reshape(-1)


def label_boundaries(labels_image: np.ndarray) -> np.ndarray:
    """Pixels (H, W) bool of labelled regions (>= 0) with a 4-neighbour of another label or on the image border."""
    lab = labels_image
    edge = np.zeros(lab.shape, dtype=bool)
    edge[0, :] = edge[-1, :] = True
    edge[:, 0] = edge[:, -1] = True
    dx = lab[:, 1:] != lab[:, :-1]
    dy = lab[1:, :] != lab[:-1, :]
    edge[:, 1:] |= dx
    edge[:, :-1] |= dx
    edge[1:, :] |= dy
    edge[:-1, :] |= dy
    return edge & (lab >= 0)


def _finish(frame: Frame, labels: np.ndarray, s: PlaneSettings, *, organized: bool
            ) -> tuple[np.ndarray, list[PlaneRegion]]:
    """Renumber planes by size (dropping those under ``min_inliers`` or past ``max_planes``) and describe them."""
    labels = relabel_by_size(labels, min_size=s.min_inliers)
    labels[labels >= s.max_planes] = -1
    n_planes = int(labels.max()) + 1 if labels.size else 0
    order = np.argsort(labels, kind="stable")
    starts = np.searchsorted(labels[order], np.arange(n_planes + 1))
    border = None
    if organized:
        border = label_boundaries(labels.reshape(frame.shape)).reshape(-1)
    pts = np.asarray(frame.xyz, dtype=np.float64)
    origin = frame.sensor_origin
    planes = []
    for k in range(n_planes):
        idx = order[starts[k]:starts[k + 1]]  # ascending: the sort is stable
        p = pts[idx]
        model, curv, rms = fit_plane_lsq(p, origin)
        if organized:
            boundary = idx[border[idx]]
            # The convex hull of a region is the hull of its border pixels: far fewer points for qhull.
            hull, _ = convex_hull_polygon(pts[boundary], model)
        else:
            hull, hv = convex_hull_polygon(p, model)
            boundary = idx[hv]
        planes.append(PlaneRegion(model, idx, column_mean(p), curv, rms, boundary, hull))
    return labels, planes


def _ransac_planes(frame: Frame, s: PlaneSettings, finite: np.ndarray, normals
                   ) -> tuple[np.ndarray, list[PlaneRegion]]:
    """Sequential RANSAC (MSAC) on the finite points, inliers within ``ransac_threshold`` whose normals agree."""
    from mks.geometry.ransac import extract_models

    frame, normals = with_normals(frame, normals)
    pts = np.asarray(frame.xyz, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    labels = np.full(frame.n, -1, dtype=np.int32)
    models = extract_models(pts, "plane", threshold=s.ransac_threshold, min_inliers=s.min_inliers,
                            max_models=s.max_planes, normals=nrm, max_normal_angle=s.refine_angle, seed=s.seed)
    for k, res in enumerate(models):
        labels[res.inliers] = k
    return _finish(frame, labels, s, organized=False)
