"""The ``zenoh`` driver: a physical sensor served by a remote station (``mks station``) over Eclipse Zenoh.

Two modes:

- ``subscribe``: the driver keeps the latest frame published on ``key`` and each read returns it;
- ``query``: each read asks the station's queryable ``<key>/acquire`` for one frame, sending the request's region
  of interest (moved into the sensor's frame) and resolution, so the station acquires only that (the driver
  aims).

The driver has a liveness of its own (:meth:`ZenohDriver.health`): the station's liveliness token
``<key>/alive`` gone, or (subscribing) no frame within ``timeout_ms``, makes the sensor non-operational and its
consumers switch to their alternates; the kernel's event names the station and the sensor. When the token and
frames come back the sensor is restored.

Subscribing, the callback only checks a message's size and parses its small JSON header; the payload is kept as
received and decoded (into views on it, no copy) when the kernel reads it, so frames the kernel never reads cost
nothing but their transport.

Frames are refused, never fused, when their payload is above ``max_payload_mb``, their payload or header does not
decode, their values break the header's output vector, or the header's output vector is *coarser* than the one
the spec declares for the sensor (:func:`precision_mismatch`); the read then fails with the reason, naming the
station and the sensor (a kernel ``failure`` event), and the kernel also holds each frame to the spec's declared
output vector. A message whose attachment does not parse is dropped with one warning.

Drivers in one process that connect with the same settings (``connect``, ``config``, ``max_payload_mb``) share one
Zenoh session (:func:`mks.net.session.acquire_session`); the last one closed closes it.

Example spec entry::

    [physical.laser]
    driver = "zenoh"
    rate = 2.0
    output = ["x", "y", "z", "object", "class"]
    params = { key = "mks/head-laser/laser", connect = ["tcp/127.0.0.1:7461"], timeout_ms = 1000 }
"""
from __future__ import annotations

import dataclasses
import threading
import time
import warnings
from pathlib import Path

import numpy as np

from mks.errors import ConfigError, InputError, MksError, SchemaError
from mks.frame import Frame
from mks.schema import FieldSchema, Schema
from mks.sensors.driver import Acquisition, Driver, DriverType

MODES = ("subscribe", "query")


@dataclasses.dataclass(frozen=True)
class ZenohSettings:
    """Settings of the ``zenoh`` driver.

    Parameters
    ----------
    key : str
        The station's key for the sensor, ``mks/<station>/<sensor>``.
    mode : {"subscribe", "query"}
        ``subscribe``: the latest published frame; ``query``: one frame acquired on demand per read.
    timeout_ms : float
        Subscribing, a station that sent no frame for this long is taken as gone; querying, how long to wait for
        a reply. Also how long the first read waits for the station. Milliseconds.
    connect : list of str
        Endpoints to connect to (``tcp/HOST:PORT``): the station, or a Zenoh router.
    config : str
        A Zenoh JSON5 config file (TLS, user-password), relative to the spec.
    max_payload_mb : float
        Largest frame payload accepted, MiB; larger frames are refused.
    """

    key: str
    mode: str = "subscribe"
    timeout_ms: float = 1000.0
    connect: tuple[str, ...] = ()
    config: str = ""
    max_payload_mb: float = 64.0

    def __post_init__(self):
        from mks.net.keys import split_key

        split_key(self.key)
        if self.mode not in MODES:
            raise ConfigError(f"mode: expected one of {list(MODES)}, got {self.mode!r}")
        if not (self.timeout_ms > 0):
            raise ConfigError(f"timeout_ms: must be > 0, got {self.timeout_ms!r}")
        if not (self.max_payload_mb > 0):
            raise ConfigError(f"max_payload_mb: must be > 0, got {self.max_payload_mb!r}")


def _step(fs: FieldSchema) -> float:
    """The smallest step a field resolves, in its unit: its ``resolution``, else 1 for an integer dtype, else 0
    (the float's own precision)."""
    if fs.resolution > 0:
        return float(fs.resolution)
    return 1.0 if np.dtype(fs.dtype).kind in "iub" else 0.0


