"""Global shape descriptors of one segment: the Complex Shape Histogram and two baselines beside it.

Every descriptor maps a segment (an ``(N, 3)`` cloud, metres) to one fixed-length, non-negative vector whose
entries are *normalized counts* (each histogram sums to 1), so that clouds of any size compare.

* ``"csh"`` -- the Complex Shape Histogram of Bedkowski et al., as the ORC thesis describes it: every point is
  flat or non-flat, and the histogram is indexed by a pair's class combination (flat-flat, flat-non-flat,
  non-flat-non-flat) x its quantized distance x the quantized angle between its normals.
* ``"ppf"`` -- a histogram of the full 4-D point pair feature of Drost et al. (distance and three angles) over the
  same pairs, without the flat class.
* ``"esf"`` -- an Ensemble-of-Shape-Functions-style descriptor (after Wohlkinger and Vincze 2011): distances,
  angles and areas of random point triplets, split by whether their sides run on, off or across the surface. It
  needs no normals.

Names joined by ``+`` (``"csh+esf"``) concatenate descriptors.

All three share one preprocessing step (:func:`prepare_segment`): non-finite rows are dropped, the segment's extent
(its diameter) is measured, and ``n_points`` *anchor* points are drawn with probability inversely proportional to
the local surface density (from k-nearest-neighbour distances), so that a Kinect segment that is dense near the
camera and sparse far away yields an evenly spread sample. Normals and the flat class are computed on the anchors
with :mod:`mks.geometry.normals`. The anchors depend only on inter-point distances, the point order and the seed, never
on the coordinate axes, so every descriptor is invariant to rigid motion (see ``docs/classification.md`` for the
exact bin layout).
"""
from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence

import numpy as np
from scipy.spatial import ConvexHull, QhullError, cKDTree
from scipy.spatial.distance import pdist

from mks.errors import ConfigError, InputError
from mks.frame import Frame
from mks.geometry.normals import estimate_normals_array, flat_mask
from mks.validation import as_points as _as_points

DESCRIPTORS = ("csh", "ppf", "esf")
DISTANCE_MODES = ("normalized", "absolute")

# Anchors are drawn from at most this many times n_points rows.
_PRESAMPLE = 10

# Flat-class combinations in CSH bin order.
PAIR_CLASSES = ("flat-flat", "flat-nonflat", "nonflat-nonflat")
# Side classes of ESF triplets.
LINE_CLASSES = ("on", "off", "mixed")


# --------------------------------------------------------------------------------------------- settings
def _positive_int(obj, name: str, minimum: int = 1) -> None:
    value = getattr(obj, name)
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < minimum:
        raise ConfigError(f"{name} must be an integer >= {minimum}, got {value!r}")


def _positive_float(obj, name: str, *, allow_zero: bool = False) -> None:
    value = getattr(obj, name)
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a number, got {value!r}") from None
    if not np.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise ConfigError(f"{name} must be a finite number {'>=' if allow_zero else '>'} 0, got {value!r}")


@dataclasses.dataclass(frozen=True)
class SamplingSettings:
    """How a segment is sampled and how its normals and flat class are computed (shared by all descriptors).

    Parameters
    ----------
    n_points : int
        Number of anchor points drawn from the segment (all points when it has fewer).
    density_k : int
        The local density that weights the anchor draw is measured by the distance to this nearest neighbour.
    normal_k : int
        Neighbours (among the anchors) of each anchor's PCA normal.
    flat_k : int
        Neighbours (among the anchors) of each anchor's flat / non-flat test.
    flat_tolerance : float
        Largest RMS plane distance of a flat neighbourhood, metres (:func:`mks.geometry.normals.flat_mask`).
    min_points : int
        Fewest finite points a segment may have.
    seed : int
        Seed of every random draw (anchors, pairs, triplets); the same seed gives the same descriptor.
    """

    n_points: int = 1000
    density_k: int = 8
    normal_k: int = 16
    flat_k: int = 30
    flat_tolerance: float = 0.002
    min_points: int = 10
    seed: int = 0

    def __post_init__(self):
        for name in ("n_points", "density_k", "normal_k", "flat_k", "min_points"):
            _positive_int(self, name, 3 if name.endswith("_k") else 1)
        _positive_int(self, "seed", 0)
        _positive_float(self, "flat_tolerance", allow_zero=True)


