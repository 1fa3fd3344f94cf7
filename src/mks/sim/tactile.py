"""A simulated tactile pad: contact points, surface normals and pressure where a small pad touches a surface.

The pad is a ``rows x cols`` grid of taxels, ``pitch`` apart, in the x-y plane of its frame; it senses along its
+z (an optical-style frame: place it with z pointing into the surface). Each taxel looks along +z from
``sensing_depth`` behind the pad surface; where an object's surface lies at or behind the pad plane (the object
presses into the compliant skin), the taxel reports a contact: the surface point, the surface normal there
(facing the pad) and a pressure ``stiffness * compression`` (kPa, compression in mm, saturating at
``max_compression``), with Gaussian noise. Other taxels report no contact (NaN point, pressure 0, ids -1).

The pad may press into an object by at most ``sensing_depth``; deeper, its taxels would start inside the solid.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from mks.errors import ConfigError, InputError
from mks.frame import Frame
from mks.schema import STANDARD_FIELDS, FieldSchema, Schema
from mks.sim.scene import Scene
from mks.sim.sensor_base import GT_SCHEMAS, XYZ_SCHEMAS, SimSensor, as_rng, build_frame, cast_rays, check_params, rotate
from mks.transform import check_transform

PRESSURE_SCHEMA = FieldSchema("pressure", "float32", unit="kPa", valid_min=0.0)
NORMAL_SCHEMAS = tuple(STANDARD_FIELDS[n] for n in ("normal_x", "normal_y", "normal_z"))


@dataclasses.dataclass(frozen=True)
class TactilePad(SimSensor):
    """Settings of a simulated tactile pad (defaults: 10 x 10 taxels at 2.5 mm, a 25 mm fingertip pad)."""

    rows: int = 10
    cols: int = 10
    pitch: float = 0.0025
    sensing_depth: float = 0.02
    contact_tolerance: float = 2e-4
    max_compression: float = 0.004
    stiffness: float = 25.0
    pressure_noise: float = 0.5

    kind = "tactile"
    NOISE = ("pressure_noise",)

    def __post_init__(self):
        for key in ("rows", "cols"):
            v = getattr(self, key)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v < 1:
                raise ConfigError(f"TactilePad: {key} must be a positive integer, got {v!r}")
        check_params(self, positive=("pitch", "sensing_depth", "max_compression", "stiffness"),
                     nonneg=("contact_tolerance", "pressure_noise"))

    @property
    def shape(self) -> tuple[int, int]:
        return (self.rows, self.cols)

    def taxels(self) -> np.ndarray:
        """Taxel centres in the pad frame, (rows * cols, 3), row-major, on z = 0."""
        y, x = np.meshgrid((np.arange(self.rows) - (self.rows - 1) / 2) * self.pitch,
                           (np.arange(self.cols) - (self.cols - 1) / 2) * self.pitch, indexing="ij")
        return np.column_stack([x.ravel(), y.ravel(), np.zeros(x.size)])

    def output_schema(self) -> Schema:
        return Schema(XYZ_SCHEMAS + NORMAL_SCHEMAS + (PRESSURE_SCHEMA,) + GT_SCHEMAS)

    def capture(self, scene: Scene, T_world_sensor: np.ndarray, *, seed=0, stamp: float = 0.0,
                roi=None) -> Frame:
        """Press the pad at ``T_world_sensor`` (pad frame, +z into the surface) and read its taxels.

        Returns
        -------
        Frame
            Organized ``rows x cols``: ``x y z`` (world contact points, NaN = no contact), ``normal_x/y/z``,
            ``pressure`` (kPa), ``object``, ``class``.
        """
        rng = as_rng(seed)
        T = check_transform(T_world_sensor, "T_world_sensor")
        start = self.taxels() - [0.0, 0.0, self.sensing_depth]
        origins = rotate(start, T[:3, :3]) + T[:3, 3]
        dirs = np.tile(T[:3, 2], (len(start), 1))
        hits, n_cast = cast_rays(scene, origins, dirs, roi)
        height = hits.t - self.sensing_depth  # surface position along +z relative to the pad plane
        contact = hits.hit & (height <= self.contact_tolerance)
        compression = np.clip(-height, 0.0, self.max_compression)
        pressure = np.where(contact, self.stiffness * compression * 1e3, 0.0)
        if self.pressure_noise > 0:
            pressure[contact] += rng.normal(0.0, self.pressure_noise, int(contact.sum()))
        pressure = np.clip(pressure, 0.0, None)
        xyz = np.where(contact[:, None], hits.point, np.nan)
        nrm = np.where(contact[:, None], hits.normal, np.nan)
        fields = {"x": xyz[:, 0].astype(np.float32), "y": xyz[:, 1].astype(np.float32),
                  "z": xyz[:, 2].astype(np.float32), "normal_x": nrm[:, 0].astype(np.float32),
                  "normal_y": nrm[:, 1].astype(np.float32), "normal_z": nrm[:, 2].astype(np.float32),
                  "pressure": pressure.astype(np.float32),
                  "object": np.where(contact, hits.object, -1).astype(np.int32),
                  "class": np.where(contact, hits.cls, -1).astype(np.int32)}
        return build_frame(fields, self.output_schema().values(), shape=self.shape, T_world_sensor=T,
                           scene=scene, sensor=self, seed=seed, stamp=stamp, rays_cast=n_cast,
                           extra_meta={"pitch": self.pitch})


def touch_pose(scene: Scene, target: str, *, approach=(0.0, 0.0, -1.0), press: float = 0.002,
               offset=(0.0, 0.0)) -> np.ndarray:
    """A pad pose that presses ``press`` metres into the named object, approaching along ``approach``.

    The pad aims at the centre of the object's world bounding box (shifted by ``offset``, metres, across the
    approach direction); the first surface the approach ray meets must be the target's.

    Returns
    -------
    ndarray, shape (4, 4)
        ``T_world_pad`` with +z along ``approach``.
    """
    idx = scene.index(target)
    a = np.asarray(approach, dtype=np.float64)
    if a.shape != (3,) or not np.isfinite(a).all() or np.linalg.norm(a) == 0:
        raise InputError(f"touch_pose: approach must be a non-zero 3-vector, got {approach!r}")
    a /= np.linalg.norm(a)
    x = np.cross(a, [0.0, 1.0, 0.0]) if abs(a[1]) < 0.9 else np.cross(a, [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(a, x)
    b = scene.objects[idx].world_bounds()
    centre = b.mean(axis=0) + offset[0] * x + offset[1] * y
    start = centre - a * (np.linalg.norm(b[1] - b[0]) + 0.5)
    hits = scene.cast(start, a[None, :])
    if not hits.hit[0] or hits.object[0] != idx:
        what = "nothing" if not hits.hit[0] else f"{scene.objects[hits.object[0]].name!r} first"
        raise InputError(f"touch_pose: approaching {target!r} along {a.tolist()} meets {what}")
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, y, a])
    T[:3, 3] = hits.point[0] + a * press
    return T
