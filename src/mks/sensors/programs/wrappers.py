"""Programs that wrap the algorithms of the lower layers (geometry, models), published as :data:`PROGRAMS`.

Each imports its algorithm when it runs and declares the module in ``needs``, so the kernel loads without it and
``mks sensors --programs`` shows what is missing. The programs add no algorithm of their own: they map a frame
and a settings object onto the layer's function and name the output vector.
"""
from __future__ import annotations

import dataclasses
import functools

import numpy as np

from mks.config import derived_settings
from mks.errors import InputError
from mks.schema import NORMALS, XYZ, FieldSchema, Schema, STANDARD_FIELDS
from mks.sensors.program_type import ProgramSet, adds_fields, same_as_input

#: The programs of this module.
PROGRAMS = ProgramSet()
program = PROGRAMS.program

_NORMAL_FIELDS = tuple(STANDARD_FIELDS[n] for n in NORMALS + ("curvature",))
SURFACE = FieldSchema("surface", "int8", valid_min=-1, valid_max=1)
SEGMENT = STANDARD_FIELDS["segment"]
CLASS = STANDARD_FIELDS["class"]
CONFIDENCE = FieldSchema("confidence", "float32", valid_min=0.0, valid_max=1.0)


@program("finite", requires={"input": XYZ}, output=same_as_input())
def _finite(inputs, settings, ctx):
    """Drop the rows without a finite location (no return)."""
    return inputs["input"].finite()


@dataclasses.dataclass(frozen=True)
class NormalsSettings:
    """Settings of ``normals`` (see :func:`mks.geometry.normals.estimate_normals`).

    Parameters
    ----------
    k : int, optional
        k nearest neighbours; default 16 for unorganized frames, image windows for organized ones.
    radius : float, optional
        Neighbourhood radius, metres, instead of k.
    max_nn : int, optional
        At most this many neighbours within ``radius``.
    """

    k: int | None = None
    radius: float | None = None
    max_nn: int | None = None


@program("normals", settings=NormalsSettings, requires={"input": XYZ}, output=adds_fields(*_NORMAL_FIELDS),
         needs=("mks.geometry.normals",))
def _normals(inputs, s: NormalsSettings, ctx):
    """Surface normals (toward the sensor) and surface-variation curvature."""
    from mks.geometry.normals import estimate_normals

    return estimate_normals(inputs["input"], k=s.k, radius=s.radius, max_nn=s.max_nn)


SURFACE_METHODS = ("planes", "local")


@dataclasses.dataclass(frozen=True)
class SurfaceSettings:
    """Settings of ``surface_curvature``.

    Parameters
    ----------
    method : {"planes", "local"}
        ``planes``: a point is planar when it lies on a planar region found by multi-plane segmentation
        (:func:`mks.geometry.planes.segment_planes`), or within ``plane_distance`` of one and inside its hull; every
        other point is curved. Region-level, so the creases of a polyhedron stay planar. ``local``: a point is
        planar when its own neighbourhood fits a plane (:func:`mks.geometry.normals.flat_mask`); creases count
        as curved.
    min_inliers : int
        Smallest planar region, points (``planes``).
    plane_distance : float
        Metres from a region's plane within which a leftover point joins it (``planes``).
    hull_margin : float
        Metres by which a region's hull is grown for that test (``planes``).
    k : int
        Neighbours of each point's plane fit (``local``).
    tolerance : float
        Largest RMS plane distance (metres) of a planar neighbourhood (``local``).
    """

    method: str = "planes"
    min_inliers: int = 200
    plane_distance: float = 0.004
    hull_margin: float = 0.003
    k: int = 30
    tolerance: float = 0.002

    def __post_init__(self):
        if self.method not in SURFACE_METHODS:
            raise ValueError(f"method must be one of {list(SURFACE_METHODS)}, got {self.method!r}")


@program("surface_curvature", settings=SurfaceSettings, requires={"input": XYZ},
         output=lambda schemas, s: Schema([STANDARD_FIELDS[c] for c in XYZ] + [SURFACE]),
         needs=("mks.geometry.normals", "mks.geometry.planes"))
