"""The ``bag`` driver: frame k is the k-th cloud, scan or depth image of one topic of a ROS 1 or ROS 2 bag.

Messages are read in order (PointCloud2, LaserScan or depth Image, as :mod:`mks.ros.bag` converts them). With
``frame`` they are transformed by the bag's TF into that frame at each message's stamp (then the spec's ``pose``
of the sensor is the pose of that frame on the robot, usually the identity). Each frame keeps the message's header
stamp in ``meta["stamp_ns"]`` (the kernel's own clock is the frame index over the sensor's rate).

A path starting ``data:`` names a file of the project's real data (``data:bags/turtlebot4``), looked up like the
tests do: ``$MKS_SHARED_DATA``, then ``../shared/data`` beside the source tree, then the cache of
``mks data fetch``.
"""
from __future__ import annotations

import dataclasses
import math
import os
import time
from pathlib import Path

from mks.errors import ConfigError, InputError
from mks.frame import Frame
from mks.sensors.driver import Acquisition, Driver, DriverType, EndOfStream

__all__ = ["BagSettings", "BagDriver", "DRIVER", "resolve_data_path"]

DATA_PREFIX = "data:"


@dataclasses.dataclass(frozen=True)
class BagSettings:
    """Settings of the ``bag`` driver.

    Parameters
    ----------
    path : str
        The bag (a ROS 1 ``.bag``, a ROS 2 bag folder, a ``.mcap``/``.db3``), relative to the spec, or
        ``data:RELATIVE`` for the project's real data.
    topic : str
        A PointCloud2, LaserScan or depth Image topic.
    frame : str
        TF frame to express the points in; empty: the message's own frame.
    rate : str or float
        ``"fast"`` (no waiting), ``"recorded"`` (wait so that messages come at their recorded pace) or a number of
        messages per second to wait for.
    start, end : float
        Window in seconds from the bag's first message (``end`` inclusive; inf: to the end).
    every : int
        Every n-th message of the topic only.
    loop : bool
        Start again after the last message; otherwise reading past it raises :class:`EndOfStream`.
    keep_invalid : bool
        LaserScan beams without a return stay as NaN (1 x N organized).
    """

    path: str
    topic: str
    frame: str = ""
    rate: str | float = "fast"
    start: float = 0.0
    end: float = math.inf
    every: int = 1
    loop: bool = False
    keep_invalid: bool = False

    def __post_init__(self):
        if isinstance(self.rate, str):
            if self.rate not in ("fast", "recorded"):
                raise ConfigError(f"bag rate must be 'fast', 'recorded' or a number of Hz, got {self.rate!r}")
        elif not (self.rate > 0 and math.isfinite(self.rate)):
            raise ConfigError(f"bag rate must be > 0 Hz, got {self.rate!r}")
        if int(self.every) < 1:
            raise ConfigError(f"bag every must be >= 1, got {self.every!r}")
        if not (self.start >= 0) or not (self.end >= self.start):
            raise ConfigError(f"bag window must have 0 <= start <= end, got start={self.start}, end={self.end}")
        if not self.topic:
            raise ConfigError("bag topic must be given")


def resolve_data_path(ref: str, base: Path) -> Path:
    """A bag path of a spec: relative to ``base``, or ``data:RELATIVE`` in the project's real data."""
    if not ref.startswith(DATA_PREFIX):
        from mks.paths import resolve_inside

        return resolve_inside(ref, base=base, key="path")
    rel = ref[len(DATA_PREFIX):].strip("/")
    roots = data_roots()
    for root in roots:
        if (root / rel).exists():
            return root / rel
    raise InputError(f"bag {ref}: the real data is not here (looked in {', '.join(str(r) for r in roots)}); set "
                     f"MKS_SHARED_DATA to the data folder or run `mks data fetch {rel}`")


def data_roots() -> list[Path]:
    """Where ``data:`` paths are looked up, first match wins."""
    roots = []
    env = os.environ.get("MKS_SHARED_DATA")
    if env:
        roots.append(Path(env))
    roots.append(Path(__file__).resolve().parents[4].parent / "shared" / "data")
    try:
        from mks.data.fetch import cache_dir

        roots.append(cache_dir())
    except Exception:  # noqa: BLE001 - pooch missing or no cache folder: one root fewer
        pass
    return roots


