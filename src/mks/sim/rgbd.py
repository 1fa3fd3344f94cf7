"""A simulated structured-light RGB-D camera (Microsoft Kinect v1 / PrimeSense class).

Model (defaults for a Kinect v1 at VGA):

- depth and colour registered on one 640x480 pinhole (fx = fy = 525 px), the optical frame of the sensor;
- returns only between ``min_range`` (0.5 m) and ``max_range`` (4.5 m) of depth z;
- depth noise Gaussian with ``sigma_z = depth_noise * z**2`` (``depth_noise`` = 1.5e-3 / m: 1.5 mm at 1 m, 2.4 cm at
  4 m, the quadratic growth measured by Khoshelham and Elberink 2012 and Nguyen et al. 2012), then quantised to
  ``depth_resolution`` (1 mm, the OpenNI depth unit);
- missing returns: surfaces seen at grazing angles drop out with a probability rising linearly from 0 at
  ``grazing_start_deg`` to 1 at ``grazing_end_deg``; pixels at depth discontinuities (a neighbour's depth differs
  by more than ``edge_jump`` times the depth, or a neighbour sees nothing) drop out with probability
  ``edge_dropout``; and surfaces the IR projector (``projector_offset`` from the camera) cannot see are
  shadowed, as in real structured-light images.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from mks.errors import ConfigError
from mks.frame import Frame
from mks.schema import Schema
from mks.sim.scene import Scene
from mks.sim.sensor_base import (GT_SCHEMAS, RGB_SCHEMA, XYZ_SCHEMAS, PinholeSensor, as_rng, build_frame, cast_rays,
                                 check_params, pixel_rays, shaded_rgb)


@dataclasses.dataclass(frozen=True)
class RGBDCamera(PinholeSensor):
    """Settings of a simulated RGB-D camera; :meth:`capture` takes a frame (see the module docstring).

    All lengths in metres, angles in degrees, colours in 0-255 levels.
    """

    min_range: float = 0.5
    max_range: float = 4.5
    depth_noise: float = 1.5e-3
    depth_resolution: float = 1e-3
    grazing_start_deg: float = 70.0
    grazing_end_deg: float = 85.0
    grazing_dropout: float = 1.0
    edge_jump: float = 0.04
    edge_dropout: float = 0.5
    projector_offset: tuple = (0.075, 0.0, 0.0)
    rgb_noise: float = 2.0
    ambient: float = 0.35

    kind = "rgbd"
    NOISE = ("depth_noise", "depth_resolution", "grazing_dropout", "edge_dropout", "rgb_noise")

    def __post_init__(self):
        super().__post_init__()
        check_params(self, positive=("min_range", "max_range"),
                     nonneg=("depth_noise", "depth_resolution", "edge_jump", "edge_dropout", "rgb_noise",
                             "grazing_dropout"))
        if self.min_range >= self.max_range:
            raise ConfigError(f"RGBDCamera: min_range ({self.min_range}) must be below max_range ({self.max_range})")
        _check_unit_interval(self, ("edge_dropout", "grazing_dropout", "ambient"))
        _check_grazing(self)
        object.__setattr__(self, "projector_offset", tuple(float(v) for v in self.projector_offset))

    def output_schema(self) -> Schema:
        return Schema(XYZ_SCHEMAS + (RGB_SCHEMA,) + GT_SCHEMAS)

    def depth_sigma(self, z: np.ndarray) -> np.ndarray:
        """Standard deviation of the depth noise at depth ``z`` (metres), not counting quantisation."""
        return self.depth_noise * np.asarray(z, dtype=np.float64) ** 2

    def capture(self, scene: Scene, T_world_sensor: np.ndarray, *, seed=0, stamp: float = 0.0,
                roi=None) -> Frame:
        """Take one organized RGB-D frame.

        Parameters
        ----------
        scene : Scene
        T_world_sensor : array_like, shape (4, 4)
            Pose of the camera's optical frame (z forward, x right, y down) in the world.
        seed : int or numpy.random.Generator
            Noise seed: the same seed gives the same frame.
        stamp : float
            Time stamp, seconds.
        roi : (lo, hi), optional
            World box; only pixels whose rays pass through it are cast and only returns inside it are kept.

        Returns
        -------
        Frame
            Organized ``height x width``, fields ``x y z`` (world, NaN = no return), ``rgb``, ``object``,
            ``class``; ``meta["intrinsics"]``.
        """
        rng = as_rng(seed)
        intr = self.intrinsics
        origin, dirs, rays = pixel_rays(intr, T_world_sensor)
        hits, n_cast = cast_rays(scene, origin, dirs, roi)
        z_true = hits.t * rays[:, 2]
        valid = hits.hit & (z_true >= self.min_range) & (z_true <= self.max_range)
        valid &= ~grazing_drop(hits.cos_incidence, self.grazing_start_deg, self.grazing_end_deg,
                               self.grazing_dropout, rng)
        if self.edge_dropout > 0:
            edges = depth_edges(np.where(hits.hit, z_true, np.inf).reshape(intr.shape), self.edge_jump).ravel()
            valid &= ~(edges & (rng.random(len(valid)) < self.edge_dropout))
        if any(self.projector_offset) and valid.any():
            T = np.asarray(T_world_sensor, dtype=np.float64)
            projector = T[:3, :3] @ np.asarray(self.projector_offset) + T[:3, 3]
            idx = np.flatnonzero(valid)
            valid[idx[scene.raycaster().occluded(projector, hits.point[idx])]] = False
        z = z_true.copy()
        if self.depth_noise > 0:
            z[valid] += rng.normal(0.0, 1.0, int(valid.sum())) * self.depth_sigma(z_true[valid])
        if self.depth_resolution > 0:
            z = np.round(z / self.depth_resolution) * self.depth_resolution
        valid &= z > 0
        xyz = np.full((len(z), 3), np.nan)
        xyz[valid] = origin + dirs[valid] * (z[valid] / rays[valid, 2])[:, None]
        rgb = shaded_rgb(hits.rgb, hits.cos_incidence, ambient=self.ambient, noise=self.rgb_noise, rng=rng)
        obj = np.where(valid, hits.object, -1).astype(np.int32)
        cls = np.where(valid, hits.cls, -1).astype(np.int32)
        fields = {"x": xyz[:, 0].astype(np.float32), "y": xyz[:, 1].astype(np.float32),
                  "z": xyz[:, 2].astype(np.float32), "rgb": rgb, "object": obj, "class": cls}
        return build_frame(fields, self.output_schema().values(), shape=intr.shape, T_world_sensor=T_world_sensor,
                           scene=scene, sensor=self, seed=seed, stamp=stamp, rays_cast=n_cast,
                           extra_meta={"intrinsics": intr.to_dict()})


def _check_unit_interval(obj, keys) -> None:
    for key in keys:
        v = getattr(obj, key)
        if not 0 <= v <= 1:
            raise ConfigError(f"{type(obj).__name__}: {key} must be in [0, 1], got {v!r}")


def _check_grazing(obj) -> None:
    if not 0 <= obj.grazing_start_deg < obj.grazing_end_deg <= 90:
        raise ConfigError(f"{type(obj).__name__}: need 0 <= grazing_start_deg < grazing_end_deg <= 90, got "
                          f"{obj.grazing_start_deg} and {obj.grazing_end_deg}")


def grazing_drop(cos_incidence: np.ndarray, start_deg: float, end_deg: float, strength: float,
                 rng: np.random.Generator) -> np.ndarray:
    """Returns lost to a grazing view: probability ``strength`` times a ramp from 0 at ``start_deg`` to 1 at
    ``end_deg`` of incidence (the angle between the ray and the surface normal); (N,) bool.

    With ``strength = 0`` (an ideal sensor) no random dropout happens, but surfaces beyond ``end_deg`` still give
    no return.
    """
    angle = np.degrees(np.arccos(np.clip(cos_incidence, 0.0, 1.0)))
    ramp = np.clip((angle - start_deg) / (end_deg - start_deg), 0.0, 1.0)
    drop = angle >= end_deg
    if strength > 0:
        drop |= rng.random(len(angle)) < strength * ramp
    return drop


def depth_edges(depth: np.ndarray, jump: float) -> np.ndarray:
    """Pixels next to a depth discontinuity, (H, W) bool.

    A pixel is on an edge when one of its 4 neighbours has a depth that differs by more than ``jump`` times its
    own, or sees nothing (``inf``) while it sees something.
    """
    z = np.asarray(depth, dtype=np.float64)
    edge = np.zeros(z.shape, dtype=bool)
    finite = np.isfinite(z)
    for axis in (0, 1):
        a = np.take(z, range(z.shape[axis] - 1), axis=axis)
        b = np.take(z, range(1, z.shape[axis]), axis=axis)
        fa = np.take(finite, range(z.shape[axis] - 1), axis=axis)
        fb = np.take(finite, range(1, z.shape[axis]), axis=axis)
        with np.errstate(invalid="ignore"):
            diff = np.abs(a - b)
            step = (fa & fb & (diff > jump * np.minimum(a, b))) | (fa != fb)
        sl_a = [slice(None)] * 2
        sl_b = [slice(None)] * 2
        sl_a[axis] = slice(0, -1)
        sl_b[axis] = slice(1, None)
        edge[tuple(sl_a)] |= step
        edge[tuple(sl_b)] |= step
    return edge & finite
