"""Helpers of the segmentation tests: a ray-cast tabletop, and a comparison of two labelings.

The tabletop has boxes and a cylinder on a table, seen by a pinhole camera.

The camera sits at the origin looking along +z (optical frame: x right, y down). Every pixel's ray is intersected
analytically with the table rectangle and each object; the nearest hit gives the point and the id of what it
hit, which is the tests' ground truth (0 = table, k >= 1 = object k, -1 = no return).
"""
from __future__ import annotations

import numpy as np

from mks.frame import Frame

# Table: a plane through TABLE_POINT with unit normal TABLE_UP (toward the camera, "up" in the world).
TABLE_UP = np.array([0.0, -np.cos(np.deg2rad(50.0)), -np.sin(np.deg2rad(50.0))])
TABLE_POINT = np.array([0.0, 0.2, 0.9])


def _table_axes():
    u = np.array([1.0, 0.0, 0.0])
    v = np.cross(TABLE_UP, u)
    return u, v


def _ray_box(d, centre, axes, half):
    """Entry distance of unit rays d (M, 3) from the origin into an oriented box; inf where they miss."""
    R = np.stack(axes)  # rows: box axes
    o = -centre @ R.T  # ray origin in box coordinates
    dl = d @ R.T
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-half - o) / dl
        t2 = (half - o) / dl
    tmin = np.nanmax(np.minimum(t1, t2), axis=1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=1)
    hit = (tmax >= tmin) & (tmax > 0)
    return np.where(hit, tmin, np.inf)


def _ray_cylinder(d, base, axis, radius, height):
    """Entry distance into a capped cylinder standing on ``base`` along ``axis``; inf where the ray misses."""
    w = -base
    dd = d - np.outer(d @ axis, axis)
    ww = w - (w @ axis) * axis
    a = (dd * dd).sum(1)
    b = 2 * dd @ ww
    c = ww @ ww - radius ** 2
    disc = b * b - 4 * a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        t_side = (-b - np.sqrt(disc)) / (2 * a)
    s = t_side * (d @ axis) + w @ axis
    t_side = np.where((disc > 0) & (s >= 0) & (s <= height) & (t_side > 0), t_side, np.inf)
    top = base + height * axis
    with np.errstate(invalid="ignore", divide="ignore"):
        t_top = (top @ axis) / (d @ axis)
    p = d * t_top[:, None]
    r = np.linalg.norm((p - top) - np.outer((p - top) @ axis, axis), axis=1)
    t_top = np.where((r <= radius) & (t_top > 0), t_top, np.inf)
    return np.minimum(t_side, t_top)


def tabletop(h: int = 120, w: int = 160, f: float = 130.0, noise: float = 0.0, seed: int = 0,
             stacked: bool = True) -> tuple[Frame, np.ndarray]:
    """An organized tabletop frame and the ground-truth id of every pixel.

    Objects: 1 a box, 2 a cylinder, 3 a box lying on box 1 (when ``stacked``).
    """
    uu, vv = np.meshgrid(np.arange(w) - w / 2 + 0.5, np.arange(h) - h / 2 + 0.5)
    d = np.stack([uu / f, vv / f, np.ones_like(uu)], -1).reshape(-1, 3)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    u, v = _table_axes()
    up = TABLE_UP
    hits = []
    # Table: a 1.0 x 0.8 m rectangle.
    with np.errstate(divide="ignore"):
        t_tab = (TABLE_POINT @ up) / (d @ up)
    p = d * t_tab[:, None] - TABLE_POINT
    inside = (np.abs(p @ u) < 0.5) & (np.abs(p @ v) < 0.4) & (t_tab > 0)
    hits.append(np.where(inside, t_tab, np.inf))
    box1_c = TABLE_POINT + 0.12 * u + 0.04 * v + 0.04 * up
    hits.append(_ray_box(d, box1_c, (u, v, up), np.array([0.10, 0.08, 0.04])))
    hits.append(_ray_cylinder(d, TABLE_POINT - 0.15 * u - 0.02 * v, up, 0.05, 0.14))
    if stacked:
        rot = np.deg2rad(25.0)
        u2 = np.cos(rot) * u + np.sin(rot) * v
        v2 = np.cross(up, u2)
        hits.append(_ray_box(d, box1_c + 0.03 * v + 0.04 * up + 0.025 * up, (u2, v2, up),
                             np.array([0.05, 0.03, 0.025])))
    T = np.stack(hits, axis=1)
    t = T.min(axis=1)
    ids = np.where(np.isfinite(t), T.argmin(axis=1), -1)
    if noise:
        rng = np.random.default_rng(seed)
        with np.errstate(invalid="ignore"):
            t = t + rng.normal(0, noise, t.shape) * t ** 2
    pts = d * t[:, None]
    pts[ids < 0] = np.nan
    frame = Frame.from_xyz(pts.astype(np.float32).reshape(h, w, 3))
    return frame, ids


def same_partition(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two labelings (-1 = none) describe the same partition of the points, whatever the label values."""
    a, b = np.asarray(a), np.asarray(b)
    if not np.array_equal(a < 0, b < 0):
        return False
    sel = a >= 0
    pairs = np.unique(np.stack([a[sel], b[sel]], 1), axis=0)
    return len(np.unique(pairs[:, 0])) == len(pairs) == len(np.unique(pairs[:, 1]))
