"""The kernel's own programs: pass-through, base frame, fusion, projection, edges and field selection.

Published as :data:`PROGRAMS` under the entry-point group ``mks.programs``; the programs that wrap the
algorithms of the lower layers are in :mod:`mks.sensors.programs.wrappers` and
:mod:`mks.sensors.programs.detect2d`.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from mks.errors import SchemaError
from mks.frame import Frame
from mks.schema import XYZ, FieldSchema, Schema
from mks.sensors import fusion
from mks.sensors.program_type import EVERY_INPUT, ProgramSet, adds_fields, same_as_input

#: The programs of this module, in the order of the listings.
PROGRAMS = ProgramSet()
program = PROGRAMS.program


@program("passthrough", output=same_as_input())
def _passthrough(inputs, settings, ctx):
    """Deliver the input unchanged (a logical sensor that maps directly onto a physical one)."""
    return inputs["input"]


@program("to_base", requires={"input": XYZ}, output=same_as_input())
def _to_base(inputs, settings, ctx):
    """Express the input in the robot base frame through its sensor's pose."""
    fr = inputs["input"]
    return fr.transformed(ctx.pose(fr.frame_id), frame_id=ctx.base_frame)


@dataclasses.dataclass(frozen=True)
class FuseSettings:
    """Settings of ``fuse``.

    Parameters
    ----------
    fields : tuple of str
        Fields to keep; empty keeps those every input has.
    """

    fields: tuple[str, ...] = ()


@program("fuse", roles=None, settings=FuseSettings,
         requires=lambda s: {EVERY_INPUT: tuple(dict.fromkeys(XYZ + tuple(s.fields)))},
         output=lambda schemas, s: (None if any(v is None for v in schemas.values())
                                    else fusion.coarser_schema(list(schemas.values()), s.fields)))
def _fuse(inputs, settings, ctx):
    """Fuse the inputs into one frame in the base frame; shared fields coerced to the coarser precision."""
    frames = list(inputs.values())
    return fusion.fuse(frames, [ctx.pose(f.frame_id) for f in frames], base_frame=ctx.base_frame,
                       fields=settings.fields)


@dataclasses.dataclass(frozen=True)
class ProjectSettings:
    """Settings of ``project``.

    Parameters
    ----------
    fields : tuple of str
        Camera-image fields to attach to the points.
    K : tuple of float, optional
        Intrinsics (fx, fy, cx, cy) in pixels; default: the image's ``meta["K"]`` or ``meta["intrinsics"]["K"]``
        (simulated cameras).
    occlusion_tolerance : float or None
        Metres; see :func:`mks.sensors.fusion.project_features`.
    drop_unseen : bool
        Drop the points the camera does not see.
    """

    fields: tuple[str, ...] = ("rgb",)
    K: tuple[float, ...] | None = None
    occlusion_tolerance: float | None = 0.02
    drop_unseen: bool = True


def _project_output(schemas, s):
    cloud, image = schemas.get("cloud"), schemas.get("image")
    if cloud is None or image is None:
        return None
    extra = [image[f] for f in s.fields]
    if not s.drop_unseen:
        extra.append(FieldSchema("seen", "uint8", valid_min=0, valid_max=1))
    names = {f.name for f in extra}
    return Schema([v for k, v in cloud.items() if k not in names] + extra)


@program("project", roles=("cloud", "image"), settings=ProjectSettings,
         requires=lambda s: {"cloud": XYZ, "image": tuple(s.fields)}, output=_project_output)
def _project(inputs, settings, ctx):
    """Attach camera features to 3-D points by projection through the camera's intrinsics and pose."""
    cloud, image = inputs["cloud"], inputs["image"]
    K = settings.K if settings.K is not None else image.meta.get("K", image.meta.get("intrinsics", {}).get("K"))
    if K is None:
        raise SchemaError("project: the camera image carries no intrinsics (meta 'K'); give params.K")
    T_base_camera = ctx.pose(image.frame_id) @ image.T_frame_sensor
    T_base_cloud = ctx.pose(cloud.frame_id)
    out = fusion.project_features(cloud, image, K=K, T_base_cloud=T_base_cloud, T_base_camera=T_base_camera,
                                  fields=settings.fields, occlusion_tolerance=settings.occlusion_tolerance,
                                  drop_unseen=settings.drop_unseen)
    return out


@dataclasses.dataclass(frozen=True)
class EdgeSettings:
    """Settings of ``edges``: the image field whose gradient is measured (``rgb`` is averaged to grey)."""

    field: str = "intensity"


EDGE_FIELD = FieldSchema("edge", "float32", valid_min=0.0)


@program("edges", settings=EdgeSettings, requires=lambda s: {"input": (s.field,)}, output=adds_fields(EDGE_FIELD))
def _edges(inputs, settings, ctx):
    """Add the edge strength (Sobel gradient magnitude) of an organized image as the field ``edge``."""
    img = inputs["input"]
    values = img.image(settings.field).astype(np.float32)
    if values.ndim == 3:
        values = values.mean(axis=2)
    return img.with_fields({"edge": fusion.edge_strength(values).reshape(-1)}, schema=[EDGE_FIELD])


@dataclasses.dataclass(frozen=True)
class SelectSettings:
    """Settings of ``select``: the fields to keep, in order."""

    fields: tuple[str, ...]

    def __post_init__(self):
        if not self.fields:
            raise ValueError("'fields' must name at least one field")


@program("select", settings=SelectSettings, requires=lambda s: {"input": tuple(s.fields)},
         output=lambda schemas, s: None if schemas.get("input") is None
         else Schema([schemas["input"][f] for f in s.fields]))
def _select(inputs, settings, ctx):
    """Keep only some fields of the input."""
    fr: Frame = inputs["input"]
    drop = [n for n in fr.names if n not in settings.fields]
    return fr.without_fields(*drop) if drop else fr
