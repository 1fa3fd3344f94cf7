"""The Zenoh key expressions of a station's sensor: its frames, its liveliness token and its queryable."""
from __future__ import annotations

import re

from mks.errors import ConfigError

PREFIX = "mks"
# A key chunk may not hold Zenoh's wildcards or separators; keep names to the spec's own name rules.
_CHUNK = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.\-]*$")


def _check(name: str, what: str) -> str:
    if not isinstance(name, str) or not _CHUNK.match(name):
        raise ConfigError(f"{what} {name!r} is not a valid key chunk: use letters, digits, '_', '-' and '.'")
    return name


def frame_key(station: str, sensor: str) -> str:
    """``mks/<station>/<sensor>``: where the sensor's frames are published."""
    return f"{PREFIX}/{_check(station, 'station name')}/{_check(sensor, 'sensor name')}"


def alive_key(key: str) -> str:
    """``<key>/alive``: the liveliness token held while the sensor is operational."""
    return f"{key}/alive"


def acquire_key(key: str) -> str:
    """``<key>/acquire``: the queryable that answers acquisition requests with one frame."""
    return f"{key}/acquire"


def split_key(key: str) -> tuple[str, str]:
    """The (station, sensor) of a frame key ``mks/<station>/<sensor>``.

    Raises
    ------
    ConfigError
        If the key does not have that form.
    """
    parts = key.split("/") if isinstance(key, str) else []
    if len(parts) != 3 or parts[0] != PREFIX:
        raise ConfigError(f"key {key!r}: expected 'mks/<station>/<sensor>'")
    return _check(parts[1], "station name"), _check(parts[2], "sensor name")
