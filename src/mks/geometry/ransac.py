"""RANSAC shape fitting with MSAC scoring: plane, sphere, cylinder (with normals), line and 3-D circle.

One fit (:func:`ransac`) draws minimal samples in seeded batches, turns each into a model hypothesis (degenerate
samples, such as collinear points for a plane, are discarded), and scores every hypothesis on all points with the
MSAC cost of Torr & Zisserman (2000), ``sum(min(r², t²))``, where ``r`` is a point's distance to the model and
``t`` the inlier threshold. A point whose normal disagrees with the model's by more than ``max_normal_angle`` is
an outlier whatever its distance. The number of iterations adapts to the best inlier ratio ``w`` found so far:
``log(1 - confidence) / log(1 - w^m)`` for samples of ``m`` points. The best model is then refitted to its
inliers by least squares (total least squares for planes and lines, geometric distance for the curved shapes),
and the refit is kept only if it lowers the MSAC cost. :func:`extract_models` repeats this on what is left, so
that a scene yields, for example, every plane with at least ``min_inliers`` points.

Model coefficients (metres; unit vectors):

========== ============================================ =================================================
kind       coefficients                                 canonical form
========== ============================================ =================================================
plane      ``a b c d``: ``a x + b y + c z + d = 0``     unit normal, ``d >= 0`` (normal faces the origin)
sphere     ``cx cy cz r``                               ``r > 0``
cylinder   ``px py pz ax ay az r``                      axis point nearest the origin, unit axis
line       ``px py pz dx dy dz``                        point nearest the origin, unit direction
circle     ``cx cy cz nx ny nz r``                      unit normal of the circle's plane
========== ============================================ =================================================

Axis and direction signs are canonical: the largest-magnitude component is positive.
"""
from __future__ import annotations

import dataclasses
import math

import numba
import numpy as np
from scipy.optimize import least_squares

from mks.errors import InputError
from mks.frame import Frame
from mks.geometry._rows import column_mean, finite_rows

KINDS = ("plane", "sphere", "cylinder", "line", "circle")


@dataclasses.dataclass(frozen=True)
class RansacResult:
    """One fitted model.

    Attributes
    ----------
    kind : str
        ``plane``, ``sphere``, ``cylinder``, ``line`` or ``circle``.
    model : ndarray
        Coefficients (see the module docstring).
    inliers : ndarray of int64
        Input rows within the threshold (and the normal angle), ascending.
    cost : float
        MSAC cost over all finite input points, m².
    rmse : float
        RMS distance of the inliers to the model, metres.
    iterations : int
        Hypotheses drawn.
    """

    kind: str
    model: np.ndarray
    inliers: np.ndarray = dataclasses.field(repr=False)
    cost: float
    rmse: float
    iterations: int

    @property
    def inlier_count(self) -> int:
        return int(len(self.inliers))


# ---------------------------------------------------------------------------------------------- helpers
def _unit(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return v / n, n[..., 0]


def _canonical_dir(d: np.ndarray) -> np.ndarray:
    """Flip unit vectors (..., 3) so that their largest-magnitude component is positive."""
    big = np.take_along_axis(d, np.abs(d).argmax(axis=-1)[..., None], axis=-1)
    return np.where(big < 0, -d, d)


def _axis_foot(p: np.ndarray, a: np.ndarray) -> np.ndarray:
    """The point of the line through ``p`` along unit ``a`` nearest the origin."""
    return p - np.sum(p * a, axis=-1, keepdims=True) * a


def _perp_basis(a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two unit vectors perpendicular to unit ``a`` (3,) and to each other."""
    helper = np.eye(3)[np.argmin(np.abs(a))]
    u = np.cross(a, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(a, u)


def _pca(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    c = column_mean(points)
    d = points - c
    w, V = np.linalg.eigh(d.T @ d / len(d))
    return c, w, V  # ascending eigenvalues, eigenvectors in columns


def _abs_cos_error(n_model: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Angle (radians) between lines: 0 for parallel or antiparallel unit vectors; shapes broadcast."""
    return np.arccos(np.clip(np.abs(np.sum(n_model * normals, axis=-1)), 0.0, 1.0))


def _radius_ok(r: np.ndarray, limits: tuple[float, float]) -> np.ndarray:
    return np.isfinite(r) & (r > limits[0]) & (r <= limits[1])


# ------------------------------------------------------------------------------------------------ models
class _Plane:
    n_min = 3
    needs_normals = False

    @staticmethod
    def from_samples(P, N, limits):
        n, s = _unit(np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0]))
        scale = np.maximum(np.linalg.norm(P[:, 1] - P[:, 0], axis=1), np.linalg.norm(P[:, 2] - P[:, 0], axis=1))
        ok = s > 1e-9 * np.maximum(scale, 1e-300) ** 2  # collinear or coincident samples
        d = -np.sum(n * P[:, 0], axis=1)
        return np.column_stack([n, d]), ok

    @staticmethod
    def residuals(M, pts):
        return np.abs(pts @ M[:, :3].T + M[:, 3]).T

    @staticmethod
    def normal_error(M, pts, normals):
        return np.arccos(np.clip(np.abs(normals @ M[:, :3].T), 0.0, 1.0)).T

    @staticmethod
    def refit(pts, normals, model, limits):
        c, _, V = _pca(pts)
        n = V[:, 0]
        return np.concatenate([n, [-n @ c]])

    @staticmethod
    def canonical(m):
        return -m if m[3] < 0 or (m[3] == 0 and _canonical_dir(m[:3]) @ m[:3] < 0) else m


