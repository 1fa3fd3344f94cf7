"""Small data files bundled with mks (a synthetic organized tabletop frame for examples and the README).

``sample_path()`` gives the path of the bundled ``tabletop.pcd``; :mod:`mks.data.make_sample` regenerates it.
"""
from __future__ import annotations

from pathlib import Path

SAMPLE = "tabletop.pcd"


def sample_path(name: str = SAMPLE) -> Path:
    """Path of a bundled data file."""
    path = Path(__file__).with_name(name)
    if not path.is_file():
        from mks.errors import InputError

        raise InputError(f"bundled data file {name!r} not found in {path.parent}")
    return path
