"""A simulated dense stereo camera (Carnegie Robotics MultiSense S7 class, as in the Atlas MultiSense SL head).

Model (defaults: 1024x544 rectified left image, 80 degree horizontal field of view, 7 cm baseline, 128
disparities, as the S7 computes with semi-global matching on its FPGA):

- the left camera is the sensor's optical frame; the right one sits ``baseline`` metres along +x;
- a pixel has depth only where the surface is seen by both cameras (the left-right consistency check of SGM
  removes half-occluded pixels) and where its disparity ``d = fx * baseline / z`` lies in
  [``min_disparity``, ``max_disparity``] and inside the right image;
- the matcher's disparity error is Gaussian (``disparity_noise`` pixels) and its output is quantised to
  ``disparity_step`` pixels (1/16, sub-pixel SGM); depth is ``fx * baseline / d``, so the depth error grows as
  ``z**2 / (fx * baseline) * sigma_d``;
- matching fails at grazing angles as for the RGB-D camera (``grazing_start_deg`` .. ``grazing_end_deg``).

Texture is not simulated: real SGM also loses textureless surfaces, which this model keeps.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from mks.errors import ConfigError
from mks.frame import Frame
from mks.schema import Schema
from mks.sim.rgbd import _check_grazing, _check_unit_interval, grazing_drop
from mks.sim.scene import Scene
from mks.sim.sensor_base import (GT_SCHEMAS, RGB_SCHEMA, XYZ_SCHEMAS, PinholeSensor, as_rng, build_frame, cast_rays,
                                 check_params, pixel_rays, shaded_rgb)


@dataclasses.dataclass(frozen=True)
class StereoCamera(PinholeSensor):
    """Settings of a simulated stereo camera (the image is the rectified left one); :meth:`capture` takes a frame."""

    width: int = 1024
    height: int = 544
    fx: float = 610.0
    fy: float = 610.0
    baseline: float = 0.07
    min_disparity: float = 1.0
    max_disparity: float = 128.0
    disparity_noise: float = 0.15
    disparity_step: float = 1.0 / 16.0
    grazing_start_deg: float = 72.0
    grazing_end_deg: float = 86.0
    grazing_dropout: float = 1.0
    rgb_noise: float = 2.0
    ambient: float = 0.35

    kind = "stereo"
    NOISE = ("disparity_noise", "disparity_step", "grazing_dropout", "rgb_noise")

    def __post_init__(self):
        super().__post_init__()
        check_params(self, positive=("baseline", "min_disparity", "max_disparity"),
                     nonneg=("disparity_noise", "disparity_step", "rgb_noise", "grazing_dropout"))
        if self.min_disparity >= self.max_disparity:
            raise ConfigError(f"StereoCamera: min_disparity ({self.min_disparity}) must be below max_disparity "
                              f"({self.max_disparity})")
        _check_unit_interval(self, ("grazing_dropout", "ambient"))
        _check_grazing(self)

    @property
    def min_range(self) -> float:
        return self.fx * self.baseline / self.max_disparity

    @property
    def max_range(self) -> float:
        return self.fx * self.baseline / self.min_disparity

    def output_schema(self) -> Schema:
        return Schema(XYZ_SCHEMAS + (RGB_SCHEMA,) + GT_SCHEMAS)

    def depth_sigma(self, z: np.ndarray) -> np.ndarray:
        """First-order depth error at depth ``z``: ``z**2 / (fx * baseline) * disparity_noise`` (no quantisation)."""
        return np.asarray(z, dtype=np.float64) ** 2 / (self.fx * self.baseline) * self.disparity_noise

    def capture(self, scene: Scene, T_world_sensor: np.ndarray, *, seed=0, stamp: float = 0.0,
                roi=None) -> Frame:
        """Take one organized stereo frame; the arguments are those of :meth:`RGBDCamera.capture`, with
        ``T_world_sensor`` the left camera's optical frame.

        Returns an organized ``height x width`` frame: ``x y z`` (world, NaN = no match), ``rgb`` (left image),
        ``object``, ``class``; ``meta["intrinsics"]`` and ``meta["baseline"]``.
        """
        rng = as_rng(seed)
        intr = self.intrinsics
        origin, dirs, rays = pixel_rays(intr, T_world_sensor)
        hits, n_cast = cast_rays(scene, origin, dirs, roi)
        z_true = hits.t * rays[:, 2]
        fb = self.fx * self.baseline
        with np.errstate(divide="ignore", invalid="ignore"):
            disp = np.where(hits.hit, fb / z_true, 0.0)
        u_left = np.tile(np.arange(intr.width, dtype=np.float64), intr.height)
        valid = hits.hit & (disp >= self.min_disparity) & (disp <= self.max_disparity) & (u_left - disp >= 0)
        valid &= ~grazing_drop(hits.cos_incidence, self.grazing_start_deg, self.grazing_end_deg,
                               self.grazing_dropout, rng)
        if valid.any():
            T = np.asarray(T_world_sensor, dtype=np.float64)
            right = T[:3, 0] * self.baseline + T[:3, 3]
            idx = np.flatnonzero(valid)
            valid[idx[scene.raycaster().occluded(right, hits.point[idx])]] = False
        d = disp.copy()
        if self.disparity_noise > 0:
            d[valid] += rng.normal(0.0, self.disparity_noise, int(valid.sum()))
        if self.disparity_step > 0:
            d = np.round(d / self.disparity_step) * self.disparity_step
        valid &= (d >= self.min_disparity) & (d <= self.max_disparity)
        xyz = np.full((len(d), 3), np.nan)
        z = fb / d[valid]
        xyz[valid] = origin + dirs[valid] * (z / rays[valid, 2])[:, None]
        rgb = shaded_rgb(hits.rgb, hits.cos_incidence, ambient=self.ambient, noise=self.rgb_noise, rng=rng)
        fields = {"x": xyz[:, 0].astype(np.float32), "y": xyz[:, 1].astype(np.float32),
                  "z": xyz[:, 2].astype(np.float32), "rgb": rgb,
                  "object": np.where(valid, hits.object, -1).astype(np.int32),
                  "class": np.where(valid, hits.cls, -1).astype(np.int32)}
        return build_frame(fields, self.output_schema().values(), shape=intr.shape, T_world_sensor=T_world_sensor,
                           scene=scene, sensor=self, seed=seed, stamp=stamp, rays_cast=n_cast,
                           extra_meta={"intrinsics": intr.to_dict(), "baseline": self.baseline})
