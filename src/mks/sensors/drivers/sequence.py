"""The ``sequence`` driver: frame k is the k-th file of a list or of a sorted glob pattern."""
from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path

from mks.errors import ConfigError
from mks.frame import Frame
from mks.sensors.driver import Acquisition, Driver, DriverType, EndOfStream
from mks.sensors.drivers.file import read_frame_file


@dataclasses.dataclass(frozen=True)
class SequenceSettings:
    """Settings of the ``sequence`` driver.

    Parameters
    ----------
    paths : tuple of str
        The files in order, relative to the spec.
    pattern : str
        A glob pattern instead (relative to the spec); its matches are sorted by name.
    loop : bool
        Start again after the last file; otherwise reading past it raises :class:`EndOfStream`.
    """

    paths: tuple[str, ...] = ()
    pattern: str = ""
    loop: bool = False


class SequenceDriver(Driver):
    """Frame k is file k of the sequence; past the end it loops or raises :class:`EndOfStream`."""

    def __init__(self, paths, *, loop: bool = False, reader: Callable[[Path], Frame] = read_frame_file):
        self.paths = [Path(p) for p in paths]
        if not self.paths:
            raise ConfigError("a file sequence needs at least one file")
        self.loop = bool(loop)
        self._reader = reader

    def read(self, acq: Acquisition) -> Frame:
        if acq.index >= len(self.paths) and not self.loop:
            raise EndOfStream(f"file sequence ended: frame {acq.index} asked of {len(self.paths)} files")
        return self._reader(self.paths[acq.index % len(self.paths)])

    def describe(self) -> str:
        return f"sequence of {len(self.paths)} files from {self.paths[0].parent}"


def _factory(s: SequenceSettings, base: Path) -> Driver:
    if bool(s.paths) == bool(s.pattern):
        raise ConfigError("give exactly one of 'paths' and 'pattern'")
    from mks.paths import glob_inside, resolve_inside

    paths = ([resolve_inside(p, base=base, key="paths") for p in s.paths] if s.paths
             else glob_inside(s.pattern, base=base, key="pattern"))
    if not paths:
        raise ConfigError(f"pattern {s.pattern!r} matches no file in {base}")
    return SequenceDriver(paths, loop=s.loop)


DRIVER = DriverType("sequence", _factory, SequenceSettings, "a sequence of files, one per frame")
