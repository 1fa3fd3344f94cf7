"""A station: a kernel that serves some of its sensors to the network over Zenoh.

For each served sensor the station

- publishes every frame, at the sensor's ``rate``, on ``mks/<station>/<sensor>`` (reliable, blocking congestion
  control: a slow subscriber slows the station rather than losing frames);
- holds the liveliness token ``mks/<station>/<sensor>/alive`` while the sensor delivers, and releases it when an
  acquisition fails (taking it again when the sensor recovers);
- answers queries on ``mks/<station>/<sensor>/acquire`` whose JSON body names a region of interest (a box in the
  sensor's frame) and a resolution, with one frame acquired for that request and cropped to the box.

Frames of a physical sensor are sent in the sensor's own frame (a simulator's world coordinates are moved there),
with ``T_world_sensor`` in the header; frames of a logical sensor are sent in the station's base frame. See
:mod:`mks.net.codec` for the wire format.

>>> station = Station(Kernel.load("head.toml"), name="head", sensors=["laser"])   # doctest: +SKIP
>>> station.run(stop_event)                                                       # doctest: +SKIP
"""
from __future__ import annotations

import dataclasses
import queue
import threading
import time
import warnings
from collections.abc import Callable, Sequence

import numpy as np

from mks.errors import ConfigError, InputError, MksError
from mks.frame import Frame
from mks.net.codec import (
    DEFAULT_MAX_PAYLOAD,
    AttachmentError,
    PayloadTooLarge,
    decode_request,
    encode_frame,
    encode_frame_parts,
)
from mks.net.keys import acquire_key, alive_key, frame_key
from mks.net.session import DEFAULT_STATION_LISTEN, SessionSettings, close_at_exit, open_session
from mks.net.shm import DEFAULT_SHM_POOL, ShmPool
from mks.sensors.driver import Request
from mks.sensors.physical import PhysicalSensor
from mks.transform import invert, transform_points


@dataclasses.dataclass
class _Served:
    """What the station keeps per served sensor."""

    name: str
    key: str
    rate: float
    frame_id: str
    physical: bool
    publisher: object = None
    sender: "_Sender | None" = None
    queryable: object = None
    token: object = None
    seq: int = 0
    replies: int = 0
    index: int = 0
    failing: str = ""
    warned: set = dataclasses.field(default_factory=set)


