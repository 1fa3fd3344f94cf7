"""What a view shows: a colour per point, detection boxes with their axes, and which way is up."""
from __future__ import annotations

import dataclasses

import numpy as np

from mks.errors import InputError

_UNASSIGNED = np.array([184, 184, 184], dtype=np.uint8)
# tab20 without its greys: distinct colours for categories (segment ids, labels, classes).
_PALETTE = np.array([
    (31, 119, 180), (174, 199, 232), (255, 127, 14), (255, 187, 120), (44, 160, 44), (152, 223, 138),
    (214, 39, 40), (255, 152, 150), (148, 103, 189), (197, 176, 213), (140, 86, 75), (196, 156, 148),
    (227, 119, 194), (247, 182, 210), (188, 189, 34), (219, 219, 141), (23, 190, 207), (158, 218, 229)],
    dtype=np.uint8)
CATEGORICAL = ("segment", "label", "object", "class", "ground", "flat", "scan", "classification")
AXES = {"x": 0, "y": 1, "z": 2}


@dataclasses.dataclass(frozen=True)
class Box:
    """An oriented box: a detected model's bounding box in its found pose.

    Parameters
    ----------
    T_scene_box : ndarray, shape (4, 4)
        Pose of the box frame in the scene; the box is centred on ``center`` in that frame.
    half_size : ndarray, shape (3,)
        Half the edge lengths along the box frame's axes, metres.
    center : ndarray, shape (3,)
        Centre in the box frame (the model's bounding-box centre), metres.
    label : str
        Text drawn with the box.
    """

    T_scene_box: np.ndarray
    half_size: np.ndarray
    center: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    label: str = ""

    def corners(self) -> np.ndarray:
        """The 8 corners in the scene, shape (8, 3)."""
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
        local = np.asarray(self.center) + signs * np.asarray(self.half_size)
        T = np.asarray(self.T_scene_box, dtype=np.float64)
        return local @ T[:3, :3].T + T[:3, 3]

    @property
    def scene_center(self) -> np.ndarray:
        T = np.asarray(self.T_scene_box, dtype=np.float64)
        return T[:3, :3] @ np.asarray(self.center) + T[:3, 3]


def boxes_from_detections(report: dict, model_points: np.ndarray | None = None, *, name: str = "model") -> list[Box]:
    """Boxes of the instances in a ``mks detect --json`` report.

    The box is the model's axis-aligned bounding box (from ``model_points`` in the model frame), or a 5 cm cube
    at the model origin when no model points are given.
    """
    instances = report.get("instances")
    if not isinstance(instances, list):
        raise InputError("a detection report needs a list 'instances' (as DetectionResult.to_json() writes it)")
    if model_points is not None and len(model_points):
        pts = np.asarray(model_points, dtype=np.float64)
        pts = pts[np.isfinite(pts).all(axis=1)]
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        center, half = (lo + hi) / 2, (hi - lo) / 2
    else:
        center, half = np.zeros(3), np.full(3, 0.025)
    boxes = []
    for i, inst in enumerate(instances):
        T = np.asarray(inst.get("T_scene_model"), dtype=np.float64)
        if T.shape != (4, 4):
            raise InputError(f"instance {i}: T_scene_model must be a 4x4 matrix")
        score = inst.get("score")
        label = f"{name} {i}" + (f" (score {float(score):.3g})" if score is not None else "")
        boxes.append(Box(T, half, center, label))
    return boxes


