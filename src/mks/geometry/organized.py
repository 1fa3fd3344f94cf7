"""Organized connected-component segmentation (Trevor et al. 2013) with pluggable comparators.

An organized frame is an image of points. A *comparator* decides, for every pair of 4-neighbouring pixels,
whether the two belong together; the segments are the connected components of the resulting pixel graph,
found in two raster passes of a union-find (numba). Comparators are small dataclasses; several are combined with
logical AND by passing a list (``[EuclideanComparator(), RGBComparator()]``).

Comparators
-----------
- :class:`EuclideanComparator`: 3-D distance below a threshold that grows with the range (the spacing of
  neighbouring pixels on a surface grows in proportion to it).
- :class:`PlaneComparator`: normal angle and difference of the plane offsets ``d = -n·p`` (Trevor's plane
  comparator), depth-dependent with range squared (depth noise of structured-light sensors grows with z²,
  Khoshelham & Elberink 2012).
- :class:`RGBComparator`: colour distance in RGB.
- :class:`LabelComparator`: equal labels, some labels excluded (PCL's use: cluster what is not a plane).
- :class:`EdgeAwareComparator`: cut the graph at pixels flagged by :func:`organized_edges` (depth
  discontinuities, concave creases, colour edges).
- :class:`ConvexityComparator`: cut at concave creases between neighbours (the junction of two touching
  objects), keep convex and flat connections.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numba
import numpy as np

from mks.errors import InputError
from mks.frame import Frame
from mks.geometry import _organized_kernels as _okern

# Bits of the edge image of :func:`organized_edges`.
EDGE_DEPTH = 1
EDGE_CONCAVE = 2
EDGE_RGB = 4
EDGE_ALL = EDGE_DEPTH | EDGE_CONCAVE | EDGE_RGB


def require_organized(frame: Frame, method: str) -> tuple[int, int]:
    """The frame's ``(height, width)``, or an :class:`~mks.errors.InputError` naming ``method``."""
    if not isinstance(frame, Frame):
        raise InputError(f"{method} needs an mks Frame, got {type(frame).__name__}")
    if not frame.is_organized:
        raise InputError(f"{method} needs an organized frame (an image of points with shape=(height, width)); "
                         f"got an unorganized frame of {frame.n} points")
    if not frame.has_xyz:
        raise InputError(f"{method} needs the location fields x y z; frame has {frame.names}")
    return frame.shape