@dataclasses.dataclass(frozen=True)
class _PairSettings(SamplingSettings):
    """Pair sampling, the distance axis and the bin counts, shared by CSH and PPF (each sets its own defaults)."""

    n_distance_bins: int = 8
    n_angle_bins: int = 6
    max_pairs: int = 20000
    distance: str = "normalized"
    max_distance: float = 0.5
    oriented: bool = False

    def __post_init__(self):
        super().__post_init__()
        for name in ("max_pairs", "n_distance_bins", "n_angle_bins"):
            _positive_int(self, name)
        if self.distance not in DISTANCE_MODES:
            raise ConfigError(f"distance must be one of {DISTANCE_MODES}, got {self.distance!r}")
        _positive_float(self, "max_distance")
        if not isinstance(self.oriented, (bool, np.bool_)):
            raise ConfigError(f"oriented must be true or false, got {self.oriented!r}")


@dataclasses.dataclass(frozen=True)
class CSHSettings(_PairSettings):
    """Settings of the Complex Shape Histogram.

    Parameters
    ----------
    n_distance_bins, n_angle_bins : int
        Bins of the distance axis and of the normal-angle axis.
    max_pairs : int
        All anchor pairs are used when there are at most this many; otherwise this many are drawn at random.
    distance : {"normalized", "absolute"}
        ``"normalized"``: distance / extent in [0, 1] (scale-free). ``"absolute"``: metres in
        ``[0, max_distance]``, longer pairs in the last bin.
    max_distance : float
        Range of the absolute distance axis, metres.
    oriented : bool
        False: normals are unoriented lines and the angle lies in [0, 90] degrees (independent of the viewpoint).
        True: normals point toward the viewpoint and the angle lies in [0, 180] degrees.
    Other parameters: see :class:`SamplingSettings`.
    """

    n_distance_bins: int = 8
    n_angle_bins: int = 6

    @property
    def length(self) -> int:
        return len(PAIR_CLASSES) * self.n_distance_bins * self.n_angle_bins


@dataclasses.dataclass(frozen=True)
class PPFSettings(_PairSettings):
    """Settings of the point-pair-feature histogram: ``n_distance_bins`` x ``n_angle_bins``**3 joint bins."""

    n_distance_bins: int = 5
    n_angle_bins: int = 5

    @property
    def length(self) -> int:
        return self.n_distance_bins * self.n_angle_bins ** 3


@dataclasses.dataclass(frozen=True)
class ESFSettings(SamplingSettings):
    """Settings of the ESF-style descriptor.

    Parameters
    ----------
    n_bins : int
        Bins of each of the ten histograms.
    n_triplets : int
        Random anchor triplets.
    n_line_samples : int
        Points tested along each triplet side.
    occupancy_factor : float
        A test point is on the surface when an anchor lies within ``occupancy_factor`` times the anchors' median
        nearest-neighbour spacing.
    Other parameters: see :class:`SamplingSettings`.
    """

    n_bins: int = 32
    n_triplets: int = 4000
    n_line_samples: int = 10
    occupancy_factor: float = 3.0

    def __post_init__(self):
        super().__post_init__()
        for name in ("n_bins", "n_triplets", "n_line_samples"):
            _positive_int(self, name)
        _positive_float(self, "occupancy_factor")

    @property
    def length(self) -> int:
        return 10 * self.n_bins


_SETTINGS = {"csh": CSHSettings, "ppf": PPFSettings, "esf": ESFSettings}


