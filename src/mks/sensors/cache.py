"""The kernel's caches of built things (simulated scenes, trained classifiers, PPF models), keyed on their inputs.

A :class:`Cache` belongs to one kernel and lives as long as it does; drivers reach it through
:attr:`~mks.sensors.driver.Acquisition.cache` and programs through :attr:`~mks.sensors.program_type.Context.cache`.
A key must hold every parameter that changes the built thing, so that a changed parameter builds anew instead of
returning a stale object. Each kind keeps its ``limit`` most recently used entries.
"""
from __future__ import annotations

import typing
from collections import Counter, OrderedDict
from collections.abc import Callable, Hashable

__all__ = ["Cache"]


class Cache:
    """Least-recently-used caches by kind.

    Parameters
    ----------
    limit : int
        Entries kept per kind.

    Attributes
    ----------
    builds : Counter
        How many times each kind was built (a cache miss), for tests and benchmarks.
    hits : Counter
        How many lookups each kind answered from the cache.
    """

    def __init__(self, *, limit: int = 4):
        if limit < 1:
            raise ValueError(f"limit must be >= 1, got {limit}")
        self.limit = int(limit)
        self._kinds: dict[str, OrderedDict] = {}
        self.builds: Counter[str] = Counter()
        self.hits: Counter[str] = Counter()

    def get(self, kind: str, key: Hashable, build: Callable[[], typing.Any]):
        """The ``kind`` object for ``key``, built by ``build()`` when absent.

        ``build`` errors propagate and store nothing.
        """
        table = self._kinds.setdefault(kind, OrderedDict())
        if key in table:
            table.move_to_end(key)
            self.hits[kind] += 1
            return table[key]
        value = build()
        self.builds[kind] += 1
        table[key] = value
        while len(table) > self.limit:
            table.popitem(last=False)
        return value

    def peek(self, kind: str, key: Hashable, default=None):
        """The cached object, or ``default``; builds nothing."""
        return self._kinds.get(kind, {}).get(key, default)

    def keys(self, kind: str) -> list:
        return list(self._kinds.get(kind, {}))

    def clear(self, kind: str | None = None) -> None:
        if kind is None:
            self._kinds.clear()
        else:
            self._kinds.pop(kind, None)

    def __len__(self) -> int:
        return sum(len(t) for t in self._kinds.values())