class Station:
    """Serve sensors of a kernel over Zenoh.

    Parameters
    ----------
    kernel : Kernel
        The station's kernel (built from a spec); it is used from one thread at a time.
    name : str
        Station name, the second chunk of every key.
    sensors : sequence of str, optional
        Sensors to serve (physical or logical); default every physical sensor of the kernel.
    session : SessionSettings
        Zenoh session settings; with no ``listen`` the station listens on ``tcp/127.0.0.1:7447`` only.
    max_payload : int
        Largest frame payload, bytes; a larger frame is not sent (one warning per sensor).
    clock : callable
        ``clock() -> int`` nanoseconds since the Unix epoch, for ``stamp_ns``.
    shared_memory : int
        Size of each served sensor's Zenoh shared-memory pool, bytes (:mod:`mks.net.shm`): frames of 64 KiB or
        more reach subscribers on this host without a copy in the transport; 0 puts every frame as bytes.
    log : callable, optional
        ``log(line)`` for status lines (serving, failing, recovered); default silent.

    Raises
    ------
    ConfigError
        For an unknown sensor name or an invalid station name.
    """

    def __init__(self, kernel, *, name: str, sensors: Sequence[str] = (), session: SessionSettings | None = None,
                 max_payload: int = DEFAULT_MAX_PAYLOAD, clock: Callable[[], int] = time.time_ns,
                 shared_memory: int = DEFAULT_SHM_POOL, log: Callable[[str], None] | None = None):
        self.kernel = kernel
        self.name = name
        self.session_settings = session or SessionSettings()
        if int(max_payload) <= 0:
            raise ConfigError(f"max payload must be > 0 bytes, got {max_payload!r}")
        self.max_payload = int(max_payload)
        ShmPool(shared_memory)  # validates the size now, not on the first frame
        self.shared_memory = int(shared_memory)
        self._clock = clock
        self._log = log or (lambda line: None)
        names = list(sensors) or [n for n, s in kernel.sensors.items() if isinstance(s, PhysicalSensor)]
        if not names:
            raise ConfigError("the spec has no physical sensor to serve; name sensors with --sensors")
        self._served: dict[str, _Served] = {}
        for n in names:
            s = kernel.sensor(n)
            physical = isinstance(s, PhysicalSensor)
            rate = s.rate if physical else _rate_of(kernel, n)
            self._served[n] = _Served(n, frame_key(name, n), float(rate),
                                      s.frame_id if physical else kernel.base_frame, physical)
        self._lock = threading.Lock()
        self._session = None
        self._t0 = 0.0
        self.published = 0

    # --------------------------------------------------------------------------------------------- state
    @property
    def keys(self) -> dict[str, str]:
        """The frame key of each served sensor."""
        return {n: s.key for n, s in self._served.items()}

    @property
    def session(self):
        return self._session

    def start(self) -> None:
        """Open the session and declare the publishers, queryables and (once a frame is delivered) tokens."""
        import zenoh

        if self._session is not None:
            return
        self._session = open_session(self.session_settings, default_listen=(DEFAULT_STATION_LISTEN,))
        close_at_exit(self)
        try:
            for s in self._served.values():
                s.publisher = self._session.declare_publisher(
                    s.key, congestion_control=zenoh.CongestionControl.BLOCK,
                    reliability=zenoh.Reliability.RELIABLE)
                s.sender = _Sender(s.publisher, name=f"mks-station-{self.name}-{s.name}", log=self._log,
                                   shm=ShmPool(self.shared_memory))
                s.queryable = self._session.declare_queryable(
                    acquire_key(s.key), lambda q, s=s: self._on_query(s, q), complete=True)
        except Exception:
            self.close()
            raise
        self._t0 = time.monotonic()

    def close(self) -> None:
        """Send the frames still queued, release the tokens, undeclare everything and close the session
        (idempotent)."""
        with self._lock:
            session, self._session = self._session, None
            for s in self._served.values():
                sender, s.sender = s.sender, None
                if sender is not None:
                    sender.close()
                for attr in ("token", "queryable", "publisher"):
                    obj = getattr(s, attr)
                    setattr(s, attr, None)
                    if obj is not None:
                        try:
                            obj.undeclare()
                        except Exception:  # already gone with a closing session
                            pass
        if session is not None:
            session.close()

    def __enter__(self) -> "Station":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ---------------------------------------------------------------------------------------- publishing
    def run(self, stop: threading.Event | None = None, *, duration: float | None = None,
            frames: int | None = None) -> int:
        """Publish frames at each sensor's rate until ``stop`` is set, ``duration`` seconds have passed or
        ``frames`` frames were published per sensor. Returns the number of frames published.

        A sensor that falls behind its rate skips to the current frame rather than queueing (its ``seq`` still
        counts the frames sent, so a subscriber can tell a lost frame from a skipped one).
        """
        self.start()
        stop = stop or threading.Event()
        end = None if duration is None else time.monotonic() + duration
        t0 = self._t0
        due = {n: t0 for n in self._served}
        while not stop.is_set():
            if frames is not None and all(s.seq >= frames for s in self._served.values()):
                break
            name = min(due, key=due.get)
            wait = due[name] - time.monotonic()
            if end is not None and time.monotonic() + max(wait, 0) >= end:
                break
            if wait > 0 and stop.wait(wait):
                break
            s = self._served[name]
            now = time.monotonic()
            s.index = max(s.index, int(np.floor((now - t0) * s.rate + 1e-9)))
            self.publish(name, s.index)
            s.index += 1
            due[name] = t0 + s.index / s.rate
        return self.published

    def publish(self, name: str, index: int) -> bool:
        """Acquire frame ``index`` of a served sensor and publish it; False when the sensor could not deliver or
        the frame was too large to send.

        The frame is handed to the sensor's sender thread, which puts it on the network while this one acquires
        and encodes the next: frames leave in order, and this call waits while the sender still holds one frame
        it has not begun to put. :meth:`close` sends what is queued.
        """
        s = self._served[name]
        with self._lock:
            if self._session is None:
                return False
            try:
                frame, acquired = self._acquire(name, index / s.rate)
                stamp_ns = self._clock()
                frame, T_world = self._in_publish_frame(s, frame)
            except MksError as exc:
                self._failed(s, str(exc))
                return False
            try:
                encoded = None
                if s.sender.shm.size and not s.sender.shm.unavailable:
                    # points already one buffer of records go into shared memory in one copy, on the sender
                    encoded = encode_frame_parts(frame, station=self.name, sensor=name, seq=s.seq,
                                                 stamp_ns=stamp_ns, T_world_sensor=T_world, acquired=acquired,
                                                 max_payload=self.max_payload)
                payload, att = encoded or encode_frame(frame, station=self.name, sensor=name, seq=s.seq,
                                                       stamp_ns=stamp_ns, T_world_sensor=T_world,
                                                       acquired=acquired, max_payload=self.max_payload,
                                                       buffer=s.sender.spare())
            except PayloadTooLarge as exc:
                self._warn_once(s, "payload", f"station {self.name!r} sensor {name!r}: frame not sent: {exc}")
                return False
            except MksError as exc:
                self._failed(s, f"frame cannot be encoded: {exc}")
                return False
            if s.token is None:
                s.token = self._session.liveliness().declare_token(alive_key(s.key))
                if s.failing:
                    self._log(f"station {self.name}: sensor {name} delivers again")
                else:
                    self._log(f"station {self.name}: serving {name} on {s.key} at {s.rate:g} Hz")
                s.failing = ""
            s.sender.send(payload, att)
            s.seq += 1
            self.published += 1
            return True

    def _failed(self, s: _Served, reason: str) -> None:
        if s.token is not None:
            try:
                s.token.undeclare()
            finally:
                s.token = None
        if s.failing != reason:
            self._log(f"station {self.name}: sensor {s.name} is not delivering ({reason}); token released")
        s.failing = reason

    def _warn_once(self, s: _Served, what: str, message: str) -> None:
        if what not in s.warned:
            s.warned.add(what)
            warnings.warn(message, stacklevel=2)

    def _acquire(self, name: str, stamp: float, request=None) -> tuple[Frame, int]:
        """A frame and the points its acquisition cost (the kernel's count for a physical sensor; the rows for
        a logical one, or a frame found in the kernel's cache)."""
        before = self.kernel.acquired[name]
        frame = self.kernel.acquire(name, stamp=stamp, request=request)
        return frame, int(self.kernel.acquired[name] - before) or frame.n

    def _in_publish_frame(self, s: _Served, frame: Frame) -> tuple[Frame, np.ndarray]:
        """The frame moved into the frame it is published in, and that frame's pose in the world."""
        k = self.kernel
        T_base_pub = k.pose(s.frame_id)
        if frame.frame_id != s.frame_id:
            frame = frame.transformed(invert(T_base_pub) @ k.pose(frame.frame_id), frame_id=s.frame_id)
        return frame, k.T_world_base @ T_base_pub

    # ----------------------------------------------------------------------------------------- queries
    def _on_query(self, s: _Served, query) -> None:
        try:
            roi, resolution = decode_request(None if query.payload is None else query.payload.to_bytes(),
                                             where=f"query on {acquire_key(s.key)}")
        except AttachmentError as exc:
            self._warn_once(s, "request", f"station {self.name!r}: request dropped: {exc}")
            _reply_err(query, str(exc))
            return
        try:
            payload, att = self.acquire_for(s.name, roi=roi, resolution=resolution)
        except MksError as exc:
            _reply_err(query, f"station {self.name!r} sensor {s.name!r}: {exc}")
            return
        try:
            query.reply(acquire_key(s.key), payload, attachment=att)
        except Exception:  # the querier went away; nothing to tell
            pass

    def acquire_for(self, name: str, *, roi: tuple[np.ndarray, np.ndarray] | None = None,
                    resolution: float = 1.0) -> tuple[bytes, bytes]:
        """One frame of a served sensor for an acquisition request, encoded: the points inside ``roi`` (a box in
        the frame the sensor is published in) at ``resolution``.

        Raises
        ------
        MksError
            If the sensor cannot deliver, or the frame is too large.
        """
        s = self._served[name]
        with self._lock:
            T_base_pub = self.kernel.pose(s.frame_id)
            base_roi = None if roi is None else _box_in(T_base_pub, roi)
            request = Request(roi=base_roi, resolution=resolution)
            t = time.monotonic() - self._t0 if self._t0 else 0.0
            index = max(s.index - 1, int(np.floor(t * s.rate + 1e-9)), 0)
            frame, acquired = self._acquire(name, index / s.rate, request)
            stamp_ns = self._clock()
            frame, T_world = self._in_publish_frame(s, frame)
            if roi is not None and frame.has_xyz:
                frame = frame.select(inside_box(frame.xyz, roi))
            seq = s.replies
            s.replies += 1
            return encode_frame(frame, station=self.name, sensor=name, seq=seq, stamp_ns=stamp_ns,
                                T_world_sensor=T_world, acquired=acquired, max_payload=self.max_payload)


