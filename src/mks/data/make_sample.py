"""Generate the bundled sample ``tabletop.pcd``: an organized depth-camera frame of a table, a box and a cylinder.

The scene is ray-cast analytically (no dependency beyond numpy): a pinhole camera 128 x 96 pixels looks down at a
table top (the plane z = 0 of the frame ``table``, 1.2 m x 0.8 m, z up), a box and an upright cylinder standing on
it. Pixels whose ray hits nothing are NaN (no return), as in a real organized cloud. Fields: ``x y z`` (metres),
``rgb`` (Lambertian-shaded colour), ``label`` (0 no return, 1 table, 2 box, 3 cylinder). The sensor pose is stored
as ``T_frame_sensor`` (PCD VIEWPOINT). Depth gets Gaussian noise growing with the square of the range, seeded.

Run ``python -m mks.data.make_sample [OUT]`` to rewrite the file.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from mks.frame import Frame

TABLE = (0.6, 0.4)  # half extents in x and y, metres
BOX = (np.array([0.05, -0.12, 0.0]), np.array([0.22, 0.04, 0.12]))
CYLINDER = (np.array([-0.16, 0.06]), 0.05, 0.18)  # centre xy, radius, height
COLORS = np.array([[0, 0, 0], [150, 110, 70], [200, 40, 40], [40, 70, 200]], dtype=np.float64)


def camera_pose(eye=(0.0, -0.9, 0.7), target=(0.0, 0.0, 0.05)) -> np.ndarray:
    """``T_table_camera`` of a camera (optical axes: x right, y down, z forward) at ``eye`` looking at ``target``."""
    from mks.sim.poses import look_at

    return look_at(eye, target)


def _hit_table(o, d):
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -o[2] / d[:, 2]
    p = o + t[:, None] * d
    ok = (t > 0) & (np.abs(p[:, 0]) <= TABLE[0]) & (np.abs(p[:, 1]) <= TABLE[1])
    n = np.tile([0.0, 0.0, 1.0], (len(d), 1))
    return np.where(ok, t, np.inf), n


def _hit_box(o, d):
    lo, hi = BOX
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - o) / d, (hi - o) / d
    tmin, tmax = np.minimum(t1, t2), np.maximum(t1, t2)
    near, far = tmin.max(axis=1), tmax.min(axis=1)
    ok = (near <= far) & (near > 0)
    axis = tmin.argmax(axis=1)
    n = np.zeros_like(d)
    n[np.arange(len(d)), axis] = -np.sign(d[np.arange(len(d)), axis])
    return np.where(ok, near, np.inf), n


def _hit_cylinder(o, d):
    (cx, cy), r, h = CYLINDER
    ox, oy = o[0] - cx, o[1] - cy
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = 2 * (ox * d[:, 0] + oy * d[:, 1])
    c = ox ** 2 + oy ** 2 - r ** 2
    disc = b ** 2 - 4 * a * c
    with np.errstate(invalid="ignore", divide="ignore"):
        t_side = (-b - np.sqrt(disc)) / (2 * a)
        t_cap = (h - o[2]) / d[:, 2]
    z_side = o[2] + t_side * d[:, 2]
    side = (disc >= 0) & (t_side > 0) & (z_side >= 0) & (z_side <= h)
    cap_p = o + t_cap[:, None] * d
    cap = (t_cap > 0) & ((cap_p[:, 0] - cx) ** 2 + (cap_p[:, 1] - cy) ** 2 <= r ** 2)
    t = np.where(side, t_side, np.inf)
    use_cap = cap & (t_cap < t)
    t = np.where(use_cap, t_cap, t)
    p = o + np.where(np.isfinite(t), t, 0)[:, None] * d
    n = np.column_stack([p[:, 0] - cx, p[:, 1] - cy, np.zeros(len(d))]) / r
    n[use_cap] = [0.0, 0.0, 1.0]
    return t, n


def make_tabletop(width: int = 128, height: int = 96, *, seed: int = 0, noise: float = 0.0015) -> Frame:
    """The sample frame (see the module docstring); ``noise`` is the depth noise standard deviation at 1 m."""
    T = camera_pose()
    f = 0.9 * width  # about 58 degrees horizontal field of view
    u, v = np.meshgrid(np.arange(width) + 0.5 - width / 2, np.arange(height) + 0.5 - height / 2)
    rays_cam = np.column_stack([u.ravel() / f, v.ravel() / f, np.ones(u.size)])
    d = rays_cam @ T[:3, :3].T
    o = T[:3, 3]
    hits = [_hit_table(o, d), _hit_box(o, d), _hit_cylinder(o, d)]
    ts = np.column_stack([h[0] for h in hits])
    which = ts.argmin(axis=1)
    t = ts[np.arange(len(d)), which]
    hit = np.isfinite(t)
    normals = np.stack([h[1] for h in hits], axis=1)[np.arange(len(d)), which]
    rng = np.random.default_rng(seed)
    depth = t * rays_cam[:, 2]
    t = t * (1 + noise * depth * rng.standard_normal(len(d)))
    pts = np.where(hit[:, None], o + t[:, None] * d, np.nan).astype(np.float32)
    label = np.where(hit, which + 1, 0).astype(np.uint32)
    light = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    shade = 0.35 + 0.65 * np.clip(normals @ light, 0, 1)
    rgb = np.where(hit[:, None], COLORS[label] * shade[:, None], 0).round().astype(np.uint8)
    return Frame.from_xyz(pts.reshape(height, width, 3), fields={"rgb": rgb, "label": label}, frame_id="table",
                          T_frame_sensor=T)


def main(argv: list[str] | None = None) -> None:
    from mks.io import write

    argv = sys.argv[1:] if argv is None else argv
    out = Path(argv[0]) if argv else Path(__file__).with_name("tabletop.pcd")
    write(make_tabletop(), out, encoding="binary_compressed", force=True)
    print(f"wrote {out} ({out.stat().st_size} bytes)")


if __name__ == "__main__":
    main()
