"""A closed door and its lever handle: the pose of each from the door's depth step in its wall and the lever.

A door leaf is a flat box; point pair features slide it along any wall. This detector uses what tells a door
from its wall instead, with an upright prior (the door hangs vertically, its hinge axis along ``up``):

1. **Wall plane.** The vertical plane with the most points: a 2-D RANSAC line over the points' horizontal
   coordinates, refitted by PCA on its band. ``n`` is its normal, turned towards the viewpoint, ``u = up x n``.
2. **Depth profile.** The points within ``band`` of the plane, in columns of ``column`` metres along ``u``: each
   column's median depth along ``n``. A door leaf is a run of columns at one depth, ``width`` long (within
   ``width_tolerance``), with a step of at least ``min_step`` or a gap on both sides (the leaf in its doorway,
   recessed or proud of the wall face). No such run, or more than one, and there is no door.
3. **Handle.** On the leaf, a height map of the mean protrusion in cells of ``cell`` metres is matched against the
   lever's own height map (:func:`handle_template`: the lever, its neck and its rose, from
   :class:`DoorGeometry`) by normalized cross-correlation, for both hinge sides, each only where it puts the
   rose (``handle_inset`` from its latch edge, within ``edge_tolerance``): the lever alone barely tells its rose
   end from its tip. A noisy sensor (the leaf's depth scatter above about 1.5 cm) gets the height map averaged over
   3x3 cells or more (``smooth``). The best placement needs ``min_handle_score`` and a lead of ``min_margin``
   over every rival: the other hinge side, and any placement no longer overlapping the lever.
4. **Poses.** The leaf plane is refitted on the leaf's own points. The lever points from its rose towards the
   hinges, which fixes the door's x axis; the handle's place on the leaf fixes the door along the wall and in
   height. ``T_scene_door`` is the frame of ``mks.sim.objects.door`` (hinge edge on x = 0, the leaf in the
   x-z plane, z up from the door's bottom); ``T_scene_handle = T_scene_door @ handle_offset(face)``, the handle
   frame at the rose's centre on the face it sits on, with the door's axes.

Anything ambiguous (no leaf, two leaves, no handle, a handle that does not lead its rivals or sits away from
the latch edge) is reported not found, with the best score that was rejected.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.ndimage import uniform_filter

from mks.errors import ConfigError, InputError
from mks.validation import as_points

__all__ = ["DoorDetection", "DoorGeometry", "DoorSettings", "detect_door", "handle_offset", "handle_template",
           "handle_points"]


@dataclasses.dataclass(frozen=True)
class DoorGeometry:
    """The door's dimensions, metres (those of ``mks.sim.objects.door_parts``' defaults).

    Parameters
    ----------
    width, height, thickness : float
        The leaf.
    handle_inset : float
        Distance of the handle's rose centre from the latch edge (x = width).
    handle_height : float
        Height of the lever's axis above the door's bottom.
    lever_offset : float
        Distance of the lever's axis in front of the face.
    lever_start, lever_length : float
        The lever's axis runs from ``lever_start`` past the rose (towards the latch) for ``lever_length``
        towards the hinges.
    lever_radius, neck_radius, rose_radius, rose_depth : float
        The lever's capsule, the neck from the face to the lever, the rose on the face and how far it stands out.
    """

    width: float = 0.9
    height: float = 2.0
    thickness: float = 0.04
    handle_inset: float = 0.08
    handle_height: float = 1.0
    lever_offset: float = 0.055
    lever_start: float = 0.005
    lever_length: float = 0.13
    lever_radius: float = 0.010
    neck_radius: float = 0.009
    rose_radius: float = 0.027
    rose_depth: float = 0.012

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ConfigError(f"DoorGeometry: {f.name} must be a finite number >= 0, got {v!r}")
        if not (0 < self.handle_inset < self.width and 0 < self.handle_height < self.height):
            raise ConfigError("DoorGeometry: the handle must lie on the leaf (0 < handle_inset < width, "
                              "0 < handle_height < height)")

    @property
    def handle_x(self) -> float:
        """x of the rose's centre in the door frame."""
        return self.width - self.handle_inset