def point_colors(frame, color_by: str | None = None) -> tuple[np.ndarray, str]:
    """An (N, 3) uint8 colour per row and what it shows.

    ``color_by``: a field name (categorical fields such as ``segment`` get one colour per value, -1 grey; other
    numeric fields a blue-to-yellow ramp over their 2nd..98th percentile; ``rgb`` its colours), or None for the
    default: ``rgb`` if present, else ``segment``, else height along the frame's up axis.
    """
    if color_by is None:
        color_by = "rgb" if "rgb" in frame else ("segment" if "segment" in frame else None)
    if color_by is None:
        if not frame.has_xyz:
            return np.tile(_UNASSIGNED, (frame.n, 1)), "grey"
        up = up_vector(frame)
        return ramp(np.asarray(frame.xyz, dtype=np.float64) @ up), "height"
    if color_by not in frame:
        raise InputError(f"color_by={color_by!r}: the frame has no field {color_by!r}; it has "
                         f"{', '.join(frame.names)}")
    values = np.asarray(frame[color_by])
    if color_by == "rgb" and values.ndim == 2 and values.shape[1] == 3:
        return values.astype(np.uint8), "rgb"
    if values.ndim != 1:
        raise InputError(f"color_by={color_by!r}: the field has {values.shape[1]} values per point; choose a "
                         "field with one")
    if color_by in CATEGORICAL or values.dtype.kind in "iub":
        return categorical(values), color_by
    return ramp(values), color_by


def categorical(values: np.ndarray) -> np.ndarray:
    """One palette colour per distinct value (in sorted order), grey for negative values."""
    values = np.asarray(values)
    out = np.tile(_UNASSIGNED, (len(values), 1))
    ids, inverse = np.unique(values, return_inverse=True)
    colour_of = np.array([_PALETTE[k % len(_PALETTE)] for k in range(len(ids))], dtype=np.uint8).reshape(-1, 3)
    keep = values >= 0 if values.dtype.kind in "if" else np.ones(len(values), bool)
    out[keep] = colour_of[inverse.reshape(-1)[keep]]
    return out


def ramp(values: np.ndarray) -> np.ndarray:
    """A blue-to-yellow colour ramp (viridis end points) over the 2nd..98th percentile; NaN grey."""
    v = np.asarray(values, dtype=np.float64)
    ok = np.isfinite(v)
    out = np.tile(_UNASSIGNED, (len(v), 1))
    if not ok.any():
        return out
    lo, hi = np.percentile(v[ok], [2, 98])
    t = np.clip((v[ok] - lo) / (hi - lo if hi > lo else 1.0), 0, 1)[:, None]
    stops = np.array([[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], np.float64)
    pos = t[:, 0] * (len(stops) - 1)
    i = np.minimum(pos.astype(int), len(stops) - 2)
    f = (pos - i)[:, None]
    out[ok] = np.rint(stops[i] * (1 - f) + stops[i + 1] * f).astype(np.uint8)
    return out


def up_vector(frame, up: str | None = None) -> np.ndarray:
    """The scene's up direction in the frame's coordinates, a unit (3,) vector.

    ``up``: ``x``, ``y``, ``z``, ``-x``, ``-y`` or ``-z`` to choose it. Otherwise it comes from the sensor pose:
    a camera frame (an organized cloud, or a ``frame_id`` naming an optical frame) has image rows running down
    the sensor's +y axis (the optical convention of ROS REP 103 and of Kinect PCD files), so up is the sensor's
    -y axis expressed in the frame; any other frame is z-up (REP 103 body frames).
    """
    if up is not None:
        text = up.strip().lower()
        sign = -1.0 if text.startswith("-") else 1.0
        axis = text.lstrip("+-")
        if axis not in AXES:
            raise InputError(f"up={up!r}: expected x, y, z, -x, -y or -z")
        v = np.zeros(3)
        v[AXES[axis]] = sign
        return v
    camera = frame.is_organized or "optical" in frame.frame_id.lower() or frame.meta.get("sensor_model") == "camera"
    if camera:
        R = np.asarray(frame.T_frame_sensor, dtype=np.float64)[:3, :3]
        return -R[:, 1]
    return np.array([0.0, 0.0, 1.0])


def view_rotation(up: np.ndarray) -> np.ndarray:
    """A rotation ``R`` (3, 3) taking the frame to a z-up view frame: ``p_view = R @ p_frame``."""
    z = np.asarray(up, dtype=np.float64) / np.linalg.norm(up)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    x = helper - z * (helper @ z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z])
