"""Hough shape models: lines, circles and planes found by voting in a quantized parameter space.

The MKS paper names two kinds of high-level model that MKS organizes data for: feature models
(:mod:`mks.models.feature`) and Hough shape models. Here every point votes for all the shapes through it, the
fullest accumulator cell is a shape, its points (within ``threshold``) are fitted by least squares and removed,
and voting repeats on the rest while a cell holds ``min_votes`` (sequential extraction, so that one strong shape
does not hide the others behind its own neighbouring cells).

* ``"line"`` (2-D, on ``x y``): the normal form ``x cos(theta) + y sin(theta) = rho`` with ``theta`` in
  ``angle_bins`` bins over [0, pi) and ``rho`` in bins of ``distance_step`` (Duda and Hart 1972). Refined by total
  least squares.
* ``"circle"`` (2-D, on ``x y``): each point votes, for every radius ``radius_min .. radius_max`` in steps of
  ``radius_step``, for the centres on the circle of that radius around it (one vote per ``distance_step`` of
  arc); centres in cells of ``distance_step``. Refined by the algebraic fit of Kasa (1976).
* ``"plane"`` (3-D): for ``directions`` unit normals spread over a hemisphere (a Fibonacci lattice), each point
  votes for ``rho = p . n`` in bins of ``distance_step``. Refined by PCA
  (:func:`mks.geometry.planes.fit_plane_lsq`).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np

from mks.errors import ConfigError, InputError

SHAPES = ("line", "circle", "plane")
#: Largest accumulator, in cells; settings that need more raise ConfigError.
MAX_CELLS = 50_000_000


@dataclasses.dataclass(frozen=True)
class HoughSettings:
    """Settings of :func:`hough_shapes` (metres).

    Parameters
    ----------
    shape : {"line", "circle", "plane"}
    distance_step : float
        Bin of ``rho`` (lines, planes) and of circle centres.
    angle_bins : int
        Lines: bins of ``theta`` over [0, pi).
    directions : int
        Planes: normal directions over the hemisphere.
    radius_min, radius_max, radius_step : float
        Circles: the radii voted for.
    threshold : float
        A point within this distance of a shape belongs to it (refinement and removal).
    min_votes : int
        Fewest votes (and inliers) of a shape.
    max_shapes : int
        Most shapes extracted.
    max_points : int
        At most this many points vote (an evenly strided subset; inliers are counted on all points).
    """

    shape: str = "plane"
    distance_step: float = 0.01
    angle_bins: int = 180
    directions: int = 2000
    radius_min: float = 0.05
    radius_max: float = 0.5
    radius_step: float = 0.01
    threshold: float = 0.01
    min_votes: int = 50
    max_shapes: int = 10
    max_points: int = 20000

    def __post_init__(self):
        if self.shape not in SHAPES:
            raise ConfigError(f"shape must be one of {SHAPES}, got {self.shape!r}")
        for key in ("distance_step", "radius_min", "radius_step", "threshold"):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v > 0):
                raise ConfigError(f"{key} must be a positive number of metres, got {v!r}")
        if not (isinstance(self.radius_max, (int, float)) and self.radius_max >= self.radius_min):
            raise ConfigError(f"radius_max must be >= radius_min ({self.radius_min}), got {self.radius_max!r}")
        for key, m in (("angle_bins", 4), ("directions", 16), ("min_votes", 3), ("max_shapes", 1),
                       ("max_points", 10)):
            v = getattr(self, key)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < m:
                raise ConfigError(f"{key} must be an integer >= {m}, got {v!r}")


@dataclasses.dataclass(frozen=True)
class HoughShape:
    """One extracted shape.

    Attributes
    ----------
    shape : str
    params : dict
        ``line``: ``normal`` (2,), ``rho`` (``normal . p = rho``), ``point`` and ``direction`` (2,);
        ``circle``: ``center`` (2,), ``radius``; ``plane``: ``normal`` (3,), ``d`` (``normal . p + d = 0``).
    votes : int
        Votes of its accumulator cell.
    inliers : ndarray of int64
        Rows of the input points within ``threshold`` of the refined shape.
    rms : float
        RMS distance of the inliers to the shape, metres.
    """

    shape: str
    params: dict
    votes: int
    inliers: np.ndarray
    rms: float

    def to_dict(self) -> dict:
        def plain(v):
            return [float(x) for x in v] if isinstance(v, (list, tuple, np.ndarray)) else float(v)

        return {"shape": self.shape, **{k: plain(v) for k, v in self.params.items()}, "votes": int(self.votes),
                "inliers": int(len(self.inliers)), "rms": float(self.rms)}


# ------------------------------------------------------------------------------------------ accumulators
def _check_cells(n: int, what: str) -> None:
    if n > MAX_CELLS:
        raise ConfigError(f"the {what} accumulator would need {n} cells (more than {MAX_CELLS}): raise "
                          "distance_step (or lower angle_bins / directions / the radius range)")


def line_accumulator(points: np.ndarray, *, distance_step: float, angle_bins: int
                     ) -> tuple[np.ndarray, np.ndarray, float]:
    """Votes of 2-D points for lines: ``(acc (angle_bins, R), theta (angle_bins,), rho_min)``.

    Point ``p`` votes once in every row ``k`` (``theta_k = k pi / angle_bins``), in the column
    ``floor((p . (cos theta_k, sin theta_k) - rho_min) / distance_step)``.
    """
    theta = np.arange(angle_bins) * (np.pi / angle_bins)
    cs = np.stack([np.cos(theta), np.sin(theta)])
    r_max = float(np.sqrt((points ** 2).sum(axis=1)).max()) if len(points) else 0.0
    rho_min = -r_max - distance_step
    n_rho = int(np.ceil(2 * (r_max + distance_step) / distance_step)) + 1
    _check_cells(angle_bins * n_rho, "line")
    col = np.floor((points @ cs - rho_min) / distance_step).astype(np.int64)
    key = (np.arange(angle_bins)[None, :] * n_rho + col).ravel()
    acc = np.bincount(key, minlength=angle_bins * n_rho).reshape(angle_bins, n_rho)
    return acc, theta, rho_min


def hemisphere_directions(n: int) -> np.ndarray:
    """``n`` unit vectors spread evenly over the hemisphere ``z >= 0`` (Fibonacci lattice), shape (n, 3)."""
    i = np.arange(n) + 0.5
    z = 1.0 - i / n
    r = np.sqrt(1.0 - z * z)
    phi = np.pi * (3.0 - np.sqrt(5.0)) * i
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


# ------------------------------------------------------------------------------------------ fits
def _fit_line(p: np.ndarray) -> tuple[np.ndarray, float]:
    c = p.mean(axis=0)
    _, vecs = np.linalg.eigh((p - c).T @ (p - c))
    n = vecs[:, 0]
    if n[1] < 0 or (n[1] == 0 and n[0] < 0):
        n = -n
    return n, float(n @ c)


def _fit_circle(p: np.ndarray) -> tuple[np.ndarray, float]:
    """Kasa's algebraic fit: least squares of ``x^2 + y^2 + D x + E y + F = 0``."""
    A = np.column_stack([p, np.ones(len(p))])
    b = -(p ** 2).sum(axis=1)
    (D, E, F), *_ = np.linalg.lstsq(A, b, rcond=None)
    c = np.array([-D / 2, -E / 2])
    return c, float(np.sqrt(max(c @ c - F, 0.0)))


