"""A simulated top-down camera over a flat scene of 2-D shapes: the MKS paper's scene 1 (its Fig. 10).

The paper's first examples run two logical sensors, a "circle detector" and a "corners holes detector", on a
camera image of flat parts lying on a table. This driver renders such an image: discs and regular polygons with
circular holes, seen by an orthographic camera looking straight down, with Gaussian pixel noise. Positions and
sizes are in scene units (the paper's image coordinates); the camera samples them at ``pixel_size`` scene units
per pixel. The image frame is organized, with the field ``intensity``; ``meta`` carries ``pixel_size`` and
``origin``, so that detectors can report scene coordinates.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from mks.errors import ConfigError, FormatError
from mks.frame import Frame
from mks.schema import FieldSchema
from mks.sensors.physical import Acquisition, Driver, DriverType, register_driver

SHAPE_KINDS = ("disc", "polygon")
INTENSITY = FieldSchema("intensity", "float32", valid_min=0.0, valid_max=1.0)


@dataclasses.dataclass(frozen=True)
class Shape2D:
    """A flat part: a disc or a regular polygon, with optional circular holes.

    Parameters
    ----------
    kind : {"disc", "polygon"}
    x, y : float
        Centre, scene units (x to the right, y down, as image coordinates).
    size : float
        Disc radius, or polygon circumradius, scene units.
    corners : int
        Polygon corners (>= 3); 0 for a disc.
    rotation_deg : float
        Polygon rotation about its centre.
    holes : tuple of (dx, dy, radius)
        Circular holes, relative to the centre, scene units.
    name : str
    """

    kind: str
    x: float
    y: float
    size: float
    corners: int = 0
    rotation_deg: float = 0.0
    holes: tuple[tuple[float, float, float], ...] = ()
    name: str = ""

    def __post_init__(self):
        if self.kind not in SHAPE_KINDS:
            raise ConfigError(f"shape {self.name!r}: kind must be one of {SHAPE_KINDS}, got {self.kind!r}")
        if not (self.size > 0 and math.isfinite(self.size)):
            raise ConfigError(f"shape {self.name!r}: size must be > 0, got {self.size!r}")
        if self.kind == "polygon" and self.corners < 3:
            raise ConfigError(f"shape {self.name!r}: a polygon needs corners >= 3, got {self.corners!r}")
        holes = tuple(tuple(float(v) for v in h) for h in self.holes)
        for h in holes:
            if len(h) != 3 or h[2] <= 0:
                raise ConfigError(f"shape {self.name!r}: each hole is [dx, dy, radius > 0], got {list(h)}")
        object.__setattr__(self, "holes", holes)

    def contains(self, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
        """Which of the points (X, Y) (arrays of one shape, scene units) lie in the part, holes excluded."""
        dx, dy = X - self.x, Y - self.y
        if self.kind == "disc":
            inside = dx * dx + dy * dy <= self.size ** 2
        else:
            k = self.corners
            apothem = self.size * math.cos(math.pi / k)
            inside = np.ones(X.shape, dtype=bool)
            for i in range(k):  # a convex polygon is the intersection of its edges' half-planes
                a = math.radians(self.rotation_deg) + 2 * math.pi * (i + 0.5) / k
                inside &= dx * math.cos(a) + dy * math.sin(a) <= apothem
        for hx, hy, hr in self.holes:
            inside &= (dx - hx) ** 2 + (dy - hy) ** 2 > hr * hr
        return inside


def shapes_from_tables(items: Sequence[Mapping], *, where: str) -> list[Shape2D]:
    """Shapes from TOML tables (``[[objects]]`` entries), with errors naming ``where`` and the entry."""
    fields = {f.name for f in dataclasses.fields(Shape2D)}
    out = []
    for k, item in enumerate(items):
        if not isinstance(item, Mapping):
            raise ConfigError(f"{where}[{k}]: expected a table, got {item!r}")
        unknown = set(item) - fields
        if unknown:
            raise ConfigError(f"{where}[{k}]: unknown key(s) {sorted(unknown)}; keys are {sorted(fields)}")
        try:
            out.append(Shape2D(**{"name": str(k + 1), **item}))
        except TypeError as exc:
            raise ConfigError(f"{where}[{k}]: {exc}") from exc
        except ConfigError as exc:
            raise ConfigError(f"{where}[{k}]: {exc}") from exc
    return out


def load_shapes(path: str | Path) -> list[Shape2D]:
    """Read a 2-D scene file: a TOML file of ``[[objects]]`` tables."""
    from mks.io.toml import read_toml

    path = Path(path)
    doc = read_toml(path)
    if "objects" not in doc:
        raise FormatError(path, "a 2-D scene needs [[objects]] tables")
    return shapes_from_tables(doc["objects"], where=f"{path}: objects")


def render(shapes: Sequence[Shape2D], *, width: int, height: int, pixel_size: float,
           origin: tuple[float, float] = (0.0, 0.0), background: float = 0.1, foreground: float = 0.9,
           noise: float = 0.0, rng: np.random.Generator | None = None) -> np.ndarray:
    """Render shapes into an image of shape (height, width), float32 in [0, 1], sampling each pixel's centre."""
    img = np.full((height, width), background, dtype=np.float32)
    for s in shapes:
        reach = s.size + 1.0
        c0 = max(0, int((s.x - reach - origin[0]) / pixel_size))
        c1 = min(width, int(math.ceil((s.x + reach - origin[0]) / pixel_size)) + 1)
        r0 = max(0, int((s.y - reach - origin[1]) / pixel_size))
        r1 = min(height, int(math.ceil((s.y + reach - origin[1]) / pixel_size)) + 1)
        if c0 >= c1 or r0 >= r1:
            continue
        X = origin[0] + (np.arange(c0, c1) + 0.5) * pixel_size
        Y = origin[1] + (np.arange(r0, r1) + 0.5) * pixel_size
        XX, YY = np.meshgrid(X, Y)
        img[r0:r1, c0:c1][s.contains(XX, YY)] = foreground
    if noise > 0:
        rng = np.random.default_rng(0) if rng is None else rng
        img += rng.normal(0.0, noise, img.shape).astype(np.float32)
    return np.clip(img, 0.0, 1.0)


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
    shapes = load_shapes(base / s.scene) if s.scene else shapes_from_tables(s.objects, where="objects")
    return Scene2DCamera(shapes, s)


register_driver(DriverType("scene2d", _factory, Scene2DSettings, "top-down camera over a flat 2-D scene"))