class _Sender:
    """Puts one publisher's messages from a thread of its own, in the order given.

    :meth:`send` waits while one message is queued and not yet taken, so at most three payloads exist at a time
    (one being put, one queued, one being encoded). A large payload, whole or in the pieces of
    :func:`~mks.net.codec.encode_frame_parts`, is copied into the shared-memory pool ``shm`` here, off the encoding
    thread; Zenoh copies any other before ``put`` returns. Either way a bytearray payload is
    then kept as a spare buffer for the next frame of the same size (:meth:`spare`).
    """

    def __init__(self, publisher, *, name: str, log: Callable[[str], None], shm: ShmPool | None = None):
        self._publisher = publisher
        self._log = log
        self.shm = shm or ShmPool(0)
        self._shm_told = False
        self._queue: queue.Queue = queue.Queue(maxsize=1)
        self._spares: list[bytearray] = []
        self._failed = ""
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)
        self._thread.start()

    def spare(self) -> bytearray | None:
        """A buffer no message holds any more (None when there is none)."""
        try:
            return self._spares.pop()
        except IndexError:
            return None

    def send(self, payload, attachment: bytes) -> None:
        self._queue.put((payload, attachment))

    def close(self) -> None:
        """Put what is queued, then stop the thread."""
        self._queue.put(None)
        self._thread.join()

    def _loop(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            payload, attachment = item
            try:
                data = self.shm.wrap(payload)
                if self.shm.size and self.shm.unavailable and not self._shm_told:
                    self._shm_told = True
                    self._log(f"{self._publisher.key_expr}: frames go as bytes, not through shared memory: "
                              f"{self.shm.unavailable}")
                self._publisher.put(data, attachment=attachment)
            except Exception as exc:  # a session closing under the sender: say so once, keep draining
                if not self._failed:
                    self._log(f"put on {self._publisher.key_expr} failed: {exc}")
                self._failed = str(exc)
                continue
            if isinstance(payload, bytearray) and len(self._spares) < 2:
                self._spares.append(payload)


def inside_box(xyz: np.ndarray, box: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Rows of ``xyz`` (N, 3) inside the closed box ``(lo, hi)``; NaN rows are outside. Shape (N,), bool."""
    lo, hi = (np.asarray(v, dtype=np.float64) for v in box)
    p = np.asarray(xyz)
    with np.errstate(invalid="ignore"):
        return np.all((p >= lo) & (p <= hi), axis=1)


def _box_in(T_target_source: np.ndarray, box) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = (np.asarray(v, dtype=np.float64) for v in box)
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    moved = transform_points(np.asarray(T_target_source, dtype=np.float64), corners)
    return moved.min(axis=0), moved.max(axis=0)


def _reply_err(query, message: str) -> None:
    try:
        query.reply_err(message)
    except Exception:  # the querier went away
        pass


def _rate_of(kernel, name: str) -> float:
    """A logical sensor's rate: that of its slowest physical source (the primary's)."""
    rates, todo, seen = [], [name], set()
    while todo:
        n = todo.pop()
        if n in seen:
            continue
        seen.add(n)
        s = kernel.sensor(n)
        if isinstance(s, PhysicalSensor):
            rates.append(s.rate)
        else:
            todo.extend(s.alternates[0].inputs.values())
    if not rates:
        raise InputError(f"sensor {name!r} reads no physical sensor; it has no rate to publish at")
    return min(rates)
