"""Shared pieces of the fuzz tests: the contract check, an address-space cap, and case budgets per profile.

The contract for every reader and command: a result, or an :class:`~mks.errors.MksError` whose message is one
line, within bounded memory (an allocation that would take the process more than :data:`CAP` above its size at
the start raises MemoryError, which fails the test) and bounded time (hypothesis reports slow cases; the long run
records them).
"""
from __future__ import annotations

import contextlib
import os
import resource
import tempfile
import time
import warnings
from pathlib import Path

from hypothesis import HealthCheck, settings

from mks.errors import MksError

CAP = 2 * 2**30
DIR = Path(tempfile.mkdtemp(prefix="mks_fuzz_"))


def budget(fast: int) -> settings:
    """Hypothesis settings with at most ``fast`` cases in the ci/dev profiles, the profile's own count in the
    long profile (10,000 cases), or ``$MKS_FUZZ_CASES`` cases when that is set."""
    n = settings().max_examples
    n = n if n >= 10_000 else min(n, fast)
    if os.environ.get("MKS_FUZZ_CASES"):  # a fixed count for every strategy (the long runs of the commands)
        n = int(os.environ["MKS_FUZZ_CASES"])
    return settings(max_examples=n, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                           HealthCheck.filter_too_much])


def _vm_bytes() -> int:
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    return 0


_PROGRESS = {"n": 0, "path": os.environ.get("MKS_FUZZ_PROGRESS"),
             "stop_at": float(os.environ.get("MKS_FUZZ_STOP_AT") or "inf")}


def stopped() -> bool:
    """True once the wall-clock deadline ``$MKS_FUZZ_STOP_AT`` (Unix seconds) has passed: a long run that must end
    by a given time skips its remaining cases (they pass without running), so hypothesis still finishes and
    reports any failure it found; ``$MKS_FUZZ_PROGRESS`` then holds the exact number of cases that ran."""
    return time.time() > _PROGRESS["stop_at"]


def _tick() -> None:
    """Count one case; with ``$MKS_FUZZ_PROGRESS`` set, keep the count in that file."""
    _PROGRESS["n"] += 1
    if _PROGRESS["path"]:
        Path(_PROGRESS["path"]).write_text(f"{_PROGRESS['n']}\n")


@contextlib.contextmanager
def memory_cap(extra: int = CAP):
    """Let the process grow by at most ``extra`` bytes of address space inside the block (one fuzz case)."""
    _tick()
    soft, hard = resource.getrlimit(resource.RLIMIT_AS)
    want = _vm_bytes() + extra
    if hard != resource.RLIM_INFINITY:
        want = min(want, hard)
    resource.setrlimit(resource.RLIMIT_AS, (want, hard))
    try:
        yield
    finally:
        resource.setrlimit(resource.RLIMIT_AS, (soft, hard))


def contract(fn, *args, **kwargs):
    """Call ``fn``; return its result or the MksError it raised (checked to be one non-empty line).

    Past the deadline of :func:`stopped` the call is skipped and None returned."""
    if stopped():
        return None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            with memory_cap():
                return fn(*args, **kwargs)
        except MksError as exc:
            msg = str(exc)
            assert msg and "\n" not in msg, repr(msg)
            return exc


def write_case(data: bytes, ext: str) -> Path:
    fd, name = tempfile.mkstemp(suffix=ext, dir=DIR)
    with os.fdopen(fd, "wb") as fh:
        fh.write(data)
    return Path(name)