def _surface_curvature(inputs, s: SurfaceSettings, ctx):
    """The paper's "surface curvature" sensor: (x, y, z, surface) with surface +1 curved, -1 planar."""
    fr = inputs["input"]
    if not fr.finite_mask().any():
        raise InputError("surface_curvature: no finite point")
    if s.method == "planes":
        planar = _planar_regions(fr, s)
    else:
        from mks.geometry.normals import flat_mask

        planar = np.zeros(fr.n, dtype=bool)
        ok = fr.finite_mask()
        planar[ok] = flat_mask(np.asarray(fr.xyz)[ok], k=min(s.k, int(ok.sum())), tolerance=s.tolerance)
    out = fr.without_fields(*[n for n in fr.names if n not in XYZ])
    out = out.with_fields({"surface": np.where(planar, -1, 1).astype(np.int8)}, schema=[SURFACE])
    return out.finite()


def _planar_regions(fr, s: SurfaceSettings) -> np.ndarray:
    from mks.geometry.planes import PlaneSettings, segment_planes

    labels, planes = segment_planes(fr, PlaneSettings(min_inliers=s.min_inliers))
    planar = labels >= 0
    pts = np.asarray(fr.xyz, dtype=np.float64)
    left = np.flatnonzero(fr.finite_mask() & ~planar)
    for p in planes:  # points of a region the segmentation left at its border (creases, mixed pixels)
        if left.size == 0:
            break
        near = np.abs(p.distance(pts[left])) <= s.plane_distance
        near[near] = p.contains(pts[left[near]], margin=s.hull_margin)
        planar[left[near]] = True
        left = left[~near]
    return planar


@functools.cache
def cluster_settings() -> type:
    """Settings of ``euclidean_clusters``: ``tolerance`` (metres, the largest gap inside a cluster), ``min_size``
    and ``max_size`` (clusters outside get segment -1), with the defaults of
    :class:`mks.geometry.clustering.EuclideanClustering` (derived on first use, which imports the algorithm)."""
    from mks.geometry.clustering import EuclideanClustering

    return derived_settings("ClusterSettings", EuclideanClustering, ("tolerance", "min_size", "max_size"),
                            doc=cluster_settings.__doc__, module=__name__)


@program("euclidean_clusters", settings=cluster_settings, requires={"input": XYZ}, output=adds_fields(SEGMENT),
         needs=("mks.geometry.clustering",))
def _clusters(inputs, s, ctx):
    """Euclidean clustering into the ``segment`` field (-1 = none)."""
    from mks.geometry.clustering import euclidean_clusters

    fr = inputs["input"].finite()
    labels = euclidean_clusters(fr.xyz, tolerance=s.tolerance, min_size=s.min_size, max_size=s.max_size)
    return fr.with_fields({"segment": labels.astype(np.int32)}, schema=[SEGMENT])


@dataclasses.dataclass(frozen=True)
class ClassifySettings:
    """Settings of ``classify_segments`` (see :func:`mks.models.classifier.classify_segments`).

    Parameters
    ----------
    model : str
        A saved shape classifier (:func:`mks.models.classifier.save_model`), relative to the spec's folder.
    min_points : int
        Segments with fewer points stay unclassified (class -1).
    """

    model: str
    min_points: int = 10


@program("classify_segments", settings=ClassifySettings, requires={"input": XYZ + ("segment",)},
         output=adds_fields(CLASS, CONFIDENCE), needs=("mks.models.classifier",))
def _classify(inputs, s: ClassifySettings, ctx):
    """Classify each segment's shape; adds ``class`` (index into the classifier's classes) and ``confidence``."""
    from mks.models.classifier import classify_segments, load_model

    from mks.paths import resolve_inside

    path = resolve_inside(s.model, base=ctx.base_dir, key="model")
    key = (str(path.resolve()), path.stat().st_mtime_ns)  # a rewritten model file is a different model
    model = load_model(path) if ctx.cache is None else ctx.cache.get("classifier", key, lambda: load_model(path))
    res = classify_segments(inputs["input"], model, min_points=s.min_points)
    return inputs["input"].with_fields({"class": res["point_class"], "confidence": res["point_confidence"]},
                                       schema=[CLASS, CONFIDENCE])


@dataclasses.dataclass(frozen=True)
class CropSettings:
    """Settings of ``crop``: keep the points inside a box given in the robot base frame.

    Parameters
    ----------
    min_bound, max_bound : tuple of 3 float
        Box corners in the base frame, metres.
    negative : bool
        Keep the points outside instead.
    """

    min_bound: tuple[float, float, float]
    max_bound: tuple[float, float, float]
    negative: bool = False


