"""Pose refinement by the iterative closest point algorithm, point-to-point and point-to-plane, with trimming.

Each iteration pairs every source point with its nearest target point (a k-d tree built once), drops pairs
farther than ``max_correspondence_distance``, keeps the ``trim_fraction`` closest of the rest (trimmed ICP after
Chetverikov et al. 2002, which tolerates partial overlap), and solves for the pose increment:

- ``point_to_point``: the closed-form least-squares rotation and translation (Kabsch / Umeyama, by SVD);
- ``point_to_plane``: the distance along the target normals, linearised in the rotation (Low 2004), solved as a
  6x6 least-squares system about the correspondences' centroid for conditioning.

Iteration stops when an increment moves no source point by more than ``tolerance`` metres.
"""
from __future__ import annotations

import dataclasses
import math

import numba
import numpy as np
from scipy.spatial import cKDTree

from mks.errors import InputError
from mks.frame import Frame
from mks.geometry._rows import column_mean, finite_rows, row_dot
from mks.geometry.normals import estimate_normals_array
from mks.spatial.kdtree import build_tree, check_tree
from mks.transform import check_transform
from mks.validation import as_normals, as_points, check_choice, check_fraction, check_int, check_positive

METHODS = ("point_to_plane", "point_to_point")


@dataclasses.dataclass(frozen=True)
class IcpResult:
    """Outcome of :func:`icp`.

    Attributes
    ----------
    T_target_source : ndarray, shape (4, 4)
        Refined pose: ``p_target = T_target_source @ p_source``.
    rmse : float
        RMS point-to-point distance of the kept correspondences at the final pose, metres (NaN if none).
    fitness : float
        Kept correspondences / finite source points, in [0, 1].
    inlier_count : int
        Number of kept correspondences at the final pose.
    iterations : int
        Iterations run.
    converged : bool
        True if the last increment moved no source point by more than the tolerance.
    inliers : ndarray of int, shape (K,)
        Source rows (into the input, NaN rows counted) of the kept correspondences.
    correspondences : ndarray of int, shape (K,)
        Their target rows (into the input target).
    """

    T_target_source: np.ndarray
    rmse: float
    fitness: float
    inlier_count: int
    iterations: int
    converged: bool
    inliers: np.ndarray = dataclasses.field(repr=False, default_factory=lambda: np.zeros(0, dtype=np.int64))
    correspondences: np.ndarray = dataclasses.field(repr=False,
                                                    default_factory=lambda: np.zeros(0, dtype=np.int64))


