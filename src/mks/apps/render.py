"""Pictures of a segmented scene with detected models overlaid, for reports (matplotlib, no display needed)."""
from __future__ import annotations

import dataclasses
import os

import numpy as np

from mks.errors import InputError

# Distinct, colour-blind-friendly colours for segments (tab20 without its greys); unassigned points are grey.
_UNASSIGNED = (0.72, 0.72, 0.72)


@dataclasses.dataclass
class Overlay:
    """Points drawn on top of the scene, such as a detected model in its found pose."""

    points: np.ndarray
    label: str
    color: str = "black"
    size: float = 4.0


def segment_colors(labels: np.ndarray) -> np.ndarray:
    """An RGB colour per point, shape (N, 3) in [0, 1]: one colour per segment id, grey for -1."""
    from matplotlib import colormaps

    labels = np.asarray(labels)
    palette = np.array([c for i, c in enumerate(colormaps["tab20"].colors) if i not in (14, 15)])
    out = np.tile(np.array(_UNASSIGNED), (labels.shape[0], 1))
    ids = np.unique(labels[labels >= 0])
    for k, seg in enumerate(ids):
        out[labels == seg] = palette[k % len(palette)]
    return out


def render_scene(points: np.ndarray, labels: np.ndarray, path: str | os.PathLike, *,
                 overlays: list[Overlay] = (), title: str = "", annotations: list[tuple[np.ndarray, str]] = (),
                 focus: tuple[np.ndarray, np.ndarray] | None = None, max_points: int = 30000, seed: int = 0,
                 dpi: int = 110) -> None:
    """Write a PNG with two views of a labelled cloud: a perspective view and a top-down view.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
        Locations in metres (world frame, z up).
    labels : ndarray of int, shape (N,)
        Segment id per point, -1 for unassigned.
    path : path
        Output PNG file.
    overlays : list of Overlay
        Point sets drawn on top, such as a detected model.
    annotations : list of (position (3,), text)
        Text labels drawn at 3-D positions, such as each object's class.
    focus : (ndarray (3,), ndarray (3,)), optional
        Box (lo, hi) in metres that both views show; default the whole cloud. Points outside it are not drawn.
    max_points : int
        Scene points drawn at most (a seeded subsample keeps the picture fast to draw).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = np.asarray(points, dtype=np.float64)
    lab = np.asarray(labels)
    if pts.ndim != 2 or pts.shape[1] != 3 or lab.shape != (pts.shape[0],):
        raise InputError(f"render_scene needs points (N, 3) and labels (N,), got {pts.shape} and {lab.shape}")
    ok = np.isfinite(pts).all(axis=1)
    if focus is not None:
        lo_f, hi_f = (np.asarray(v, dtype=np.float64) for v in focus)
        ok &= np.all((pts >= lo_f) & (pts <= hi_f), axis=1)
    pts, lab = pts[ok], lab[ok]
    if pts.shape[0] > max_points:
        keep = np.random.default_rng(seed).choice(pts.shape[0], max_points, replace=False)
        # Segment points are what the reader looks for: keep all of them when they fit.
        seg = np.flatnonzero(lab >= 0)
        if seg.size < max_points:
            rest = np.setdiff1d(np.arange(pts.shape[0]), seg)
            keep = np.concatenate([seg, np.random.default_rng(seed).choice(rest, max_points - seg.size,
                                                                             replace=False)])
        pts, lab = pts[keep], lab[keep]
    colors = segment_colors(lab)
    fig = plt.figure(figsize=(13, 6))
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    ax2 = fig.add_subplot(1, 2, 2)
    unassigned = lab < 0
    for mask, size, alpha in ((unassigned, 0.6, 0.35), (~unassigned, 1.6, 0.9)):
        ax3.scatter(pts[mask, 0], pts[mask, 1], pts[mask, 2], c=colors[mask], s=size, alpha=alpha,
                    linewidths=0, depthshade=False)
        ax2.scatter(pts[mask, 0], pts[mask, 1], c=colors[mask], s=size, alpha=alpha, linewidths=0)
    for ov in overlays:
        op = np.asarray(ov.points, dtype=np.float64)
        ax3.scatter(op[:, 0], op[:, 1], op[:, 2], c=ov.color, s=ov.size, label=ov.label, depthshade=False)
        ax2.scatter(op[:, 0], op[:, 1], c=ov.color, s=ov.size, label=ov.label)
    for pos, text in annotations:
        ax3.text(pos[0], pos[1], pos[2], text, fontsize=8, weight="bold")
        ax2.annotate(text, (pos[0], pos[1]), fontsize=8, weight="bold", xytext=(4, 4),
                     textcoords="offset points")
    if len(pts):
        lo, hi = (pts.min(axis=0), pts.max(axis=0)) if focus is None else (lo_f, hi_f)
        half = (hi - lo).max() / 2 + 1e-9
        mid = (hi + lo) / 2
        ax3.set_xlim(mid[0] - half, mid[0] + half)
        ax3.set_ylim(mid[1] - half, mid[1] + half)
        ax3.set_zlim(mid[2] - half, mid[2] + half)
    ax3.view_init(elev=28, azim=-150)
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("z [m]")
    ax2.set_aspect("equal", adjustable="box" if focus is not None else "datalim")
    if focus is not None:
        ax2.set_xlim(lo_f[0], hi_f[0])
        ax2.set_ylim(lo_f[1], hi_f[1])
    ax2.set_xlabel("x [m]")
    ax2.set_ylabel("y [m]")
    ax2.set_title("top view")
    ax3.set_title("perspective view")
    if overlays:
        ax2.legend(loc="upper right", fontsize=8, markerscale=3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
