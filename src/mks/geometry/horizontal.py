"""Near-horizontal surfaces (floors, tabletops, stair treads, tops of rubble) and a stairs model fitted to them.

:func:`horizontal_surfaces` works in any frame whose ``up`` direction is known (the world frame of a robot,
REP 103: z up):

1. points whose normal lies within ``max_tilt_deg`` of ``up`` are *horizontal*;
2. their heights ``h = p . up`` are binned (``height_bin``); the fullest bin seeds a *layer*, the horizontal points
   within ``layer_distance`` of the bin's mean height, which are then removed; this repeats while a layer holds
   ``min_points`` (greedy peak extraction keeps two close heights from being counted twice);
3. each layer is split into Euclidean clusters (``cluster_tolerance``, as :func:`mks.geometry.clustering.
   euclidean_clusters`); a cluster of ``min_points`` is a surface when its least-squares plane
   (:func:`mks.geometry.planes.fit_plane_lsq`) is itself within ``max_tilt_deg`` of ``up``;
4. each surface reports its height (the plane's height at the centroid), normal (towards ``up``), area (occupied
   ``area_cell`` squares of the points projected on the plane) and extent (axis-aligned box).

:func:`fit_stairs` finds, among narrow surfaces, the longest chain of parallel ones whose heights rise by
``min_rise .. max_rise`` per step while they advance by ``min_run .. max_run`` across their length: the treads of
a stairway, with the rise (median height difference) and the tread depth (median advance).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from mks.errors import ConfigError, InputError
from mks.frame import Frame


@dataclasses.dataclass(frozen=True)
class HorizontalSettings:
    """Settings of :func:`horizontal_surfaces`.

    Parameters
    ----------
    up : tuple of 3 floats
        The up direction in the cloud's frame (normalized here).
    max_tilt_deg : float
        Largest angle between a point's (and a surface's) normal and ``up``, degrees.
    height_bin : float
        Bin of the height histogram that seeds layers, metres.
    layer_distance : float
        Points within this height of a layer's seed height belong to it, metres.
    cluster_tolerance : float
        Largest gap inside one surface, metres.
    min_points : int
        Fewest points of a surface.
    area_cell : float
        Edge of the squares that measure a surface's area, metres.
    max_surfaces : int
        Most surfaces returned (the largest by points).
    normal_k : int
        Neighbours of estimated normals on an unorganized cloud without normals.
    """

    up: tuple = (0.0, 0.0, 1.0)
    max_tilt_deg: float = 10.0
    height_bin: float = 0.01
    layer_distance: float = 0.02
    cluster_tolerance: float = 0.05
    min_points: int = 200
    area_cell: float = 0.02
    max_surfaces: int = 64
    normal_k: int = 24

    def __post_init__(self):
        up = np.asarray(self.up, dtype=np.float64)
        if up.shape != (3,) or not np.isfinite(up).all() or not np.linalg.norm(up) > 0:
            raise ConfigError(f"up must be 3 finite numbers, not all zero, got {self.up!r}")
        if not 0 < self.max_tilt_deg < 90:
            raise ConfigError(f"max_tilt_deg must be in (0, 90), got {self.max_tilt_deg!r}")
        for key in ("height_bin", "layer_distance", "cluster_tolerance", "area_cell"):
            v = getattr(self, key)
            if not (np.isfinite(v) and v > 0):
                raise ConfigError(f"{key} must be a positive distance in metres, got {v!r}")
        for key, m in (("min_points", 3), ("max_surfaces", 1), ("normal_k", 3)):
            v = getattr(self, key)
            if isinstance(v, bool) or int(v) != v or v < m:
                raise ConfigError(f"{key} must be an integer >= {m}, got {v!r}")


@dataclasses.dataclass(frozen=True)
class HorizontalSurface:
    """One near-horizontal surface.

    Attributes
    ----------
    id : int
        Its label in the ``segment`` labels.
    height : float
        Height of its plane at the centroid along ``up``, metres.
    normal : ndarray, shape (3,)
        Unit normal of the least-squares plane, on the side of ``up``.
    area : float
        Occupied area, m².
    extent : ndarray, shape (2, 3)
        Axis-aligned bounding box (minimum and maximum corners), metres.
    centroid : ndarray, shape (3,)
    size : int
        Points.
    tilt_deg : float
        Angle between ``normal`` and ``up``.
    axis : ndarray, shape (3,)
        Unit direction of the surface's larger spread in its plane (the principal axis of its points).
    length, width : float
        Spans of the points along ``axis`` and across it, in the plane, metres.
    """

    id: int
    height: float
    normal: np.ndarray
    area: float
    extent: np.ndarray
    centroid: np.ndarray
    size: int
    tilt_deg: float
    axis: np.ndarray = dataclasses.field(default_factory=lambda: np.array([1.0, 0.0, 0.0]))
    length: float = 0.0
    width: float = 0.0

    def to_dict(self) -> dict:
        return {"id": int(self.id), "kind": "horizontal", "size": int(self.size), "height": float(self.height),
                "normal": [float(v) for v in self.normal], "area": float(self.area),
                "tilt_deg": float(self.tilt_deg), "centroid": [float(v) for v in self.centroid],
                "extent": {"min": [float(v) for v in self.extent[0]], "max": [float(v) for v in self.extent[1]]},
                "axis": [float(v) for v in self.axis], "length": float(self.length), "width": float(self.width)}


def _arrays(cloud, normals, settings) -> tuple[np.ndarray, np.ndarray]:
    if isinstance(cloud, Frame):
        if normals is None:
            from mks.geometry.planes import with_normals

            _, normals = with_normals(cloud)
        points = np.asarray(cloud.xyz, dtype=np.float64)
    else:
        points = np.asarray(cloud, dtype=np.float64)
        if points.ndim != 2 or points.shape[1] != 3:
            raise InputError(f"points must have shape (N, 3), got {points.shape}")
        if normals is None:
            from mks.geometry.normals import estimate_normals_array

            normals, _ = estimate_normals_array(points, k=settings.normal_k)
    normals = np.asarray(normals, dtype=np.float64)
    if normals.shape != points.shape:
        raise InputError(f"normals must have the points' shape {points.shape}, got {normals.shape}")
    return points, normals


def _shape(points: np.ndarray, normal: np.ndarray, cell: float) -> tuple[float, np.ndarray, float, float]:
    """Occupied area, principal axis (3,), length and width of points in the plane of ``normal``."""
    a = np.eye(3)[np.argmin(np.abs(normal))]
    e1 = np.cross(normal, a)
    e1 /= np.linalg.norm(e1)
    basis = np.stack([e1, np.cross(normal, e1)])
    uv = points @ basis.T
    cells = np.floor(uv / cell).astype(np.int64)
    area = float(len(np.unique(cells, axis=0))) * cell * cell
    centred = uv - uv.mean(axis=0)
    _, vecs = np.linalg.eigh(centred.T @ centred)
    major, minor = vecs[:, 1], vecs[:, 0]
    along, across = centred @ major, centred @ minor
    return area, major @ basis, float(np.ptp(along)), float(np.ptp(across))


def horizontal_surfaces(cloud, settings: HorizontalSettings | None = None, *, normals: np.ndarray | None = None
                        ) -> tuple[np.ndarray, list[HorizontalSurface]]:
    """Near-horizontal surfaces of a cloud (see the module docstring).

    Parameters
    ----------
    cloud : Frame or ndarray, shape (N, 3)
        Points in metres, in a frame where ``settings.up`` is up; NaN rows are never labelled.
    settings : HorizontalSettings
    normals : ndarray, shape (N, 3), optional
        Unit normals (signs do not matter); estimated when missing (organized frames from the image).

    Returns
    -------
    labels : ndarray of int32, shape (N,)
        Surface id per point, -1 elsewhere; ids number surfaces by decreasing size.
    surfaces : list of HorizontalSurface
        Indexed by id.
    """
    from mks.geometry.clustering import euclidean_clusters
    from mks.geometry.planes import fit_plane_lsq

    s = settings or HorizontalSettings()
    points, nrm = _arrays(cloud, normals, s)
    up = np.asarray(s.up, dtype=np.float64)
    up = up / np.linalg.norm(up)
    labels = np.full(len(points), -1, dtype=np.int32)
    ok = np.isfinite(points).all(axis=1) & np.isfinite(nrm).all(axis=1)
    cos_tilt = np.cos(np.radians(s.max_tilt_deg))
    flat = np.flatnonzero(ok & (np.abs(nrm @ up) >= cos_tilt * np.maximum(np.linalg.norm(nrm, axis=1), 1e-12)))
    if len(flat) < s.min_points:
        return labels, []
    h = points[flat] @ up
    lo = float(h.min())
    bins = np.floor((h - lo) / s.height_bin).astype(np.int64)
    free = np.ones(len(flat), dtype=bool)
    found = []  # (rows into points, model)
    while free.sum() >= s.min_points:
        counts = np.bincount(bins[free], minlength=int(bins.max()) + 1)
        b = int(np.argmax(counts))
        if counts[b] < s.min_points // 4:
            break
        seed = free & (np.abs(bins - b) <= 1)
        centre = float(np.median(h[seed]))
        layer = np.flatnonzero(free & (np.abs(h - centre) <= s.layer_distance))
        free[layer] = False
        if len(layer) < s.min_points:
            continue
        flat_pts = points[flat[layer]] - np.outer(h[layer] - centre, up)
        clus = euclidean_clusters(flat_pts, tolerance=s.cluster_tolerance, min_size=s.min_points)
        for c in range(int(clus.max()) + 1 if len(clus) else 0):
            rows = flat[layer[clus == c]]
            model, _, _ = fit_plane_lsq(points[rows], viewpoint=points[rows].mean(axis=0) + up)
            if model[:3] @ up >= cos_tilt:
                found.append((rows, model))
    found.sort(key=lambda f: -len(f[0]))
    surfaces = []
    for k, (rows, model) in enumerate(found[: s.max_surfaces]):
        p = points[rows]
        c = p.mean(axis=0)
        n = model[:3]
        labels[rows] = k
        area, axis, length, width = _shape(p, n, s.area_cell)
        surfaces.append(HorizontalSurface(k, float(c @ up), n, area, np.stack([p.min(axis=0), p.max(axis=0)]), c,
                                          len(rows), float(np.degrees(np.arccos(np.clip(n @ up, -1, 1)))),
                                          axis, length, width))
    return labels, surfaces


# ------------------------------------------------------------------------------------------------ stairs
@dataclasses.dataclass(frozen=True)
class StairsSettings:
    """Settings of :func:`fit_stairs` (metres and degrees).

    Parameters
    ----------
    min_rise, max_rise : float
        Height step between consecutive treads.
    min_run, max_run : float
        Horizontal advance between consecutive treads across their length (the tread depth); a tread is no
        wider than ``max_run`` across its length.
    max_turn_deg : float
        Largest angle between the lengths of consecutive treads, and between consecutive advances.
    min_steps : int
        Fewest treads of a stairway.
    up : tuple of 3 floats
    """

    min_rise: float = 0.08
    max_rise: float = 0.30
    min_run: float = 0.12
    max_run: float = 0.60
    max_turn_deg: float = 20.0
    min_steps: int = 2
    up: tuple = (0.0, 0.0, 1.0)

    def __post_init__(self):
        if not 0 < self.min_rise < self.max_rise:
            raise ConfigError(f"need 0 < min_rise < max_rise, got {self.min_rise!r}, {self.max_rise!r}")
        if not 0 < self.min_run < self.max_run:
            raise ConfigError(f"need 0 < min_run < max_run, got {self.min_run!r}, {self.max_run!r}")
        if not 0 < self.max_turn_deg <= 90:
            raise ConfigError(f"max_turn_deg must be in (0, 90], got {self.max_turn_deg!r}")
        if int(self.min_steps) != self.min_steps or self.min_steps < 2:
            raise ConfigError(f"min_steps must be an integer >= 2, got {self.min_steps!r}")


@dataclasses.dataclass(frozen=True)
class Stairs:
    """A stairway: its treads bottom to top.

    Attributes
    ----------
    treads : list of int
        Surface ids.
    heights : ndarray, shape (T,)
        Tread heights, metres.
    rise : float
        Median height step, metres.
    depth : float
        Median horizontal advance between consecutive treads along ``direction`` (the tread depth of a regular
        stairway), metres.
    direction : ndarray, shape (3,)
        Horizontal unit vector up the stairs.
    """

    treads: list
    heights: np.ndarray
    rise: float
    depth: float
    direction: np.ndarray

    def to_dict(self) -> dict:
        return {"treads": [int(t) for t in self.treads], "heights": [float(h) for h in self.heights],
                "rise": float(self.rise), "depth": float(self.depth),
                "direction": [float(v) for v in self.direction], "steps": len(self.treads)}


def fit_stairs(surfaces: list[HorizontalSurface], settings: StairsSettings | None = None) -> Stairs | None:
    """The longest regular chain of treads among ``surfaces``, or None when none has ``min_steps``.

    A tread is a surface at most ``max_run`` wide. Tread ``j`` follows tread ``i`` when it is ``min_rise ..
    max_rise`` higher, their lengths are parallel (``max_turn_deg``), it lies ``min_run .. max_run`` further
    across ``i``'s length (the climb direction, which must agree with the chain's so far within ``max_turn_deg``)
    and the two overlap along their length (offset below half the longer one). Chains are built bottom-up by
    dynamic programming over the surfaces sorted by height; ties in length go to the chain whose rises vary
    least.
    """
    s = settings or StairsSettings()
    up = np.asarray(s.up, dtype=np.float64)
    up = up / np.linalg.norm(up)
    order = sorted((i for i in range(len(surfaces)) if surfaces[i].width <= s.max_run),
                   key=lambda i: surfaces[i].height)
    n = len(order)
    if n < s.min_steps:
        return None
    surf = [surfaces[i] for i in order]
    heights = np.array([t.height for t in surf])
    flat = np.array([t.centroid - (t.centroid @ up) * up for t in surf])
    axes = []
    for t in surf:
        a = t.axis - (t.axis @ up) * up
        axes.append(a / max(np.linalg.norm(a), 1e-12))
    cos_turn = np.cos(np.radians(s.max_turn_deg))
    # best[j]: (length, -spread of rises, previous, climb direction, rises, runs) of the best chain ending at j
    best: list[tuple] = [(1, 0.0, -1, None, [], [])] * n
    for j in range(n):
        for i in range(j):
            rise = heights[j] - heights[i]
            if not s.min_rise <= rise <= s.max_rise or abs(axes[i] @ axes[j]) < cos_turn:
                continue
            adv = flat[j] - flat[i]
            d = np.cross(up, axes[i])
            if adv @ d < 0:
                d = -d
            run = float(adv @ d)
            lateral = abs(float(adv @ axes[i]))
            if not s.min_run <= run <= s.max_run or lateral > 0.5 * max(surf[i].length, surf[j].length):
                continue
            prev = best[i][3]
            if prev is not None and d @ prev < cos_turn:
                continue
            rises = best[i][4] + [rise]
            cand = (best[i][0] + 1, -float(np.std(rises)), i, d if prev is None else prev, rises,
                    best[i][5] + [run])
            if cand[:2] > best[j][:2]:
                best[j] = cand
    end = max(range(n), key=lambda j: best[j][:2])
    if best[end][0] < s.min_steps:
        return None
    chain = []
    j = end
    while j >= 0:
        chain.append(j)
        j = best[j][2]
    chain.reverse()
    return Stairs([surf[j].id for j in chain], heights[chain], float(np.median(best[end][4])),
                  float(np.median(best[end][5])), best[end][3])


@dataclasses.dataclass(frozen=True)
class HorizontalSegmentation:
    """Labels, surfaces and the stairway among them (None when there is none), as ``mks segment --method
    horizontal`` reports them."""

    labels: np.ndarray
    surfaces: list
    stairs: Stairs | None
    method: str = "horizontal"

    @property
    def n_segments(self) -> int:
        return len(self.surfaces)

    def summary(self) -> dict:
        """JSON-ready: method, point counts, one entry per surface, and ``stairs`` (or null)."""
        return {"method": self.method, "points": int(self.labels.size), "assigned": int((self.labels >= 0).sum()),
                "segments": [s.to_dict() for s in self.surfaces],
                "stairs": None if self.stairs is None else self.stairs.to_dict()}


def segment_horizontal(cloud, settings: HorizontalSettings | None = None,
                       stairs: StairsSettings | None = None, *, normals: np.ndarray | None = None
                       ) -> HorizontalSegmentation:
    """:func:`horizontal_surfaces`, then :func:`fit_stairs` on them (with the same ``up``)."""
    s = settings or HorizontalSettings()
    labels, surfaces = horizontal_surfaces(cloud, s, normals=normals)
    st = stairs or StairsSettings(up=tuple(s.up))
    return HorizontalSegmentation(labels, surfaces, fit_stairs(surfaces, st))


__all__ = ["HorizontalSegmentation", "HorizontalSettings", "HorizontalSurface", "Stairs", "StairsSettings",
           "fit_stairs", "horizontal_surfaces", "segment_horizontal"]