class _Sphere:
    n_min = 4
    needs_normals = False

    @staticmethod
    def from_samples(P, N, limits):
        A = np.concatenate([P, np.ones(P.shape[:2] + (1,))], axis=2)
        b = -np.sum(P * P, axis=2)
        c0 = P.mean(axis=1, keepdims=True)
        spread = np.abs(P - c0).max(axis=(1, 2))
        # Coplanar samples make A singular; judge the determinant on centred, scaled samples.
        Q = (P - c0) / np.maximum(spread, 1e-300)[:, None, None]
        det = np.linalg.det(np.concatenate([Q, np.ones(Q.shape[:2] + (1,))], axis=2))
        ok = np.abs(det) > 1e-9
        A[~ok] = np.eye(4)
        sol = np.linalg.solve(A, b[..., None])[..., 0]
        c = -sol[:, :3] / 2
        r2 = np.sum(c * c, axis=1) - sol[:, 3]
        r = np.sqrt(np.maximum(r2, 0))
        ok &= (r2 > 0) & _radius_ok(r, limits)
        return np.column_stack([c, r]), ok

    @staticmethod
    def residuals(M, pts):
        return np.abs(np.linalg.norm(pts[None] - M[:, None, :3], axis=2) - M[:, 3:4])

    @staticmethod
    def normal_error(M, pts, normals):
        radial, _ = _unit(pts[None] - M[:, None, :3])
        return _abs_cos_error(radial, normals[None])

    @staticmethod
    def refit(pts, normals, model, limits):
        def fun(x):
            return np.linalg.norm(pts - x[:3], axis=1) - x[3]

        x = least_squares(fun, model, method="lm" if len(pts) >= 4 else "trf").x
        x[3] = abs(x[3])
        return x

    @staticmethod
    def canonical(m):
        return m


