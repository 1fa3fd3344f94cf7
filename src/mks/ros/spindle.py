"""Spindle assembly: planar laser scans on a spinning joint -> one 3-D cloud per half or full turn.

A 2-D laser (the thesis's Hokuyo, the MultiSense SL's) turns on a motor; each beam is measured at its own time
``stamp + i * time_increment`` and so at its own spindle angle. Each beam is posed by the laser's pose at that time
(``T_target_laser(t)``, from TF or from the joint angle and the mount), and beams are grouped by how far the
spindle has turned since the first beam of the cloud: a new cloud starts every half turn (pi) or full turn (2 pi).
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterable

import numpy as np

from mks.errors import ConfigError, InputError
from mks.frame import Frame
from mks.ros.laserscan import from_laserscan
from mks.ros.tf import TfBuffer, matrix_to_quaternion, normalize_frame, quaternion_to_matrix

__all__ = ["SpindleSettings", "AngleSeries", "joint_pose", "tf_pose", "SpindleAssembler", "assemble_spindle"]

PoseFn = Callable[[np.ndarray], np.ndarray]


@dataclasses.dataclass(frozen=True)
class SpindleSettings:
    """How scans are grouped into clouds.

    Parameters
    ----------
    per : {"half", "full"}
        One cloud per half turn (pi: a spinning 2-D laser with a 180 degree or wider field of view sees everything
        each half turn) or per full turn (2 pi).
    min_points : int
        Clouds with fewer points are not emitted.
    """

    per: str = "half"
    min_points: int = 1

    def __post_init__(self):
        if self.per not in ("half", "full"):
            raise ConfigError(f"spindle per must be 'half' or 'full', got {self.per!r}")
        if int(self.min_points) < 0:
            raise ConfigError(f"spindle min_points must be >= 0, got {self.min_points!r}")

    @property
    def period(self) -> float:
        return math.pi if self.per == "half" else 2 * math.pi


class AngleSeries:
    """A joint angle over time (radians, unwrapped), interpolated linearly between samples.

    Parameters
    ----------
    stamps_ns : array_like of int, shape (K,)
    angles : array_like of float, shape (K,)
        Radians; wrapped values (in ``[-pi, pi)``) are unwrapped.
    name : str
        The joint, for error messages.
    """

    def __init__(self, stamps_ns, angles, *, name: str = "joint"):
        st = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
        a = np.asarray(angles, dtype=np.float64).reshape(-1)
        if st.shape != a.shape or st.size < 2:
            raise InputError(f"joint {name!r}: need at least two (stamp, angle) samples, got {st.size}")
        order = np.argsort(st, kind="stable")
        self.stamps_ns, self.name = st[order], name
        self.angles = np.unwrap(a[order])

    @classmethod
    def from_joint_states(cls, messages: Iterable, joint: str) -> "AngleSeries":
        """From ``sensor_msgs/JointState`` messages: the ``position`` of the joint named ``joint``."""
        stamps, angles = [], []
        for msg in messages:
            names = list(msg.name)
            if joint in names:
                i = names.index(joint)
                stamps.append(int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec))
                angles.append(float(msg.position[i]))
        if not stamps:
            raise InputError(f"no JointState message names joint {joint!r}")
        return cls(stamps, angles, name=joint)

    @classmethod
    def from_tf(cls, tf: TfBuffer, child: str, *, axis=None) -> "AngleSeries":
        """From the moving TF edge ``parent -> child``: its rotation angle about ``axis`` (default: the mean axis)."""
        child = normalize_frame(child)
        edge = tf._edges.get(child)
        if edge is None or edge.static:
            raise InputError(f"TF frame {child!r} is not a moving frame, so it gives no spindle angle")
        st, q, _ = edge.arrays()
        vec = q[:, :3]
        if axis is None:
            # The axis of the largest rotations; flip samples onto one hemisphere first.
            big = vec[np.linalg.norm(vec, axis=1) > 1e-6]
            if not big.size:
                raise InputError(f"TF frame {child!r} does not rotate")
            ref = big[np.argmax(np.linalg.norm(big, axis=1))]
            axis = np.sum(np.where((big @ ref)[:, None] < 0, -big, big), axis=0)
        axis = np.asarray(axis, dtype=np.float64)
        axis = axis / np.linalg.norm(axis)
        angles = 2 * np.arctan2(vec @ axis, q[:, 3])
        return cls(st, angles, name=child)

    def __call__(self, stamps_ns) -> np.ndarray:
        """Angles (rad) at the stamps, shape (K,); an :class:`InputError` outside the samples' time span."""
        t = np.asarray(stamps_ns, dtype=np.int64)
        lo, hi = self.stamps_ns[0], self.stamps_ns[-1]
        if t.size and (t.min() < lo or t.max() > hi):
            worst = t.min() if t.min() < lo else t.max()
            off = (lo - worst) if worst < lo else (worst - hi)
            raise InputError(f"joint {self.name!r}: stamp {int(worst)} ns is {off * 1e-9:.6f} s outside the "
                             f"angle samples [{lo}, {hi}] ns")
        return np.interp(t.astype(np.float64), self.stamps_ns.astype(np.float64), self.angles)


def _axis_rotation(axis, angles) -> np.ndarray:
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    half = np.asarray(angles, dtype=np.float64)[:, None] / 2
    q = np.hstack([np.sin(half) * axis, np.cos(half)])
    return quaternion_to_matrix(q)


