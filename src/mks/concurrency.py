"""Running independent pieces of work side by side on threads, in input order.

The kernels of mks release the interpreter (numba ``nogil``, scipy's k-d tree queries, large numpy operations),
so a few threads overlap well on work such as simulating training views or describing segments. Two threads may
each run numba's parallel kernels at once only under a thread-safe threading layer (TBB or OpenMP; numba's
fallback work queue is not), so without one the work runs in turn.
"""
from __future__ import annotations

import importlib
import os
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor


def concurrent_kernels_ok() -> bool:
    """Whether numba's threading layer lets two threads run parallel kernels at once (TBB or OpenMP)."""
    for layer in ("numba.np.ufunc.tbbpool", "numba.np.ufunc.omppool"):
        try:
            importlib.import_module(layer)
            return True
        except ImportError:
            continue
    return False


def thread_map(fn: Callable, items: Iterable, *, threads: int = 2) -> list:
    """``[fn(x) for x in items]`` on up to ``threads`` threads (at most the CPU count); results in input order.

    Exceptions propagate as from the plain loop (the first in input order is raised).
    """
    items = list(items)
    workers = min(len(items), os.cpu_count() or 1, max(1, int(threads)))
    if workers <= 1 or not concurrent_kernels_ok():
        return [fn(x) for x in items]
    with ThreadPoolExecutor(max_workers=workers) as pool:
        return list(pool.map(fn, items))


__all__ = ["concurrent_kernels_ok", "thread_map"]
