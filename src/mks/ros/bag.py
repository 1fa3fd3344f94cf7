"""Open ROS 1 and ROS 2 bags (through rosbags), summarize them, and iterate their messages as frames.

:func:`open_bag` takes a ROS 1 ``.bag`` file (format 2.0), a ROS 2 bag directory (sqlite3 or mcap storage, with
its ``metadata.yaml``), or a single ``.mcap`` / ``.db3`` file. Messages of types that neither the bag nor the
ROS 2 Humble type store defines are skipped with one warning naming the topic. Every failure to read (a wrong
path, a missing ``metadata.yaml``, a truncated file, a corrupt chunk, an old format) is a
:class:`~mks.errors.FormatError` naming the bag.
"""
from __future__ import annotations

import dataclasses
import os
import traceback
import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from mks.errors import FormatError, InputError, MksError
from mks.frame import Frame

__all__ = ["FORMATS", "Bag", "BagMessage", "open_bag", "bag_format", "message_to_frame", "CONVERTIBLE",
           "header_stamp_ns"]

FORMATS = ("rosbag1", "rosbag2-sqlite3", "rosbag2-mcap")
POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
LASERSCAN = "sensor_msgs/msg/LaserScan"
IMAGE = "sensor_msgs/msg/Image"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
TFMESSAGE = "tf2_msgs/msg/TFMessage"
#: Message types that become frames.
CONVERTIBLE = (POINTCLOUD2, LASERSCAN, IMAGE)


def bag_format(path: str | os.PathLike) -> str:
    """The format of a bag path: ``"rosbag1"``, ``"rosbag2-sqlite3"`` or ``"rosbag2-mcap"``.

    Raises
    ------
    FormatError
        If the path does not exist, is a directory without ``metadata.yaml``, is a ROS 1 bag of another format
        version than 2.0, or is no bag at all.
    """
    p = Path(path)
    if not p.exists():
        raise FormatError(p, "no such bag file or directory")
    if p.is_dir():
        meta = p / "metadata.yaml"
        if not meta.is_file():
            raise FormatError(p, "directory has no metadata.yaml, so it is not a ROS 2 bag (pass a ROS 2 bag "
                                 "directory, a .mcap or .db3 file, or a ROS 1 .bag file)")
        try:
            text = meta.read_text(errors="replace")
        except OSError as exc:
            raise FormatError(meta, f"cannot read: {exc.strerror or exc}") from None
        for line in text.splitlines():
            key, _, value = line.strip().partition(":")
            if key == "storage_identifier":
                value = value.strip().strip("'\"")
                if value in ("sqlite3", "mcap"):
                    return f"rosbag2-{value}"
                raise FormatError(meta, f"ROS 2 storage {value!r} is not supported (only sqlite3 and mcap)")
        raise FormatError(meta, "no storage_identifier: not a ROS 2 bag's metadata")
    suffix = p.suffix.lower()
    if suffix == ".mcap":
        return "rosbag2-mcap"
    if suffix == ".db3":
        return "rosbag2-sqlite3"
    try:
        with p.open("rb") as fh:
            magic = fh.read(13)
    except OSError as exc:
        raise FormatError(p, f"cannot read: {exc.strerror or exc}") from None
    if magic.startswith(b"#ROSBAG V"):
        version = magic[len(b"#ROSBAG V"):].split(b"\n")[0].decode("ascii", "replace")
        if version != "2.0":
            raise FormatError(p, f"ROS 1 bag format V{version} is not supported (only V2.0); migrate it with "
                                 f"ROS 1's `rosbag fix`")
        return "rosbag1"
    if magic.startswith(b"\x89MCAP"):
        return "rosbag2-mcap"
    if magic.startswith(b"SQLite format"):
        return "rosbag2-sqlite3"
    raise FormatError(p, "not a bag: no ROS 1 bag magic (#ROSBAG V2.0), no mcap magic, no sqlite3 header")


def _describe(exc: BaseException) -> str:
    """One line for an exception raised inside rosbags (some of its checks are bare asserts)."""
    if isinstance(exc, AssertionError):
        frames = traceback.extract_tb(exc.__traceback__)
        last = frames[-1] if frames else None
        if last is not None and last.name == "read_index_data" and "count * 12" in (last.line or ""):
            return ("an index record's data length disagrees with its entry count (some 2010-era bags have "
                    "this; the reference ROS reader ignores the field) and rosbags refuses it; rewrite the "
                    "index with ROS 1's `rosbag reindex`")
        where = f" in {last.name}: {last.line}" if last is not None else ""
        return f"malformed bag (a consistency check failed{where})"
    text = " ".join(str(a) for a in exc.args) if exc.args else type(exc).__name__
    text = " ".join(text.split())
    return text if text else type(exc).__name__


def header_stamp_ns(msg, fallback: int = 0) -> int:
    """The header stamp of a message in nanoseconds, or ``fallback`` when it has none (or it is zero)."""
    header = getattr(msg, "header", None)
    if header is None:
        return int(fallback)
    ns = int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)
    return ns if ns else int(fallback)


