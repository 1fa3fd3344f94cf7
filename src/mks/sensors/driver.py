"""What a driver is asked and what a driver is: the contract between the kernel and every source of frames.

A driver is the "individual sensor of some known class" of the MKS paper. The kernel hands it an
:class:`Acquisition` (frame index, time, :class:`Request`, poses) and it returns a :class:`~mks.frame.Frame`.
A :class:`DriverType` is what a package registers under the entry-point group ``mks.drivers``: a name, a
settings dataclass (the spec's ``params`` table) and a factory ``factory(settings, base_dir) -> Driver``.

Lifecycle: a kernel builds its drivers when it loads a spec and calls :meth:`Driver.close` when it closes, so
drivers that hold files, bags or network sessions release them. Before each acquisition the kernel asks
:meth:`Driver.health`; a driver with a liveness of its own (a remote station) reports there when its source goes
away and when it comes back, and the kernel switches consumers to alternates and back.
"""
from __future__ import annotations

import dataclasses
import typing
from collections.abc import Callable
from pathlib import Path

import numpy as np

from mks.errors import ConfigError, MksError
from mks.frame import Frame
from mks.sensors.cache import Cache
from mks.transform import transform_points

__all__ = ["Acquisition", "Driver", "DriverType", "EndOfStream", "FULL", "Request"]


class EndOfStream(MksError):
    """A finite source (a bag or file sequence without ``loop``) has no frame left.

    Raised by :meth:`Driver.read`; the kernel does not count it as a sensor failure and passes it to the caller.
    """


@dataclasses.dataclass(frozen=True)
class Request:
    """What a consumer asks of an acquisition: the active-acquisition controls of a task.

    Parameters
    ----------
    roi : (ndarray, ndarray), optional
        Axis-aligned box ``(lo, hi)``, each shape (3,), metres, in the kernel's base frame. Drivers that can aim
        acquire only there; others crop after reading.
    resolution : float
        Sampling density relative to the sensor's own (2 = twice as fine along each axis), for drivers that can
        change it.
    fields : tuple of str
        Features the consumer still needs; empty means all.
    """

    roi: tuple[np.ndarray, np.ndarray] | None = None
    resolution: float = 1.0
    fields: tuple[str, ...] = ()

    def __post_init__(self):
        if self.roi is not None:
            lo, hi = (np.asarray(v, dtype=np.float64).reshape(3) for v in self.roi)
            if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo <= hi)):
                raise ConfigError(f"request roi must be a finite box with lo <= hi, got {lo} {hi}")
            lo.setflags(write=False)
            hi.setflags(write=False)
            object.__setattr__(self, "roi", (lo, hi))
        if not (self.resolution > 0 and np.isfinite(self.resolution)):
            raise ConfigError(f"request resolution must be > 0, got {self.resolution}")
        object.__setattr__(self, "fields", tuple(self.fields))

    @property
    def key(self) -> tuple:
        """A hashable identity, for the kernel's cache."""
        roi = None if self.roi is None else (tuple(self.roi[0].tolist()), tuple(self.roi[1].tolist()))
        return (roi, float(self.resolution), self.fields)

    @property
    def is_default(self) -> bool:
        return self.roi is None and self.resolution == 1.0 and not self.fields


#: The request for everything a sensor sees, at its own resolution.
FULL = Request()


@dataclasses.dataclass(frozen=True)
class Acquisition:
    """What a driver is asked for: one frame, its time, the request, and where the sensor is.

    Attributes
    ----------
    index : int
        Frame number (``floor(time * rate)``).
    stamp : float
        Frame time, seconds.
    request : Request
        Region of interest (base frame), resolution, fields.
    T_base_sensor : ndarray, shape (4, 4)
        The sensor's pose on the robot.
    T_world_base : ndarray, shape (4, 4)
        The robot's pose in the world (identity unless the spec gives ``robot_pose``).
    cache : Cache, optional
        The kernel's cache, for drivers that share what they build (a simulated scene) between sensors; None
        outside a kernel.
    """

    index: int
    stamp: float = 0.0
    request: Request = FULL
    T_base_sensor: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(4))
    T_world_base: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(4))
    cache: Cache | None = None

    @property
    def T_world_sensor(self) -> np.ndarray:
        return self.T_world_base @ self.T_base_sensor

    def roi_in(self, T_target_base: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
        """The request's ROI as an axis-aligned box in another frame (the box around its 8 moved corners)."""
        if self.request.roi is None:
            return None
        lo, hi = self.request.roi
        corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        moved = transform_points(np.asarray(T_target_base, dtype=np.float64), corners)
        return moved.min(axis=0), moved.max(axis=0)


class Driver:
    """Base class of drivers: :meth:`read` turns an :class:`Acquisition` into a :class:`Frame`.

    Drivers are context managers: ``with driver:`` closes it on exit.

    Attributes
    ----------
    aims : bool
        True when the driver honours ``request.roi`` while acquiring (it acquires less); otherwise the sensor
        crops after reading and the whole frame counts as acquired.
    in_sensor_frame : bool
        True when frames come in sensor coordinates (files); False when they come in a named frame of their own
        (a simulator's ``world``), which the kernel's transform table must know.
    """

    aims: bool = False
    in_sensor_frame: bool = True

    def read(self, acq: Acquisition) -> Frame:  # pragma: no cover - interface
        """The frame of ``acq``.

        Raises
        ------
        EndOfStream
            When a finite source has no frame ``acq.index``.
        MksError
            When the source cannot deliver (the kernel marks the sensor failed for this frame).
        """
        raise NotImplementedError

    def cost(self, frame: Frame) -> int:
        """How many points (rows, rays) acquiring ``frame`` took."""
        return frame.n

    def describe(self) -> str:
        return type(self).__name__

    def health(self) -> tuple[bool, str] | None:
        """The source's liveness: None when the driver has none of its own (the default); ``(False, reason)``
        when the source is gone (a remote station died); ``(True, reason)`` when it is there."""
        return None

    def close(self) -> None:
        """Release what the driver holds (files, bags, sessions). Idempotent; the default holds nothing."""

    def __enter__(self) -> "Driver":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@dataclasses.dataclass(frozen=True)
class DriverType:
    """A registered driver class: ``factory(settings, base_dir) -> Driver`` and its settings dataclass.

    Parameters
    ----------
    name : str
        The name a spec's ``driver`` key uses.
    factory : callable
        ``factory(settings, base_dir: Path) -> Driver``; relative paths resolve against ``base_dir``.
    settings : dataclass type, or callable returning one
        The ``params`` table's fields; a callable defers importing the module that defines them.
    description : str
        One line for ``mks sensors`` listings.
    """

    name: str
    factory: Callable[[typing.Any, Path], Driver]
    settings: typing.Any
    description: str = ""

    @property
    def settings_type(self) -> type:
        st = self.settings
        return st if dataclasses.is_dataclass(st) else st()
