"""Physical sensors: a driver, its parameters, a pose on the robot, a rate, an operational state, an output vector.

A :class:`PhysicalSensor` is what a kernel builds from a spec's ``[physical.NAME]`` table: it holds the
:class:`~mks.sensors.driver.Driver` the registry built (:mod:`mks.sensors.registry`), stamps the frames it reads,
crops them to a request's region when the driver cannot aim, and holds them to the declared output vector.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np

from mks.errors import ConfigError, InputError
from mks.frame import Frame
from mks.schema import Schema
from mks.sensors.driver import FULL, Acquisition, Driver, DriverType, Request
from mks.sensors.cache import Cache
from mks.sensors.vector import conform
from mks.transform import check_transform, invert

__all__ = ["Acquisition", "Driver", "DriverType", "PhysicalSensor"]


# ---------------------------------------------------------------------------------------------- the sensor
@dataclasses.dataclass
class PhysicalSensor:
    """A physical sensor of the kernel.

    Parameters
    ----------
    name : str
        Unique sensor name; also the name of its coordinate frame unless ``frame_id`` is given.
    driver : Driver
        Where frames come from.
    T_base_sensor : ndarray, shape (4, 4)
        Pose of the sensor on the robot: ``p_base = T_base_sensor @ p_sensor``.
    rate : float
        Frames per second; frame k has the time stamp ``k / rate``.
    operational : bool
        A non-operational sensor delivers nothing, so its consumers switch to alternates.
    output : Schema, optional
        The characteristic output vector; every frame is held to it (see :func:`mks.sensors.vector.conform`).
    params : dict
        The driver parameters as given, for listings.
    driver_name : str
        The registered driver name, for listings.
    frame_id : str
        Name of the sensor's coordinate frame (default: ``name``).
    where : str
        Where the sensor was declared, for error messages.
    """

    name: str
    driver: Driver
    T_base_sensor: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(4))
    rate: float = 10.0
    operational: bool = True
    output: Schema | None = None
    params: dict = dataclasses.field(default_factory=dict)
    driver_name: str = ""
    frame_id: str = ""
    where: str = ""

    kind = "physical"

    def __post_init__(self):
        if not self.name:
            raise ConfigError("a sensor needs a name")
        self.T_base_sensor = check_transform(self.T_base_sensor, f"pose of sensor {self.name!r}")
        if not (isinstance(self.rate, (int, float)) and math.isfinite(self.rate) and self.rate > 0):
            raise ConfigError(f"{self.where or self.name}: rate must be a positive number of frames per second, "
                              f"got {self.rate!r}")
        self.frame_id = self.frame_id or self.name
        declare = getattr(self.driver, "declare_output", None)
        if declare is not None and self.output is not None:
            declare(self.output)  # a driver that can refuse frames coarser than the vector before decoding them

    @property
    def inputs(self) -> tuple[str, ...]:
        return ()

    def dependencies(self) -> set[str]:
        return set()

    def sample_index(self, t: float) -> int:
        """Index of the latest frame at time ``t`` (seconds)."""
        return max(0, int(math.floor(t * self.rate + 1e-9)))

    def read(self, index: int, request: Request = FULL, *,
             pose: Callable[[str], np.ndarray] | None = None,
             T_world_base: np.ndarray | None = None, cache: Cache | None = None) -> tuple[Frame, int]:
        """Acquire frame ``index``.

        Parameters
        ----------
        index : int
        request : Request
        pose : callable, optional
            ``pose(frame_id) -> T_base_frame``, to crop to the ROI when the driver cannot aim.
        T_world_base : ndarray, optional
            The robot's pose in the world, for simulated drivers.
        cache : Cache, optional
            The kernel's cache, handed to the driver.

        Returns
        -------
        frame : Frame
            In the sensor frame (``frame_id``), or in the driver's own frame for simulators; held to ``output``.
        acquired : int
            Points the driver acquired: the amount of data this frame cost.
        """
        stamp = index / self.rate
        acq = Acquisition(index, stamp, request, self.T_base_sensor,
                          np.eye(4) if T_world_base is None else T_world_base, cache)
        frame = self.driver.read(acq)
        if not isinstance(frame, Frame):
            raise InputError(f"driver of sensor {self.name!r} returned {type(frame).__name__}, not a Frame")
        acquired = int(self.driver.cost(frame))
        meta = {**frame.meta, "sensor": self.name}
        if self.driver.in_sensor_frame:
            frame = frame.with_meta(frame_id=self.frame_id, stamp=stamp, meta=meta)
        else:
            frame = frame.with_meta(stamp=stamp, meta=meta)
        if request.roi is not None and not self.driver.aims and frame.has_xyz:
            from mks.geometry.filters import crop_box_mask

            T_base_frame = np.eye(4) if pose is None else pose(frame.frame_id)
            frame = frame.select(crop_box_mask(frame.xyz, *request.roi, T_frame_box=invert(T_base_frame)))
        if self.output is not None:
            frame = conform(frame, self.output, where=f"sensor {self.name!r}")
        return frame, acquired

    def describe(self) -> str:
        state = "" if self.operational else " [non-operational]"
        return f"physical {self.name}: {self.driver.describe()}, {self.rate:g} Hz{state}"
