"""Recording a kernel's outputs into a ROS 2 mcap bag: clouds, detections and the TF tree of each frame.

For one task result it writes, at the frame's stamp, every logical sensor the task ran whose frame has locations as
``sensor_msgs/msg/PointCloud2`` on ``/mks/<sensor>`` (all fields: segment, class, ...), each model's matches as
``/mks/<model>/poses`` (PoseStamped) and ``/mks/<model>/markers`` (a labelled box per match), and once the kernel's
transform tree (``world -> base -> each physical sensor``) on ``/tf_static``.
"""
from __future__ import annotations

import numpy as np

from mks.ros.record import BoxDetection, McapRecorder

__all__ = ["kernel_tf_edges", "match_boxes", "KernelRecorder"]


def kernel_tf_edges(kernel) -> list[tuple[str, str, np.ndarray]]:
    """``(parent, child, T_parent_child)``: the world -> base pose and each physical sensor on the base."""
    from mks.sensors.physical import PhysicalSensor

    edges = [("world", kernel.base_frame, np.asarray(kernel.T_world_base, dtype=np.float64))]
    for s in kernel.sensors.values():
        if isinstance(s, PhysicalSensor) and s.frame_id != kernel.base_frame:
            edges.append((kernel.base_frame, s.frame_id, np.asarray(s.T_base_sensor, dtype=np.float64)))
    return edges


def match_boxes(items: list[dict], label: str) -> list[BoxDetection]:
    """Boxes of a model's matches: posed by ``T_base_model`` or placed at ``x y z``, sized by ``length``,
    ``breadth`` and ``height`` where the match has them (10 cm otherwise)."""
    out = []
    for k, item in enumerate(items):
        if "T_base_model" in item:
            T = np.asarray(item["T_base_model"], dtype=np.float64)
        elif all(c in item for c in ("x", "y", "z")):
            T = np.eye(4)
            T[:3, 3] = [float(item["x"]), float(item["y"]), float(item["z"])]
        else:
            continue
        size = tuple(max(float(item.get(key, 0.1) or 0.0), 0.02) for key in ("length", "breadth", "height"))
        score = item.get("score", item.get("dissimilarity", float("nan")))
        out.append(BoxDetection(label, T, size, float(score) if score is not None else float("nan"), k))
    return out


class KernelRecorder:
    """Writes a kernel's results frame by frame (see the module docstring); use as a context manager."""

    def __init__(self, path, kernel, *, force: bool = False):
        self.kernel = kernel
        self.rec = McapRecorder(path, force=force)
        self._tf_written = False

    def __enter__(self) -> "KernelRecorder":
        self.rec.open()
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.rec.__exit__(exc_type, exc, tb)

    def frame(self, result, stamp_ns: int) -> None:
        """Record one task result (its sensors' frames are still in the kernel's cache) at ``stamp_ns``."""
        from mks.sensors.logical import LogicalSensor

        k = self.kernel
        if not self._tf_written:
            self.rec.transforms(kernel_tf_edges(k), stamp_ns=stamp_ns)
            self._tf_written = True
        for name in result.plan:
            s = k.sensors.get(name)
            if not isinstance(s, LogicalSensor):
                continue
            frame = k.acquire(name)
            if frame.has_xyz and frame.schema["x"].count == 1 and frame.n:
                self.rec.cloud(f"/mks/{name}", frame, stamp_ns=stamp_ns, frame_id=frame.frame_id or k.base_frame)
        for model, items in result.matches.items():
            sensor = result.sensors.get(model)
            frame_id = k.base_frame
            if sensor is not None and sensor in k.sensors:
                frame_id = k.acquire(sensor).frame_id or k.base_frame
            self.rec.detections(f"/mks/{model}", match_boxes(items, model), frame_id=frame_id, stamp_ns=stamp_ns)

    def close(self):
        return self.rec.close()
