"""Kernel programs over horizontal surfaces: ``horizontal_surfaces`` (one vector per near-horizontal surface, in
the base frame, with its place in a stairway when the surfaces form one).

Published as :data:`PROGRAMS` under the entry-point group ``mks.programs``.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from mks.schema import STANDARD_FIELDS, XYZ, FieldSchema, Schema
from mks.sensors.program_type import ProgramSet

PROGRAMS = ProgramSet()
program = PROGRAMS.program

#: The output vector of ``horizontal_surfaces``.
SURFACE_VECTOR = Schema([
    STANDARD_FIELDS["segment"],
    STANDARD_FIELDS["x"], STANDARD_FIELDS["y"], STANDARD_FIELDS["z"],
    FieldSchema("height", "float32", unit="m"),
    FieldSchema("normal_x", "float32"), FieldSchema("normal_y", "float32"), FieldSchema("normal_z", "float32"),
    FieldSchema("area", "float32", unit="m2", valid_min=0.0),
    FieldSchema("length", "float32", unit="m", valid_min=0.0),
    FieldSchema("width", "float32", unit="m", valid_min=0.0),
    FieldSchema("points", "int32", valid_min=0),
    FieldSchema("tread", "int32", valid_min=-1),
    FieldSchema("rise", "float32", unit="m", valid_min=0.0),
    FieldSchema("depth", "float32", unit="m", valid_min=0.0),
])


@dataclasses.dataclass(frozen=True)
class HorizontalSurfaceSettings:
    """Settings of ``horizontal_surfaces`` (see :class:`mks.geometry.horizontal.HorizontalSettings`).

    Parameters
    ----------
    up : tuple of 3 float
        The base frame's vertical.
    max_tilt_deg, layer_distance, cluster_tolerance, min_points
        As in :class:`~mks.geometry.horizontal.HorizontalSettings`.
    min_rise, max_rise, min_run, max_run : float
        The stairway's steps (:class:`~mks.geometry.horizontal.StairsSettings`), metres.
    """

    up: tuple[float, float, float] = (0.0, 0.0, 1.0)
    max_tilt_deg: float = 10.0
    layer_distance: float = 0.02
    cluster_tolerance: float = 0.05
    min_points: int = 200
    min_rise: float = 0.08
    max_rise: float = 0.30
    min_run: float = 0.12
    max_run: float = 0.60

    def __post_init__(self):
        from mks.geometry.horizontal import HorizontalSettings, StairsSettings

        HorizontalSettings(up=tuple(self.up), max_tilt_deg=self.max_tilt_deg, layer_distance=self.layer_distance,
                           cluster_tolerance=self.cluster_tolerance, min_points=self.min_points)
        StairsSettings(min_rise=self.min_rise, max_rise=self.max_rise, min_run=self.min_run, max_run=self.max_run,
                       up=tuple(self.up))


@program("horizontal_surfaces", settings=HorizontalSurfaceSettings, requires={"input": XYZ},
         output=lambda schemas, s: SURFACE_VECTOR, needs=("mks.geometry.horizontal",))
def _horizontal_surfaces(inputs, s: HorizontalSurfaceSettings, ctx):
    """One vector per near-horizontal surface of the input, in the base frame: centroid, ``height`` along the
    vertical, normal, ``area``, ``length`` and ``width`` in its plane, ``points``; and, when the surfaces form a
    stairway (:func:`mks.geometry.horizontal.fit_stairs`), each tread's step number ``tread`` from 0 at the
    bottom (-1 for other surfaces) with the stairway's ``rise`` and tread ``depth`` (0 on other surfaces), so
    that a feature model ``{rise, depth}`` matches the treads of a stairway of those dimensions."""
    from mks.frame import Frame
    from mks.geometry.horizontal import HorizontalSettings, StairsSettings, segment_horizontal

    fr = inputs["input"]
    base = fr.transformed(ctx.pose(fr.frame_id))
    seg = segment_horizontal(base, HorizontalSettings(up=tuple(s.up), max_tilt_deg=s.max_tilt_deg,
                                                      layer_distance=s.layer_distance,
                                                      cluster_tolerance=s.cluster_tolerance,
                                                      min_points=s.min_points),
                             StairsSettings(min_rise=s.min_rise, max_rise=s.max_rise, min_run=s.min_run,
                                            max_run=s.max_run, up=tuple(s.up)))
    tread = {t: k for k, t in enumerate(seg.stairs.treads)} if seg.stairs is not None else {}
    rise = seg.stairs.rise if seg.stairs is not None else 0.0
    depth = seg.stairs.depth if seg.stairs is not None else 0.0
    rows = {n: [] for n in SURFACE_VECTOR}
    for g in seg.surfaces:
        vals = {"segment": g.id, "x": g.centroid[0], "y": g.centroid[1], "z": g.centroid[2], "height": g.height,
                "normal_x": g.normal[0], "normal_y": g.normal[1], "normal_z": g.normal[2], "area": g.area,
                "length": g.length, "width": g.width, "points": g.size, "tread": tread.get(g.id, -1),
                "rise": rise if g.id in tread else 0.0, "depth": depth if g.id in tread else 0.0}
        for n, v in vals.items():
            rows[n].append(v)
    fields = {n: np.asarray(rows[n], dtype=SURFACE_VECTOR[n].np_dtype) for n in SURFACE_VECTOR}
    return Frame(fields, schema=list(SURFACE_VECTOR.values()), frame_id=ctx.base_frame, stamp=fr.stamp,
                 meta={"sensor": ctx.sensor})
