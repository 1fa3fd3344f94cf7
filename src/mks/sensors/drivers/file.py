"""The ``file`` driver: every frame is the content of one point-cloud or table file (``mks.io.read``)."""
from __future__ import annotations

import dataclasses
import os
from collections.abc import Callable
from pathlib import Path

from mks.frame import Frame
from mks.sensors.driver import Acquisition, Driver, DriverType


def read_frame_file(path: Path) -> Frame:
    """Read a file with :func:`mks.io.read` (imported on first use: the kernel loads before any reader)."""
    from mks.io import read

    return read(path)


@dataclasses.dataclass(frozen=True)
class FileSettings:
    """Settings of the ``file`` driver: one file (relative to the spec), read again whenever it changes."""

    path: str


class FileDriver(Driver):
    """Every frame is the content of one file (a static scene, or a file another process rewrites).

    Parameters
    ----------
    path : path
    reader : callable
        ``reader(path) -> Frame``.
    """

    def __init__(self, path: str | os.PathLike, *, reader: Callable[[Path], Frame] = read_frame_file):
        self.path = Path(path)
        self._reader = reader
        self._cached: tuple[int, Frame] | None = None

    def read(self, acq: Acquisition) -> Frame:
        mtime = os.stat(self.path).st_mtime_ns  # raises FileNotFoundError when the file went away
        if self._cached is None or self._cached[0] != mtime:
            self._cached = (mtime, self._reader(self.path))
        return self._cached[1]

    def close(self) -> None:
        self._cached = None

    def describe(self) -> str:
        return f"file {self.path}"


def _factory(s: FileSettings, base: Path) -> Driver:
    from mks.paths import resolve_inside

    return FileDriver(resolve_inside(s.path, base=base, key="path"))


DRIVER = DriverType("file", _factory, FileSettings, "one point-cloud or table file (mks.io.read)")