@dataclasses.dataclass(frozen=True)
class DoorSettings:
    """Settings of :func:`detect_door` (lengths in metres, angles in degrees).

    Parameters
    ----------
    min_height, max_height : float
        Heights (along ``up``) of the points the wall and the leaf are measured on: above the floor's noise.
    plane_threshold : float
        Band half-width of the wall-plane RANSAC.
    plane_iterations : int
        RANSAC samples.
    band : float
        Points within this distance of the wall plane make the depth profile (a recess or a proud leaf and the
        lever lie in it).
    column : float
        Width of a depth-profile column.
    min_column_points : int
        Columns with fewer points are empty (a gap, or not seen).
    level_tolerance : float
        A column belongs to a leaf whose depth its median is within this of.
    min_step : float
        The step from the leaf to a neighbouring column (or an empty gap) that makes an edge.
    width_tolerance : float
        A run of leaf columns is a door when its length is within this of the door's width.
    max_run_gap : int
        Empty columns allowed inside a leaf run.
    cell : float
        Cell of the handle height maps.
    min_handle_score : float
        Normalized cross-correlation of the handle's height map a handle needs.
    min_margin : float
        Lead of the handle's score over any other placement (or hinge side).
    rival_distance : float
        Placements moved by more than this in height (or by more than the lever's length along the face) from
        the best are rivals.
    edge_tolerance : float
        The handle must lie within this of where the geometry puts it from the leaf's latch edge.
    smooth : int
        Side of the box filter (cells) over the height map; 0 chooses it from the leaf's depth scatter
        (1 up to about 1.5 cm, then 3, 5, ...).
    seed : int
        Seed of the RANSAC samples.
    """

    min_height: float = 0.1
    max_height: float = 2.2
    plane_threshold: float = 0.02
    plane_iterations: int = 1000
    band: float = 0.15
    column: float = 0.01
    min_column_points: int = 8
    level_tolerance: float = 0.015
    min_step: float = 0.025
    width_tolerance: float = 0.04
    max_run_gap: int = 2
    cell: float = 0.005
    min_handle_score: float = 0.5
    min_margin: float = 0.15
    rival_distance: float = 0.05
    edge_tolerance: float = 0.03
    smooth: int = 0
    seed: int = 0

    def __post_init__(self):
        for name in ("plane_threshold", "band", "column", "level_tolerance", "min_step", "width_tolerance", "cell",
                     "rival_distance", "edge_tolerance"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ConfigError(f"DoorSettings: {name} must be a finite number > 0, got {v!r}")
        for name in ("plane_iterations", "min_column_points"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 1):
                raise ConfigError(f"DoorSettings: {name} must be an integer >= 1")
        if not (isinstance(self.smooth, int) and self.smooth >= 0 and (self.smooth == 0 or self.smooth % 2 == 1)):
            raise ConfigError(f"DoorSettings: smooth must be 0 (automatic) or an odd number of cells, "
                              f"got {self.smooth!r}")
        if not self.min_height < self.max_height:
            raise ConfigError("DoorSettings: min_height must be below max_height")


@dataclasses.dataclass(frozen=True)
class DoorDetection:
    """What :func:`detect_door` found.

    Attributes
    ----------
    door_found, handle_found : bool
    T_scene_door, T_scene_handle : ndarray, shape (4, 4), or None
        Poses when found (the handle's is ``T_scene_door @ handle_offset(face)``).
    door_score : float
        Fraction of the leaf's columns at the leaf's depth (0 when no leaf run was found).
    handle_score : float
        Normalized cross-correlation of the handle's height map at the best placement (the best rejected one
        when not found).
    face : int
        +1 when the door's +y face (the hinges' side) faces the viewpoint, -1 for the -y face, 0 when unknown.
    reason : str
        Why not found ("" when found).
    leaf : tuple of float or None
        The leaf run's ends along the wall (``u``, metres) when one was found.
    """

    door_found: bool
    handle_found: bool
    T_scene_door: np.ndarray | None
    T_scene_handle: np.ndarray | None
    door_score: float
    handle_score: float
    face: int = 0
    reason: str = ""
    leaf: tuple | None = None


def handle_offset(geometry: DoorGeometry = DoorGeometry(), face: int = 1) -> np.ndarray:
    """``T_door_handle``: the handle frame at its rose's centre on face ``face`` (+1: +y, -1: -y), door axes."""
    if face not in (1, -1):
        raise ConfigError(f"handle_offset: face must be +1 or -1, got {face!r}")
    T = np.eye(4)
    T[:3, 3] = (geometry.handle_x, face * geometry.thickness / 2, geometry.handle_height)
    return T


def handle_points(geometry: DoorGeometry = DoorGeometry(), *, spacing: float = 0.002) -> np.ndarray:
    """Points on the surface of the +y face's handle (lever, neck, front of the rose), in the handle frame.

    Returns
    -------
    ndarray, shape (N, 3)
        x along the door (the lever towards -x), y out of the face, z up.
    """
    g = geometry
    out = []
    r = g.lever_radius
    a = np.arange(0, 2 * np.pi, spacing / r)
    for x in np.arange(g.lever_start - g.lever_length, g.lever_start + 1e-9, spacing):
        out.append(np.c_[np.full_like(a, x), g.lever_offset + r * np.cos(a), r * np.sin(a)])
    a = np.arange(0, 2 * np.pi, spacing / g.neck_radius)
    for y in np.arange(0, g.lever_offset, spacing):
        out.append(np.c_[g.neck_radius * np.cos(a), np.full_like(a, y), g.neck_radius * np.sin(a)])
    rr = np.arange(0, g.rose_radius, spacing)
    for rad in rr:
        a = np.arange(0, 2 * np.pi, spacing / max(rad, spacing))
        out.append(np.c_[rad * np.cos(a), np.full_like(a, g.rose_depth), rad * np.sin(a)])
    return np.concatenate(out)


def handle_template(geometry: DoorGeometry = DoorGeometry(), *, cell: float = 0.005, flip: bool = False
                    ) -> tuple[np.ndarray, int, int]:
    """Height map of the handle seen straight on: the largest protrusion from the face in each cell.

    Parameters
    ----------
    geometry : DoorGeometry
    cell : float
        Cell size, metres.
    flip : bool
        Mirror along the face (the lever pointing to +u instead of -u).

    Returns
    -------
    heights : ndarray, shape (rows, cols)
        Protrusion in metres (0 off the handle); rows along z, columns along u.
    row0, col0 : int
        The cell holding the rose's centre.
    """
    g = geometry
    u_lo = g.lever_start - g.lever_length - g.lever_radius - cell
    u_hi = max(g.lever_start + g.lever_radius, g.rose_radius) + cell
    z_hi = max(g.lever_radius, g.rose_radius, g.neck_radius) + cell
    us = np.arange(math.floor(u_lo / cell), math.ceil(u_hi / cell) + 1) * cell
    zs = np.arange(-math.ceil(z_hi / cell), math.ceil(z_hi / cell) + 1) * cell
    U, Z = np.meshgrid(us, zs)
    h = np.zeros_like(U)
    rose = U ** 2 + Z ** 2 <= g.rose_radius ** 2
    h[rose] = g.rose_depth
    neck = U ** 2 + Z ** 2 <= g.neck_radius ** 2
    h[neck] = np.maximum(h[neck], g.lever_offset)
    # The lever's capsule: distance from the axis segment in (u, z).
    uc = np.clip(U, g.lever_start - g.lever_length, g.lever_start)
    d2 = (U - uc) ** 2 + Z ** 2
    lev = d2 <= g.lever_radius ** 2
    h[lev] = np.maximum(h[lev], g.lever_offset + np.sqrt(g.lever_radius ** 2 - d2[lev]))
    row0, col0 = int(np.argmin(np.abs(zs))), int(np.argmin(np.abs(us)))
    if flip:
        h = h[:, ::-1]
        col0 = h.shape[1] - 1 - col0
    return h, row0, col0


def _unit(v) -> np.ndarray:
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _wall_plane(xy: np.ndarray, s: DoorSettings, rng) -> tuple[np.ndarray, float] | None:
    """(unit normal in the horizontal plane, offset c: n . p = c) of the densest vertical line, or None."""
    n_pts = len(xy)
    if n_pts < 50:
        return None
    sub = xy if n_pts <= 5000 else xy[rng.choice(n_pts, 5000, replace=False)]  # scoring only; refit on all
    i = rng.integers(len(sub), size=(s.plane_iterations, 2))
    d = sub[i[:, 1]] - sub[i[:, 0]]
    ln = np.linalg.norm(d, axis=1)
    ok = ln > 0.2
    if not ok.any():
        return None
    d, base = d[ok] / ln[ok, None], sub[i[ok, 0]]
    normals = np.c_[-d[:, 1], d[:, 0]]
    c = np.einsum("ij,ij->i", normals, base)
    counts = (np.abs(sub @ normals.T - c) < 0.5 * s.plane_threshold).sum(axis=0)
    k = int(np.argmax(counts))
    n, c0 = normals[k], c[k]
    for _ in range(5):  # PCA refit on a narrow band: a recessed leaf beside the wall face must not tilt it
        band = xy[np.abs(xy @ n - c0) < 0.5 * s.plane_threshold]
        if len(band) < 50:
            return None
        m = band.mean(axis=0)
        w, v = np.linalg.eigh(np.cov((band - m).T))
        n = v[:, 0]
        c0 = float(n @ m)
    return n, c0


def _runs(mask: np.ndarray, max_gap: int) -> list[tuple[int, int]]:
    """Runs [start, end] (inclusive) of True, bridging up to ``max_gap`` False entries."""
    idx = np.flatnonzero(mask)
    if len(idx) == 0:
        return []
    runs, start, prev = [], idx[0], idx[0]
    for i in idx[1:]:
        if i - prev > max_gap + 1:
            runs.append((start, prev))
            start = i
        prev = i
    runs.append((start, prev))
    return runs


def _is_edge(med: np.ndarray, valid: np.ndarray, level: float, cols, s: DoorSettings) -> bool:
    """Whether the columns ``cols`` just outside a run (nearest first) show an edge: one of them seen and off
    the level by a step (a jamb or a gap may lie between), so that the run does not just end where the sensor
    stopped seeing."""
    seen = [c for c in cols if 0 <= c < len(med) and valid[c]]
    return any(abs(med[c] - level) >= s.min_step for c in seen)


def _leaf_runs(u, d, g: DoorGeometry, s: DoorSettings):
    """Leaf candidates: (u_start, u_end, level, score) of every run of one depth as wide as the door."""
    lo = float(u.min())
    col = np.floor((u - lo) / s.column).astype(np.int64)
    ncol = int(col.max()) + 1
    order = np.argsort(col, kind="stable")
    bounds = np.searchsorted(col[order], np.arange(ncol + 1))
    med = np.full(ncol, np.nan)
    counts = np.diff(bounds)
    for k in np.flatnonzero(counts >= s.min_column_points):
        med[k] = np.median(d[order[bounds[k]:bounds[k + 1]]])
    valid = np.isfinite(med)
    if valid.sum() < 10:
        return []
    # Candidate levels: peaks of the histogram of the column medians.
    hist_bins = np.arange(-s.band, s.band + 0.005, 0.005)
    hist, edges = np.histogram(med[valid], bins=hist_bins)
    levels = []
    for k in np.argsort(hist)[::-1][:8]:
        if hist[k] < 5:
            break
        lv = 0.5 * (edges[k] + edges[k + 1])
        near = valid & (np.abs(med - lv) < s.level_tolerance)
        lv = float(np.median(med[near]))
        if all(abs(lv - o) > s.level_tolerance for o in levels):
            levels.append(lv)
    want = g.width / s.column
    found = []
    for lv in levels:
        mask = valid & (np.abs(med - lv) < s.level_tolerance)
        for a, b in _runs(mask, s.max_run_gap):
            # Trim the ends: columns that mix the leaf with a jamb or a gap sit off the leaf's own level.
            lv_run = float(np.median(med[a:b + 1][mask[a:b + 1]]))
            while a < b and not (valid[a] and abs(med[a] - lv_run) < 0.4 * s.level_tolerance):
                a += 1
            while b > a and not (valid[b] and abs(med[b] - lv_run) < 0.4 * s.level_tolerance):
                b -= 1
            length = (b - a + 1) * s.column
            if abs(length - g.width) > s.width_tolerance:
                continue
            if not (_is_edge(med, valid, lv, list(range(a - 1, a - 11, -1)), s)
                    and _is_edge(med, valid, lv, list(range(b + 1, b + 11)), s)):
                continue
            score = float(mask[a:b + 1].sum() / max(want, 1))
            found.append((lo + a * s.column, lo + (b + 1) * s.column, lv, min(score, 1.0)))
    return found


def _height_map(u, z, h, u0, z0, shape, cell):
    """Mean of ``h`` per cell of a grid from (u0, z0); NaN where empty."""
    r = np.floor((z - z0) / cell).astype(np.int64)
    c = np.floor((u - u0) / cell).astype(np.int64)
    ok = (r >= 0) & (r < shape[0]) & (c >= 0) & (c < shape[1])
    flat = r[ok] * shape[1] + c[ok]
    sums = np.bincount(flat, weights=h[ok], minlength=shape[0] * shape[1])
    cnt = np.bincount(flat, minlength=shape[0] * shape[1])
    with np.errstate(invalid="ignore", divide="ignore"):
        m = sums / cnt
    return m.reshape(shape), cnt.reshape(shape)


def _match_handle(H, W, tmpl, coverage: float = 0.5):
    """Normalized cross-correlation of template ``tmpl`` at every placement in height map ``H`` (weights ``W``:
    1 where the cell holds points): array of scores, placements by their top-left cell; placements whose window
    is seen on less than ``coverage`` of its cells score -1."""
    from scipy.signal import fftconvolve

    t = tmpl
    ones = np.ones_like(t)
    Hf = np.where(W > 0, H, 0.0)
    # Per placement: sums over the template window of the seen cells only.
    n = fftconvolve(W, ones[::-1, ::-1], mode="valid")
    sh = fftconvolve(Hf, ones[::-1, ::-1], mode="valid")
    shh = fftconvolve(Hf * Hf, ones[::-1, ::-1], mode="valid")
    st = fftconvolve(W, t[::-1, ::-1], mode="valid")
    stt = fftconvolve(W, (t * t)[::-1, ::-1], mode="valid")
    sht = fftconvolve(Hf, t[::-1, ::-1], mode="valid")
    with np.errstate(invalid="ignore", divide="ignore"):
        cov = sht - sh * st / n
        vh = shh - sh * sh / n
        vt = stt - st * st / n
        ncc = cov / np.sqrt(np.maximum(vh, 1e-12) * np.maximum(vt, 1e-12))
    ncc[~np.isfinite(ncc) | (n < coverage * t.size)] = -1.0
    return ncc


def _refine_peak(score: np.ndarray, r: int, c: int) -> tuple[float, float]:
    """Sub-cell peak by a parabola through the neighbours in each direction."""
    def par(a, b, cc):
        den = a - 2 * b + cc
        return 0.0 if den >= 0 else float(np.clip(0.5 * (a - cc) / den, -0.5, 0.5))
    dr = par(score[r - 1, c], score[r, c], score[r + 1, c]) if 0 < r < score.shape[0] - 1 else 0.0
    dc = par(score[r, c - 1], score[r, c], score[r, c + 1]) if 0 < c < score.shape[1] - 1 else 0.0
    return r + dr, c + dc


def detect_door(points, *, viewpoint, up=(0.0, 0.0, 1.0), geometry: DoorGeometry = DoorGeometry(),
                settings: DoorSettings = DoorSettings()) -> DoorDetection:
    """Find a closed door in its wall and its lever handle (see the module docstring).

    Parameters
    ----------
    points : Frame or array_like, shape (N, 3)
        The scene, metres; rows with NaN are dropped.
    viewpoint : array_like, shape (3,)
        The sensor's position in the same frame (which side of the wall was seen).
    up : array_like, shape (3,)
        The vertical in the scene's frame; heights are measured along it from the frame's origin (``min_height``
        and ``max_height``).
    geometry : DoorGeometry
    settings : DoorSettings

    Returns
    -------
    DoorDetection

    Raises
    ------
    InputError
        Unusable points or viewpoint.
    """
    g, s = geometry, settings
    p = as_points(points, nan="drop", min_points=1, name="points")
    vp = np.asarray(viewpoint, dtype=np.float64).reshape(-1)
    if vp.shape != (3,) or not np.isfinite(vp).all():
        raise InputError(f"detect_door: viewpoint must be 3 finite numbers, got {viewpoint!r}")
    up = np.asarray(up, dtype=np.float64).reshape(-1)
    if up.shape != (3,) or not np.isfinite(up).all() or np.linalg.norm(up) == 0:
        raise InputError(f"detect_door: up must be a non-zero 3-vector, got {up!r}")
    up = _unit(up)
    miss = DoorDetection(False, False, None, None, 0.0, 0.0, 0, "")
    # Horizontal coordinates (e1, e2) and height.
    e1 = _unit(np.cross(up, [1.0, 0, 0]) if abs(up[0]) < 0.9 else np.cross(up, [0, 1.0, 0]))
    e2 = np.cross(up, e1)
    hgt = p @ up
    keep = (hgt > s.min_height) & (hgt < s.max_height)
    p, hgt = p[keep], hgt[keep]
    xy = np.c_[p @ e1, p @ e2]
    rng = np.random.default_rng(s.seed)
    plane = _wall_plane(xy, s, rng)
    if plane is None:
        return dataclasses.replace(miss, reason="no vertical plane")
    n2, c = plane
    n3 = n2[0] * e1 + n2[1] * e2
    if n3 @ vp < c:  # the normal towards the viewpoint
        n3, n2, c = -n3, -n2, -c
    u3 = np.cross(up, n3)
    depth = xy @ n2 - c
    band = np.abs(depth) < s.band
    u = p[band] @ u3
    d, z = depth[band], hgt[band]
    if len(u) < 100:
        return dataclasses.replace(miss, reason="too few points on the wall")
    leaves = _leaf_runs(u, d, g, s)
    if not leaves:
        return dataclasses.replace(miss, reason="no door leaf in the wall's depth profile")
    if len(leaves) > 1:
        return dataclasses.replace(miss, door_score=max(x[3] for x in leaves),
                                   reason=f"{len(leaves)} door-wide leaves: ambiguous")
    u_a, u_b, level, door_score = leaves[0]
    # Refit the leaf's plane on its own points (it may not be exactly parallel to the wall).
    on = (u > u_a + 0.02) & (u < u_b - 0.02) & (np.abs(d - level) < 2 * s.level_tolerance)
    P = p[band][on]
    if len(P) < 50:
        return dataclasses.replace(miss, door_score=door_score, reason="too few points on the leaf")
    Pxy = np.c_[P @ e1, P @ e2]
    m = Pxy.mean(axis=0)
    _, v = np.linalg.eigh(np.cov((Pxy - m).T))
    nl = v[:, 0] if v[:, 0] @ n2 > 0 else -v[:, 0]
    nl3 = nl[0] * e1 + nl[1] * e2
    ul3 = np.cross(up, nl3)
    cl = float(nl @ m)
    Q = p[band]
    dq = np.c_[Q @ e1, Q @ e2] @ nl - cl          # protrusion from the leaf's face
    uq = Q @ ul3
    face_res = dq[on]
    scale = 1.4826 * float(np.median(np.abs(face_res - np.median(face_res))))
    # Height map of the leaf's protrusion (the leaf's columns only, off its edges).
    cell = s.cell
    u0, z0 = u_a + 0.02, float(max(z.min(), s.min_height))
    shape = (int(math.ceil((min(float(z.max()), s.max_height) - z0) / cell)),
             int(math.ceil((u_b - 0.02 - u0) / cell)))
    sel = (uq > u0) & (uq < u_b - 0.02) & (dq > -3 * max(scale, 0.005)) & (dq < g.lever_offset + 0.06)
    Hm, cnt = _height_map(uq[sel], z[sel], dq[sel], u0, z0, shape, cell)
    # A noisy sensor (the leaf's depth scatter above about 1.5 cm) gets its height map averaged over k x k cells,
    # and then only placements seen almost everywhere count (the mean of a few cells at the edge of a sensor's
    # view would match anything).
    k_smooth = s.smooth if s.smooth > 0 else 1 + 2 * int(round(max(0.0, scale - 0.01) / 0.01))
    if k_smooth > 1:  # the template gets the same blur below
        num = uniform_filter(np.where(cnt > 0, Hm * cnt, 0.0), k_smooth, mode="constant")
        den = uniform_filter(cnt.astype(np.float64), k_smooth, mode="constant")
        with np.errstate(invalid="ignore", divide="ignore"):
            Hm = num / den
        cnt = np.where(den > 0, 1, 0)
    Wm = (cnt > 0).astype(np.float64)
    best = []
    for flip in (False, True):
        t, r0, c0 = handle_template(g, cell=cell, flip=flip)
        if k_smooth > 1:
            t = uniform_filter(np.pad(t, k_smooth), k_smooth, mode="constant")
            r0, c0 = r0 + k_smooth, c0 + k_smooth
        if shape[0] < t.shape[0] or shape[1] < t.shape[1]:
            return dataclasses.replace(miss, door_score=door_score, reason="leaf too small for the handle")
        sc = _match_handle(Hm, Wm, t, 0.5 if k_smooth == 1 else 0.9)
        best.append((sc, r0, c0, flip))
    # Each hinge side puts the rose near its latch edge: the lever's shape alone barely tells its rose end from
    # its tip (the mirrored lever shifted by its length matches almost as well), the leaf's edges do.
    hyps = []
    for sc, r0, c0, flip in best:
        latch = u_a if flip else u_b
        expected = latch + g.handle_inset if flip else latch - g.handle_inset
        cols = np.arange(sc.shape[1])
        u_rose = u0 + (cols + c0 + 0.5) * cell
        window = np.abs(u_rose - expected) <= s.edge_tolerance
        masked = np.where(window[None, :], sc, -1.0)
        r, cidx = np.unravel_index(int(np.argmax(masked)), sc.shape)
        hyps.append((float(masked[r, cidx]), r, cidx, sc, r0, c0, flip))
    hyps.sort(key=lambda h: h[0], reverse=True)
    score, r, cidx, sc, r0, c0, flip = hyps[0]
    rr, cc = _refine_peak(sc, r, cidx)
    u_h = u0 + (cc + c0 + 0.5) * cell
    z_h = z0 + (rr + r0 + 0.5) * cell
    # Rivals: the other hinge side at its own latch edge, and any placement on this side away from the best.
    # (A placement is a rival when it no longer overlaps the best one's lever: shifted by more than the
    # lever's length along the face, or by more than ``rival_distance`` in height.)
    rows, cols = np.indices(sc.shape)
    far = (np.abs(cols - cidx) * cell > g.lever_length + 2 * g.lever_radius) | \
        (np.abs(rows - r) * cell > s.rival_distance)
    rival = max(hyps[1][0], float(sc[far].max()) if far.any() else -1.0)
    reasons = []
    if score < s.min_handle_score:
        reasons.append(f"handle score {score:.2f} below {s.min_handle_score:.2f}")
    if score - rival < s.min_margin:
        reasons.append(f"handle leads its best rival by {score - rival:.2f} only")
    if reasons:
        return DoorDetection(False, False, None, None, door_score, max(score, 0.0), 0, "; ".join(reasons),
                             (float(u_a), float(u_b)))
    # Door axes: x from the hinges towards the latch, z up, y = z x x; the face seen is +y when y faces the
    # viewpoint.
    x_d = ul3 if not flip else -ul3
    y_d = np.cross(up, x_d)
    face = 1 if y_d @ nl3 > 0 else -1
    R = np.c_[x_d, y_d, up]
    # The rose centre on the face: along the wall u_h, height z_h, on the leaf's plane.
    base_xy = cl * nl                                 # the leaf plane's foot in the horizontal coordinates
    foot = base_xy[0] * e1 + base_xy[1] * e2
    P_h = foot + (u_h - foot @ ul3) * ul3 + z_h * up
    T_door = np.eye(4)
    T_door[:3, :3] = R
    T_door[:3, 3] = P_h - R @ handle_offset(g, face)[:3, 3]
    return DoorDetection(True, True, T_door, T_door @ handle_offset(g, face), door_score, score, face, "",
                         (float(u_a), float(u_b)))