def _line_residual(p, n, rho):
    return p @ n - rho


def _circle_residual(p, c, r):
    return np.sqrt(((p - c) ** 2).sum(axis=1)) - r


def _plane_residual(p, n, d):
    return p @ n + d


# ------------------------------------------------------------------------------------------ extraction
def _points(points, dim: int) -> np.ndarray:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] < dim:
        raise InputError(f"Hough {'2-D' if dim == 2 else '3-D'} shapes need points of shape (N, {dim}), "
                         f"got {p.shape}")
    return p[:, :dim]


def hough_shapes(points: np.ndarray, settings: HoughSettings | None = None) -> list[HoughShape]:
    """Extract shapes of ``settings.shape`` from points, most inliers first.

    Parameters
    ----------
    points : ndarray, shape (N, 2) or (N, 3)
        Metres; lines and circles use the first two columns. Non-finite rows are ignored.
    settings : HoughSettings

    Returns
    -------
    list of HoughShape
    """
    s = settings or HoughSettings()
    dim = 3 if s.shape == "plane" else 2
    p_all = _points(points, dim)
    rows_all = np.flatnonzero(np.isfinite(p_all).all(axis=1))
    if len(rows_all) == 0:
        return []
    # Centre the coordinates so that rho ranges stay small; shapes are reported in the input frame.
    origin = p_all[rows_all].mean(axis=0)
    p = p_all[rows_all] - origin
    free = np.ones(len(p), dtype=bool)
    shapes: list[HoughShape] = []
    while len(shapes) < s.max_shapes and free.sum() >= s.min_votes:
        idx = np.flatnonzero(free)
        voters = idx[:: max(1, int(math.ceil(len(idx) / s.max_points)))]
        weight = len(idx) / len(voters)
        found = _vote(p[voters], s)
        if found is None:
            break
        model, votes = found
        votes = int(round(votes * weight))
        if votes < s.min_votes:
            break
        residual = {"line": _line_residual, "circle": _circle_residual, "plane": _plane_residual}[s.shape]
        fit = {"line": _fit_line, "circle": _fit_circle, "plane": _fit_plane}[s.shape]
        inl = idx[np.abs(residual(p[idx], *model)) <= s.threshold]
        # Two refinements: the cell's coarse model gathers the inliers, the fit moves onto them.
        for _ in range(2):
            if len(inl) < dim + 1:
                break
            model = fit(p[inl])
            inl = idx[np.abs(residual(p[idx], *model)) <= s.threshold]
        if len(inl) < s.min_votes:
            # The cell's votes came from scattered points; drop its voters' strongest support and go on.
            free[inl] = False
            if len(inl) == 0:
                break
            continue
        free[inl] = False
        rms = float(np.sqrt(np.mean(residual(p[inl], *model) ** 2)))
        shapes.append(HoughShape(s.shape, _params(s.shape, model, origin), votes, rows_all[inl], rms))
    shapes.sort(key=lambda h: -len(h.inliers))
    return shapes


