"""Headless PNG pictures of frames (matplotlib's Agg canvas; no display needed).

Two views of the scene turned so that its up axis (from the sensor pose, or chosen) points up: a perspective view
and a top-down view, with detection boxes drawn as wire frames with their labels.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from mks.errors import InputError
from mks.viz.scene import Box, point_colors, up_vector, view_rotation

_EDGES = [(0, 1), (0, 2), (0, 4), (1, 3), (1, 5), (2, 3), (2, 6), (3, 7), (4, 5), (4, 6), (5, 7), (6, 7)]


def render_png(path: str | os.PathLike, frames: list[tuple[str, object]], *, color_by: str | None = None,
               up: str | None = None, boxes: list[Box] = (), force: bool = False, max_points: int = 60000,
               seed: int = 0, title: str = "", dpi: int = 110) -> Path:
    """Draw frames (all in the same coordinates) into a PNG file.

    Parameters
    ----------
    path : path-like
        The PNG file; refused if it exists, unless ``force``.
    frames : list of (name, Frame)
    color_by : str, optional
        Field to colour by (see :func:`mks.viz.scene.point_colors`).
    up : str, optional
        ``x``, ``y``, ``z`` or negated; default from the first frame's sensor pose (:func:`up_vector`).
    boxes : list of Box
        Detection boxes in the frames' coordinates.
    max_points : int
        Points drawn at most (a seeded subsample keeps drawing fast).
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from mks.io import check_output_path

    out = check_output_path(path, force=force)
    if out.suffix.lower() != ".png":
        raise InputError(f"{path}: the picture is a .png file")
    if not frames:
        raise InputError("nothing to draw: no frames")
    R = view_rotation(up_vector(frames[0][1], up))
    pts, cols = [], []
    for name, frame in frames:
        if not frame.has_xyz:
            raise InputError(f"{name}: a frame without x y z cannot be drawn")
        c, _ = point_colors(frame, color_by)
        ok = frame.finite_mask()
        pts.append(np.asarray(frame.xyz, dtype=np.float64)[ok] @ R.T)
        cols.append(c[ok])
    P, C = np.concatenate(pts), np.concatenate(cols) / 255.0
    if len(P) > max_points:
        keep = np.sort(np.random.default_rng(seed).choice(len(P), max_points, replace=False))
        P, C = P[keep], C[keep]
    fig = Figure(figsize=(13, 6))
    FigureCanvasAgg(fig)
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2)
    ax3.scatter(P[:, 0], P[:, 1], P[:, 2], c=C, s=0.8, linewidths=0, depthshade=False)
    ax2.scatter(P[:, 0], P[:, 1], c=C, s=0.8, linewidths=0)
    for box in boxes:
        corners = box.corners() @ R.T
        for a, b in _EDGES:
            ax3.plot(*corners[[a, b]].T, color="darkorange", linewidth=1.2)
            ax2.plot(*corners[[a, b], :2].T, color="darkorange", linewidth=1.0)
        top = corners[np.argmax(corners[:, 2])]
        ax3.text(top[0], top[1], top[2], box.label, fontsize=8, weight="bold")
        ax2.annotate(box.label, (corners[:, 0].max(), corners[:, 1].max()), fontsize=8, weight="bold",
                     xytext=(3, 3), textcoords="offset points")
    if len(P):
        lo, hi = P.min(axis=0), P.max(axis=0)
        half, mid = (hi - lo).max() / 2 + 1e-9, (hi + lo) / 2
        for setter, k in ((ax3.set_xlim, 0), (ax3.set_ylim, 1), (ax3.set_zlim, 2)):
            setter(mid[k] - half, mid[k] + half)
    ax3.view_init(elev=25, azim=-120)
    ax3.set_title("perspective view (up axis vertical)")
    ax2.set_aspect("equal", adjustable="datalim")
    ax2.set_title("top view")
    for ax in (ax3, ax2):
        ax.set_xlabel("m")
        ax.set_ylabel("m")
    fig.suptitle(title or ", ".join(name for name, _ in frames))
    fig.tight_layout()
    from mks.io.atomic import atomic_writer

    with atomic_writer(out, force=force) as fh:
        fig.savefig(fh, format="png", dpi=dpi)
    return out