@dataclasses.dataclass(frozen=True)
class BagMessage:
    """One message of a bag: its topic, type, log time (ns), and the decoded message object."""

    index: int
    topic: str
    msgtype: str
    log_ns: int
    msg: object

    @property
    def stamp_ns(self) -> int:
        """The header stamp (ns), or the log time for messages without one."""
        return header_stamp_ns(self.msg, self.log_ns)


class Bag:
    """An open bag. Use :func:`open_bag` (a context manager)."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self.format = bag_format(self.path)
        self._reader = None
        self._skip: dict[str, str] = {}

    # ------------------------------------------------------------------------------------- open and close
    def __enter__(self) -> "Bag":
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def open(self) -> None:
        from rosbags.highlevel import AnyReader

        from mks.ros.typestore import typestore

        target = self.path
        if self.format.startswith("rosbag2") and self.path.is_file() and (self.path.parent / "metadata.yaml").is_file():
            target = self.path.parent  # a storage file inside its bag directory: read the whole bag
        try:
            reader = AnyReader([target], default_typestore=typestore())
            reader.open()
        except MksError:
            raise
        except Exception as exc:  # rosbags raises many types (ReaderError, AnyReaderError, AssertionError, ...)
            raise FormatError(self.path, _describe(exc)) from None
        self._reader = reader
        known = reader.typestore.fielddefs
        missing = {c.msgtype for c in reader.connections if c.msgtype not in known}
        if missing:
            # A bag that defines some types may still use standard ones it does not define.
            base = typestore().fielddefs
            try:
                reader.typestore.register({k: v for k, v in base.items() if k not in known})
            except Exception:  # noqa: BLE001 - a clash with the bag's own definitions: keep the bag's
                pass
        for c in reader.connections:
            if c.msgtype not in reader.typestore.fielddefs and c.topic not in self._skip:
                self._skip[c.topic] = c.msgtype
                warnings.warn(f"{self.path}: topic {c.topic} has type {c.msgtype}, which neither the bag nor the "
                              f"ROS 2 Humble types define; its messages are skipped", stacklevel=2)

    def close(self) -> None:
        if self._reader is not None:
            try:
                self._reader.close()
            finally:
                self._reader = None

    @property
    def reader(self):
        if self._reader is None:
            raise InputError(f"{self.path}: bag is not open")
        return self._reader

    # --------------------------------------------------------------------------------------------- summary
    @property
    def start_ns(self) -> int:
        return int(self.reader.start_time) if self.reader.message_count else 0

    @property
    def end_ns(self) -> int:
        # rosbags' end time is one past the last message.
        return int(self.reader.end_time) - 1 if self.reader.message_count else 0

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) * 1e-9 if self.reader.message_count else 0.0

    @property
    def topics(self) -> list[dict]:
        """``[{"name", "type", "count"}]`` sorted by name."""
        out = []
        for name, info in sorted(self.reader.topics.items()):
            out.append({"name": name, "type": info.msgtype or "(mixed)", "count": int(info.msgcount)})
        return out

    def topic_type(self, topic: str) -> str:
        for t in self.topics:
            if t["name"] == topic:
                return t["type"]
        names = ", ".join(t["name"] for t in self.topics)
        raise InputError(f"{self.path}: no topic {topic!r}; topics are {names}")

    @property
    def skipped(self) -> dict[str, str]:
        """Topics whose messages cannot be decoded (no type definition), with their types."""
        return dict(self._skip)

    # -------------------------------------------------------------------------------------------- messages
    def messages(self, topics=None, *, start_ns: int | None = None, end_ns: int | None = None,
                 raw: bool = False) -> Iterator[BagMessage]:
        """Messages in log-time order, decoded (or ``msg`` = the raw bytes with ``raw``).

        Parameters
        ----------
        topics : str or iterable of str, optional
            Only these topics (default all that can be decoded).
        start_ns, end_ns : int, optional
            Log-time window, absolute nanoseconds, ``end_ns`` inclusive.
        """
        reader = self.reader
        if isinstance(topics, str):
            topics = [topics]
        wanted = None if topics is None else set(topics)
        if wanted is not None:
            have = {c.topic for c in reader.connections}
            unknown = sorted(wanted - have)
            if unknown:
                raise InputError(f"{self.path}: no topic {unknown[0]!r}; topics are {', '.join(sorted(have))}")
        conns = [c for c in reader.connections if c.topic not in self._skip
                 and (wanted is None or c.topic in wanted)]
        if not conns:
            return
        index = 0
        gen = reader.messages(connections=conns, start=start_ns,
                              stop=None if end_ns is None else int(end_ns) + 1)
        while True:
            try:
                conn, log_ns, data = next(gen)
            except StopIteration:
                return
            except MksError:
                raise
            except Exception as exc:  # noqa: BLE001 - rosbags' errors on a damaged file are of many types
                raise FormatError(self.path, f"damaged data (a corrupt chunk or a cut-off file) after message {index}: {_describe(exc)}") from None
            if raw:
                msg = data
            else:
                try:
                    msg = reader.deserialize(data, conn.msgtype)
                except Exception as exc:  # noqa: BLE001
                    raise FormatError(self.path, f"topic {conn.topic} message at {log_ns} ns cannot be decoded as "
                                                 f"{conn.msgtype}: {_describe(exc)}") from None
            yield BagMessage(index, conn.topic, conn.msgtype, int(log_ns), msg)
            index += 1

    def tf(self):
        """A :class:`~mks.ros.tf.TfBuffer` of every ``tf2_msgs/TFMessage`` on ``/tf`` and ``/tf_static``."""
        from mks.ros.tf import TfBuffer

        buf = TfBuffer()
        topics = [t["name"] for t in self.topics if t["type"] == TFMESSAGE and t["name"] not in self._skip
                  and t["name"].rstrip("/").endswith(("/tf", "/tf_static"))]
        if topics:
            for m in self.messages(topics):
                buf.add_message(m.msg, static=m.topic.endswith("tf_static"))
        return buf

    def frames(self, topic: str, *, target: str | None = None, tf=None, every: int = 1,
               start_ns: int | None = None, end_ns: int | None = None,
               keep_invalid: bool = False) -> Iterator[tuple[BagMessage, Frame]]:
        """The messages of one topic as frames (PointCloud2, LaserScan, depth Image with its CameraInfo).

        Parameters
        ----------
        topic : str
        target : str, optional
            Express every frame in this TF frame, at the message's header stamp; ``T_frame_sensor`` is then the
            sensor's pose in ``target``.
        tf : TfBuffer, optional
            The TF buffer (default: read from the bag when ``target`` is given).
        every : int
            Every n-th message only.
        start_ns, end_ns : int, optional
            Log-time window, absolute nanoseconds.
        keep_invalid : bool
            LaserScan: keep beams without a return as NaN (1 x N organized).
        """
        if int(every) < 1:
            raise InputError(f"every must be >= 1, got {every!r}")
        msgtype = self.topic_type(topic)
        if topic in self._skip:
            return
        if msgtype not in CONVERTIBLE:
            raise InputError(f"{self.path}: topic {topic} has type {msgtype}; only "
                             f"{', '.join(t.split('/')[-1] for t in CONVERTIBLE)} become point frames")
        if target is not None and tf is None:
            tf = self.tf()
        info_topic = None
        if msgtype == IMAGE:
            info_topic = topic.rsplit("/", 1)[0] + "/camera_info"
            if all(t["name"] != info_topic for t in self.topics):
                raise InputError(f"{self.path}: depth image topic {topic} needs its CameraInfo on {info_topic}, "
                                 f"which the bag does not have")
        info = None
        k = 0
        wanted = [topic] if info_topic is None else [topic, info_topic]
        for m in self.messages(wanted, start_ns=start_ns, end_ns=end_ns):
            if m.topic == info_topic:
                info = m.msg
                continue
            k += 1
            if (k - 1) % int(every):
                continue
            source = f"{self.path} {topic} message {k - 1}"
            frame = message_to_frame(m.msg, msgtype, info=info, keep_invalid=keep_invalid, source=source)
            if frame is None:
                continue
            if target is not None:
                T = tf.T_target_source(target, frame.frame_id, m.stamp_ns)
                frame = frame.transformed(T, frame_id=_norm(target))
            yield BagMessage(k - 1, m.topic, m.msgtype, m.log_ns, m.msg), frame


def _norm(name: str) -> str:
    from mks.ros.tf import normalize_frame

    return normalize_frame(name)


def message_to_frame(msg, msgtype: str, *, info=None, keep_invalid: bool = False, source: str = "") -> Frame | None:
    """A frame from a PointCloud2, LaserScan or Image message (None for a depth image before any CameraInfo)."""
    if msgtype == POINTCLOUD2:
        from mks.ros.pointcloud2 import from_pointcloud2

        return from_pointcloud2(msg, source=source or "PointCloud2")
    if msgtype == LASERSCAN:
        from mks.ros.laserscan import from_laserscan

        return from_laserscan(msg, keep_invalid=keep_invalid, source=source or "LaserScan")
    if msgtype == IMAGE:
        from mks.ros.image import COLOR_ENCODINGS, from_color_image, from_depth_image

        if str(msg.encoding) in COLOR_ENCODINGS:
            return from_color_image(msg, source=source or "Image")
        if info is None:
            warnings.warn(f"{source}: depth image before any CameraInfo; skipped", stacklevel=2)
            return None
        return from_depth_image(msg, info, source=source or "Image")
    raise InputError(f"{source}: messages of type {msgtype} do not become frames")


def open_bag(path: str | os.PathLike) -> Bag:
    """A :class:`Bag` to use as a context manager: ``with open_bag(p) as bag: ...``."""
    return Bag(path)


def stamp_array(messages) -> np.ndarray:
    """Header stamps (ns) of bag messages, shape (K,)."""
    return np.array([m.stamp_ns for m in messages], dtype=np.int64)