@program("crop", settings=CropSettings, requires={"input": XYZ}, output=same_as_input(),
         needs=("mks.geometry.filters",))
def _crop(inputs, s: CropSettings, ctx):
    """Keep the points inside an axis-aligned box of the base frame (a crop box)."""
    from mks.geometry.filters import crop_box

    fr = inputs["input"]
    # The box is in the base frame; the points are in their own frame: pose the box there.
    T_frame_box = np.linalg.inv(ctx.pose(fr.frame_id))
    return crop_box(fr, s.min_bound, s.max_bound, T_frame_box=T_frame_box, negative=s.negative)[0]


@dataclasses.dataclass(frozen=True)
class VoxelSettings:
    """Settings of ``voxel_grid`` (see :func:`mks.geometry.filters.voxel_down_sample`).

    Parameters
    ----------
    voxel_size : float
        Voxel edge, metres.
    mode : {"centroid", "nearest"}
    """

    voxel_size: float = 0.01
    mode: str = "centroid"


@program("voxel_grid", settings=VoxelSettings, requires={"input": XYZ}, output=same_as_input(),
         needs=("mks.geometry.filters",))
def _voxel(inputs, s: VoxelSettings, ctx):
    """Voxel-grid downsampling: one point per occupied voxel."""
    from mks.geometry.filters import voxel_down_sample

    return voxel_down_sample(inputs["input"], s.voxel_size, mode=s.mode)[0]


@functools.cache
def tabletop_object_settings() -> type:
    """Settings of ``tabletop_objects`` (see :func:`mks.geometry.tabletop.segment_tabletop`), with the defaults of
    :class:`~mks.geometry.tabletop.TabletopSettings` and :class:`~mks.geometry.planes.PlaneSettings`.

    Parameters
    ----------
    min_height, max_height : float
        Metres above the support plane where object points lie.
    cluster_tolerance : float
        Metres between neighbouring points of one object.
    min_cluster_size : int
        Smaller clusters are dropped.
    concave_threshold : float, optional
        Concave creases below this convexity cut objects apart; None keeps touching objects together.
    stack_height : float
        Metres above a support plane from which a parallel object face counts as a stack plane that cuts what
        stands on it from what carries it (see :mod:`mks.geometry.tabletop`); a large value disables the cut.
    max_planes, min_plane_inliers : int
        At most this many planes are extracted (``PlaneSettings.max_planes``), each with at least this many points
        (``PlaneSettings.min_inliers``); support planes are the large ones.
    keep_organized : bool
        Keep an organized frame's layout (other pixels get NaN locations and segment -1) instead of selecting the
        object points (default True).
    join_pieces : bool
        Join the clusters that are pieces of one object and drop flat leftovers of the support planes
        (:class:`~mks.geometry.joining.JoinSettings` defaults; default False).
    """
    from mks.geometry.planes import PlaneSettings
    from mks.geometry.tabletop import TabletopSettings

    return derived_settings(
        "TabletopObjectSettings", TabletopSettings,
        ("min_height", "max_height", "cluster_tolerance", "min_cluster_size", "concave_threshold", "stack_height"),
        also=[(PlaneSettings, ("max_planes", ("min_plane_inliers", "min_inliers")))],
        own=[("keep_organized", bool, True), ("join_pieces", bool, False)], doc=tabletop_object_settings.__doc__,
        module=__name__)


@program("tabletop_objects", settings=tabletop_object_settings, requires={"input": XYZ},
         output=adds_fields(SEGMENT), needs=("mks.geometry.tabletop",))
def _tabletop(inputs, s, ctx):
    """The objects standing on the support planes (the planes removed), each a ``segment`` from 0."""
    from mks.geometry.planes import PlaneSettings
    from mks.geometry.joining import JoinSettings
    from mks.geometry.tabletop import TabletopSettings, segment_tabletop

    fr = inputs["input"]
    planes = PlaneSettings(max_planes=s.max_planes, min_inliers=s.min_plane_inliers)
    seg = segment_tabletop(fr, TabletopSettings(planes=planes, stack_height=s.stack_height,
                                                min_height=s.min_height, max_height=s.max_height,
                                                cluster_tolerance=s.cluster_tolerance,
                                                min_cluster_size=s.min_cluster_size,
                                                concave_threshold=s.concave_threshold,
                                                joining=JoinSettings() if s.join_pieces else None))
    clusters = [g.id for g in seg.segments if g.kind == "cluster"]
    if not clusters:
        raise InputError("tabletop_objects: no object stands on a support plane")
    keep = np.isin(seg.labels, clusters)
    segment = np.where(keep, seg.labels - min(clusters), -1).astype(np.int32)
    if s.keep_organized and fr.is_organized:
        return fr.masked(keep).with_fields({"segment": segment}, schema=[SEGMENT])
    return fr.select(keep).with_fields({"segment": segment[keep]}, schema=[SEGMENT])


