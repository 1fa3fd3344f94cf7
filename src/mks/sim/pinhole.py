"""Pinhole intrinsics: pixel rays, projection, and the regions of interest that aim a simulated sensor."""
from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np

from mks.errors import ConfigError, InputError


@dataclasses.dataclass(frozen=True)
class PinholeIntrinsics:
    """A pinhole camera without distortion, in the optical frame (z forward, x right, y down).

    Pixel (u, v) has its centre at column u, row v; ``u = fx x / z + cx``, ``v = fy y / z + cy``.

    Parameters
    ----------
    width, height : int
        Image size, pixels.
    fx, fy : float
        Focal lengths, pixels.
    cx, cy : float, optional
        Principal point, pixels; default the image centre ``((width - 1) / 2, (height - 1) / 2)``.
    """

    width: int = 640
    height: int = 480
    fx: float = 525.0
    fy: float = 525.0
    cx: float | None = None
    cy: float | None = None

    def __post_init__(self):
        for key in ("width", "height"):
            v = getattr(self, key)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
                raise ConfigError(f"intrinsics: {key} must be a positive integer, got {v!r}")
        from mks.io.limits import current_limits

        if int(self.width) * int(self.height) > current_limits().max_image_pixels:
            raise ConfigError(f"intrinsics: {self.width} x {self.height} pixels is larger than the limit "
                              f"{current_limits().max_image_pixels} (ReadLimits.max_image_pixels)")
        for key in ("fx", "fy"):
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"intrinsics: {key} must be a positive number of pixels, got {v!r}")
        if self.cx is None:
            object.__setattr__(self, "cx", (self.width - 1) / 2)
        if self.cy is None:
            object.__setattr__(self, "cy", (self.height - 1) / 2)
        for key in ("cx", "cy"):
            if not math.isfinite(getattr(self, key)):
                raise ConfigError(f"intrinsics: {key} must be finite")

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float) -> "PinholeIntrinsics":
        """Square pixels with the given horizontal field of view."""
        if not 0 < hfov_deg < 180:
            raise ConfigError(f"intrinsics: horizontal field of view must be in (0, 180) degrees, got {hfov_deg}")
        f = (width / 2) / math.tan(math.radians(hfov_deg) / 2)
        return cls(width, height, f, f)

    @property
    def K(self) -> np.ndarray:
        """The 3x3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def shape(self) -> tuple[int, int]:
        return (self.height, self.width)

    def scaled(self, factor: float) -> "PinholeIntrinsics":
        """The same field of view at ``factor`` times the resolution (rounded)."""
        w, h = max(1, round(self.width * factor)), max(1, round(self.height * factor))
        sx, sy = w / self.width, h / self.height
        return PinholeIntrinsics(w, h, self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5,
                                 (self.cy + 0.5) * sy - 0.5)

    def rays(self) -> np.ndarray:
        """Unit ray directions of all pixels in row-major order, shape (height * width, 3), optical frame."""
        return _rays(self.width, self.height, self.fx, self.fy, self.cx, self.cy)

    def project(self, points: np.ndarray) -> np.ndarray:
        """Pixel coordinates (N, 2) = (u, v) of optical-frame points (N, 3); NaN for points with z <= 0."""
        p = np.asarray(points, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise InputError(f"points must have shape (N, 3), got {p.shape}")
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.where(p[:, 2] > 0, p[:, 2], np.nan)
            return np.column_stack([self.fx * p[:, 0] / z + self.cx, self.fy * p[:, 1] / z + self.cy])

    def to_dict(self) -> dict:
        return {"width": self.width, "height": self.height, "fx": self.fx, "fy": self.fy, "cx": self.cx,
                "cy": self.cy, "K": self.K.tolist()}


@functools.lru_cache(maxsize=16)
def _rays(width: int, height: int, fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    d = np.column_stack([((u - cx) / fx).ravel(), ((v - cy) / fy).ravel(), np.ones(u.size)])
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d.setflags(write=False)
    return d


def check_roi(roi) -> tuple[np.ndarray, np.ndarray] | None:
    """Validate an axis-aligned world box ``(lo, hi)``; None passes through."""
    if roi is None:
        return None
    try:
        lo, hi = (np.asarray(v, dtype=np.float64).reshape(3) for v in roi)
    except (TypeError, ValueError):
        raise InputError(f"roi must be a pair (lo, hi) of 3 numbers each, got {roi!r}") from None
    if not (np.isfinite(lo).all() and np.isfinite(hi).all() and np.all(lo <= hi)):
        raise InputError(f"roi must be a finite box with lo <= hi, got {lo.tolist()} {hi.tolist()}")
    return lo, hi


def rays_through_box(origins: np.ndarray, directions: np.ndarray, roi) -> np.ndarray:
    """Rays (unit directions, world) that pass through the box ``roi = (lo, hi)`` ahead of the origin; (N,) bool.

    A sensor aimed at a region of interest casts only these rays, so that it acquires less.
    """
    lo, hi = roi
    o = np.broadcast_to(np.asarray(origins, dtype=np.float64), np.shape(directions))
    d = np.asarray(directions, dtype=np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = 1.0 / d
        t1, t2 = (lo - o) * inv, (hi - o) * inv
    # a zero direction component: inside the slab for every t, or never
    inside = (o >= lo) & (o <= hi)
    t1 = np.where(d == 0, np.where(inside, -np.inf, np.inf), t1)
    t2 = np.where(d == 0, np.where(inside, np.inf, -np.inf), t2)
    tmin = np.minimum(t1, t2).max(axis=1)
    tmax = np.maximum(t1, t2).min(axis=1)
    return (tmax >= np.maximum(tmin, 0.0))


def in_box(points: np.ndarray, roi) -> np.ndarray:
    lo, hi = roi
    with np.errstate(invalid="ignore"):
        return np.all((points >= lo) & (points <= hi), axis=1)
