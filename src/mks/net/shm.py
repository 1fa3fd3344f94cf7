"""Publishing large payloads through Zenoh's shared memory.

A payload put as ``bytes`` is copied by Zenoh into a buffer of its own and then, on loopback, through the TCP
socket on both sides. A payload put from a shared-memory buffer crosses to a subscriber on the same host as a
reference: one copy into the buffer, none in the transport. A subscriber on another host, or one whose session
has shared memory off, gets the bytes as usual (Zenoh copies the buffer out for that link), so a pool is safe to use
whoever listens.

The pool is a POSIX shared-memory segment in ``/dev/shm``, made on the first payload that uses it, and only when
``/dev/shm`` has twice the pool's size free (a container's ``/dev/shm`` is often 64 MiB; a write past a full tmpfs
kills the process). A process killed with ``kill -9`` leaves its segment behind until the next Zenoh process on the
host starts (Zenoh removes orphaned segments then).
"""
from __future__ import annotations

import numbers

from mks.errors import ConfigError

#: Default size of a station's shared-memory pool, bytes (a dozen 300k-point frames of x y z intensity).
DEFAULT_SHM_POOL = 64 * 2**20

#: Where POSIX shared memory lives on Linux.
SHM_DIR = "/dev/shm"

#: Payloads smaller than this are put as bytes: the copy they would save costs less than a pool allocation.
SHM_MIN_PAYLOAD = 64 * 2**10


class ShmPool:
    """Copies payloads into a Zenoh shared-memory pool, falling back to the payload itself.

    Parameters
    ----------
    size : int
        Pool size, bytes; 0 turns the pool off (every payload is put as given).
    min_payload : int
        Smallest payload that goes through the pool, bytes.

    Attributes
    ----------
    shared : int
        Payloads handed out as shared-memory buffers.
    copied : int
        Payloads handed back as given, because they were small, larger than the free pool, or shared memory is
        unavailable here (:attr:`unavailable` says why).
    """

    def __init__(self, size: int = DEFAULT_SHM_POOL, *, min_payload: int = SHM_MIN_PAYLOAD):
        if not _whole(size, 0):
            raise ConfigError(f"shared-memory pool size: expected bytes >= 0, got {size!r}")
        if not _whole(min_payload, 1):
            raise ConfigError(f"shared-memory min_payload: expected bytes >= 1, got {min_payload!r}")
        self.size = int(size)
        self.min_payload = int(min_payload)
        self.unavailable = "" if self.size else "pool size 0"
        self.shared = 0
        self.copied = 0
        self._provider = None

    def wrap(self, payload: bytes | bytearray | tuple[bytes, ...]):
        """``payload`` copied into a shared-memory buffer (a ``zenoh.shm.ZShmMut`` to pass to ``put``), or
        ``payload`` itself when it is small, does not fit in the pool's free space, or there is no pool.

        ``payload`` may be a tuple of ``bytes`` pieces (:func:`mks.net.codec.encode_frame_parts`): they are written
        one after the other into the buffer, or joined into one ``bytes`` when the payload goes as given.

        Never blocks: a pool whose buffers are all still held by subscribers makes the payload go as bytes.
        """
        n = sum(len(p) for p in payload) if isinstance(payload, tuple) else len(payload)
        if self.unavailable or n < self.min_payload or n > self.size:
            return self._as_given(payload)
        import zenoh

        if self._provider is None:
            free = _shm_free_bytes()
            if free is not None and free < 2 * self.size:
                # Touching a tmpfs page past its size limit kills the process (SIGBUS): leave room to spare.
                self.unavailable = (f"{free / 2**20:.0f} MiB free in {SHM_DIR}, less than twice the pool "
                                    f"({self.size / 2**20:.0f} MiB): a smaller pool (--shm-mb) would fit")
                return self._as_given(payload)
            try:
                self._provider = zenoh.shm.ShmProvider.default_backend(self.size)
            except Exception as exc:  # no /dev/shm, or a build without shared memory
                self.unavailable = f"no shared-memory provider: {exc}"
                return self._as_given(payload)
        # Reclaim the chunks subscribers have let go of first: the allocator then hands back one just freed, still
        # in cache, where otherwise it walks the whole pool and every copy goes to cold memory (twice as slow).
        self._provider.garbage_collect()
        try:
            buf = self._provider.alloc(n, policy=zenoh.shm.GarbageCollect(zenoh.shm.Defragment()))
        except Exception:  # every chunk is held: send this one as bytes rather than wait
            return self._as_given(payload)
        at = 0
        for piece in payload if isinstance(payload, tuple) else (payload,):
            buf[at:at + len(piece)] = piece
            at += len(piece)
        self.shared += 1
        return buf

    def _as_given(self, payload):
        self.copied += 1
        return b"".join(payload) if isinstance(payload, tuple) else payload


def _whole(value, least: int) -> bool:
    return isinstance(value, numbers.Integral) and not isinstance(value, bool) and value >= least


def _shm_free_bytes() -> int | None:
    """Free bytes in :data:`SHM_DIR` (None where it cannot be told: another OS)."""
    import os

    try:
        st = os.statvfs(SHM_DIR)
    except (OSError, AttributeError):
        return None
    return st.f_bavail * st.f_frsize