def split_descriptor(descriptor: str) -> list[str]:
    """The descriptor names in ``"csh"`` or ``"csh+esf"``, checked."""
    if not isinstance(descriptor, str) or not descriptor:
        raise ConfigError(f"descriptor must be a name such as 'csh', got {descriptor!r}")
    names = [s.strip() for s in descriptor.split("+")]
    for name in names:
        if name not in _SETTINGS:
            raise ConfigError(f"unknown descriptor {name!r}; choose from {', '.join(DESCRIPTORS)} "
                              "or join names with '+'")
    if len(set(names)) != len(names):
        raise ConfigError(f"descriptor {descriptor!r} names a descriptor twice")
    return names


def make_settings(descriptor: str, params: Mapping | None = None) -> list[SamplingSettings]:
    """Settings objects for each part of ``descriptor``; each key of ``params`` goes to every part that has it.

    Raises
    ------
    ConfigError
        If a key belongs to no part, or a value is invalid.
    """
    names = split_descriptor(descriptor)
    params = dict(params or {})
    fields = {n: {f.name for f in dataclasses.fields(_SETTINGS[n])} for n in names}
    unknown = [k for k in params if not any(k in f for f in fields.values())]
    if unknown:
        allowed = sorted(set().union(*fields.values()))
        raise ConfigError(f"unknown setting(s) {unknown} for descriptor {descriptor!r}; allowed: {allowed}")
    try:
        return [_SETTINGS[n](**{k: v for k, v in params.items() if k in fields[n]}) for n in names]
    except TypeError as exc:  # a wrongly typed value that __post_init__ could not phrase
        raise ConfigError(f"descriptor settings: {exc}") from None


def parse_params(descriptor: str, items: Mapping[str, str]) -> dict:
    """Descriptor settings from text (``{"n_angle_bins": "8", "oriented": "true"}``), each converted to the type
    of its field's default; unknown keys and unparsable values raise :class:`ConfigError` naming the key."""
    names = split_descriptor(descriptor)
    defaults = {}
    for n in names:
        for f in dataclasses.fields(_SETTINGS[n]):
            defaults.setdefault(f.name, f.default)
    out = {}
    for key, text in items.items():
        if key not in defaults:
            raise ConfigError(f"unknown setting {key!r} for descriptor {descriptor!r}; allowed: {sorted(defaults)}")
        kind = type(defaults[key])
        t = str(text).strip()
        try:
            if kind is bool:
                if t.lower() not in ("true", "false", "1", "0", "yes", "no"):
                    raise ValueError
                out[key] = t.lower() in ("true", "1", "yes")
            else:
                out[key] = kind(t)
        except ValueError:
            raise ConfigError(f"setting {key!r}: expected {kind.__name__}, got {text!r}") from None
    return out


def descriptor_length(descriptor: str, params: Mapping | None = None) -> int:
    """Length of the vector :func:`describe` returns for these settings."""
    return sum(s.length for s in make_settings(descriptor, params))


# ------------------------------------------------------------------------------------------ preparation
@dataclasses.dataclass(frozen=True)
class PreparedSegment:
    """A segment's anchors with normals and flat class.

    Attributes
    ----------
    points : ndarray, shape (M, 3)
        Anchor locations, metres.
    normals : ndarray, shape (M, 3)
        Unit normals oriented toward the viewpoint; NaN where the neighbourhood was degenerate.
    flat : ndarray of bool, shape (M,)
        The CSH flat class of each anchor.
    extent : float
        Diameter of the whole segment (largest distance between two of its points), metres.
    """

    points: np.ndarray
    normals: np.ndarray
    flat: np.ndarray
    extent: float


