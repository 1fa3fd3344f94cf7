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
    if annotations:
        # Labels go last, once the views are fixed: they are placed in screen space so that none overlaps another.
        from mpl_toolkits.mplot3d import proj3d

        anchors = np.array([np.asarray(p, dtype=np.float64) for p, _ in annotations]).reshape(-1, 3)
        texts = [t for _, t in annotations]
        x2, y2, _ = proj3d.proj_transform(anchors[:, 0], anchors[:, 1], anchors[:, 2], ax3.get_proj())
        place_labels(ax3, np.column_stack([x2, y2]), texts)
        place_labels(ax2, anchors[:, :2], texts)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)


def place_labels(ax, anchors: np.ndarray, texts: list[str], *, fontsize: float = 8) -> list:
    """Annotate ``anchors`` (data coordinates of ``ax``, shape (K, 2)) with ``texts`` so that no two labels overlap.

    Each label is tried at growing distances in eight directions from its point, in screen space, and takes the
    first place that overlaps no label placed before it; a thin leader line joins it to its point, and a light
    box keeps it readable over the points drawn under it. Returns the annotation artists.
    """
    anchors = np.asarray(anchors, dtype=np.float64).reshape(-1, 2)
    ax.apply_aspect()  # an equal-aspect view settles its limits only when drawn: settle them before measuring
    px = ax.transData.transform(anchors)
    scale = ax.figure.dpi / 72.0  # screen pixels per point while placing (saving at another dpi scales all alike)
    placed: list[tuple[float, float, float, float]] = []
    out = []
    directions = [(1, 1), (-1, 1), (1, -1), (-1, -1), (0, 1.4), (0, -1.4), (1.4, 0), (-1.4, 0)]
    for (ax_px, ay_px), (xd, yd), text in zip(px, anchors, texts):
        w = (0.62 * fontsize * len(text) + 10) * scale  # text plus its box's padding and a margin
        h = (1.5 * fontsize + 8) * scale
        choice = None
        for radius in (10, 20, 32, 46, 62, 80, 100):
            for dx, dy in directions:
                ox, oy = dx * radius * scale, dy * radius * scale
                x0 = ax_px + ox - (w if dx < 0 else (w / 2 if dx == 0 else 0))
                y0 = ay_px + oy - (h if dy < 0 else (h / 2 if dy == 0 else 0))
                m = 3 * scale  # the label's box padding reaches beyond the text on every side
                box = (x0 - m, y0 - m, x0 + w + m, y0 + h + m)
                if not any(box[0] < b[2] and b[0] < box[2] and box[1] < b[3] and b[1] < box[3] for b in placed):
                    choice = (ox / scale, oy / scale, box, dx, dy)
                    break
            if choice is not None:
                break
        if choice is None:  # crowded beyond all candidates: stack it above the highest label
            top = max(b[3] for b in placed)
            choice = (0.0, (top - ay_px) / scale + 4, (ax_px - w / 2, top + 4, ax_px + w / 2, top + 4 + h), 0, 1)
        ox, oy, box, dx, dy = choice
        placed.append(box)
        out.append(ax.annotate(
            text, (xd, yd), xytext=(ox, oy), textcoords="offset points", fontsize=fontsize, weight="bold",
            ha="right" if dx < 0 else ("center" if dx == 0 else "left"),
            va="top" if dy < 0 else ("center" if dy == 0 else "bottom"), zorder=20,
            bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": "0.6", "alpha": 0.85, "lw": 0.5},
            arrowprops={"arrowstyle": "-", "color": "0.3", "lw": 0.6, "shrinkA": 0, "shrinkB": 2}))
    return out
