"""Data for mks: a bundled synthetic tabletop frame, and the registry of real data ``mks data fetch`` gets.

``sample_path()`` gives the path of the bundled ``tabletop.pcd``; :mod:`mks.data.make_sample` regenerates it.
:mod:`mks.data.registry` lists the real data files and :mod:`mks.data.fetch` fetches them into the user cache.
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