class _Cylinder:
    n_min = 2
    needs_normals = True

    @staticmethod
    def from_samples(P, N, limits):
        p1, p2, n1, n2 = P[:, 0], P[:, 1], N[:, 0], N[:, 1]
        a, s = _unit(np.cross(n1, n2))
        ok = s > 1e-6  # parallel normals: no axis direction
        # Closest points of the normal lines p1 + t n1 and p2 + u n2: the axis passes through them.
        w0 = p1 - p2
        b = np.sum(n1 * n2, axis=1)
        d = np.sum(n1 * w0, axis=1)
        e = np.sum(n2 * w0, axis=1)
        den = 1 - b * b
        with np.errstate(invalid="ignore", divide="ignore"):
            t = (b * e - d) / den
        c = p1 + t[:, None] * n1
        a = _canonical_dir(np.where(ok[:, None], a, (0.0, 0.0, 1.0)))
        foot = _axis_foot(c, a)
        r1 = np.linalg.norm(np.cross(p1 - foot, a), axis=1)
        ok &= _radius_ok(r1, limits)
        return np.column_stack([foot, a, r1]), ok

    @staticmethod
    def _radial(M, pts):
        v = pts[None] - M[:, None, :3]
        a = M[:, None, 3:6]
        return v - np.sum(v * a, axis=2, keepdims=True) * a

    @staticmethod
    def residuals(M, pts):
        return np.abs(np.linalg.norm(_Cylinder._radial(M, pts), axis=2) - M[:, 6:7])

    @staticmethod
    def normal_error(M, pts, normals):
        radial, _ = _unit(_Cylinder._radial(M, pts))
        return _abs_cos_error(radial, normals[None])

    @staticmethod
    def refit(pts, normals, model, limits):
        p0, a0, r0 = model[:3], model[3:6], model[6]
        u, v = _perp_basis(a0)

        def unpack(x):
            a = a0 + x[0] * u + x[1] * v
            a = a / np.linalg.norm(a)
            return p0 + x[2] * u + x[3] * v, a, x[4]

        def fun(x):
            p, a, r = unpack(x)
            w = pts - p
            return np.linalg.norm(w - np.outer(w @ a, a), axis=1) - r

        x = least_squares(fun, np.array([0, 0, 0, 0, r0], float), method="lm" if len(pts) >= 5 else "trf").x
        p, a, r = unpack(x)
        a = _canonical_dir(a)
        return np.concatenate([_axis_foot(p, a), a, [abs(r)]])

    @staticmethod
    def canonical(m):
        return m


class _Line:
    n_min = 2
    needs_normals = False

    @staticmethod
    def from_samples(P, N, limits):
        d, s = _unit(P[:, 1] - P[:, 0])
        ok = s > 1e-12 * np.maximum(np.abs(P).max(axis=(1, 2)), 1.0)
        d = _canonical_dir(np.where(ok[:, None], d, (0.0, 0.0, 1.0)))
        return np.column_stack([_axis_foot(P[:, 0], d), d]), ok

    @staticmethod
    def residuals(M, pts):
        v = pts[None] - M[:, None, :3]
        return np.linalg.norm(np.cross(v, M[:, None, 3:6]), axis=2)

    normal_error = None

    @staticmethod
    def refit(pts, normals, model, limits):
        c, _, V = _pca(pts)
        d = _canonical_dir(V[:, 2])
        return np.concatenate([_axis_foot(c, d), d])

    @staticmethod
    def canonical(m):
        return m


class _Circle:
    n_min = 3
    needs_normals = False

    @staticmethod
    def from_samples(P, N, limits):
        a = P[:, 0] - P[:, 2]
        b = P[:, 1] - P[:, 2]
        axb = np.cross(a, b)
        s2 = np.sum(axb * axb, axis=1)
        scale = np.maximum(np.sum(a * a, axis=1), np.sum(b * b, axis=1))
        ok = s2 > 1e-18 * np.maximum(scale, 1e-300) ** 2
        s2 = np.where(ok, s2, 1.0)
        num = np.cross(np.sum(a * a, axis=1)[:, None] * b - np.sum(b * b, axis=1)[:, None] * a, axb)
        c = P[:, 2] + num / (2 * s2[:, None])
        n, _ = _unit(np.where(ok[:, None], axb, (0.0, 0.0, 1.0)))
        r = np.linalg.norm(P[:, 0] - c, axis=1)
        ok &= _radius_ok(r, limits)
        return np.column_stack([c, _canonical_dir(n), r]), ok

    @staticmethod
    def residuals(M, pts):
        v = pts[None] - M[:, None, :3]
        h = np.sum(v * M[:, None, 3:6], axis=2)
        q = np.sqrt(np.maximum(np.sum(v * v, axis=2) - h * h, 0))
        return np.sqrt((q - M[:, 6:7]) ** 2 + h * h)

    normal_error = None

    @staticmethod
    def refit(pts, normals, model, limits):
        c0, n0, r0 = model[:3], model[3:6], model[6]
        u, v = _perp_basis(n0)

        def unpack(x):
            n = n0 + x[0] * u + x[1] * v
            return c0 + x[2] * u + x[3] * v + x[4] * n0, n / np.linalg.norm(n), x[5]

        def fun(x):
            c, n, r = unpack(x)
            w = pts - c
            h = w @ n
            q = np.sqrt(np.maximum(np.sum(w * w, axis=1) - h * h, 0))
            return np.concatenate([q - r, h])

        x = least_squares(fun, np.array([0, 0, 0, 0, 0, r0], float), method="lm" if len(pts) >= 3 else "trf").x
        c, n, r = unpack(x)
        return np.concatenate([c, _canonical_dir(n), [abs(r)]])

    @staticmethod
    def canonical(m):
        return m


