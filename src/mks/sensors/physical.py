"""Physical sensors: a driver, its parameters, a pose on the robot, a rate, an operational state, an output vector.

A driver is the "individual sensor of some known class" of the MKS paper: it turns a frame index and a
:class:`~mks.sensors.programs.Request` into a :class:`~mks.frame.Frame`. Built-in drivers read a file (``file``),
a file sequence (``sequence``), a simulated sensor of :mod:`mks.sim` (``sim``) or a rendered 2-D scene
(``scene2d``); installed packages add drivers through the entry-point group ``mks.drivers``.
"""
from __future__ import annotations

import dataclasses
import glob
import math
import os
import typing
from collections.abc import Callable, Mapping
from pathlib import Path

import numpy as np

from mks.errors import ConfigError, InputError
from mks.frame import Frame
from mks.schema import Schema
from mks.sensors.programs import FULL, Request, build_settings, load_plugins, lookup
from mks.sensors.vector import conform
from mks.transform import check_transform, invert, transform_points

DRIVER_ENTRY_POINT_GROUP = "mks.drivers"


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
    """

    index: int
    stamp: float = 0.0
    request: Request = FULL
    T_base_sensor: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(4))
    T_world_base: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(4))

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
        raise NotImplementedError

    def cost(self, frame: Frame) -> int:
        """How many points (rows, rays) acquiring ``frame`` took."""
        return frame.n

    def describe(self) -> str:
        return type(self).__name__


@dataclasses.dataclass(frozen=True)
class DriverType:
    """A registered driver class: ``factory(settings, base_dir) -> Driver`` and its settings dataclass."""

    name: str
    factory: Callable[[typing.Any, Path], Driver]
    settings: typing.Any
    description: str = ""

    @property
    def settings_type(self) -> type:
        st = self.settings
        return st if dataclasses.is_dataclass(st) else st()


_DRIVERS: dict[str, DriverType] = {}
_DRIVERS_LOADED = {"entry_points": False, "builtins": False}


def register_driver(dtype: DriverType, *, replace: bool = False) -> DriverType:
    if dtype.name in _DRIVERS and not replace and _DRIVERS[dtype.name] is not dtype:
        raise ConfigError(f"a driver named {dtype.name!r} is already registered; pass replace=True")
    _DRIVERS[dtype.name] = dtype
    return dtype


def _ensure_drivers() -> None:
    if not _DRIVERS_LOADED["builtins"]:
        _DRIVERS_LOADED["builtins"] = True
        import mks.sensors.scene2d  # noqa: F401  (registers the 2-D scene camera)
        import mks.sensors.simulated  # noqa: F401  (registers the mks.sim drivers)
    if not _DRIVERS_LOADED["entry_points"]:
        _DRIVERS_LOADED["entry_points"] = True
        load_plugins(DRIVER_ENTRY_POINT_GROUP,
                     lambda name, obj: register_driver(obj, replace=True) if isinstance(obj, DriverType) else None)


def get_driver(name: str) -> DriverType:
    _ensure_drivers()
    return lookup(_DRIVERS, name, "driver")


def drivers() -> dict[str, DriverType]:
    _ensure_drivers()
    return dict(sorted(_DRIVERS.items()))


def make_driver(name: str, params: Mapping | None, *, base_dir: str | os.PathLike = ".", where: str = "") -> Driver:
    """Build a driver from its registered name and a ``params`` table (paths relative to ``base_dir``)."""
    dtype = get_driver(name)
    settings = build_settings(dtype.settings_type, params or {}, where=where or f"driver {name!r}")
    where = where or f"driver {name!r}"
    try:
        return dtype.factory(settings, Path(base_dir))
    except (ConfigError, InputError, ValueError) as exc:
        msg = str(exc)
        raise ConfigError(msg if msg.startswith(where) else f"{where}: {msg}") from exc


# --------------------------------------------------------------------------------------------- file drivers
def _read_file(path: Path) -> Frame:
    from mks.io import read  # lower layer; imported here so the kernel loads before I/O is needed

    return read(path)


@dataclasses.dataclass(frozen=True)
class FileSettings:
    """Settings of the ``file`` driver: one file, read again whenever it changes on disk."""

    path: str


class FileDriver(Driver):
    """Every frame is the content of one file (a static scene, or a file another process rewrites)."""

    def __init__(self, path: str | os.PathLike, *, reader: Callable[[Path], Frame] = _read_file):
        self.path = Path(path)
        self._reader = reader
        self._cached: tuple[float, Frame] | None = None

    def read(self, acq: Acquisition) -> Frame:
        mtime = os.stat(self.path).st_mtime_ns  # raises FileNotFoundError when the file went away
        if self._cached is None or self._cached[0] != mtime:
            self._cached = (mtime, self._reader(self.path))
        return self._cached[1]

    def describe(self) -> str:
        return f"file {self.path}"


@dataclasses.dataclass(frozen=True)
class SequenceSettings:
    """Settings of the ``sequence`` driver: frame k is the k-th file of a list or of a sorted glob pattern."""

    paths: tuple[str, ...] = ()
    pattern: str = ""
    loop: bool = False


class SequenceDriver(Driver):
    """Frame k is file k of the sequence; past the end it loops or fails."""

    def __init__(self, paths, *, loop: bool = False, reader: Callable[[Path], Frame] = _read_file):
        self.paths = [Path(p) for p in paths]
        if not self.paths:
            raise ConfigError("a file sequence needs at least one file")
        self.loop = bool(loop)
        self._reader = reader

    def read(self, acq: Acquisition) -> Frame:
        if acq.index >= len(self.paths) and not self.loop:
            raise InputError(f"file sequence ended: frame {acq.index} asked of {len(self.paths)} files")
        return self._reader(self.paths[acq.index % len(self.paths)])

    def describe(self) -> str:
        return f"sequence of {len(self.paths)} files from {self.paths[0].parent}"


def _file_factory(s: FileSettings, base: Path) -> Driver:
    return FileDriver(base / s.path)


def _sequence_factory(s: SequenceSettings, base: Path) -> Driver:
    if bool(s.paths) == bool(s.pattern):
        raise ConfigError("give exactly one of 'paths' and 'pattern'")
    paths = [base / p for p in s.paths] if s.paths else sorted(Path(p) for p in glob.glob(str(base / s.pattern)))
    if not paths:
        raise ConfigError(f"pattern {s.pattern!r} matches no file in {base}")
    return SequenceDriver(paths, loop=s.loop)


register_driver(DriverType("file", _file_factory, FileSettings, "one point-cloud or table file (mks.io.read)"))
register_driver(DriverType("sequence", _sequence_factory, SequenceSettings, "a sequence of files, one per frame"))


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
             T_world_base: np.ndarray | None = None) -> tuple[Frame, int]:
        """Acquire frame ``index``.

        Parameters
        ----------
        index : int
        request : Request
        pose : callable, optional
            ``pose(frame_id) -> T_base_frame``, to crop to the ROI when the driver cannot aim.
        T_world_base : ndarray, optional
            The robot's pose in the world, for simulated drivers.

        Returns
        -------
        frame : Frame
            In the sensor frame (``frame_id``), or in the driver's own frame for simulators; held to ``output``.
        acquired : int
            Points the driver acquired: the amount of data this frame cost.
        """
        stamp = index / self.rate
        acq = Acquisition(index, stamp, request, self.T_base_sensor,
                          np.eye(4) if T_world_base is None else T_world_base)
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
