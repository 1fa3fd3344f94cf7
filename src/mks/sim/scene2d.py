"""A flat scene of 2-D shapes seen by a top-down camera: the MKS paper's scene 1 (its Fig. 10).

The paper's first examples run two logical sensors, a "circle detector" and a "corners holes detector", on a
camera image of flat parts lying on a table. :func:`render` draws such an image: discs and regular polygons with
circular holes, seen by an orthographic camera looking straight down, with Gaussian pixel noise. Positions and
sizes are in scene units (the paper's image coordinates); the camera samples them at ``pixel_size`` scene units
per pixel. The kernel's ``scene2d`` driver (:mod:`mks.sensors.drivers.scene2d`) delivers the images as organized
frames with the field ``intensity``.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from mks.errors import ConfigError, FormatError
from mks.schema import FieldSchema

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
    from mks.io.limits import current_limits

    if int(width) * int(height) > current_limits().max_image_pixels:  # before 4 bytes a pixel are taken
        raise ConfigError(f"image of {width} x {height} pixels is larger than the limit "
                          f"{current_limits().max_image_pixels} (ReadLimits.max_image_pixels)")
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