def kabsch(source: np.ndarray, target: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Least-squares rigid pose ``T_target_source`` mapping paired points ``source`` (K, 3) onto ``target`` (K, 3).

    Raises
    ------
    InputError
        If fewer than 3 pairs are given.
    """
    p = np.asarray(source, dtype=np.float64)
    q = np.asarray(target, dtype=np.float64)
    if p.shape != q.shape or p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"kabsch needs two (K, 3) arrays of the same shape, got {p.shape} and {q.shape}")
    if len(p) < 3:
        raise InputError(f"kabsch needs at least 3 point pairs, got {len(p)}")
    w = np.ones(len(p)) if weights is None else np.asarray(weights, dtype=np.float64)
    w = w / w.sum()
    cp = w @ p
    cq = w @ q
    H = (p - cp).T @ ((q - cq) * w[:, None])
    U, _, Vt = np.linalg.svd(H)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T)) or 1.0])
    R = Vt.T @ D @ U.T
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = cq - R @ cp
    return T


def _point_to_plane_step(p: np.ndarray, q: np.ndarray, n: np.ndarray) -> np.ndarray:
    """Increment ``dT`` of one point-to-plane step for paired points ``p`` -> ``q`` with target normals ``n``."""
    keep = np.arange(len(p), dtype=np.int64)
    j = np.arange(len(q), dtype=np.int64)
    return _point_to_plane_kernel(np.ascontiguousarray(p, dtype=np.float64), keep, j,
                                  np.ascontiguousarray(q, dtype=np.float64),
                                  np.ascontiguousarray(n, dtype=np.float64))[0]


@numba.njit(cache=True, nogil=True)
def _point_to_plane_kernel(p, keep, j, tgt, nrm):  # pragma: no cover - compiled
    """One point-to-plane step over the pairs ``p[keep[i]] -> tgt[j[keep[i]]]``: the 6x6 normal equations about
    the pairs' centroid (for conditioning), a tiny ridge, and the increment as a 4x4 pose by Rodrigues' formula.
    Returns ``(dT, angle)``, the increment's rotation angle in radians."""
    k = len(keep)
    c = np.zeros(3)
    for i in range(k):
        for a in range(3):
            c[a] += p[keep[i], a]
    for a in range(3):
        c[a] /= k
    AtA = np.zeros((6, 6))
    Atb = np.zeros(6)
    row = np.empty(6)
    for i in range(k):
        s = keep[i]
        t = j[s]
        px, py, pz = p[s, 0] - c[0], p[s, 1] - c[1], p[s, 2] - c[2]
        nx, ny, nz = nrm[t, 0], nrm[t, 1], nrm[t, 2]
        row[0] = py * nz - pz * ny
        row[1] = pz * nx - px * nz
        row[2] = px * ny - py * nx
        row[3] = nx
        row[4] = ny
        row[5] = nz
        b = -((p[s, 0] - tgt[t, 0]) * nx + (p[s, 1] - tgt[t, 1]) * ny + (p[s, 2] - tgt[t, 2]) * nz)
        for a in range(6):
            Atb[a] += row[a] * b
            for e in range(a, 6):
                AtA[a, e] += row[a] * row[e]
    tr = 0.0
    for a in range(6):
        tr += AtA[a, a]
        for e in range(a):
            AtA[a, e] = AtA[e, a]
    # A tiny ridge keeps directions the geometry does not constrain (a single plane) from running away.
    for a in range(6):
        AtA[a, a] += 1e-12 * tr + 1e-300
    x = np.linalg.solve(AtA, Atb)
    wx, wy, wz = x[0], x[1], x[2]
    angle = math.sqrt(wx * wx + wy * wy + wz * wz)
    R = np.eye(3)
    if angle > 0.0:
        ux, uy, uz = wx / angle, wy / angle, wz / angle
        sa, ca = math.sin(angle), math.cos(angle)
        va = 1.0 - ca
        R[0, 0] = ca + ux * ux * va
        R[0, 1] = ux * uy * va - uz * sa
        R[0, 2] = ux * uz * va + uy * sa
        R[1, 0] = uy * ux * va + uz * sa
        R[1, 1] = ca + uy * uy * va
        R[1, 2] = uy * uz * va - ux * sa
        R[2, 0] = uz * ux * va - uy * sa
        R[2, 1] = uz * uy * va + ux * sa
        R[2, 2] = ca + uz * uz * va
    T = np.eye(4)
    for a in range(3):
        T[a, 3] = c[a] + x[3 + a]
        for e in range(3):
            T[a, e] = R[a, e]
            T[a, 3] -= R[a, e] * c[e]
    return T, angle


def _rotation_angle(R: np.ndarray) -> float:
    """Rotation angle of a 3x3 rotation, radians (stable for small angles)."""
    s = 0.5 * math.sqrt((R[2, 1] - R[1, 2]) ** 2 + (R[0, 2] - R[2, 0]) ** 2 + (R[1, 0] - R[0, 1]) ** 2)
    return math.atan2(s, 0.5 * (R[0, 0] + R[1, 1] + R[2, 2] - 1.0))


def _trim(dist: np.ndarray, fraction: float) -> np.ndarray:
    """Indices of the ``fraction`` smallest finite distances."""
    ok = np.flatnonzero(np.isfinite(dist))
    keep = int(np.ceil(fraction * len(ok)))
    if keep < len(ok):
        part = np.argpartition(dist[ok], keep - 1)[:keep]
        ok = ok[part]
    return ok


@dataclasses.dataclass(frozen=True)
class IcpTarget:
    """A checked ICP target, made once by :func:`icp_target` and passed as :func:`icp`'s ``target`` to refine
    many hypotheses against one cloud without checking and indexing it again.

    Attributes
    ----------
    points : ndarray, shape (K, 3)
        The finite target rows kept (with finite normals for point-to-plane), metres.
    normals : ndarray, shape (K, 3) or None
        Their unit normals (None for a point-to-point target).
    tree : scipy.spatial.cKDTree
        Index over ``points``.
    rows : ndarray of int, shape (K,)
        Their rows in the input target (what :class:`IcpResult` ``correspondences`` count).
    """

    points: np.ndarray
    normals: np.ndarray | None
    tree: cKDTree = dataclasses.field(repr=False)
    rows: np.ndarray = dataclasses.field(repr=False)


def icp_target(target, *, target_normals: np.ndarray | None = None, method: str = "point_to_plane",
               normal_k: int = 16, workers: int = -1, tree: cKDTree | None = None) -> IcpTarget:
    """Check and index an ICP target once (see :func:`icp` for the parameters and the NaN policy).

    Raises
    ------
    InputError
        Fewer than 3 usable target points, malformed arrays, or a tree over other points.
    """
    check_choice(method, METHODS, "icp: method")
    tgt_all = as_points(target, nan="keep", name="icp: target")
    if target_normals is None and isinstance(target, Frame) and target.has_normals:
        target_normals = target.normals
    tgt_ok = finite_rows(tgt_all)
    if tree is not None:
        if not tgt_ok.all():
            raise InputError(f"icp: tree= needs an all-finite target; {int((~tgt_ok).sum())} target row(s) hold "
                             "NaN or inf")
        tree = check_tree(tree, len(tgt_all), name="icp: tree")
    nrm_all = None
    if method == "point_to_plane":
        if target_normals is None:
            if tree is None and tgt_ok.all():
                tree = build_tree(tgt_all)  # shared by the normal estimation and the matching
            target_normals, _ = estimate_normals_array(tgt_all, k=normal_k, workers=workers, tree=tree)
        nrm_all = as_normals(target_normals, n=len(tgt_all), nan="keep", name="icp: target_normals")
        tgt_ok &= finite_rows(nrm_all)
    tgt_rows = np.flatnonzero(tgt_ok)
    if len(tgt_rows) < 3:
        raise InputError(f"icp needs at least 3 finite points in source and target (with finite normals for "
                         f"point_to_plane); got a target with {len(tgt_rows)}")
    every = len(tgt_rows) == len(tgt_all)  # no copy of a large, clean target
    tgt = tgt_all if every else tgt_all[tgt_rows]
    nrm = None if nrm_all is None else (nrm_all if every else nrm_all[tgt_rows])
    if tree is None or not every:
        # A given tree indexes every target row; rows dropped for their normals need a tree of their own.
        tree = build_tree(tgt)
    return IcpTarget(tgt, nrm, tree, tgt_rows)


def icp(source, target, *, target_normals: np.ndarray | None = None, T_init: np.ndarray | None = None,
        method: str = "point_to_plane", max_iterations: int = 30,
        max_correspondence_distance: float | None = None, trim_fraction: float = 0.9,
        tolerance: float = 1e-6, normal_k: int = 16, workers: int = -1, tree: cKDTree | None = None) -> IcpResult:
    """Refine the pose of ``source`` on ``target``.

    Parameters
    ----------
    source : Frame or array_like, shape (N, 3)
        Points to move, metres. NaN rows are ignored.
    target : Frame, array_like, shape (M, 3), or IcpTarget
        Fixed points, metres. A frame's normals are used as ``target_normals`` if it has them. An
        :class:`IcpTarget` (from :func:`icp_target`) is used as it is: ``target_normals``, ``normal_k`` and
        ``tree`` are then ignored.
    target_normals : array_like, shape (M, 3), optional
        Unit normals of the target (point-to-plane); estimated with ``normal_k`` neighbours when missing.
    T_init : array_like, shape (4, 4), optional
        Initial ``T_target_source``; default identity.
    method : {"point_to_plane", "point_to_point"}
    max_iterations : int
        Upper bound on iterations.
    max_correspondence_distance : float, optional
        Pairs farther apart (metres) are rejected; default no limit (trimming alone rejects).
    trim_fraction : float
        Fraction in (0, 1] of the remaining pairs kept each iteration, the closest ones.
    tolerance : float
        Convergence when an increment moves no source point by more than this, metres.
    normal_k : int
        Neighbours for estimating target normals when needed.
    workers : int
        Threads for the nearest-neighbour queries.
    tree : scipy.spatial.cKDTree, optional
        Prebuilt index over exactly the target's points (``mks.spatial.kdtree.build_tree(target)``); the target
        must then be all finite (with finite normals for point-to-plane). Built here when None (and shared with the
        estimation of missing target normals).

    Returns
    -------
    IcpResult

    Raises
    ------
    InputError
        Fewer than 3 finite source or target points, malformed arrays, or a tree over other points.
    SettingError
        Bad method or settings (a :class:`~mks.errors.ConfigError`, and an InputError too).

    Notes
    -----
    NaN policy: rows of ``source`` and ``target`` holding NaN or inf (and target rows with non-finite normals)
    are dropped (``as_points(nan="drop")``); the indices of the result count rows of the inputs.
    """
    check_choice(method, METHODS, "icp: method")
    check_fraction(trim_fraction, "icp: trim_fraction", low_open=True)
    check_int(max_iterations, "icp: max_iterations", minimum=1)
    if max_correspondence_distance is not None:
        check_positive(max_correspondence_distance, "icp: max_correspondence_distance", allow_inf=True)
    check_positive(tolerance, "icp: tolerance", allow_zero=True)
    src_all = as_points(source, nan="keep", name="icp: source")
    if isinstance(target, IcpTarget):
        if method == "point_to_plane" and target.normals is None:
            raise InputError("icp: point_to_plane needs an IcpTarget made with method='point_to_plane'")
    else:
        target = icp_target(target, target_normals=target_normals, method=method, normal_k=normal_k,
                            workers=workers, tree=tree)
    tgt, nrm, tree, tgt_rows = target.points, target.normals, target.tree, target.rows
    src_rows = np.flatnonzero(finite_rows(src_all))
    if len(src_rows) < 3:
        raise InputError(f"icp needs at least 3 finite points in source and target (with finite normals for "
                         f"point_to_plane); got {len(src_rows)} and {len(tgt_rows)}")
    src = src_all[src_rows]
    T = np.eye(4) if T_init is None else check_transform(T_init, "T_init")
    ub = np.inf if max_correspondence_distance is None else float(max_correspondence_distance)
    centred = src - column_mean(src)
    extent = float(np.sqrt(row_dot(centred, centred).max()))

    def match(T):
        p = src @ T[:3, :3].T + T[:3, 3]
        dist, j = tree.query(p, k=1, distance_upper_bound=ub, workers=workers)
        keep = _trim(dist, trim_fraction)
        return p, dist, j, keep

    converged = False
    it = 0
    for it in range(1, int(max_iterations) + 1):
        p, dist, j, keep = match(T)
        if len(keep) < (6 if method == "point_to_plane" else 3):
            break
        if method == "point_to_point":
            pk = p[keep]
            dT = kabsch(pk, tgt[j[keep]])
            angle = _rotation_angle(dT[:3, :3])
        else:
            dT, angle = _point_to_plane_kernel(p, keep.astype(np.int64, copy=False), j, tgt, nrm)
            pk = p[keep]
        T = dT @ T
        # Largest displacement of a source point: translation plus rotation about the source's spread.
        mean = column_mean(pk)
        shift = np.linalg.norm(dT[:3, 3] + dT[:3, :3] @ mean - mean) + angle * 2 * extent
        if shift <= tolerance:
            converged = True
            break
    p, dist, j, keep = match(T)
    rmse = float(np.sqrt(np.mean(dist[keep] ** 2))) if len(keep) else float("nan")
    return IcpResult(T_target_source=T, rmse=rmse, fitness=len(keep) / len(src), inlier_count=int(len(keep)),
                     iterations=it, converged=converged, inliers=src_rows[keep],
                     correspondences=tgt_rows[j[keep]])