def as_points(cloud, *, name: str = "segment") -> tuple[np.ndarray, np.ndarray]:
    """The finite locations of a Frame or an (N, 3) array as float64, and a viewpoint for normal orientation.

    NaN policy: rows holding NaN or inf are dropped (``mks.validation.as_points(nan="drop")``). The viewpoint
    of a Frame is its sensor origin, so that it moves with :meth:`Frame.transformed`; that of an array is the
    origin (the sensor frame of the cloud).
    """
    pts = _as_points(cloud, nan="drop", name=name)
    viewpoint = np.asarray(cloud.sensor_origin, float) if isinstance(cloud, Frame) else np.zeros(3)
    return pts, viewpoint


def segment_extent(points: np.ndarray) -> float:
    """Diameter of a cloud: the largest distance between two of its points, metres (exact).

    The farthest pair lies on the convex hull, so only hull vertices are compared.
    """
    pts = np.asarray(points, dtype=np.float64)
    if len(pts) < 2:
        return 0.0
    if len(pts) > 1500:
        try:
            # QJ joggles flat or collinear input instead of failing; only the vertex indices are used.
            pts = pts[ConvexHull(pts, qhull_options="QJ").vertices]
        except (QhullError, ValueError):
            pass
    if len(pts) > 6000:  # degenerate input whose hull failed: a seeded sample keeps this bounded
        pts = pts[np.random.default_rng(0).choice(len(pts), 6000, replace=False)]
    return float(pdist(pts).max())


def draw_anchors(points: np.ndarray, n_points: int, *, density_k: int = 8, seed: int = 0) -> np.ndarray:
    """Indices of ``n_points`` rows drawn without replacement with probability ∝ 1 / local surface density.

    The density at a point is estimated as ``density_k / (pi r**2)`` with ``r`` the distance to its
    ``density_k``-th nearest neighbour, so the weight is ``r**2``. The draw is the exponential-key method of
    Efraimidis and Spirakis: the rows with the largest ``log(u) / weight`` for uniform ``u``. All rows are
    returned (in order) when there are at most ``n_points``; clouds of more than ``10 * n_points`` rows are first
    thinned to that many by a uniform draw.
    """
    n = len(points)
    if n <= n_points:
        return np.arange(n)
    rng = np.random.default_rng(seed)
    pool = np.arange(n)
    if n > _PRESAMPLE * n_points:
        # A uniform draw by index first bounds the cost; it keeps the density pattern the weights undo.
        pool = np.sort(rng.choice(n, _PRESAMPLE * n_points, replace=False))
    sub = points[pool]
    k = min(density_k, len(sub) - 1) + 1  # the point itself comes first
    r = cKDTree(sub).query(sub, k=[k], workers=1)[0][:, 0]
    weight = np.maximum(r * r, 1e-24)
    keys = np.log(np.maximum(rng.random(len(sub)), 1e-300)) / weight
    return pool[np.sort(np.argpartition(-keys, n_points - 1)[:n_points])]


def prepare_segment(cloud, settings: SamplingSettings | None = None, *, name: str = "segment") -> PreparedSegment:
    """Drop non-finite rows, measure the extent, draw anchors and compute their normals and flat class.

    Parameters
    ----------
    cloud : Frame or array_like, shape (N, 3)
        The segment, metres.
    settings : SamplingSettings, optional
    name : str
        Used in error messages.

    Raises
    ------
    InputError
        Fewer than ``settings.min_points`` finite points, or all points at one location.
    """
    s = settings or SamplingSettings()
    pts, viewpoint = as_points(cloud, name=name)
    if len(pts) < max(s.min_points, 3):
        raise InputError(f"{name}: has {len(pts)} finite points; a shape descriptor needs at least "
                         f"{max(s.min_points, 3)}")
    extent = segment_extent(pts)
    if not extent > 0:
        raise InputError(f"{name}: all {len(pts)} points are at one location")
    idx = draw_anchors(pts, s.n_points, density_k=s.density_k, seed=s.seed)
    anchors = pts[idx]
    k_n = min(s.normal_k, len(anchors))
    normals, _ = estimate_normals_array(anchors, k=k_n, viewpoint=viewpoint, workers=1)
    flat = flat_mask(anchors, k=min(s.flat_k, len(anchors)), tolerance=s.flat_tolerance)
    return PreparedSegment(anchors, normals, flat, extent)