_MODELS = {"plane": _Plane, "sphere": _Sphere, "cylinder": _Cylinder, "line": _Line, "circle": _Circle}


def residuals(kind: str, model: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Distance (metres) of each point to a model, shape (N,); NaN for NaN points."""
    if kind not in _MODELS:
        raise InputError(f"unknown model kind {kind!r}; known: {', '.join(KINDS)}")
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return _MODELS[kind].residuals(np.asarray(model, dtype=np.float64)[None], pts)[0]


# ------------------------------------------------------------------------------------------------ fitting
def _inputs(points, normals, kind: str, max_normal_angle):
    if kind not in _MODELS:
        raise InputError(f"unknown model kind {kind!r}; known: {', '.join(KINDS)}")
    spec = _MODELS[kind]
    want_normals = spec.needs_normals or max_normal_angle is not None
    if want_normals and spec.normal_error is None and max_normal_angle is not None:
        raise InputError(f"ransac: normal-angle consistency is not defined for a {kind}")
    if isinstance(points, Frame):
        if normals is None and want_normals and points.has_normals:
            normals = points.normals
        points = points.xyz
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"ransac: points must have shape (N, 3), got {pts.shape}")
    nrm = None
    if want_normals:
        if normals is None:
            raise InputError(f"ransac: a {kind} fit{' with max_normal_angle' if not spec.needs_normals else ''} "
                             "needs normals (pass normals= or a frame with normal_x normal_y normal_z)")
        nrm = np.asarray(normals, dtype=np.float64)
        if nrm.shape != pts.shape:
            raise InputError(f"ransac: normals must have shape {pts.shape}, got {nrm.shape}")
    ok = finite_rows(pts)
    if nrm is not None:
        ok &= finite_rows(nrm)
    return spec, pts, nrm, np.flatnonzero(ok)


def _required_iterations(inlier_ratio: float, n_min: int, confidence: float) -> float:
    w = inlier_ratio ** n_min
    if w <= 0:
        return math.inf
    if w >= 1:
        return 1
    return math.log(1 - confidence) / math.log1p(-w)


#: Hypotheses one thread scores together, a block of points at a time (the block stays in cache for all).
_TILE = 8
_BLOCK = 1024


@numba.njit(cache=True, parallel=True)
def _plane_costs(pts, M, t, nrm, cos_min, use_normals, bound, threads=1):  # pragma: no cover - compiled
    """MSAC cost of each plane hypothesis; stops summing (cost inf) once it exceeds ``bound``, which is exact
    for finding the best hypothesis because the cost only grows.

    Tiles of hypotheses run in parallel; each hypothesis still sums its points in order, one block at a time,
    and is checked against ``bound`` after every block, so the costs do not depend on the thread count.
    """
    nb, n = M.shape[0], pts.shape[0]
    cost = np.full(nb, np.inf)
    t2 = t * t
    # Batches are small (8 hypotheses on a 250k-point cloud): tiles small enough to give every thread one.
    size = max(1, min(_TILE, (nb + threads - 1) // threads))
    n_tiles = (nb + size - 1) // size
    for tile in numba.prange(n_tiles):
        lo = tile * size
        hi = min(nb, lo + size)
        s = np.zeros(hi - lo)
        alive = np.ones(hi - lo, np.bool_)
        n_alive = hi - lo
        i = 0
        while i < n and n_alive > 0:
            stop = min(n, i + _BLOCK)
            for h in range(hi - lo):
                if not alive[h]:
                    continue
                a, bb, c, d = M[lo + h, 0], M[lo + h, 1], M[lo + h, 2], M[lo + h, 3]
                acc = s[h]
                if use_normals:
                    for j in range(i, stop):
                        r = abs(a * pts[j, 0] + bb * pts[j, 1] + c * pts[j, 2] + d)
                        ok = (r <= t) & (abs(a * nrm[j, 0] + bb * nrm[j, 1] + c * nrm[j, 2]) >= cos_min)
                        acc += r * r if ok else t2
                else:
                    for j in range(i, stop):
                        # min(r, t)**2 is r*r for an inlier and t*t otherwise, without a branch.
                        r = min(abs(a * pts[j, 0] + bb * pts[j, 1] + c * pts[j, 2] + d), t)
                        acc += r * r
                s[h] = acc
                if acc > bound:
                    alive[h] = False
                    n_alive -= 1
            i = stop
        for h in range(hi - lo):
            if alive[h] and s[h] <= bound:
                cost[lo + h] = s[h]
    return cost


@numba.njit(cache=True, parallel=True)
def _plane_inliers(pts, model, t, nrm, cos_min, use_normals):  # pragma: no cover - compiled
    """Inlier mask and per-point MSAC cost of one plane, in one parallel pass (the residual and normal tests of
    :func:`_plane_costs`)."""
    n = pts.shape[0]
    inl = np.empty(n, np.bool_)
    cost = np.empty(n)
    a, b, c, d = model[0], model[1], model[2], model[3]
    t2 = t * t
    for j in numba.prange(n):
        r = abs(a * pts[j, 0] + b * pts[j, 1] + c * pts[j, 2] + d)
        ok = r <= t
        if use_normals:
            ok = ok and abs(a * nrm[j, 0] + b * nrm[j, 1] + c * nrm[j, 2]) >= cos_min
        inl[j] = ok
        cost[j] = r * r if ok else t2
    return inl, cost


def _inlier_mask(spec, model, pts, nrm, threshold, max_angle):
    """Inlier mask (N,) and MSAC cost of one model."""
    if spec is _Plane:
        cos_min = math.cos(max_angle) if max_angle is not None else 0.0
        inl, cost = _plane_inliers(pts, np.ascontiguousarray(model, dtype=np.float64), float(threshold),
                                   nrm if nrm is not None else pts[:1], cos_min, max_angle is not None)
        return inl, float(cost.sum())
    r = spec.residuals(model[None], pts)[0]
    inl = r <= threshold
    if max_angle is not None:
        inl &= spec.normal_error(model[None], pts, nrm)[0] <= max_angle
    return inl, float(np.where(inl, r * r, threshold * threshold).sum())


def _costs(spec, M, pts, nrm, threshold, max_angle, bound):
    """MSAC costs (B,) of hypotheses; hypotheses that cannot beat ``bound`` may get inf."""
    if spec is _Plane:
        dummy = nrm if nrm is not None else pts[:1]
        cos_min = math.cos(max_angle) if max_angle is not None else 0.0
        return _plane_costs(pts, M, float(threshold), dummy, cos_min, max_angle is not None, bound,
                            numba.get_num_threads())
    r = spec.residuals(M, pts)
    inl = r <= threshold
    if max_angle is not None:
        inl &= spec.normal_error(M, pts, nrm) <= max_angle
    return np.where(inl, r * r, threshold * threshold).sum(axis=1)


def ransac(points, kind: str = "plane", *, threshold: float = 0.01, normals: np.ndarray | None = None,
           max_iterations: int = 1000, confidence: float = 0.99, max_normal_angle: float | None = None,
           radius_limits: tuple[float, float] = (0.0, math.inf), refit: bool = True, seed: int = 0,
           batch_size: int | None = None) -> RansacResult:
    """Fit one model by RANSAC with MSAC scoring, an adaptive iteration count and a least-squares refit.

    Parameters
    ----------
    points : Frame or array_like, shape (N, 3)
        Metres. NaN rows (or rows with NaN normals, where normals are used) are ignored.
    kind : {"plane", "sphere", "cylinder", "line", "circle"}
    threshold : float
        Inlier distance, metres.
    normals : array_like, shape (N, 3), optional
        Needed for ``cylinder`` and for ``max_normal_angle``; taken from a frame that has them.
    max_normal_angle : float, optional
        Radians. Inliers must also have a normal within this angle of the model's (plane normal, sphere or
        cylinder radial direction), sign-agnostic. For planes it also screens the samples: a plane is scored only
        when the normals of at least two of its three points agree with it.
    max_iterations : int
        Upper bound on hypotheses.
    confidence : float
        Probability, in (0, 1), of drawing at least one all-inlier sample, for the adaptive iteration count.
    radius_limits : (float, float)
        Hypotheses of spheres, cylinders and circles with a radius outside ``(lo, hi]`` metres are discarded.
    refit : bool
        Refit the best model to its inliers by least squares (kept if it lowers the MSAC cost).
    seed : int
        Seed of the sampler: the same inputs and seed give the same result.
    batch_size : int, optional
        Hypotheses scored together (memory ~ ``batch_size * N`` floats); by default sized to the input.

    Returns
    -------
    RansacResult

    Raises
    ------
    InputError
        Unknown kind, bad settings, fewer finite points than the model needs, missing normals, or only
        degenerate samples found (for example all points collinear for a plane).
    """
    if not (np.isfinite(threshold) and threshold > 0):
        raise InputError(f"ransac: threshold must be a positive distance in metres, got {threshold!r}")
    if not (0 < confidence < 1):
        raise InputError(f"ransac: confidence must be in (0, 1), got {confidence!r}")
    if int(max_iterations) != max_iterations or max_iterations < 1:
        raise InputError(f"ransac: max_iterations must be a positive integer, got {max_iterations!r}")
    if max_normal_angle is not None and not (0 <= max_normal_angle <= np.pi / 2):
        raise InputError(f"ransac: max_normal_angle must be in [0, pi/2] radians, got {max_normal_angle!r}")
    lo_r, hi_r = (float(v) for v in radius_limits)
    if not (0 <= lo_r < hi_r):
        raise InputError(f"ransac: radius_limits must satisfy 0 <= lo < hi, got {radius_limits!r}")
    spec, pts_all, nrm_all, rows = _inputs(points, normals, kind, max_normal_angle)
    n = len(rows)
    if n < spec.n_min:
        what = "no finite points" if n == 0 else f"only {n} finite point(s)"
        raise InputError(f"ransac: a {kind} needs at least {spec.n_min} points, got {what}")
    pts = np.ascontiguousarray(pts_all[rows])
    nrm = None if nrm_all is None else np.ascontiguousarray(nrm_all[rows])
    rng = np.random.default_rng(seed)
    if batch_size is None:
        batch_size = int(np.clip(2_000_000 // max(n, 1), 4, 64))
    best_cost, best_model, best_inl = math.inf, None, None
    required = math.inf
    it = 0
    while it < max_iterations and it < required:
        b = int(min(batch_size, max_iterations - it))
        idx = rng.integers(0, n, size=(b, spec.n_min))
        distinct = np.all(np.sort(idx, axis=1)[:, 1:] != np.sort(idx, axis=1)[:, :-1], axis=1)
        M, ok = spec.from_samples(pts[idx], None if nrm is None else nrm[idx], (lo_r, hi_r))
        ok &= distinct & finite_rows(M)
        if spec is _Plane and max_normal_angle is not None:
            # A plane that two of its own three points would not count as inliers (their normals disagree with
            # it) is not scored: such samples mostly span two surfaces, and each would cost a pass over the
            # cloud. An all-inlier sample always passes, so the adaptive count's guarantee is unchanged.
            with np.errstate(invalid="ignore"):
                agree = np.abs(np.einsum("bk,bjk->bj", M[:, :3], nrm[idx])) >= math.cos(max_normal_angle)
            ok &= agree.sum(axis=1) >= 2
        it += b
        if not ok.any():
            continue
        M = np.ascontiguousarray(M[ok])
        cost = _costs(spec, M, pts, nrm, threshold, max_normal_angle, best_cost)
        k = int(np.argmin(cost))
        if cost[k] < best_cost:
            best_model = M[k]
            best_inl, best_cost = _inlier_mask(spec, best_model, pts, nrm, threshold, max_normal_angle)
            required = _required_iterations(best_inl.sum() / n, spec.n_min, confidence)
    if best_model is None:
        raise InputError(f"ransac: every sample of the {n} points was degenerate for a {kind} "
                         f"(e.g. collinear points for a plane, coplanar for a sphere, parallel normals for a "
                         f"cylinder) or outside the radius limits")
    if refit and best_inl.sum() >= spec.n_min:
        model = best_model
        for _ in range(3):
            sel = np.flatnonzero(best_inl)
            try:
                cand = spec.refit(pts[sel], None if nrm is None else nrm[sel], model, (lo_r, hi_r))
            except (np.linalg.LinAlgError, ValueError):
                break
            if not np.isfinite(cand).all():
                break
            inl, cost = _inlier_mask(spec, cand, pts, nrm, threshold, max_normal_angle)
            if not cost < best_cost:
                break
            model, best_cost, best_inl = cand, cost, inl
        best_model = model
    model = spec.canonical(np.asarray(best_model, dtype=np.float64))
    r = spec.residuals(model[None], pts)[0]
    sel = np.flatnonzero(best_inl)
    rmse = float(np.sqrt(np.mean(r[sel] ** 2))) if len(sel) else math.nan
    return RansacResult(kind=kind, model=model, inliers=rows[sel], cost=best_cost, rmse=rmse, iterations=it)


def fit_plane(points, *, threshold: float = 0.01, **kwargs) -> RansacResult:
    """RANSAC plane ``a x + b y + c z + d = 0``; see :func:`ransac`."""
    return ransac(points, "plane", threshold=threshold, **kwargs)


def fit_sphere(points, *, threshold: float = 0.01, **kwargs) -> RansacResult:
    """RANSAC sphere ``(cx, cy, cz, r)``; see :func:`ransac`."""
    return ransac(points, "sphere", threshold=threshold, **kwargs)


def fit_cylinder(points, *, threshold: float = 0.01, normals=None, **kwargs) -> RansacResult:
    """RANSAC cylinder from point pairs with normals ``(px, py, pz, ax, ay, az, r)``; see :func:`ransac`."""
    return ransac(points, "cylinder", threshold=threshold, normals=normals, **kwargs)


def fit_line(points, *, threshold: float = 0.01, **kwargs) -> RansacResult:
    """RANSAC 3-D line ``(px, py, pz, dx, dy, dz)``; see :func:`ransac`."""
    return ransac(points, "line", threshold=threshold, **kwargs)


def fit_circle(points, *, threshold: float = 0.01, **kwargs) -> RansacResult:
    """RANSAC 3-D circle ``(cx, cy, cz, nx, ny, nz, r)``; see :func:`ransac`."""
    return ransac(points, "circle", threshold=threshold, **kwargs)


def extract_models(points, kind: str = "plane", *, threshold: float = 0.01, min_inliers: int = 100,
                   max_models: int = 10, normals: np.ndarray | None = None, seed: int = 0,
                   **kwargs) -> list[RansacResult]:
    """Sequential RANSAC: fit, remove the inliers, repeat while a model has at least ``min_inliers``.

    Parameters
    ----------
    points, kind, threshold, normals
        As for :func:`ransac`.
    min_inliers : int
        Smallest accepted model.
    max_models : int
        Upper bound on models returned.
    seed : int
        Model ``i`` is fitted with seed ``seed + i``.
    **kwargs
        Passed to :func:`ransac`.

    Returns
    -------
    list of RansacResult
        In extraction order (largest first, typically); ``inliers`` index the input rows, and no row is an
        inlier of two models. Empty if no model reaches ``min_inliers``.
    """
    if int(min_inliers) != min_inliers or min_inliers < 1:
        raise InputError(f"extract_models: min_inliers must be a positive integer, got {min_inliers!r}")
    if int(max_models) != max_models or max_models < 1:
        raise InputError(f"extract_models: max_models must be a positive integer, got {max_models!r}")
    spec, pts_all, nrm_all, rows = _inputs(points, normals, kind, kwargs.get("max_normal_angle"))
    if len(rows) < spec.n_min:
        raise InputError(f"extract_models: a {kind} needs at least {spec.n_min} finite points, got {len(rows)}")
    remaining = rows
    out: list[RansacResult] = []
    while len(out) < max_models and len(remaining) >= max(spec.n_min, min_inliers):
        try:
            res = ransac(pts_all[remaining], kind, threshold=threshold,
                         normals=None if nrm_all is None else nrm_all[remaining], seed=seed + len(out), **kwargs)
        except InputError:
            break  # what is left is degenerate
        if res.inlier_count < min_inliers:
            break
        out.append(dataclasses.replace(res, inliers=remaining[res.inliers]))
        keep = np.ones(len(remaining), dtype=bool)
        keep[res.inliers] = False
        remaining = remaining[keep]
    return out