DESCRIPTION_VECTOR = Schema([
    SEGMENT,
    STANDARD_FIELDS["x"], STANDARD_FIELDS["y"], STANDARD_FIELDS["z"],
    FieldSchema("height", "float32", unit="m", valid_min=0.0),
    FieldSchema("length", "float32", unit="m", valid_min=0.0),
    FieldSchema("breadth", "float32", unit="m", valid_min=0.0),
    FieldSchema("points", "int32", valid_min=0),
])


@dataclasses.dataclass(frozen=True)
class SegmentFeatureSettings:
    """Settings of ``segment_features``.

    Parameters
    ----------
    min_points : int
        Segments with fewer points give no vector.
    up : tuple of 3 float
        The base frame's vertical (height is measured along it).
    """

    min_points: int = 20
    up: tuple[float, float, float] = (0.0, 0.0, 1.0)


def _describe_output(schemas, s):
    base = schemas.get("input")
    extra = [STANDARD_FIELDS["object"]] if base is not None and "object" in base else []
    return Schema(list(DESCRIPTION_VECTOR.values()) + extra)


@program("segment_features", settings=SegmentFeatureSettings, requires={"input": XYZ + ("segment",)},
         output=_describe_output, needs=("mks.geometry.segments",))
def _segment_features(inputs, s: SegmentFeatureSettings, ctx):
    """One description vector per segment, in the base frame: centroid (x, y, z), height along the vertical,
    length and breadth (extents along the principal axes of the horizontal footprint) and point count (the
    object description vectors of the paper's Fig. 9). With a ground-truth ``object`` field, each vector also
    carries its segment's majority object id, for evaluation."""
    from mks.geometry.segments import describe

    fr = inputs["input"]
    up = np.asarray(s.up, dtype=np.float64)
    if not np.linalg.norm(up) > 0:
        raise InputError("segment_features: 'up' must be a non-zero vector")
    up = up / np.linalg.norm(up)
    pts = np.asarray(fr.transformed(ctx.pose(fr.frame_id)).xyz, dtype=np.float64)
    seg = np.asarray(fr["segment"])
    ok = fr.finite_mask() & (seg >= 0)
    n_seg = int(seg[ok].max()) + 1 if ok.any() else 0
    segments = describe(pts[ok], seg[ok], ["cluster"] * n_seg)
    # A horizontal basis: two unit vectors orthogonal to 'up'.
    a = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 1.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(up, a)
    rows = {k: [] for k in ["segment", "x", "y", "z", "height", "length", "breadth", "points", "object"]}
    for g in segments:
        if g.size < s.min_points:
            continue
        sel = ok & (seg == g.id)
        p = pts[sel]
        h = p @ up
        flat = np.column_stack([p @ a, p @ b])
        flat -= flat.mean(axis=0)
        _, vecs = np.linalg.eigh(flat.T @ flat)
        proj = flat @ vecs  # principal axes of the footprint, smallest variance first
        ext = proj.max(axis=0) - proj.min(axis=0)
        rows["segment"].append(g.id)
        for c, v in zip("xyz", g.centroid):
            rows[c].append(v)
        rows["height"].append(h.max() - h.min())
        rows["length"].append(ext[1])
        rows["breadth"].append(ext[0])
        rows["points"].append(g.size)
        if "object" in fr:
            ids = np.asarray(fr["object"])[sel]
            vals, counts = np.unique(ids, return_counts=True)
            rows["object"].append(vals[np.argmax(counts)])
    vec = _describe_output({"input": fr.schema}, s)
    fields = {n: np.asarray(rows[n], dtype=vec[n].np_dtype) for n in vec}
    from mks.frame import Frame

    return Frame(fields, schema=list(vec.values()), frame_id=ctx.base_frame, stamp=fr.stamp,
                 meta={"sensor": ctx.sensor})
