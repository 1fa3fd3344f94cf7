"""Write results as a ROS 2 mcap bag (through rosbags) that rosbags, ``ros2 bag`` and Foxglove can open.

A :class:`McapRecorder` writes clouds as ``sensor_msgs/msg/PointCloud2`` (every frame field, so segment and class
labels too), detections as one ``geometry_msgs/msg/PoseStamped`` per object and a
``visualization_msgs/msg/MarkerArray`` (a box and a text label per object), and the TF tree as
``tf2_msgs/msg/TFMessage`` on ``/tf_static`` (and ``/tf`` for moving frames). The mcap file carries the message
definitions, so no type store is needed to read it back. A path ending in ``.mcap`` becomes that one file; any other
path becomes a ROS 2 bag directory (``metadata.yaml`` + the mcap storage file).
"""
from __future__ import annotations

import dataclasses
import os
import shutil
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from mks.errors import InputError
from mks.frame import Frame

__all__ = ["BoxDetection", "McapRecorder", "DEFAULT_COLORS"]

# Box colours (r, g, b), cycled by detection id.
DEFAULT_COLORS = ((0.90, 0.30, 0.20), (0.20, 0.60, 0.90), (0.30, 0.80, 0.30), (0.95, 0.75, 0.20),
                  (0.70, 0.40, 0.85), (0.40, 0.85, 0.85))


@dataclasses.dataclass(frozen=True)
class BoxDetection:
    """One detected object: a labelled, posed box.

    Parameters
    ----------
    label : str
        Class or model name.
    T_frame_object : array_like, shape (4, 4)
        Pose of the box centre in the message frame.
    size : (3,) floats
        Full box extents along the object's x, y, z axes, metres.
    score : float
        Detection score (shown in the label when finite).
    id : int
        Marker id (unique per detection in one message).
    """

    label: str
    T_frame_object: np.ndarray
    size: tuple[float, float, float] = (0.1, 0.1, 0.1)
    score: float = float("nan")
    id: int = 0


def _pose_msg(T):
    from mks.ros.tf import matrix_to_quaternion
    from mks.ros.typestore import msg_type

    T = np.asarray(T, dtype=np.float64)
    q = matrix_to_quaternion(T[:3, :3])
    return msg_type("geometry_msgs/msg/Pose")(
        position=msg_type("geometry_msgs/msg/Point")(x=float(T[0, 3]), y=float(T[1, 3]), z=float(T[2, 3])),
        orientation=msg_type("geometry_msgs/msg/Quaternion")(x=float(q[0]), y=float(q[1]), z=float(q[2]),
                                                             w=float(q[3])))


