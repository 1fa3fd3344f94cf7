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
import warnings

import numba
import numpy as np
from scipy.spatial import ConvexHull, QhullError

from mks.errors import InputError
from mks.frame import Frame
from mks.geometry import _organized_kernels as _ok
from mks.geometry.organized import connected_components, normal_planes, relabel_by_size, require_organized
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
    u = _cross3(normal, a)
    u /= np.linalg.norm(u)
    return np.stack([u, _cross3(normal, u)])


def _cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.cross`` of two 3-vectors, term for term (np.cross costs ~50 us of argument handling per call)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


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
    h, w = require_organized(frame, "organized plane segmentation")
    frame, normals = with_normals(frame, normals)
    # The plane-comparator graph (float32, as PlaneComparator) and its components, in numba passes.
    nx, ny, nz = normal_planes(frame, normals)
    xyz, r2, valid = _ok.centred_planes(*(np.asarray(frame[c], dtype=np.float32) for c in ("x", "y", "z")),
                                        np.asarray(frame.sensor_origin, dtype=np.float64), h, w)
    part, right, down = _ok.plane_graph(xyz, r2, valid, *(np.ascontiguousarray(c, dtype=np.float32)
                                                          for c in (nx, ny, nz)),
                                        np.float32(np.cos(s.angular_threshold)), np.float32(s.distance_threshold),
                                        True)
    cc = connected_components(part, right[:, :max(w - 1, 0)], down[:max(h - 1, 0)]).reshape(-1)
    cc = relabel_by_size(cc, min_size=s.min_inliers)
    pts = np.asarray(frame.xyz, dtype=np.float64)
    n_cc = int(cc.max()) + 1
    origin = np.asarray(frame.sensor_origin, dtype=np.float64)
    if n_cc == 0:
        return _finish(frame, cc, s, organized=True, pts=pts)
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
        if not np.array_equal(labels, cc):  # otherwise the models are those of the components
            n_l = int(labels.max()) + 1
            _, cents, covs = _moments(pts, labels, n_l)
            models, _ = _models_from_moments(cents, covs, origin)
        labels = _refine((h, w), r2, valid, pts, (nx, ny, nz), labels, models, s)
    return _finish(frame, labels, s, organized=True, pts=pts)


def _refine(shape, range2, valid, pts, normals, labels, models, s: PlaneSettings, margin: int = 16) -> np.ndarray:
    """Grow each plane over the connected, unassigned pixels lying on its model, near its bounding box.

    A flood fill per plane, in label order, inside the plane's bounding box grown by ``margin`` pixels: the
    unassigned 4-neighbours within ``refine_distance`` (times the squared range) of the model whose normals are
    within ``refine_angle`` of it (or unknown) join it (numba, ``_organized_kernels.refine_planes``).
    """
    h, w = shape
    lab = np.ascontiguousarray(labels.reshape(h, w), dtype=np.int32).copy()
    r2 = np.where(valid, range2, np.float32(np.inf))
    boxes = _ok.label_boxes(lab, len(models), margin)
    nx, ny, nz = normals
    _ok.refine_planes(lab, pts, nx, ny, nz, r2, np.ascontiguousarray(models, dtype=np.float64), boxes,
                      float(s.refine_distance), float(np.cos(s.refine_angle)))
    return lab.reshape(-1)


def label_boundaries(labels_image: np.ndarray) -> np.ndarray:
    """Pixels (H, W) bool of labelled regions (>= 0) with a 4-neighbour of another label or on the image border."""
    lab = np.asarray(labels_image)
    if lab.ndim != 2:
        raise InputError(f"a label image must have shape (H, W), got {lab.shape}")
    return _ok.label_boundaries(np.ascontiguousarray(lab))


def _finish(frame: Frame, labels: np.ndarray, s: PlaneSettings, *, organized: bool, pts: np.ndarray | None = None
            ) -> tuple[np.ndarray, list[PlaneRegion]]:
    """Renumber planes by size (dropping those under ``min_inliers`` or past ``max_planes``) and describe them."""
    labels = relabel_by_size(labels, min_size=s.min_inliers)
    labels[labels >= s.max_planes] = -1
    n_planes = int(labels.max()) + 1 if labels.size else 0
    # The rows of each plane, ascending: a counting sort (a stable argsort of the labels).
    order, starts = _ok.group_rows(labels, n_planes)
    border = None
    if organized:
        border = label_boundaries(labels.reshape(frame.shape)).reshape(-1)
    if pts is None:
        pts = np.asarray(frame.xyz, dtype=np.float64)
    origin = frame.sensor_origin
    fits, cols = _fit_groups(pts, order, starts, origin)
    planes = []
    for k in range(n_planes):
        idx = order[starts[k]:starts[k + 1]]  # ascending: the sort is stable
        model, curv, rms = fits[k]
        if organized:
            boundary = idx[border[idx]]
            # The convex hull of a region is the hull of its border pixels: far fewer points for qhull.
            hull, _ = convex_hull_polygon(pts[boundary], model)
        else:
            hull, hv = convex_hull_polygon(pts[idx], model)
            boundary = idx[hv]
        centroid = np.array([cols[j, starts[k]:starts[k + 1]].mean() for j in range(3)])
        planes.append(PlaneRegion(model, idx, centroid, curv, rms, boundary, hull))
    return labels, planes


def _fit_groups(pts: np.ndarray, order: np.ndarray, starts: np.ndarray, viewpoint
                ) -> tuple[list[tuple[np.ndarray, float, float]], np.ndarray]:
    """:func:`fit_plane_lsq` of every group of rows ``order[starts[k]:starts[k+1]]`` in one numba pass, and the
    groups' coordinates (3, M) in that order.

    The moments of each group are taken about the same centre, in the same order, as ``fit_plane_lsq`` on the
    group's points takes them, so that the fits are the same to the bit.
    """
    k = len(starts) - 1
    centres = np.zeros((k, 3))
    for g in range(k):
        n = starts[g + 1] - starts[g]
        sample = pts[order[starts[g]:starts[g + 1]:max(1, n // 1000)]]
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            centres[g] = np.nan_to_num(np.nanmean(sample, axis=0)) if len(sample) else 0.0
    cnt, s1, s2, cols = _ok.group_moments(np.ascontiguousarray(pts, dtype=np.float64), order,
                                          np.asarray(starts, dtype=np.int64), centres)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = s1 / cnt[:, None]
        m2 = s2 / cnt[:, None]
    cov = np.empty((k, 3, 3))
    for c, (i, j) in enumerate(((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))):
        cov[:, i, j] = cov[:, j, i] = m2[:, c] - mean[:, i] * mean[:, j]
    cen = mean + centres
    vp = np.zeros(3) if viewpoint is None else np.asarray(viewpoint, dtype=np.float64)
    fits = []
    for g in range(k):
        evals, evecs = np.linalg.eigh(cov[g])
        n = evecs[:, 0]
        c = cen[g]
        if n @ (vp - c) < 0:
            n = -n
        total = evals.sum()
        curv = float(max(evals[0], 0.0) / total) if total > 0 else 0.0
        fits.append((np.r_[n, -n @ c], curv, float(np.sqrt(max(evals[0], 0.0)))))
    return fits, cols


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