# ---------------------------------------------------------------------------------------------- pairs
def sample_pairs(m: int, max_pairs: int, *, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Index arrays ``(i, j)`` of point pairs, ``i != j``: all ``m (m-1) / 2`` pairs when there are at most
    ``max_pairs``, otherwise ``max_pairs`` pairs drawn uniformly (with replacement) with a seeded generator."""
    if m * (m - 1) // 2 <= max_pairs:
        return np.triu_indices(m, 1)
    rng = np.random.default_rng(seed + 1)  # not the anchor stream
    i = rng.integers(0, m, max_pairs)
    j = rng.integers(0, m - 1, max_pairs)
    return i, j + (j >= i)


def _quantize(values: np.ndarray, top: float, n_bins: int) -> np.ndarray:
    """Bin ``floor(values / top * n_bins)``, values at or past ``top`` in the last bin."""
    return np.clip((values * (n_bins / top)).astype(np.int64), 0, n_bins - 1)


def _angle(u: np.ndarray, v: np.ndarray, oriented: bool) -> np.ndarray:
    """Angle between row vectors, ``atan2(|u x v|, u . v)`` (the thesis's Equation 4, made total); with
    ``oriented=False`` the lines' angle ``atan2(|u x v|, |u . v|)`` in [0, pi/2]."""
    dot = np.einsum("ij,ij->i", u, v)
    cross = np.linalg.norm(np.cross(u, v), axis=1)
    return np.arctan2(cross, dot if oriented else np.abs(dot))


def _pair_geometry(seg: PreparedSegment, s: _PairSettings):
    i, j = sample_pairs(len(seg.points), s.max_pairs, seed=s.seed)
    ok = np.isfinite(seg.normals[i]).all(axis=1) & np.isfinite(seg.normals[j]).all(axis=1)
    i, j = i[ok], j[ok]
    if len(i) == 0:
        raise InputError("segment: no anchor has a valid normal (all neighbourhoods are degenerate)")
    d = seg.points[j] - seg.points[i]
    dist = np.linalg.norm(d, axis=1)
    if s.distance == "normalized":
        dbin = _quantize(dist / seg.extent, 1.0, s.n_distance_bins)
    else:
        dbin = _quantize(dist, s.max_distance, s.n_distance_bins)
    return i, j, d, dist, dbin


def _normalized_counts(index: np.ndarray, length: int, weights: np.ndarray | None = None) -> np.ndarray:
    h = np.bincount(index, weights=weights, minlength=length).astype(np.float64)
    total = h.sum()
    return h / total if total > 0 else h


# ------------------------------------------------------------------------------------------ descriptors
def csh(cloud, settings: CSHSettings | None = None, *, prepared: PreparedSegment | None = None) -> np.ndarray:
    """The Complex Shape Histogram of one segment.

    Parameters
    ----------
    cloud : Frame or array_like, shape (N, 3)
        The segment, metres (ignored when ``prepared`` is given).
    settings : CSHSettings, optional
    prepared : PreparedSegment, optional
        Anchors, normals and flat class already computed with the same sampling settings.

    Returns
    -------
    ndarray, shape (3 * n_distance_bins * n_angle_bins,)
        Pair counts divided by the number of pairs (sums to 1). Entry
        ``(c * n_distance_bins + d) * n_angle_bins + a`` counts pairs of class combination ``c``
        (0 flat-flat, 1 flat-non-flat, 2 non-flat-non-flat), distance bin ``d`` and normal-angle bin ``a``.
    """
    s = settings or CSHSettings()
    seg = prepared if prepared is not None else prepare_segment(cloud, s)
    i, j, _, _, dbin = _pair_geometry(seg, s)
    combo = 2 - seg.flat[i].astype(np.int64) - seg.flat[j].astype(np.int64)
    top = np.pi if s.oriented else np.pi / 2
    abin = _quantize(_angle(seg.normals[i], seg.normals[j], s.oriented), top, s.n_angle_bins)
    return _normalized_counts((combo * s.n_distance_bins + dbin) * s.n_angle_bins + abin, s.length)


def ppf_histogram(cloud, settings: PPFSettings | None = None, *,
                  prepared: PreparedSegment | None = None) -> np.ndarray:
    """Joint histogram of the 4-D point pair feature ``(|d|, ∠(n1, d), ∠(n2, d), ∠(n1, n2))`` over a segment.

    Returns
    -------
    ndarray, shape (n_distance_bins * n_angle_bins**3,)
        Entry ``((d * A + a1) * A + a2) * A + a3`` with ``A = n_angle_bins``. Pairs are unordered: with
        unoriented normals the two normal-to-line angles are sorted (``a1 <= a2``, angles in [0, 90] degrees);
        with oriented ones both orderings of each pair count one half (angles in [0, 180] degrees).
    """
    s = settings or PPFSettings()
    seg = prepared if prepared is not None else prepare_segment(cloud, s)
    i, j, d, dist, dbin = _pair_geometry(seg, s)
    keep = dist > 0
    i, j, d, dbin = i[keep], j[keep], d[keep], dbin[keep]
    n1, n2, A = seg.normals[i], seg.normals[j], s.n_angle_bins
    top = np.pi if s.oriented else np.pi / 2
    a1, a2 = _angle(n1, d, s.oriented), _angle(n2, d, s.oriented)
    a3 = _quantize(_angle(n1, n2, s.oriented), top, A)

    def key(x, y):
        return ((dbin * A + _quantize(x, top, A)) * A + _quantize(y, top, A)) * A + a3

    if s.oriented:
        # Swapping the pair's ends turns d into -d: (a1, a2) -> (pi - a2, pi - a1).
        index = np.concatenate([key(a1, a2), key(np.pi - a2, np.pi - a1)])
        return _normalized_counts(index, s.length)
    return _normalized_counts(key(np.minimum(a1, a2), np.maximum(a1, a2)), s.length)


def esf(cloud, settings: ESFSettings | None = None, *, prepared: PreparedSegment | None = None) -> np.ndarray:
    """An ESF-style ensemble of shape functions over random anchor triplets (no normals needed).

    For each triplet ``(a, b, c)`` each side is tested at ``n_line_samples`` evenly spaced points: the share of
    them near an anchor is the side's *on-surface ratio*, and the side is ``on`` (all near), ``off`` (none) or
    ``mixed``. Ten histograms of ``n_bins`` bins follow, in this order:

    1-3. side length / extent, for on, off and mixed sides (D2);
    4.   the on-surface ratio of every side;
    5-7. each corner angle in [0, 180] degrees, by the class of the opposite side (A3);
    8-10. ``sqrt(area)`` of the triangle / the largest possible (``sqrt(sqrt(3) / 4) * extent``), for triangles
          whose three sides are all on, all off, or otherwise (D3).

    Returns
    -------
    ndarray, shape (10 * n_bins,)
        Each of the four shape functions (D2, ratio, A3, D3) sums to 1.
    """
    s = settings or ESFSettings()
    seg = prepared if prepared is not None else prepare_segment(cloud, s)
    pts, m, nb = seg.points, len(seg.points), s.n_bins
    tree = cKDTree(pts)
    spacing = float(np.median(tree.query(pts, k=2)[0][:, 1]))
    radius = s.occupancy_factor * max(spacing, 1e-9)
    rng = np.random.default_rng(s.seed + 2)
    tri = rng.integers(0, m, (s.n_triplets, 3))
    tri = tri[(tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])]
    if len(tri) == 0:
        raise InputError("segment: too few anchors for ESF triplets")
    a, b, c = pts[tri[:, 0]], pts[tri[:, 1]], pts[tri[:, 2]]
    t = (np.arange(s.n_line_samples) + 0.5) / s.n_line_samples
    starts, ends = np.stack([a, b, c], 1), np.stack([b, c, a], 1)          # sides ab, bc, ca: (T, 3, 3)
    probes = starts[:, :, None, :] + (ends - starts)[:, :, None, :] * t[None, None, :, None]
    near = np.isfinite(tree.query(probes.reshape(-1, 3), k=1, distance_upper_bound=radius)[0])
    ratio = near.reshape(len(tri), 3, s.n_line_samples).mean(axis=2)      # (T, 3)
    side_cls = np.where(ratio >= 1.0, 0, np.where(ratio <= 0.0, 1, 2))
    length = np.linalg.norm(ends - starts, axis=2) / seg.extent
    d2 = _normalized_counts((side_cls * nb + _quantize(length, 1.0, nb)).ravel(), 3 * nb)
    rat = _normalized_counts(_quantize(ratio, 1.0 + 1e-9, nb).ravel(), nb)
    # The corner opposite side ab is c, opposite bc is a, opposite ca is b.
    corners = np.stack([_angle(a - c, b - c, True), _angle(b - a, c - a, True), _angle(c - b, a - b, True)], 1)
    a3 = _normalized_counts((side_cls * nb + _quantize(corners, np.pi, nb)).ravel(), 3 * nb)
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1)
    size = np.sqrt(area) / (np.sqrt(np.sqrt(3.0) / 4.0) * seg.extent)
    tri_cls = np.where((side_cls == 0).all(1), 0, np.where((side_cls == 1).all(1), 1, 2))
    d3 = _normalized_counts(tri_cls * nb + _quantize(size, 1.0, nb), 3 * nb)
    return np.concatenate([d2, rat, a3, d3])


