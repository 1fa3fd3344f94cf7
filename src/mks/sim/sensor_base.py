"""What the simulated sensors share: seeded noise, shading, ground truth and frame assembly.

Every simulated frame is in the ``"world"`` frame with ``T_frame_sensor = T_world_sensor``, carries the per-point
int32 ground-truth fields ``object`` and ``class`` (-1 where there is no return), and ``meta`` with:

- ``sensor``: the sensor kind (``"rgbd"``, ``"stereo"``, ``"laser"``, ``"camera"``, ``"tactile"``);
- ``scene``: the scene name; ``seed``: the noise seed;
- ``objects``: per object ``name``, ``class``, ``object_id``, ``class_id``, ``T_world_object`` (ground truth);
- ``classes``: class name -> id; ``settings``: the sensor's parameters;
- ``rays_cast``: how many rays the capture cast (fewer when aimed at a region of interest);
- sensor-specific entries (``intrinsics`` for cameras, ``line_spindle_angle`` for the laser, ...).
"""
from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import numpy as np

from mks.errors import ConfigError
from mks.frame import Frame
from mks.schema import STANDARD_FIELDS, FieldSchema, Schema
from mks.sim.scene import Scene
from mks.transform import check_transform

GT_SCHEMAS = (STANDARD_FIELDS["object"], STANDARD_FIELDS["class"])
XYZ_SCHEMAS = tuple(STANDARD_FIELDS[c] for c in "xyz")
RGB_SCHEMA = STANDARD_FIELDS["rgb"]


def as_rng(seed) -> np.random.Generator:
    """A generator from an int seed (or a generator, passed through)."""
    if isinstance(seed, np.random.Generator):
        return seed
    if seed is None or not isinstance(seed, (int, np.integer)) or isinstance(seed, bool) or seed < 0:
        raise ConfigError(f"seed must be a non-negative integer, got {seed!r}")
    return np.random.default_rng(int(seed))


def shaded_rgb(rgb: np.ndarray, cos_incidence: np.ndarray, *, ambient: float, noise: float,
               rng: np.random.Generator, background=(0, 0, 0)) -> np.ndarray:
    """Surface colours lit by a light at the sensor (Lambert + ambient), with Gaussian pixel noise, (N, 3) uint8.

    ``cos_incidence == 0`` marks pixels that see nothing; they get ``background``.
    """
    lit = rgb.astype(np.float64) * (ambient + (1.0 - ambient) * cos_incidence)[:, None]
    lit[cos_incidence <= 0] = background
    if noise > 0:
        lit += rng.normal(0.0, noise, lit.shape)
    return np.clip(np.round(lit), 0, 255).astype(np.uint8)


def check_params(obj, positive=(), nonneg=(), name: str = "") -> None:
    """Check dataclass settings, naming the field on error."""
    who = name or type(obj).__name__
    for key in positive:
        v = getattr(obj, key)
        if not (isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
                and np.isfinite(v) and v > 0):
            raise ConfigError(f"{who}: {key} must be a positive number, got {v!r}")
    for key in nonneg:
        v = getattr(obj, key)
        if not (isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)
                and np.isfinite(v) and v >= 0):
            raise ConfigError(f"{who}: {key} must be a number >= 0, got {v!r}")


class SimSensor:
    """Mixin of the simulated sensor settings dataclasses."""

    kind: str = ""
    #: settings that add noise or drop returns; :meth:`ideal` sets them to zero
    NOISE: tuple[str, ...] = ()

    def ideal(self):
        """The same sensor without noise or random dropouts (for ground truth and analytic tests)."""
        return dataclasses.replace(self, **{k: 0.0 for k in self.NOISE})

    def settings(self) -> dict:
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            out[f.name] = v.tolist() if isinstance(v, np.ndarray) else v
        return out


@dataclasses.dataclass(frozen=True)
class PinholeSensor(SimSensor):
    """Settings shared by the simulated cameras: a pinhole image (see :class:`~mks.sim.pinhole.PinholeIntrinsics`)."""

    width: int = 640
    height: int = 480
    fx: float = 525.0
    fy: float = 525.0
    cx: float | None = None
    cy: float | None = None

    def __post_init__(self):
        self.intrinsics  # validates the image settings

    @property
    def intrinsics(self):
        from mks.sim.pinhole import PinholeIntrinsics

        return PinholeIntrinsics(self.width, self.height, self.fx, self.fy, self.cx, self.cy)


def build_frame(fields: Mapping[str, np.ndarray], schemas, *, shape, T_world_sensor: np.ndarray, scene: Scene,
                sensor: SimSensor, seed, stamp: float, rays_cast: int, extra_meta: Mapping | None = None) -> Frame:
    """Assemble a simulated frame in the world frame, with ground truth in ``meta``."""
    meta = {
        "sensor": sensor.kind,
        "scene": scene.name,
        "seed": seed if isinstance(seed, (int, np.integer)) else None,
        "objects": scene.ground_truth(),
        "classes": dict(scene.classes),
        "settings": sensor.settings(),
        "rays_cast": int(rays_cast),
    }
    meta.update(extra_meta or {})
    return Frame(dict(fields), schema=[s for s in schemas if s.name in fields], shape=shape, frame_id="world",
                 stamp=stamp, T_frame_sensor=check_transform(T_world_sensor, "T_world_sensor"), meta=meta)


def output_schema(*schemas: FieldSchema) -> Schema:
    return Schema(schemas)


def cast_rays(scene: Scene, origins: np.ndarray, directions: np.ndarray, roi=None) -> tuple:
    """Cast world rays, only those through ``roi`` when given; returns (SceneHits for all rays, rays cast).

    Rays not cast, and hits outside the region of interest, come back as misses.
    """
    from mks.sim.pinhole import check_roi, in_box, rays_through_box
    from mks.sim.scene import SceneHits

    roi = check_roi(roi)
    d = np.asarray(directions, dtype=np.float64)
    n = len(d)
    o = np.asarray(origins, dtype=np.float64)
    if roi is None:
        return scene.cast(o, d), n
    mask = rays_through_box(o, d, roi)
    sub = scene.cast(o if o.shape == (3,) else o[mask], d[mask])
    keep = np.zeros(n, dtype=bool)
    keep[np.flatnonzero(mask)[sub.hit & in_box(sub.point, roi)]] = True
    idx = np.flatnonzero(mask)

    def full(arr, fill):
        out = np.full((n,) + arr.shape[1:], fill, dtype=arr.dtype)
        out[idx] = arr
        out[~keep] = fill
        return out

    hits = SceneHits(full(sub.t, np.inf), full(sub.face, -1), full(sub.object, -1), full(sub.cls, -1),
                     full(sub.point, np.nan), full(sub.normal, np.nan), full(sub.rgb, 0),
                     full(sub.cos_incidence, 0.0))
    return hits, int(mask.sum())


def pixel_rays(intrinsics, T_world_sensor: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(origin (3,), world directions (N, 3), optical-frame directions (N, 3)) of a camera's pixels."""
    T = check_transform(T_world_sensor, "T_world_sensor")
    rays = intrinsics.rays()
    return T[:3, 3].copy(), rotate(rays, T[:3, :3]), rays


def rotate(v: np.ndarray, R: np.ndarray) -> np.ndarray:
    """``v @ R.T`` for (N, 3) vectors; einsum, because BLAS matmul of a thin (N, 3) array is slow when threaded."""
    return np.einsum("ij,kj->ik", v, R)