class OrganizedView:
    """Images of an organized frame computed once and shared by comparators.

    Coordinates and normals are kept as separate contiguous (H, W) float32 planes: the comparators' shifted
    differences then run on contiguous memory, several times faster than on interleaved (H, W, 3) images.

    Parameters
    ----------
    frame : Frame
        Organized, with ``x y z``.
    normals : ndarray, shape (N, 3), optional
        Unit normals (oriented toward the sensor); taken from the frame's normal fields when absent.
    method : str
        Name of the calling method, for the error on an unorganized frame.
    """

    def __init__(self, frame: Frame, *, normals: np.ndarray | None = None, method: str = "organized segmentation"):
        self.shape = require_organized(frame, method)
        self.frame = frame
        h, w = self.shape
        origin = np.asarray(frame.sensor_origin, dtype=np.float32)
        # Planes relative to the sensor origin: ranges and offsets are then about the sensor.
        self.xyz = tuple(np.asarray(frame[c], dtype=np.float32).reshape(h, w) - origin[i]
                         for i, c in enumerate(("x", "y", "z")))
        x, y, z = self.xyz
        self.range2 = x * x + y * y + z * z
        self.valid = np.isfinite(self.range2)
        if normals is not None:
            normals = np.asarray(normals)
            if normals.shape != (frame.n, 3):
                raise InputError(f"normals must have shape ({frame.n}, 3), got {normals.shape}")
            self._normals = tuple(np.ascontiguousarray(normals[:, i], dtype=np.float32).reshape(h, w)
                                  for i in range(3))
        elif frame.has_normals:
            self._normals = tuple(np.asarray(frame[c], dtype=np.float32).reshape(h, w)
                                  for c in ("normal_x", "normal_y", "normal_z"))
        else:
            self._normals = None
        self._range = None
        self._rgb = None
        self._offset = None

    @property
    def range(self) -> np.ndarray:
        """Distance from the sensor origin, (H, W) float32 metres (NaN where invalid)."""
        if self._range is None:
            self._range = np.sqrt(self.range2)
        return self._range

    @property
    def normals(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Normal components as three (H, W) float32 images."""
        if self._normals is None:
            raise InputError("this comparator needs normals: estimate them first "
                             "(mks.geometry.normals.estimate_normals) or pass normals=")
        return self._normals

    @property
    def has_normals(self) -> bool:
        return self._normals is not None

    @property
    def offset(self) -> np.ndarray:
        """Offset ``d = -n·p`` of each pixel's tangent plane (sensor origin at 0), (H, W) float32."""
        if self._offset is None:
            (nx, ny, nz), (x, y, z) = self.normals, self.xyz
            self._offset = -(nx * x + ny * y + nz * z)
        return self._offset

    @property
    def rgb(self) -> np.ndarray:
        """Colour image (H, W, 3) float32 in 0..255, from the ``rgb`` field or a packed ``rgba`` / ``rgb`` one."""
        if self._rgb is None:
            self._rgb = rgb_image(self.frame).astype(np.float32)
        return self._rgb


def rgb_image(frame: Frame) -> np.ndarray:
    """Colour of an organized frame as (H, W, 3) uint8 (or (N, 3) when unorganized).

    Accepts a 3-component ``rgb`` field, or a packed 32-bit ``rgba`` / ``rgb`` field (PCL's layout: red in bits
    16-23, green in 8-15, blue in 0-7; float-packed values are reinterpreted bit-for-bit).
    """
    arr = None
    for name in ("rgb", "rgba"):
        if name in frame:
            arr = np.asarray(frame[name])
            break
    if arr is None:
        raise InputError(f"the RGB comparator needs a colour field rgb or rgba; frame has {frame.names}")
    if arr.ndim == 2 and arr.shape[1] >= 3:
        out = arr[:, :3].astype(np.uint8)
    elif arr.ndim == 1 and arr.dtype.itemsize == 4:
        packed = arr.view(np.uint32)
        out = np.stack([(packed >> 16) & 255, (packed >> 8) & 255, packed & 255], axis=1).astype(np.uint8)
    else:
        raise InputError(f"colour field has shape {arr.shape} and dtype {arr.dtype}; expected (N, 3) or packed "
                         "32-bit values")
    return out.reshape(frame.shape + (3,)) if frame.is_organized else out


_RIGHT = ((slice(None), slice(None, -1)), (slice(None), slice(1, None)))
_DOWN = ((slice(None, -1), slice(None)), (slice(1, None), slice(None)))


def neighbour_pairs(img: np.ndarray):
    """Views of each pixel and its right neighbour, then of each pixel and its lower neighbour."""
    return (img[_RIGHT[0]], img[_RIGHT[1]]), (img[_DOWN[0]], img[_DOWN[1]])


def _sq_dist(planes, sa, sb) -> np.ndarray:
    """Squared distance between the pixels ``sa`` and ``sb`` of a tuple of component planes."""
    out = None
    for p in planes:
        d = p[sa] - p[sb]
        d *= d
        out = d if out is None else out.__iadd__(d)
    return out


def _dot(u, v, sa, sb) -> np.ndarray:
    out = None
    for a, b in zip(u, v):
        d = a[sa] * b[sb]
        out = d if out is None else out.__iadd__(d)
    return out


def _depth_scale(view: OrganizedView, depth_dependent: bool, sa, sb, power: int = 2):
    """A threshold's scale factor for a pair: the mean range (``power=1``) or squared range, or 1."""
    if not depth_dependent:
        return np.float32(1.0)
    if power == 1:
        return 0.5 * (view.range[sa] + view.range[sb])
    return 0.5 * (view.range2[sa] + view.range2[sb])


@dataclasses.dataclass(frozen=True)
class EuclideanComparator:
    """Neighbours closer than ``distance_threshold`` (scaled by the range when ``depth_dependent``).

    Parameters
    ----------
    distance_threshold : float
        Metres at a range of 1 m (or everywhere when not depth-dependent). At 1 m a Kinect's pixel spacing is
        about 2 mm: on the mOSD scenes 99% of neighbours on one object are closer than 0.4-0.7% of their range,
        neighbours on two different objects farther than 9%, so 1% bridges grazing surfaces but no gap.
    depth_dependent : bool
        Scale the threshold by the range from the sensor origin: the distance between neighbouring pixels on a
        surface grows in proportion to it.
    """

    distance_threshold: float = 0.01
    depth_dependent: bool = True

    def __post_init__(self):
        _positive("distance_threshold", self.distance_threshold)

    def connect(self, view: OrganizedView):
        t = np.float32(self.distance_threshold)
        out = []
        for sa, sb in (_RIGHT, _DOWN):
            lim = _depth_scale(view, self.depth_dependent, sa, sb, power=1) * t
            out.append(_sq_dist(view.xyz, sa, sb) < lim * lim)
        return tuple(out)


@dataclasses.dataclass(frozen=True)
class PlaneComparator:
    """Neighbours on one plane: normals within ``angular_threshold`` and plane offsets within ``distance_threshold``.

    Parameters
    ----------
    angular_threshold : float
        Radians between the two normals (normals must be oriented consistently, toward the sensor).
    distance_threshold : float
        Metres between the two tangent planes' offsets ``d = -n·p`` at a range of 1 m.
    depth_dependent : bool
        Scale the distance threshold by the squared range.
    """

    angular_threshold: float = np.deg2rad(3.0)
    distance_threshold: float = 0.02
    depth_dependent: bool = True

    def __post_init__(self):
        _positive("angular_threshold", self.angular_threshold)
        _positive("distance_threshold", self.distance_threshold)

    def connect(self, view: OrganizedView):
        cos_t = np.float32(np.cos(self.angular_threshold))
        t = np.float32(self.distance_threshold)
        nrm, off = view.normals, view.offset
        out = []
        for sa, sb in (_RIGHT, _DOWN):
            lim = _depth_scale(view, self.depth_dependent, sa, sb) * t
            out.append((_dot(nrm, nrm, sa, sb) > cos_t) & (np.abs(off[sa] - off[sb]) < lim))
        return tuple(out)


@dataclasses.dataclass(frozen=True)
class RGBComparator:
    """Neighbours whose colours differ by less than ``color_threshold`` (Euclidean distance in 0..255 RGB)."""

    color_threshold: float = 20.0

    def __post_init__(self):
        _positive("color_threshold", self.color_threshold)

    def connect(self, view: OrganizedView):
        t2 = np.float32(self.color_threshold) ** 2
        rgb = view.rgb
        planes = (rgb[..., 0], rgb[..., 1], rgb[..., 2])
        return tuple(_sq_dist(planes, sa, sb) < t2 for sa, sb in (_RIGHT, _DOWN))


@dataclasses.dataclass(frozen=True)
class LabelComparator:
    """Neighbours with equal labels, where neither label is in ``exclude``.

    Parameters
    ----------
    labels : str or ndarray
        A field name of the frame, or an (N,) integer array (for example plane labels from a previous pass).
    exclude : sequence of int
        Labels that never connect (PCL excludes the plane labels to cluster the rest).
    """

    labels: str | np.ndarray = "label"
    exclude: tuple[int, ...] = ()

    def connect(self, view: OrganizedView):
        if isinstance(self.labels, str):
            if self.labels not in view.frame:
                raise InputError(f"the label comparator needs field {self.labels!r}; frame has {view.frame.names}")
            lab = np.asarray(view.frame[self.labels])
        else:
            lab = np.asarray(self.labels)
            if lab.shape != (view.frame.n,):
                raise InputError(f"labels must have shape ({view.frame.n},), got {lab.shape}")
        lab = lab.reshape(view.shape)
        eqs = [a == b for a, b in neighbour_pairs(lab)]
        if len(self.exclude):
            keep = ~np.isin(lab, np.asarray(self.exclude))
            eqs = [e & ka & kb for e, (ka, kb) in zip(eqs, neighbour_pairs(keep))]
        return tuple(eqs)


@dataclasses.dataclass(frozen=True)
class ConvexityComparator:
    """Cut concave creases: neighbours are disconnected where the surface folds inward between them.

    For pixels ``p, q`` with normals ``n_p, n_q`` (toward the sensor), the fold is concave when
    ``(n_q - n_p)·(q - p) / |q - p| < -concave_threshold`` (the convexity criterion of Moosmann et al. 2009 and
    Stein et al.'s LCCP, 2014); convex and flat folds score >= 0. Normals from image windows turn gradually
    across a crease, so the edge between pixels ``c`` and ``c + 1`` is scored on the wider baseline from
    ``c - (step - 1) // 2`` to ``c + 1 + (step - 1) // 2``: a crease between two box faces then scores near -1
    while a smooth concave surface of radius R scores about ``-step * spacing / R``.
    """

    concave_threshold: float = 0.3
    step: int = 5

    def __post_init__(self):
        _positive("concave_threshold", self.concave_threshold)
        if int(self.step) != self.step or self.step < 1 or self.step % 2 == 0:
            raise InputError(f"step must be a positive odd integer, got {self.step!r}")

    def connect(self, view: OrganizedView):
        from scipy import ndimage

        half = (int(self.step) - 1) // 2
        h, w = view.shape
        out = []
        for axis in (0, 1):
            # Edge (c, c+1) gets the score of the pixel pair (c - half, c + 1 + half); edges without one stay.
            edge_scores = np.full((h - 1, w) if axis == 0 else (h, w - 1), np.inf, dtype=np.float32)
            score = convexity_scores(view, axis, int(self.step))
            inner = (slice(half, half + score.shape[0]), slice(None)) if axis == 0 else \
                (slice(None), slice(half, half + score.shape[1]))
            edge_scores[inner] = np.where(np.isfinite(score), score, np.inf)
            # A wide baseline scores several edges around one crease alike: cut only the first edge of the run
            # that reaches the local minimum, so that no sliver of pixels is left between two cuts.
            local_min = ndimage.minimum_filter1d(edge_scores, 2 * half + 1, axis=axis, mode="nearest")
            prev = np.roll(edge_scores, 1, axis=axis)
            if axis == 0:
                prev[0] = np.inf
            else:
                prev[:, 0] = np.inf
            cut = (edge_scores < -self.concave_threshold) & (edge_scores <= local_min) & (edge_scores < prev)
            out.append(~cut)
        return out[1], out[0]


def convexity_scores(view: OrganizedView, axis: int, step: int) -> np.ndarray:
    """``(n_b - n_a)·(p_b - p_a) / |p_b - p_a|`` for pixels ``step`` apart along ``axis``; NaN where undefined."""
    nrm, xyz = view.normals, view.xyz
    sa = (slice(None, -step), slice(None)) if axis == 0 else (slice(None), slice(None, -step))
    sb = (slice(step, None), slice(None)) if axis == 0 else (slice(None), slice(step, None))
    # Accumulated component by component on contiguous planes.
    score = None
    for n, p in zip(nrm, xyz):
        term = (n[sb] - n[sa]) * (p[sb] - p[sa])
        score = term if score is None else score.__iadd__(term)
    with np.errstate(invalid="ignore", divide="ignore"):
        return score / np.sqrt(_sq_dist(xyz, sa, sb))


@dataclasses.dataclass(frozen=True)
class EdgeSettings:
    """Thresholds of :func:`organized_edges`.

    Parameters
    ----------
    depth_discontinuity : float
        Relative range jump between neighbours (fraction of the range) that marks both sides as a depth edge.
    concave_threshold : float
        Convexity score below which a pixel sits on a concave crease (see :class:`ConvexityComparator`).
    concave_step : int
        Pixel distance of the convexity test.
    rgb_threshold : float
        Sobel gradient magnitude of the grey image (0..255 scale) that marks a colour edge.
    """

    depth_discontinuity: float = 0.02
    concave_threshold: float = 0.3
    concave_step: int = 5
    rgb_threshold: float = 60.0


@dataclasses.dataclass(frozen=True)
class EdgeAwareComparator:
    """Cut the graph at edge pixels: a pair connects only if neither pixel carries an edge bit in ``types``.

    Parameters
    ----------
    edges : ndarray, shape (N,) or (H, W), optional
        An edge image (bits :data:`EDGE_DEPTH`, :data:`EDGE_CONCAVE`, :data:`EDGE_RGB`) or a boolean mask; when
        absent it is computed by :func:`organized_edges` with ``settings``.
    types : int
        Which edge bits cut.
    settings : EdgeSettings
        Thresholds for :func:`organized_edges` when ``edges`` is absent.
    """

    edges: np.ndarray | None = None
    types: int = EDGE_DEPTH | EDGE_CONCAVE
    settings: EdgeSettings | None = None

    def connect(self, view: OrganizedView):
        if self.edges is None:
            edges = organized_edges(view, settings=self.settings or EdgeSettings())
        else:
            edges = np.asarray(self.edges)
            if edges.size != view.frame.n:
                raise InputError(f"edges must have {view.frame.n} entries, got {edges.size}")
            edges = edges.reshape(view.shape)
        cut = (edges & self.types) != 0 if edges.dtype != bool else edges
        return tuple(~(a | b) for a, b in neighbour_pairs(cut))


def organized_edges(frame_or_view: Frame | OrganizedView, *, settings: EdgeSettings | None = None,
                    types: int = EDGE_ALL, normals: np.ndarray | None = None) -> np.ndarray:
    """Edge image of an organized frame: depth discontinuities, concave creases and colour edges.

    Parameters
    ----------
    frame_or_view : Frame or OrganizedView
    settings : EdgeSettings, optional
    types : int
        Edge bits to compute; concave creases need normals, colour edges a colour field.

    Returns
    -------
    ndarray, shape (H, W), uint8
        Bitwise OR of :data:`EDGE_DEPTH`, :data:`EDGE_CONCAVE`, :data:`EDGE_RGB`; 0 on invalid pixels.
    """
    view = frame_or_view if isinstance(frame_or_view, OrganizedView) else OrganizedView(
        frame_or_view, normals=normals, method="organized_edges")
    s = settings or EdgeSettings()
    h, w = view.shape
    out = np.zeros((h, w), dtype=np.uint8)
    if types & EDGE_DEPTH:
        rng = view.range
        with np.errstate(invalid="ignore"):
            for (a, b), (sa, sb) in zip(neighbour_pairs(rng), neighbour_pairs(out)):
                jump = np.abs(a - b) > s.depth_discontinuity * np.fmin(a, b)
                sa |= (jump * EDGE_DEPTH).astype(np.uint8)
                sb |= (jump * EDGE_DEPTH).astype(np.uint8)
    if types & EDGE_CONCAVE and view.has_normals:
        out |= concave_pixels(view, s.concave_threshold, s.concave_step).astype(np.uint8) * EDGE_CONCAVE
    if types & EDGE_RGB and any(n in view.frame for n in ("rgb", "rgba")):
        from scipy import ndimage

        rgb = view.rgb
        grey = 0.299 * rgb[..., 0] + 0.587 * rgb[..., 1] + 0.114 * rgb[..., 2]
        mag = np.hypot(ndimage.sobel(grey, axis=0), ndimage.sobel(grey, axis=1))
        out |= (mag > s.rgb_threshold).astype(np.uint8) * EDGE_RGB
    out[~view.valid] = 0
    return out


def concave_pixels(view: OrganizedView, threshold: float, step: int = 1) -> np.ndarray:
    """Pixels on a concave crease: a pixel ``step`` away scores below ``-threshold`` (H, W) bool."""
    out = np.zeros(view.shape, dtype=bool)
    for axis in (0, 1):
        with np.errstate(invalid="ignore"):
            bad = convexity_scores(view, axis, step) < -threshold
        if axis == 0:
            out[:-step] |= bad
            out[step:] |= bad
        else:
            out[:, :-step] |= bad
            out[:, step:] |= bad
    return out


def _positive(name: str, value: float) -> None:
    if not (np.isfinite(value) and value > 0):
        raise InputError(f"{name} must be a positive number, got {value!r}")


# ------------------------------------------------------------------------------------- connected components
@numba.njit(cache=True)
def _find(parent, i):
    while parent[i] != i:
        parent[i] = parent[parent[i]]
        i = parent[i]
    return i


@numba.njit(cache=True)
def _components(valid, right, down):
    """Union-find over the 4-neighbour graph; returns labels (H, W) int32 numbered in raster order, -1 invalid.

    One raster pass links each pixel to its left or upper neighbour (a union only when it connects to both), so
    that every parent precedes its child and each component's root is its first pixel; a second raster pass
    then resolves each pixel's root in O(1) (its parent's root is already resolved) and numbers the roots.
    """
    h, w = valid.shape
    parent = np.empty(h * w, dtype=np.int32)
    for r in range(h):
        for c in range(w):
            i = r * w + c
            parent[i] = i
            if not valid[r, c]:
                continue
            left = c > 0 and right[r, c - 1] and valid[r, c - 1]
            up = r > 0 and down[r - 1, c] and valid[r - 1, c]
            if left and up:
                a = _find(parent, i - 1)
                b = _find(parent, i - w)
                if a < b:
                    parent[b] = a
                    parent[i] = a
                else:
                    parent[a] = b
                    parent[i] = b
            elif left:
                parent[i] = parent[i - 1]
            elif up:
                parent[i] = parent[i - w]
    labels = np.full((h, w), -1, dtype=np.int32)
    flat = labels.reshape(h * w)
    nxt = 0
    for i in range(h * w):
        if parent[i] == i:
            if valid.flat[i]:
                flat[i] = nxt
                nxt += 1
            continue
        root = parent[parent[i]]
        parent[i] = root
        flat[i] = flat[root]
    return labels


def connected_components(valid: np.ndarray, right: np.ndarray, down: np.ndarray) -> np.ndarray:
    """Connected components of a 4-neighbour pixel graph.

    Parameters
    ----------
    valid : ndarray, shape (H, W), bool
        Pixels that take part.
    right : ndarray, shape (H, W-1), bool
        Whether pixel ``(r, c)`` connects to ``(r, c+1)``.
    down : ndarray, shape (H-1, W), bool
        Whether pixel ``(r, c)`` connects to ``(r+1, c)``.

    Returns
    -------
    ndarray, shape (H, W), int32
        Component of each valid pixel, numbered 0, 1, ... in raster order of their first pixel; -1 elsewhere.
    """
    valid = np.ascontiguousarray(valid, dtype=np.bool_)
    h, w = valid.shape
    right = np.ascontiguousarray(right, dtype=np.bool_)
    down = np.ascontiguousarray(down, dtype=np.bool_)
    if right.shape != (h, max(w - 1, 0)) or down.shape != (max(h - 1, 0), w):
        raise InputError(f"edge masks of shapes {right.shape} and {down.shape} do not fit an image {h}x{w}")
    if right.shape[1] == 0:
        right = np.zeros((h, 1), dtype=np.bool_)
    if down.shape[0] == 0:
        down = np.zeros((1, w), dtype=np.bool_)
    return _components(valid, right, down)


def relabel_by_size(labels: np.ndarray, *, min_size: int = 1, max_size: int | None = None) -> np.ndarray:
    """Renumber components by decreasing size (ties: first occurrence), dropping those outside the size range.

    Parameters
    ----------
    labels : ndarray of int
        Component ids ``>= 0``; negative entries are unassigned.
    min_size, max_size : int
        Components with fewer or more points become -1.

    Returns
    -------
    ndarray, same shape, int32
    """
    arr = np.asarray(labels)
    flat = np.ascontiguousarray(arr.reshape(-1))
    if flat.dtype.kind not in "iu":
        raise InputError(f"labels must be integers, got dtype {flat.dtype}")
    # One numba pass for the sizes, a stable sort of the sizes, one pass for the new ids.
    out = _okern.relabel_by_size(flat.astype(np.int64, copy=False) if flat.dtype.kind == "u" else flat,
                                 int(min_size), -1 if max_size is None else int(max_size))
    return out.reshape(arr.shape)


def normal_planes(frame: Frame, normals: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The normal components ``(nx, ny, nz)``, each (N,), of ``normals`` (N, 3) or of the frame's normal fields.

    Views, in the dtype they have; an :class:`~mks.errors.InputError` when neither is there or the shape is wrong.
    """
    if normals is not None:
        normals = np.asarray(normals)
        if normals.shape != (frame.n, 3):
            raise InputError(f"normals must have shape ({frame.n}, 3), got {normals.shape}")
        return normals[:, 0], normals[:, 1], normals[:, 2]
    if frame.has_normals:
        return tuple(np.asarray(frame[c]) for c in ("normal_x", "normal_y", "normal_z"))
    raise InputError("this comparator needs normals: estimate them first "
                     "(mks.geometry.normals.estimate_normals) or pass normals=")


def comparator_graph(view: OrganizedView, comparators: Sequence) -> tuple[np.ndarray, np.ndarray]:
    """AND of the comparators' (right, down) connection masks, restricted to valid pixel pairs."""
    (va, vb), (vc, vd) = neighbour_pairs(view.valid)
    right, down = va & vb, vc & vd
    for comp in comparators:
        r, d = comp.connect(view)
        right &= r
        down &= d
    return right, down


def segment_organized(frame: Frame, comparators=None, *, min_size: int = 1, max_size: int | None = None,
                      mask: np.ndarray | None = None, normals: np.ndarray | None = None) -> np.ndarray:
    """Connected-component segmentation of an organized frame.

    Parameters
    ----------
    frame : Frame
        Organized frame with ``x y z`` (and normals or colour when a comparator needs them).
    comparators : comparator or sequence of comparators, optional
        Combined with logical AND; default :class:`EuclideanComparator`.
    min_size, max_size : int
        Segments with fewer or more points are dropped (-1).
    mask : ndarray, shape (N,), bool, optional
        Only these points take part; the others get -1.
    normals : ndarray, shape (N, 3), optional
        Normals when the frame has none as fields.

    Returns
    -------
    ndarray, shape (N,), int32
        Segment of each point, numbered by decreasing size; -1 for invalid, masked or dropped points.

    Raises
    ------
    InputError
        If the frame is not organized, or a comparator lacks the fields it needs.
    """
    view = OrganizedView(frame, normals=normals, method="organized segmentation")
    if comparators is None:
        comparators = [EuclideanComparator()]
    elif not isinstance(comparators, (list, tuple)):
        comparators = [comparators]
    valid = view.valid
    if mask is not None:
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (frame.n,):
            raise InputError(f"mask must have shape ({frame.n},), got {mask.shape}")
        valid = valid & mask.reshape(view.shape)
    right, down = comparator_graph(view, comparators)
    labels = connected_components(valid, right, down)
    return relabel_by_size(labels.reshape(-1), min_size=min_size, max_size=max_size)