_FUNCTIONS = {"csh": csh, "ppf": ppf_histogram, "esf": esf}


def describe(cloud, descriptor: str = "csh", params: Mapping | None = None, *, name: str = "segment") -> np.ndarray:
    """One segment's descriptor vector.

    Parameters
    ----------
    cloud : Frame or array_like, shape (N, 3)
        The segment, metres.
    descriptor : str
        ``"csh"``, ``"ppf"``, ``"esf"`` or several joined by ``+`` (concatenated in that order).
    params : mapping, optional
        Settings by name (fields of :class:`CSHSettings`, :class:`PPFSettings`, :class:`ESFSettings`).
    name : str
        Used in error messages.

    Returns
    -------
    ndarray, shape (descriptor_length(descriptor, params),), float64
    """
    settings = make_settings(descriptor, params)
    names = split_descriptor(descriptor)
    cache: dict[SamplingSettings, PreparedSegment] = {}
    parts = []
    for n, s in zip(names, settings):
        # Parts that sample alike share one preparation (anchors, normals, flat class).
        base = SamplingSettings(**{f.name: getattr(s, f.name) for f in dataclasses.fields(SamplingSettings)})
        if base not in cache:
            cache[base] = prepare_segment(cloud, base, name=name)
        parts.append(_FUNCTIONS[n](None, s, prepared=cache[base]))
    return np.concatenate(parts)


def describe_many(clouds: Sequence, descriptor: str = "csh", params: Mapping | None = None, *,
                  threads: int = 2) -> np.ndarray:
    """Descriptors of many segments, shape (len(clouds), D); errors name the segment's position.

    ``threads`` segments are described at a time (:func:`mks.concurrency.thread_map`); each descriptor is seeded
    by its own segment, so the result does not depend on it.
    """
    from mks.concurrency import thread_map

    make_settings(descriptor, params)  # fail on bad settings before any work
    if len(clouds) == 0:
        raise InputError("no segments given")
    return np.stack(thread_map(lambda kc: describe(kc[1], descriptor, params, name=f"segment {kc[0]}"),
                               enumerate(clouds), threads=threads))