def _fit_plane(p: np.ndarray) -> tuple[np.ndarray, float]:
    from mks.geometry.planes import fit_plane_lsq

    model, _, _ = fit_plane_lsq(p, viewpoint=p.mean(axis=0) + np.array([0.0, 0.0, 1e6]))
    return model[:3], float(model[3])


def _vote(p: np.ndarray, s: HoughSettings):
    """The best cell's coarse model and its votes, or None."""
    if s.shape == "line":
        acc, theta, rho_min = line_accumulator(p, distance_step=s.distance_step, angle_bins=s.angle_bins)
        k, j = np.unravel_index(int(np.argmax(acc)), acc.shape)
        n = np.array([math.cos(theta[k]), math.sin(theta[k])])
        return (n, rho_min + (j + 0.5) * s.distance_step), int(acc[k, j])
    if s.shape == "plane":
        dirs = hemisphere_directions(s.directions)
        r_max = float(np.sqrt((p ** 2).sum(axis=1)).max()) + s.distance_step
        n_rho = int(np.ceil(2 * r_max / s.distance_step)) + 1
        _check_cells(s.directions * n_rho, "plane")
        acc = np.zeros(s.directions * n_rho, dtype=np.int64)
        offset = np.arange(s.directions)[None, :] * n_rho
        # Chunks of voters bound the (points x directions) temporaries.
        for a in range(0, len(p), 2048):
            col = np.floor((p[a:a + 2048] @ dirs.T + r_max) / s.distance_step).astype(np.int64)
            acc += np.bincount((offset + col).ravel(), minlength=len(acc))
        k, j = divmod(int(np.argmax(acc)), n_rho)
        return (dirs[k], -(-r_max + (j + 0.5) * s.distance_step)), int(acc[k * n_rho + j])
    # circle
    radii = np.arange(s.radius_min, s.radius_max + 0.5 * s.radius_step, s.radius_step)
    lo = p.min(axis=0) - s.radius_max - s.distance_step
    hi = p.max(axis=0) + s.radius_max + s.distance_step
    dims = np.ceil((hi - lo) / s.distance_step).astype(np.int64) + 1
    _check_cells(int(dims[0] * dims[1] * len(radii)), "circle")
    best = (None, 0)
    for ri, r in enumerate(radii):
        n_ang = max(8, int(math.ceil(2 * math.pi * r / s.distance_step)))
        ang = np.arange(n_ang) * (2 * math.pi / n_ang)
        ring = r * np.column_stack([np.cos(ang), np.sin(ang)])
        cells = np.floor((p[:, None, :] + ring[None, :, :] - lo) / s.distance_step).astype(np.int64)
        key = cells[..., 0] * dims[1] + cells[..., 1]
        # One vote per point and cell: a point's ring may cross a cell twice.
        key = np.unique(key + (np.arange(len(p))[:, None] * int(dims[0] * dims[1]))) % int(dims[0] * dims[1])
        acc = np.bincount(key, minlength=int(dims[0] * dims[1]))
        c = int(np.argmax(acc))
        if acc[c] > best[1]:
            cx, cy = divmod(c, int(dims[1]))
            centre = lo + (np.array([cx, cy]) + 0.5) * s.distance_step
            best = ((centre, float(r)), int(acc[c]))
    return None if best[0] is None else best


def _params(shape: str, model, origin: np.ndarray) -> dict:
    if shape == "line":
        n, rho = model
        rho = rho + float(n @ origin)
        return {"normal": n, "rho": rho, "point": n * rho, "direction": np.array([-n[1], n[0]])}
    if shape == "circle":
        c, r = model
        return {"center": c + origin, "radius": r}
    n, d = model
    return {"normal": n, "d": d - float(n @ origin)}


__all__ = ["HoughSettings", "HoughShape", "SHAPES", "hemisphere_directions", "hough_shapes", "line_accumulator"]