def precision_mismatch(got: Schema, declared: Schema) -> str | None:
    """Why a frame's output vector is coarser than the declared one, or None when it is as fine or finer.

    The rule, per declared field that the frame has:

    - a declared ``resolution > 0`` is a bound: the frame's field must resolve steps at least that small (its own
      ``resolution``; with none, 1 for an integer dtype and the float's precision for a float), else the frame is
      refused;
    - a declared float with ``resolution = 0`` asks for that float's full precision: a frame's float of fewer
      bytes (float32 for a declared float64) is refused; any other field passes (``resolution = 0`` on a field
      named in a spec, like the standard ``x``, states no bound).

    A finer field is accepted and coerced to the declared vector: its values are a valid coarser measurement, and
    the kernel casts them to the declared dtype and reports the declared resolution.
    """
    for name, want in declared.items():
        have = got.get(name)
        if have is None:
            continue
        unit = f" {want.unit}" if want.unit else ""
        a = _step(have)
        if want.resolution > 0 and a > want.resolution * (1 + 1e-9):
            return (f"field {name!r} is resolved to {a:g}{unit} ({have.dtype}), coarser than the declared "
                    f"resolution {want.resolution:g}{unit}")
        dh, dw = np.dtype(have.dtype), np.dtype(want.dtype)
        if want.resolution == 0 and dh.kind == dw.kind == "f" and dh.itemsize < dw.itemsize:
            return f"field {name!r} is {have.dtype}, coarser than the declared {want.dtype} at full precision"
    return None