class BagDriver(Driver):
    """Frame k is the k-th selected message of the topic (see :class:`BagSettings`)."""

    def __init__(self, path: str | os.PathLike, settings: BagSettings, *, base_dir: str | os.PathLike | None = None):
        self.ref = str(path)
        self.base_dir = None if base_dir is None else Path(base_dir)
        self.path = Path(path) if base_dir is None else None
        self.settings = settings
        self._bag = None
        self._tf = None
        self._iter = None
        self._next = 0  # index of the frame the iterator yields next
        self._last: tuple[int, Frame] | None = None
        self._count: int | None = None
        self._wall0: float | None = None
        self._stamp0: int | None = None
        #: Header stamp (ns) of the last frame delivered.
        self.last_stamp_ns: int | None = None

    def _open(self):
        """Open the bag on first use (loading a spec reads no data, so a spec validates without it)."""
        if self._bag is None:
            from mks.ros.bag import open_bag

            if self.path is None:
                self.path = resolve_data_path(self.ref, self.base_dir)
            bag = open_bag(self.path)
            bag.open()
            try:
                bag.topic_type(self.settings.topic)
                self._tf = bag.tf() if self.settings.frame else None
            except BaseException:
                bag.close()
                raise
            self._bag = bag
        return self._bag

    def _frames(self):
        s, bag = self.settings, self._open()
        t0 = bag.start_ns
        end = None if math.isinf(s.end) else t0 + int(round(s.end * 1e9))
        return bag.frames(s.topic, target=s.frame or None, tf=self._tf, every=s.every,
                          start_ns=t0 + int(round(s.start * 1e9)), end_ns=end, keep_invalid=s.keep_invalid)

    def _restart(self) -> None:
        self._iter = self._frames()
        self._next = 0

    def read(self, acq: Acquisition) -> Frame:
        k = int(acq.index)
        if self._last is not None and self._last[0] == k:
            return self._last[1]
        if self.settings.loop and self._count is not None:
            k %= self._count
        if self._iter is None or k < self._next:
            self._restart()
        frame = None
        while self._next <= k:
            try:
                _, frame = next(self._iter)
            except StopIteration:
                if self._count is None:
                    self._count = self._next
                if not self.settings.loop or self._count == 0:
                    self._iter = None
                    raise EndOfStream(f"bag {self.path} topic {self.settings.topic}: no message {acq.index} "
                                      f"({self._next} in the window)") from None
                k %= self._count
                self._restart()
                continue
            self._next += 1
        self._pace(frame)
        self._last = (int(acq.index), frame)
        self.last_stamp_ns = int(frame.meta.get("stamp_ns", round(frame.stamp * 1e9)))
        return frame

    def _pace(self, frame: Frame) -> None:
        rate = self.settings.rate
        if rate == "fast":
            return
        now = time.monotonic()
        stamp = int(frame.meta.get("stamp_ns", round(frame.stamp * 1e9)))
        if self._wall0 is None:
            self._wall0, self._stamp0, self._n_paced = now, stamp, 0
            return
        self._n_paced += 1
        due = (self._wall0 + (stamp - self._stamp0) * 1e-9 if rate == "recorded"
               else self._wall0 + self._n_paced / float(rate))
        if due > now:
            time.sleep(min(due - now, 60.0))

    def describe(self) -> str:
        s = self.settings
        into = f" into {s.frame}" if s.frame else ""
        return f"bag {self.path or self.ref} topic {s.topic}{into}"

    def close(self) -> None:
        self._iter = None
        self._last = None
        if self._bag is not None:
            self._bag.close()
            self._bag = None


def _factory(s: BagSettings, base: Path) -> Driver:
    if s.path.startswith(DATA_PREFIX):
        return BagDriver(s.path, s, base_dir=base)
    return BagDriver(Path(base) / s.path, s)


DRIVER = DriverType("bag", _factory, BagSettings, "messages of a ROS 1 or ROS 2 bag topic (clouds, scans, depth)")
