"""The ``scene2d`` driver: a top-down camera over a flat scene of 2-D shapes (:mod:`mks.sim.scene2d`).

The image frame is organized, with the field ``intensity``; ``meta`` carries ``pixel_size`` and ``origin``, so
that detectors can report scene coordinates. Frame k draws its own pixel noise.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from mks.errors import ConfigError
from mks.frame import Frame
from mks.sensors.driver import Acquisition, Driver, DriverType
from mks.sim.scene2d import INTENSITY, Shape2D, load_shapes, render, shapes_from_tables


@dataclasses.dataclass(frozen=True)
class Scene2DSettings:
    """Settings of the ``scene2d`` driver.

    Parameters
    ----------
    scene : str
        A 2-D scene file (``[[objects]]`` tables), relative to the spec; or give ``objects`` inline.
    objects : tuple of tables
        Inline shapes, as :class:`Shape2D` keys.
    width, height : int
        Image size, pixels.
    pixel_size : float
        Scene units per pixel.
    origin : (float, float)
        Scene coordinates of the image's top-left corner.
    noise : float
        Standard deviation of Gaussian pixel noise (intensity in [0, 1]); each frame draws new noise.
    seed : int
        Seed of the noise.
    """

    scene: str = ""
    objects: tuple[dict, ...] = ()
    width: int = 1024
    height: int = 1024
    pixel_size: float = 0.5
    origin: tuple[float, float] = (0.0, 0.0)
    noise: float = 0.02
    seed: int = 0

    def __post_init__(self):
        if self.width < 1 or self.height < 1:
            raise ValueError(f"image size must be positive, got {self.width} x {self.height}")
        if not self.pixel_size > 0:
            raise ValueError(f"pixel_size must be > 0, got {self.pixel_size}")
        if self.noise < 0:
            raise ValueError(f"noise must be >= 0, got {self.noise}")


class Scene2DCamera(Driver):
    """Renders a :class:`Shape2D` scene; frame k has its own noise (seeded by ``seed`` and k)."""

    def __init__(self, shapes: Sequence[Shape2D], settings: Scene2DSettings):
        self.shapes = list(shapes)
        self.settings = settings

    def read(self, acq: Acquisition) -> Frame:
        s = self.settings
        img = render(self.shapes, width=s.width, height=s.height, pixel_size=s.pixel_size, origin=s.origin,
                     noise=s.noise, rng=np.random.default_rng((s.seed, acq.index)))
        return Frame({"intensity": img.reshape(-1)}, schema=[INTENSITY], shape=img.shape,
                     meta={"pixel_size": s.pixel_size, "origin": tuple(s.origin)})

    def describe(self) -> str:
        s = self.settings
        return f"2-D scene camera, {len(self.shapes)} objects, {s.width}x{s.height} px"


def _factory(s: Scene2DSettings, base: Path) -> Driver:
    if bool(s.scene) == bool(s.objects):
        raise ConfigError("give exactly one of 'scene' (a file) and 'objects' (inline tables)")
    from mks.paths import resolve_inside

    shapes = (load_shapes(resolve_inside(s.scene, base=base, key="scene")) if s.scene
              else shapes_from_tables(s.objects, where="objects"))
    return Scene2DCamera(shapes, s)


DRIVER = DriverType("scene2d", _factory, Scene2DSettings, "top-down camera over a flat 2-D scene")
