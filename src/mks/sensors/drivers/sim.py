"""The ``sim`` driver: a physical sensor backed by a simulated sensor of :mod:`mks.sim`.

The sensor sees a simulated scene from its pose on the robot (``T_world_sensor = T_world_base @ T_base_sensor``).
It aims: a request's region of interest goes to the simulator, which casts only the rays through it, so the
points acquired (``meta["rays_cast"]``) drop. Pinhole cameras also honour a request's resolution. Frames come in
the ``world`` frame with the sensor pose as ``T_frame_sensor`` and the ground-truth fields ``object`` and
``class``. Sensors of one kernel that look at one scene share it (and its ray-casting structures) through the
kernel's cache; :mod:`mks.sim` is imported only when a sim driver is built.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

from mks.errors import ConfigError, MksError
from mks.frame import Frame
from mks.sensors.cache import Cache
from mks.sensors.driver import Acquisition, Driver, DriverType


def scene_key(source: str, seed: int | None) -> tuple:
    """The cache key of a scene: its source and placement seed, and the file's modification time (an edited scene
    file is a different scene)."""
    path = Path(source)
    return (source, seed, path.stat().st_mtime_ns if path.is_file() else None)


def load_shared_scene(source: str, seed: int | None, cache: Cache | None):
    """The scene ``source`` placed with ``seed``, from ``cache`` when it holds it."""
    from mks.sim import load_scene

    if cache is None:
        return load_scene(source, seed=seed)
    return cache.get("scene", scene_key(source, seed), lambda: load_scene(source, seed=seed))


@dataclasses.dataclass(frozen=True)
class SimSettings:
    """Settings of the ``sim`` driver.

    Parameters
    ----------
    sensor : str
        ``rgbd``, ``stereo``, ``laser``, ``camera`` or ``tactile`` (:data:`mks.sim.SENSORS`).
    scene : str
        A bundled scene name (``mks simulate --list``) or a scene TOML file relative to the spec.
    settings : dict
        Parameters of the simulated sensor (the fields of its settings class, e.g. ``width``, ``range_noise``).
    seed : int
        Noise seed; frame k draws with ``seed + k``.
    scene_seed : int, optional
        Placement seed of the scene's random objects.
    """

    sensor: str
    scene: str
    settings: dict = dataclasses.field(default_factory=dict)
    seed: int = 0
    scene_seed: int | None = None


class SimDriver(Driver):
    """Captures frames of a simulated sensor; aims at the requested region of interest."""

    aims = True
    in_sensor_frame = False

    def __init__(self, sensor, scene_source: str, *, seed: int = 0, scene_seed: int | None = None):
        self.sensor = sensor
        self.scene_source = scene_source
        self.seed = seed
        self.scene_seed = scene_seed
        self._scene = None

    def scene(self, cache: Cache | None = None):
        """The scene this sensor sees (shared through the kernel's ``cache`` when given)."""
        if cache is not None:
            return load_shared_scene(self.scene_source, self.scene_seed, cache)
        if self._scene is None:
            self._scene = load_shared_scene(self.scene_source, self.scene_seed, None)
        return self._scene

    def read(self, acq: Acquisition) -> Frame:
        sensor = self.sensor
        if acq.request.resolution != 1.0 and hasattr(sensor, "intrinsics"):
            intr = sensor.intrinsics.scaled(acq.request.resolution).to_dict()
            names = {f.name for f in dataclasses.fields(sensor)}
            sensor = dataclasses.replace(sensor, **{k: v for k, v in intr.items() if k in names})
        roi = acq.roi_in(acq.T_world_base)  # the request's box is in the base frame; the simulator's in the world
        return sensor.capture(self.scene(acq.cache), acq.T_world_sensor, seed=self.seed + acq.index,
                              stamp=acq.stamp, roi=roi)

    def cost(self, frame: Frame) -> int:
        return int(frame.meta.get("rays_cast", frame.n))

    def close(self) -> None:
        self._scene = None

    def describe(self) -> str:
        return f"simulated {self.sensor.kind} in scene {Path(self.scene_source).stem}"


def _factory(s: SimSettings, base: Path) -> Driver:
    from mks.sim import SENSORS, list_examples

    if s.sensor not in SENSORS:
        raise ConfigError(f"sensor: unknown simulated sensor {s.sensor!r}; known: {sorted(SENSORS)}")
    try:
        sensor = SENSORS[s.sensor](**s.settings)
    except TypeError as exc:
        names = sorted(f.name for f in dataclasses.fields(SENSORS[s.sensor]))
        raise ConfigError(f"settings: {exc}; the {s.sensor} settings are {names}") from None
    except MksError as exc:
        raise ConfigError(f"settings: {exc}") from None
    if s.scene in list_examples():
        source = s.scene
    else:
        from mks.paths import resolve_inside

        path = resolve_inside(s.scene, base=base, key="scene")
        if not path.is_file():
            raise ConfigError(f"scene: {s.scene!r} is neither a bundled scene ({list_examples()}) nor a file "
                              f"(looked for {path})")
        source = str(path)
    return SimDriver(sensor, source, seed=s.seed, scene_seed=s.scene_seed)


DRIVER = DriverType("sim", _factory, SimSettings, "a simulated sensor of mks.sim (rgbd, stereo, laser, camera, "
                                                  "tactile)")
