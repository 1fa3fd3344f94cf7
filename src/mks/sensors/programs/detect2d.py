"""The MKS paper's "circle detector" and "corners holes detector" as programs, published as :data:`PROGRAMS`.

Both deliver one row per part of a camera image (:func:`mks.geometry.detect2d.find_regions`), in the paper's
object order; the ``object`` field numbers them from 1 and positions are in scene units.
"""
from __future__ import annotations

import numpy as np

from mks.frame import Frame
from mks.schema import FieldSchema, Schema
from mks.sensors.program_type import ProgramSet

#: The programs of this module.
PROGRAMS = ProgramSet()
program = PROGRAMS.program


def region_settings() -> type:
    """:class:`mks.geometry.detect2d.RegionSettings`, imported when a spec first uses a detector (the algorithm
    imports scipy.signal)."""
    from mks.geometry.detect2d import RegionSettings

    return RegionSettings


OBJECT = FieldSchema("object", "int32", valid_min=-1)
X_PX = FieldSchema("x", "float32", unit="px")
Y_PX = FieldSchema("y", "float32", unit="px")
RADIUS = FieldSchema("radius", "float32", valid_min=0.0)
CORNERS = FieldSchema("corners", "int32", valid_min=0)
HOLES = FieldSchema("holes", "int32", valid_min=0)
CIRCLE_VECTOR = Schema([OBJECT, X_PX, Y_PX, RADIUS])
CORNERS_HOLES_VECTOR = Schema([OBJECT, X_PX, Y_PX, CORNERS, HOLES])


def _vector(img: Frame, vector: Schema, columns: dict, ctx) -> Frame:
    """A detector's output frame: one row per part, ``object`` numbered from 1, then ``columns``."""
    n = len(next(iter(columns.values()))) if columns else 0
    fields = {"object": np.arange(1, n + 1, dtype=np.int32)}
    fields.update({k: np.asarray(v, dtype=vector[k].np_dtype) for k, v in columns.items()})
    return Frame(fields, schema=list(vector.values()), frame_id=img.frame_id, stamp=img.stamp,
                 meta={"sensor": ctx.sensor})


@program("detect_circles", settings=region_settings, requires=lambda s: {"input": (s.field,)},
         output=lambda schemas, s: CIRCLE_VECTOR)
def detect_circles(inputs, settings, ctx) -> Frame:
    """The paper's "circle detector": (object, x, y, radius) per part; radius 0 when it shows no circle."""
    from mks.geometry.detect2d import regions_of, scene_coords

    img = inputs["input"]
    regions = regions_of(img, settings)
    x, y, ps = scene_coords(img, regions)
    radius = [g.circle_radius * ps / settings.radius_unit for g in regions]
    return _vector(img, CIRCLE_VECTOR, {"x": x, "y": y, "radius": radius}, ctx)


@program("detect_corners_holes", settings=region_settings, requires=lambda s: {"input": (s.field,)},
         output=lambda schemas, s: CORNERS_HOLES_VECTOR)
def detect_corners_holes(inputs, settings, ctx) -> Frame:
    """The paper's "corners holes detector": (object, x, y, corners, holes) per part."""
    from mks.geometry.detect2d import regions_of, scene_coords

    img = inputs["input"]
    regions = regions_of(img, settings)
    x, y, _ = scene_coords(img, regions)
    return _vector(img, CORNERS_HOLES_VECTOR, {"x": x, "y": y, "corners": [g.corners for g in regions],
                                              "holes": [g.holes for g in regions]}, ctx)
