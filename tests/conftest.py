"""Shared fixtures and the real test data.

Real data comes from, in order: the small files kept in the repository (``tests/data/``), the shared data
folder (``$MKS_SHARED_DATA``, else ``../shared/data`` beside the project root) and the cache that
``mks data fetch`` fills (``$MKS_DATA_DIR`` or the user cache). Both folders use the same layout, so a test names a
file as ``shared_data / "pcl" / "milk.pcd"`` and gets the first copy found. A test whose file is nowhere is
skipped, and the run ends with one line saying how many were left out and how to get the data.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

ROOT = Path(__file__).resolve().parents[1]
REPO_DATA = Path(__file__).resolve().parent / "data"
SHARED_DATA = Path(os.environ.get("MKS_SHARED_DATA", ROOT.parent / "shared" / "data"))
MISSING_REASON = "real test data not found"

settings.register_profile("ci", max_examples=60, deadline=None, derandomize=True)
settings.register_profile("dev", max_examples=100, deadline=None)
# The long fuzz run of docs/reliability.md: pytest tests/test_fuzz_*.py --hypothesis-profile=long
settings.register_profile("long", max_examples=10_000, deadline=None, derandomize=True)
settings.load_profile("ci" if os.environ.get("CI") else "dev")


def _fetch_cache() -> Path | None:
    env = os.environ.get("MKS_DATA_DIR")
    if env:
        return Path(env)
    try:
        import pooch
    except ImportError:
        return None
    return Path(pooch.os_cache("mks"))


def data_roots() -> list[Path]:
    """The folders searched for real data, first match wins."""
    roots = [REPO_DATA, SHARED_DATA]
    cache = _fetch_cache()
    if cache is not None:
        roots.append(cache)
    return roots


def find_data(relative: str | os.PathLike) -> Path | None:
    """The first copy of a data path (a file, or a folder when the shared folder has it), or None."""
    rel = Path(relative)
    if rel.parts and rel.suffix == "" and (SHARED_DATA / rel).is_dir():
        return SHARED_DATA / rel  # a whole folder: the shared one is complete, the repository's a subset
    for root in data_roots():
        if (root / rel).exists():
            return root / rel
    return None


class DataPath(os.PathLike):
    """A path inside the real data, resolved to the first copy found; a test using a missing one is skipped.

    Supports ``/`` to go deeper and, once resolved, every :class:`pathlib.Path` method and attribute.
    """

    def __init__(self, *parts: str):
        self._parts = tuple(str(p) for p in parts)

    def __truediv__(self, other) -> "DataPath":
        return DataPath(*self._parts, *Path(str(other)).parts)

    def resolve_data(self) -> Path:
        if not self._parts:  # the whole corpus (a test that globs it): only the complete shared folder will do
            if not SHARED_DATA.is_dir():
                pytest.skip(f"{MISSING_REASON}: the whole shared data folder {SHARED_DATA}")
            return SHARED_DATA
        found = find_data(Path(*self._parts))
        if found is None:
            pytest.skip(f"{MISSING_REASON}: {Path(*self._parts)}")
        return found

    def __fspath__(self) -> str:
        return str(self.resolve_data())

    def __str__(self) -> str:
        return str(self.resolve_data())

    def __repr__(self) -> str:
        return f"DataPath({'/'.join(self._parts)!r})"

    def __getattr__(self, name):
        return getattr(self.resolve_data(), name)

    def __eq__(self, other) -> bool:
        return Path(self) == Path(other)

    def __hash__(self) -> int:
        return hash(self._parts)


@pytest.fixture(scope="session")
def shared_data() -> DataPath:
    """The real test data (see the module docstring); a test whose file is nowhere is skipped."""
    return DataPath()


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(12345)


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    """One line on how many tests lacked real data, and how to get it."""
    skipped = terminalreporter.stats.get("skipped", [])
    missing = [r for r in skipped if MISSING_REASON in str(getattr(r, "longrepr", ""))]
    if missing:
        terminalreporter.write_line(
            f"{len(missing)} test(s) skipped: {MISSING_REASON} (looked in {', '.join(map(str, data_roots()))}); "
            "get it with `mks data fetch` (MKS_DATA_MIRROR=DIR for a local copy) or set MKS_SHARED_DATA=DIR",
            yellow=True, bold=True)
