"""A simulated colour camera: an image only, for 2-D features.

The frame is organized ``height x width`` (row-major pixels) with the fields ``rgb`` and the ground truth
``object`` and ``class`` of the surface each pixel sees, and no ``x y z``: a camera does not measure where a
pixel's feature is. Its intrinsics travel in ``meta["intrinsics"]`` (``width height fx fy cx cy K``), with the pose
in ``T_frame_sensor``, so that a logical sensor can lift 2-D features to 3-D by projection against range data
(the MKS paper's camera + laser integration). Pixel (u, v) is row ``v``, column ``u`` of ``frame.image("rgb")``.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from mks.errors import ConfigError
from mks.frame import Frame
from mks.schema import Schema
from mks.sim.rgbd import _check_unit_interval
from mks.sim.scene import Scene
from mks.sim.sensor_base import (GT_SCHEMAS, RGB_SCHEMA, PinholeSensor, as_rng, build_frame, cast_rays,
                                 check_params, pixel_rays, shaded_rgb)


@dataclasses.dataclass(frozen=True)
class Camera(PinholeSensor):
    """Settings of a simulated colour camera (a pinhole, lit from the camera, with pixel noise).

    ``background`` is the colour of pixels that see nothing; ``max_range`` limits what it sees (metres).
    """

    max_range: float = 100.0
    rgb_noise: float = 2.0
    ambient: float = 0.35
    background: tuple = (0, 0, 0)

    kind = "camera"
    NOISE = ("rgb_noise",)

    def __post_init__(self):
        super().__post_init__()
        check_params(self, positive=("max_range",), nonneg=("rgb_noise",))
        _check_unit_interval(self, ("ambient",))
        bg = tuple(int(v) for v in self.background)
        if len(bg) != 3 or not all(0 <= v <= 255 for v in bg):
            raise ConfigError(f"Camera: background must be 3 integers in 0..255, got {self.background!r}")
        object.__setattr__(self, "background", bg)

    def output_schema(self) -> Schema:
        return Schema((RGB_SCHEMA,) + GT_SCHEMAS)

    def capture(self, scene: Scene, T_world_sensor: np.ndarray, *, seed=0, stamp: float = 0.0,
                roi=None) -> Frame:
        """Take one image: an organized frame with ``rgb``, ``object`` and ``class`` (see the module docstring).

        ``T_world_sensor`` is the pose of the optical frame (z forward, x right, y down); ``roi`` (a world box)
        restricts the image to the pixels that see into it (others get the background colour and id -1).
        """
        rng = as_rng(seed)
        intr = self.intrinsics
        origin, dirs, _ = pixel_rays(intr, T_world_sensor)
        hits, n_cast = cast_rays(scene, origin, dirs, roi)
        seen = hits.hit & (hits.t <= self.max_range)
        cos = np.where(seen, np.maximum(hits.cos_incidence, 1e-6), 0.0)
        rgb = shaded_rgb(hits.rgb, cos, ambient=self.ambient, noise=self.rgb_noise, rng=rng,
                         background=self.background)
        fields = {"rgb": rgb, "object": np.where(seen, hits.object, -1).astype(np.int32),
                  "class": np.where(seen, hits.cls, -1).astype(np.int32)}
        return build_frame(fields, self.output_schema().values(), shape=intr.shape, T_world_sensor=T_world_sensor,
                           scene=scene, sensor=self, seed=seed, stamp=stamp, rays_cast=n_cast,
                           extra_meta={"intrinsics": intr.to_dict()})