class ZenohDriver(Driver):
    """Frames of a sensor that a remote station serves over Zenoh.

    Parameters
    ----------
    settings : ZenohSettings
    base_dir : Path
        Folder a relative ``config`` path resolves against.
    """

    in_sensor_frame = True

    def __init__(self, settings: ZenohSettings, base_dir: Path = Path(".")):
        from mks.net.codec import payload_limit
        from mks.net.keys import split_key

        self.settings = settings
        self.key = settings.key
        self.station, self.sensor = split_key(settings.key)
        self.aims = settings.mode == "query"
        self.timeout = float(settings.timeout_ms) / 1000.0
        self.max_payload = payload_limit(settings.max_payload_mb)
        self.config = str(base_dir / settings.config) if settings.config else ""
        self.declared: Schema | None = None
        self._cond = threading.Condition()
        self._session = None
        self._subs: list = []
        self._opened_at = 0.0
        self._alive: bool | None = None  # None: not heard yet
        self._alive_at = 0.0
        self._latest: tuple | None = None  # (payload ZBytes, header), as received
        self._frame: tuple | None = None  # (the _latest it came from, its decoded frame)
        self._latest_at = 0.0
        self._refused: str = ""  # why the newest message was refused ("" when the newest is good)
        self._warned: set[str] = set()
        self._closed = False
        #: Frames received and kept, messages dropped (bad attachment) and refused, seq gaps seen.
        self.received = 0
        self.dropped = 0
        self.refused = 0
        self.lost = 0
        self._last_seq: int | None = None

    def declare_output(self, output: Schema) -> None:
        """The spec's declared output vector of the sensor: frames coarser than it are refused."""
        self.declared = output

    # ------------------------------------------------------------------------------------------ session
    def _who(self) -> str:
        return f"station {self.station!r} sensor {self.sensor!r}"

    @property
    def session_settings(self):
        """The settings of the (shared) session this driver connects with."""
        from mks.net.session import SessionSettings

        return SessionSettings(connect=self.settings.connect, config=self.config, max_message=self.max_payload)

    def _ensure_open(self) -> None:
        if self._session is not None:
            return
        if self._closed:
            raise InputError(f"{self._who()}: the zenoh driver was closed")
        from mks.net.keys import alive_key
        from mks.net.session import acquire_session, close_at_exit
        from mks.ros import pointcloud2  # noqa: F401  (imported here, not by the first frame's read)
        from mks.ros.typestore import typestore

        # Build the ROS type store now: done by the first frame's read, it takes long enough (a second on a busy
        # machine) for the frames behind it to look late.
        typestore()
        session = acquire_session(self.session_settings)
        self._session = session
        close_at_exit(self)
        self._opened_at = time.monotonic()
        try:
            self._subs.append(session.liveliness().declare_subscriber(alive_key(self.key), self._on_token,
                                                                      history=True))
            if self.settings.mode == "subscribe":
                self._subs.append(session.declare_subscriber(self.key, self._on_sample))
        except Exception:
            self.close()
            raise
        # Give the station one timeout to be found, and then (subscribing) one more for its first frame, so that
        # a kernel started beside it does not begin on an alternate.
        with self._cond:
            self._cond.wait_for(lambda: self._alive is not None, self.timeout)
            if self._alive and self.settings.mode == "subscribe":
                self._cond.wait_for(lambda: self._latest is not None or self._refused, self.timeout)

    def close(self) -> None:
        """Undeclare the subscribers and give the session back (idempotent); the last driver on a session
        closes it."""
        from mks.net.session import release_session

        self._closed = True
        subs, self._subs = self._subs, []
        session, self._session = self._session, None
        for sub in subs:
            try:
                sub.undeclare()
            except Exception:  # already gone with the session
                pass
        if session is not None:
            release_session(session)
        with self._cond:
            self._latest = self._frame = None

    # -------------------------------------------------------------------------------------------- events
    def _on_token(self, sample) -> None:
        import zenoh

        with self._cond:
            self._alive = sample.kind == zenoh.SampleKind.PUT
            if self._alive:
                self._alive_at = time.monotonic()
            else:
                self._latest = self._frame = None  # a dead station's last frame is not served as new
            self._cond.notify_all()

    def _warn_once(self, what: str, message: str) -> None:
        if what not in self._warned:
            self._warned.add(what)
            warnings.warn(message, stacklevel=2)

    def _refuse(self, exc: Exception) -> None:
        with self._cond:
            self.refused += 1
            self._refused = str(exc)
            self._cond.notify_all()
        self._warn_once(f"refused:{type(exc).__name__}", f"{self._who()}: frame refused: {exc}")

    def _on_sample(self, sample) -> None:
        """Check the size and the header; keep the payload as it came (decoded when read)."""
        from mks.net.codec import AttachmentError

        where = f"{self._who()} on {self.key}"
        try:
            header = self._header(sample.payload, sample.attachment, where)
        except AttachmentError as exc:
            with self._cond:
                self.dropped += 1
            self._warn_once("attachment", f"{self._who()}: message dropped: {exc}")
            return
        except MksError as exc:
            self._refuse(exc)
            return
        with self._cond:
            if self._last_seq is not None and header.seq > self._last_seq + 1:
                self.lost += header.seq - self._last_seq - 1
            self._last_seq = header.seq
            self.received += 1
            self._latest, self._latest_at, self._refused = (sample.payload, header), time.monotonic(), ""
            self._cond.notify_all()

    def _header(self, payload, attachment, where: str):
        """Check the size before anything is copied, then the header: it must name this station's sensor and
        be no coarser than the declared output vector."""
        from mks.net.codec import PayloadTooLarge, decode_header

        if len(payload) > self.max_payload:
            raise PayloadTooLarge(len(payload), self.max_payload, where)
        header = decode_header(None if attachment is None else attachment.to_bytes(), where=f"{where} attachment")
        if (header.station, header.sensor) != (self.station, self.sensor):
            raise InputError(f"{where}: the header names station {header.station!r} sensor {header.sensor!r}")
        if self.declared is not None:
            why = precision_mismatch(header.output, self.declared)
            if why:
                raise SchemaError(f"{where}: {why}; a frame coarser than the output vector the spec declares is "
                                  f"refused")
        return header

    def _decode(self, payload, attachment, where: str):
        from mks.net.codec import decode_payload

        header = self._header(payload, attachment, where)
        return decode_payload(payload.to_bytes(), header, max_payload=self.max_payload, where=where), header

    # ------------------------------------------------------------------------------------------- driver
    def health(self) -> tuple[bool, str]:
        """``(False, reason)`` when the station's token is gone or (subscribing) no frame came within
        ``timeout_ms``; ``(True, reason)`` otherwise. The reason names the station and the sensor."""
        from mks.net.keys import alive_key

        self._ensure_open()
        now = time.monotonic()
        with self._cond:
            alive, latest_at, alive_at = self._alive, self._latest_at, self._alive_at
        if not alive:
            state = "is gone" if alive is False else "was not found"
            return False, f"{self._who()}: liveliness token {alive_key(self.key)} {state}"
        if self.settings.mode == "subscribe":
            # Before any frame (or after a restart), count from when the token came.
            age = now - max(latest_at, alive_at, self._opened_at)
            if age > self.timeout:
                return False, (f"{self._who()}: no frame on {self.key} for {age * 1000:.0f} ms "
                               f"(timeout_ms {self.settings.timeout_ms:g})")
        return True, f"{self._who()} is alive on {self.key}"

    def read(self, acq: Acquisition) -> Frame:
        self._ensure_open()
        if self.settings.mode == "query":
            return self._query(acq)
        with self._cond:
            self._cond.wait_for(lambda: self._latest is not None or self._refused, self.timeout)
            if self._refused:
                raise InputError(f"the latest frame was refused: {self._refused}")  # names the station
            latest = self._latest
            if latest is None:
                raise InputError(f"{self._who()}: no frame on {self.key} within {self.settings.timeout_ms:g} ms")
            done = self._frame
            if done is not None and done[0] is latest:
                return done[1]
        from mks.net.codec import decode_payload

        payload, header = latest
        try:
            frame = decode_payload(payload.to_bytes(), header, max_payload=self.max_payload,
                                   where=f"{self._who()} on {self.key}")
        except MksError as exc:
            with self._cond:
                if self._latest is latest:
                    self._refused = str(exc)
                self.refused += 1
            self._warn_once(f"refused:{type(exc).__name__}", f"{self._who()}: frame refused: {exc}")
            raise InputError(f"the latest frame was refused: {exc}") from None  # names the station
        with self._cond:
            if self._latest is latest:
                self._frame = (latest, frame)
        return frame

    def _query(self, acq: Acquisition) -> Frame:
        from mks.net.codec import encode_request
        from mks.net.keys import acquire_key
        from mks.transform import invert

        roi = acq.roi_in(invert(acq.T_base_sensor))
        body = encode_request(roi=roi, resolution=acq.request.resolution)
        where = f"{self._who()} reply on {acquire_key(self.key)}"
        for reply in self._session.get(acquire_key(self.key), payload=body, timeout=self.timeout):
            if reply.ok is None:
                msg = reply.err.payload.to_string() if reply.err is not None else "an error"
                raise InputError(f"{self._who()}: the station refused the request: {msg}")
            frame, _ = self._decode(reply.ok.payload, reply.ok.attachment, where)
            with self._cond:
                self.received += 1
            return frame
        raise InputError(f"{self._who()}: no reply on {acquire_key(self.key)} within "
                         f"{self.settings.timeout_ms:g} ms")

    def cost(self, frame: Frame) -> int:
        return int(frame.meta.get("acquired", frame.n))

    def describe(self) -> str:
        return f"zenoh {self.key} ({self.settings.mode})"


def _factory(s: ZenohSettings, base: Path) -> Driver:
    return ZenohDriver(s, base)


DRIVER = DriverType("zenoh", _factory, ZenohSettings,
                    "a sensor served by a remote station over Eclipse Zenoh (mks station)")