class McapRecorder:
    """Writes messages into a new ROS 2 mcap bag; use as a context manager.

    Parameters
    ----------
    path : path-like
        ``OUT.mcap`` (one file) or a folder name (a ROS 2 bag directory).
    force : bool
        Replace an existing output.
    """

    def __init__(self, path: str | os.PathLike, *, force: bool = False):
        self.path = Path(path)
        self.single_file = self.path.suffix.lower() == ".mcap"
        if self.path.exists() and not force:
            raise InputError(f"{self.path}: exists; pass force=True (--force) to replace it")
        if not self.path.parent.is_dir():
            raise InputError(f"{self.path}: folder {self.path.parent} does not exist")
        self._force = force
        # Written beside the output and moved into place when complete, so that no half bag is left behind.
        self._bagdir = self.path.with_name(self.path.name + ".part")
        self._writer = None
        self._conns: dict[str, object] = {}
        self.counts: dict[str, int] = {}

    def __enter__(self) -> "McapRecorder":
        self.open()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def open(self) -> None:
        from rosbags.rosbag2 import StoragePlugin, Writer

        if self._bagdir.exists():
            shutil.rmtree(self._bagdir)
        self._writer = Writer(self._bagdir, version=Writer.VERSION_LATEST, storage_plugin=StoragePlugin.MCAP)
        self._writer.open()

    def abort(self) -> None:
        """Stop without writing the output (the partial bag is removed)."""
        if self._writer is not None:
            try:
                self._writer.close()
            except Exception:  # noqa: BLE001 - already failing; do not hide the first error
                pass
            self._writer = None
        shutil.rmtree(self._bagdir, ignore_errors=True)

    def close(self) -> Path:
        """Finish the bag and move it into place; returns the output path."""
        if self._writer is None:
            return self.path
        self._writer.close()
        self._writer = None
        if self.path.exists():
            shutil.rmtree(self.path) if self.path.is_dir() else self.path.unlink()
        if self.single_file:
            files = sorted(self._bagdir.glob("*.mcap"))
            os.replace(files[0], self.path)
            shutil.rmtree(self._bagdir)
        else:
            os.replace(self._bagdir, self.path)
        return self.path

    # ------------------------------------------------------------------------------------------- writing
    def write(self, topic: str, msgtype: str, msg, stamp_ns: int) -> None:
        """Write one message object (a rosbags ROS 2 Humble message) at log time ``stamp_ns``."""
        from mks.ros.typestore import typestore

        if self._writer is None:
            raise InputError(f"{self.path}: recorder is not open")
        conn = self._conns.get(topic)
        if conn is None:
            conn = self._conns[topic] = self._writer.add_connection(topic, msgtype, typestore=typestore())
        elif conn.msgtype != msgtype:
            raise InputError(f"topic {topic} carries {conn.msgtype}; cannot also write {msgtype}")
        self._writer.write(conn, int(stamp_ns), typestore().serialize_cdr(msg, msgtype))
        self.counts[topic] = self.counts.get(topic, 0) + 1

    def cloud(self, topic: str, frame: Frame, *, stamp_ns: int | None = None, frame_id: str | None = None) -> None:
        """A frame as PointCloud2 (every field is written: x y z, segment, class, ...)."""
        from mks.ros.pointcloud2 import MSGTYPE, to_pointcloud2

        msg = to_pointcloud2(frame, stamp_ns=stamp_ns, frame_id=frame_id)
        self.write(topic, MSGTYPE, msg, msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)

    def detections(self, topic: str, boxes: Iterable[BoxDetection], *, frame_id: str, stamp_ns: int) -> None:
        """Each detection as a PoseStamped on ``TOPIC/poses``, and all as one MarkerArray on ``TOPIC/markers``
        (a CUBE per object and a TEXT_VIEW_FACING label above it; a DELETEALL first clears the previous set)."""
        from mks.ros.typestore import make_header, msg_type

        boxes = list(boxes)
        header = make_header(stamp_ns, frame_id)
        marker_t = msg_type("visualization_msgs/msg/Marker")
        vec3, rgba = msg_type("geometry_msgs/msg/Vector3"), msg_type("std_msgs/msg/ColorRGBA")
        dur = msg_type("builtin_interfaces/msg/Duration")(sec=0, nanosec=0)
        ident = np.eye(4)

        def marker(kind, mid, ns, pose_T, scale, color, text="", action=None):
            return marker_t(
                header=header, ns=ns, id=int(mid), type=kind, action=marker_t.ADD if action is None else action,
                pose=_pose_msg(pose_T), scale=vec3(x=float(scale[0]), y=float(scale[1]), z=float(scale[2])),
                color=rgba(r=float(color[0]), g=float(color[1]), b=float(color[2]), a=float(color[3])),
                lifetime=dur, frame_locked=False, points=[], colors=[], texture_resource="",
                texture=msg_type("sensor_msgs/msg/CompressedImage")(header=header, format="",
                                                                    data=np.zeros(0, np.uint8)),
                uv_coordinates=[], text=text, mesh_resource="",
                mesh_file=msg_type("visualization_msgs/msg/MeshFile")(filename="", data=np.zeros(0, np.uint8)),
                mesh_use_embedded_materials=False)

        markers = [marker(marker_t.CUBE, 0, "", ident, (1, 1, 1), (0, 0, 0, 0), action=marker_t.DELETEALL)]
        for k, b in enumerate(boxes):
            T = np.asarray(b.T_frame_object, dtype=np.float64)
            if T.shape != (4, 4) or not np.all(np.isfinite(T)):
                raise InputError(f"detection {k} ({b.label!r}): T_frame_object must be a finite 4x4 pose")
            size = np.asarray(b.size, dtype=np.float64)
            col = DEFAULT_COLORS[int(b.id) % len(DEFAULT_COLORS)]
            self.write(f"{topic}/poses", "geometry_msgs/msg/PoseStamped",
                       msg_type("geometry_msgs/msg/PoseStamped")(header=header, pose=_pose_msg(T)), stamp_ns)
            markers.append(marker(marker_t.CUBE, b.id, "boxes", T, size, (*col, 0.5)))
            above = T.copy()
            above[:3, :3] = np.eye(3)
            above[:3, 3] = T[:3, 3] + [0, 0, 0.6 * float(np.linalg.norm(size)) + 0.05]
            text = b.label if not np.isfinite(b.score) else f"{b.label} {b.score:.2f}"
            markers.append(marker(marker_t.TEXT_VIEW_FACING, b.id, "labels", above, (0, 0, 0.1), (1, 1, 1, 1), text))
        self.write(f"{topic}/markers", "visualization_msgs/msg/MarkerArray",
                   msg_type("visualization_msgs/msg/MarkerArray")(markers=markers), stamp_ns)

    def transforms(self, edges: Iterable[tuple[str, str, np.ndarray]], *, stamp_ns: int = 0,
                   static: bool = True) -> None:
        """``(parent, child, T_parent_child)`` edges as one TFMessage on ``/tf_static`` (or ``/tf``)."""
        from mks.ros.tf import matrix_to_quaternion
        from mks.ros.typestore import make_header, msg_type

        out = []
        for parent, child, T in edges:
            T = np.asarray(T, dtype=np.float64)
            q = matrix_to_quaternion(T[:3, :3])
            tf_t = msg_type("geometry_msgs/msg/Transform")(
                translation=msg_type("geometry_msgs/msg/Vector3")(x=float(T[0, 3]), y=float(T[1, 3]),
                                                                  z=float(T[2, 3])),
                rotation=msg_type("geometry_msgs/msg/Quaternion")(x=float(q[0]), y=float(q[1]), z=float(q[2]),
                                                                  w=float(q[3])))
            out.append(msg_type("geometry_msgs/msg/TransformStamped")(
                header=make_header(stamp_ns, parent), child_frame_id=str(child), transform=tf_t))
        if out:
            self.write("/tf_static" if static else "/tf", "tf2_msgs/msg/TFMessage",
                       msg_type("tf2_msgs/msg/TFMessage")(transforms=out), stamp_ns)