def joint_pose(angle: AngleSeries, *, axis=(1.0, 0.0, 0.0), T_target_spindle=None, T_spindle_laser=None) -> PoseFn:
    """Laser poses from the spindle angle: ``T_target_spindle @ Rot(axis, angle(t)) @ T_spindle_laser``.

    Parameters
    ----------
    angle : AngleSeries
    axis : (3,)
        Spindle axis in the spindle's mount frame (the MultiSense SL spins about x).
    T_target_spindle, T_spindle_laser : (4, 4), optional
        The fixed mount of the spindle in the target frame, and of the laser on the spinning part. Identity.
    """
    A = np.eye(4) if T_target_spindle is None else np.asarray(T_target_spindle, dtype=np.float64)
    B = np.eye(4) if T_spindle_laser is None else np.asarray(T_spindle_laser, dtype=np.float64)

    def pose(stamps_ns: np.ndarray) -> np.ndarray:
        R = _axis_rotation(axis, angle(stamps_ns))
        M = np.zeros((R.shape[0], 4, 4))
        M[:, :3, :3] = R
        M[:, 3, 3] = 1.0
        return A @ M @ B

    return pose


def tf_pose(tf: TfBuffer, target: str, laser_frame: str) -> PoseFn:
    """Laser poses from a TF buffer: ``T_target_laser`` at each stamp (interpolated)."""

    def pose(stamps_ns: np.ndarray) -> np.ndarray:
        return tf.T_target_source_many(target, laser_frame, stamps_ns)

    return pose


class SpindleAssembler:
    """Feeds LaserScans in time order; returns a 3-D cloud each time a half (or full) turn completes.

    Parameters
    ----------
    angle : callable
        Spindle angle (rad, unwrapped) at an array of stamps (ns), e.g. an :class:`AngleSeries`.
    pose : callable
        ``T_target_laser`` at an array of stamps (ns), shape (K, 4, 4): :func:`tf_pose` or :func:`joint_pose`.
    target_frame : str
        Name of the frame the clouds are expressed in.
    settings : SpindleSettings, optional
    """

    def __init__(self, *, angle: Callable, pose: PoseFn, target_frame: str,
                 settings: SpindleSettings | None = None):
        self.angle, self.pose, self.target_frame = angle, pose, normalize_frame(target_frame)
        self.settings = settings or SpindleSettings()
        self._angle0: float | None = None
        self._turn = 0
        self._parts: list[dict] = []

    def add(self, scan) -> list[Frame]:
        """Add one LaserScan message; returns the clouds that it completes (usually none or one)."""
        frame = from_laserscan(scan)
        stamp_ns = frame.meta["stamp_ns"]
        beams = frame.source_index
        t_ns = stamp_ns + np.round(beams * float(scan.time_increment) * 1e9).astype(np.int64)
        if not t_ns.size:
            return []
        ang = self.angle(t_ns)
        if self._angle0 is None:
            self._angle0 = float(ang[0])
        turn = np.floor(np.abs(ang - self._angle0) / self.settings.period).astype(np.int64)
        T = self.pose(t_ns)
        p = np.einsum("kij,kj->ki", T[:, :3, :3], frame.xyz.astype(np.float64)) + T[:, :3, 3]
        part = {"xyz": p, "t_ns": t_ns, "angle": ang, "turn": turn, "range": frame["range"],
                "intensity": frame["intensity"] if "intensity" in frame else None, "T": T}
        out = []
        for k in np.unique(turn):
            if k > self._turn:
                cloud = self._emit()
                if cloud is not None:
                    out.append(cloud)
                self._turn = int(k)
            sel = turn == k
            self._parts.append({key: (v[sel] if isinstance(v, np.ndarray) else v) for key, v in part.items()})
        return out

    def flush(self) -> Frame | None:
        """The cloud of the turn in progress (incomplete: ``meta["complete"]`` is False), or None."""
        cloud = self._emit(complete=False)
        return cloud

    def _emit(self, *, complete: bool = True) -> Frame | None:
        parts, self._parts = self._parts, []
        if not parts:
            return None
        xyz = np.vstack([p["xyz"] for p in parts])
        if xyz.shape[0] < self.settings.min_points or xyz.shape[0] == 0:
            return None
        t_ns = np.concatenate([p["t_ns"] for p in parts])
        t0 = int(t_ns[0])
        fields = {"x": xyz[:, 0].astype(np.float32), "y": xyz[:, 1].astype(np.float32),
                  "z": xyz[:, 2].astype(np.float32),
                  "range": np.concatenate([p["range"] for p in parts]),
                  "time": ((t_ns - t0) * 1e-9).astype(np.float32),
                  "spindle_angle": np.concatenate([p["angle"] for p in parts]).astype(np.float32)}
        if all(p["intensity"] is not None for p in parts):
            fields["intensity"] = np.concatenate([p["intensity"] for p in parts])
        Ts = np.concatenate([p["T"] for p in parts])
        T_mid = Ts[Ts.shape[0] // 2].copy()
        # Re-orthonormalize the sensor pose (float round-off from composition).
        T_mid[:3, :3] = quaternion_to_matrix(matrix_to_quaternion(T_mid[:3, :3]))
        return Frame(fields, frame_id=self.target_frame, stamp=t0 * 1e-9, T_frame_sensor=T_mid,
                     meta={"format": "spindle", "stamp_ns": t0, "turn": self._turn, "complete": complete,
                           "per": self.settings.per})


def assemble_spindle(scans: Iterable, *, angle: Callable, pose: PoseFn, target_frame: str,
                     settings: SpindleSettings | None = None, include_partial: bool = False) -> list[Frame]:
    """All clouds from a sequence of LaserScans (see :class:`SpindleAssembler`)."""
    asm = SpindleAssembler(angle=angle, pose=pose, target_frame=target_frame, settings=settings)
    out: list[Frame] = []
    for scan in scans:
        out.extend(asm.add(scan))
    if include_partial:
        last = asm.flush()
        if last is not None:
            out.append(last)
    return out
