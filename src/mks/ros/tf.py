"""A TF buffer: the tree of coordinate frames from ``/tf`` and ``/tf_static``, looked up at any time.

Each edge is a parent frame, a child frame and a time series of poses ``T_parent_child`` (translation + unit
quaternion). :meth:`TfBuffer.T_target_source` composes the chain between two frames through their lowest common
ancestor, interpolating each moving edge at the stamp (linear in translation, slerp in rotation); static edges hold
at any time. Frame names are normalized: a leading ``/`` (ROS 1 style) is dropped.

Scalar lookups run in plain Python (no numpy per edge), which is what makes tens of thousands of lookups per second
possible; :meth:`TfBuffer.T_target_source_many` evaluates one chain at many stamps with numpy.
"""
from __future__ import annotations

import bisect
import math
import struct
from collections.abc import Iterable

import numpy as np

from mks.errors import InputError

__all__ = ["TfBuffer", "normalize_frame", "quaternion_to_matrix", "matrix_to_quaternion", "TF_TOPICS"]

TF_TOPICS = ("/tf", "/tf_static")


def normalize_frame(name: str) -> str:
    """A frame name without its leading ``/`` (``"/base_link"`` and ``"base_link"`` are the same frame)."""
    return str(name).lstrip("/")


def quaternion_to_matrix(q) -> np.ndarray:
    """Rotation matrix, shape (..., 3, 3), of unit quaternions ``(x, y, z, w)``, shape (..., 4)."""
    q = np.asarray(q, dtype=np.float64)
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    out = np.empty(q.shape[:-1] + (3, 3))
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - z * w)
    out[..., 0, 2] = 2 * (x * z + y * w)
    out[..., 1, 0] = 2 * (x * y + z * w)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - x * w)
    out[..., 2, 0] = 2 * (x * z - y * w)
    out[..., 2, 1] = 2 * (y * z + x * w)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def matrix_to_quaternion(R) -> np.ndarray:
    """Unit quaternion ``(x, y, z, w)`` with ``w >= 0`` of a rotation matrix (3, 3)."""
    R = np.asarray(R, dtype=np.float64)
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [(R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s, 0.25 * s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        q = [0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s, (R[2, 1] - R[1, 2]) / s]
    elif R[1, 1] > R[2, 2]:
        s = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        q = [(R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s, (R[0, 2] - R[2, 0]) / s]
    else:
        s = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        q = [(R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s, (R[1, 0] - R[0, 1]) / s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


# --------------------------------------------------------------------- scalar pose algebra in plain Python
def _qrot(q, v):
    x, y, z, w = q
    vx, vy, vz = v
    # v + 2 w (u x v) + 2 u x (u x v), u = (x, y, z)
    cx, cy, cz = y * vz - z * vy, z * vx - x * vz, x * vy - y * vx
    return (vx + 2 * (w * cx + y * cz - z * cy), vy + 2 * (w * cy + z * cx - x * cz),
            vz + 2 * (w * cz + x * cy - y * cx))


def _compose(a, b):
    """(q, t) of pose a @ pose b (written out: this is the inner loop of a lookup)."""
    (ax, ay, az, aw), (tx, ty, tz) = a
    (bx, by, bz, bw), (vx, vy, vz) = b
    cx, cy, cz = ay * vz - az * vy, az * vx - ax * vz, ax * vy - ay * vx
    return ((aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
             aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz),
            (tx + vx + 2 * (aw * cx + ay * cz - az * cy), ty + vy + 2 * (aw * cy + az * cx - ax * cz),
             tz + vz + 2 * (aw * cz + ax * cy - ay * cx)))


def _inverse(a):
    q, t = a
    qi = (-q[0], -q[1], -q[2], q[3])
    r = _qrot(qi, t)
    return qi, (-r[0], -r[1], -r[2])


_MATRIX = struct.Struct("16d")


def _to_matrix(pose) -> np.ndarray:
    (x, y, z, w), (tx, ty, tz) = pose
    # Plain Python, then the 16 doubles packed straight into a fresh array: building it from nested lists costs
    # more than the rest of a lookup.
    out = np.empty((4, 4))
    _MATRIX.pack_into(out, 0,
                      1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w), tx,
                      2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w), ty,
                      2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y), tz,
                      0.0, 0.0, 0.0, 1.0)
    return out


def _compose_matrix(a, b) -> np.ndarray:
    """The 4x4 matrix of pose a @ pose b: :func:`_compose` and :func:`_to_matrix` in one (the last step of a
    lookup), without the intermediate tuples."""
    (ax, ay, az, aw), (tx, ty, tz) = a
    (bx, by, bz, bw), (vx, vy, vz) = b
    cx, cy, cz = ay * vz - az * vy, az * vx - ax * vz, ax * vy - ay * vx
    x = aw * bx + ax * bw + ay * bz - az * by
    y = aw * by - ax * bz + ay * bw + az * bx
    z = aw * bz + ax * by - ay * bx + az * bw
    w = aw * bw - ax * bx - ay * by - az * bz
    out = np.empty((4, 4))
    _MATRIX.pack_into(out, 0,
                      1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
                      tx + vx + 2 * (aw * cx + ay * cz - az * cy),
                      2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
                      ty + vy + 2 * (aw * cy + az * cx - ax * cz),
                      2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
                      tz + vz + 2 * (aw * cz + ax * cy - ay * cx),
                      0.0, 0.0, 0.0, 1.0)
    return out


_IDENT = ((0.0, 0.0, 0.0, 1.0), (0.0, 0.0, 0.0))


class _Edge:
    __slots__ = ("parent", "static", "stamps", "poses", "_sorted", "_arrays", "_iv")

    def __init__(self, parent: str, static: bool):
        self.parent = parent
        self.static = static
        self.stamps: list[int] = []
        self.poses: list = []
        self._sorted = True
        self._arrays = None
        self._iv = None

    def add(self, stamp_ns: int, pose) -> None:
        if self.static:
            # A static transform has no history: the latest one holds at any time.
            self.stamps, self.poses = [stamp_ns], [pose]
        else:
            if self.stamps and stamp_ns < self.stamps[-1]:
                self._sorted = False
            self.stamps.append(stamp_ns)
            self.poses.append(pose)
        self._arrays = None
        self._iv = None

    def _sort(self) -> None:
        if not self._sorted:
            order = sorted(range(len(self.stamps)), key=self.stamps.__getitem__)
            self.stamps = [self.stamps[i] for i in order]
            self.poses = [self.poses[i] for i in order]
            self._sorted = True

    def _intervals(self) -> list:
        """Per interval between samples, what slerp needs (computed once): start, 1/length, the first quaternion
        q0, the unit quaternion u orthogonal to it in the plane of q0 and q1 (q1 taken on q0's hemisphere; None
        for a nearly parallel pair, which is lerped), the angle between them, the start translation and its
        change. Slerp at fraction a is then ``cos(a theta) q0 + sin(a theta) u``."""
        self._sort()
        out = []
        for k in range(len(self.stamps) - 1):
            (q0, t0), (q1, t1) = self.poses[k], self.poses[k + 1]
            dot = q0[0] * q1[0] + q0[1] * q1[1] + q0[2] * q1[2] + q0[3] * q1[3]
            if dot < 0:
                q1, dot = (-q1[0], -q1[1], -q1[2], -q1[3]), -dot
            span = self.stamps[k + 1] - self.stamps[k]
            if dot > 0.9995:
                theta, u = 0.0, q1  # nearly parallel: normalized lerp towards q1, no division by sin(theta) ~ 0
            else:
                theta = math.acos(dot)
                inv_sin = 1.0 / math.sin(theta)
                u = tuple((b - dot * a) * inv_sin for a, b in zip(q0, q1))
            out.append((self.stamps[k], 1.0 / span if span else 0.0, q0, u, theta, t0,
                        (t1[0] - t0[0], t1[1] - t0[1], t1[2] - t0[2])))
        self._iv = out
        return out

    def at(self, stamp_ns: int | None, child: str):
        if self.static:
            return self.poses[-1]
        return self.interp(stamp_ns, child)

    def interp(self, stamp_ns: int | None, child: str):
        """The pose of a moving edge at a stamp (the latest for None): a sample, or slerp/lerp between two."""
        iv = self._iv
        if iv is None:
            iv = self._intervals()  # sorts the samples too
        if stamp_ns is None:
            return self.poses[-1]
        st = self.stamps
        i = bisect.bisect_left(st, stamp_ns)
        if i < len(st) and st[i] == stamp_ns:
            return self.poses[i]
        if i == 0 or i == len(st):
            raise self._out_of_range(stamp_ns, child)
        s0, inv_span, q0, u, theta, t0, d = iv[i - 1]
        a = (stamp_ns - s0) * inv_span
        if theta == 0.0:
            w0 = 1.0 - a
            x, y, z, w = (w0 * q0[0] + a * u[0], w0 * q0[1] + a * u[1], w0 * q0[2] + a * u[2],
                          w0 * q0[3] + a * u[3])
            norm = 1.0 / math.sqrt(x * x + y * y + z * z + w * w)
            q = (x * norm, y * norm, z * norm, w * norm)
        else:
            c, sn = math.cos(a * theta), math.sin(a * theta)
            q = (c * q0[0] + sn * u[0], c * q0[1] + sn * u[1], c * q0[2] + sn * u[2], c * q0[3] + sn * u[3])
        return q, (t0[0] + a * d[0], t0[1] + a * d[1], t0[2] + a * d[2])

    def _out_of_range(self, stamp_ns: int, child: str) -> InputError:
        first, last = self.stamps[0], self.stamps[-1]
        if stamp_ns < first:
            how = f"{(first - stamp_ns) * 1e-9:.6f} s before the first"
        else:
            how = f"{(stamp_ns - last) * 1e-9:.6f} s after the last"
        return InputError(f"TF {self.parent!r} -> {child!r}: stamp {stamp_ns} ns is {how} transform "
                          f"(the buffer holds {len(self.stamps)} from {first} to {last} ns)")

    def arrays(self):
        if self._arrays is None:
            self._sort()
            q = np.array([p[0] for p in self.poses], dtype=np.float64).reshape(-1, 4)
            t = np.array([p[1] for p in self.poses], dtype=np.float64).reshape(-1, 3)
            self._arrays = (np.asarray(self.stamps, dtype=np.int64), q, t)
        return self._arrays

    def at_many(self, stamps: np.ndarray, child: str):
        st, q, t = self.arrays()
        k = stamps.shape[0]
        if self.static:
            return np.repeat(q[-1:], k, axis=0), np.repeat(t[-1:], k, axis=0)
        bad = (stamps < st[0]) | (stamps > st[-1])
        if bad.any():
            worst = stamps[bad][np.argmax(np.abs(stamps[bad] - np.where(stamps[bad] < st[0], st[0], st[-1])))]
            raise self._out_of_range(int(worst), child)
        i = np.clip(np.searchsorted(st, stamps, side="left"), 1, max(len(st) - 1, 1))
        if len(st) == 1:
            return np.repeat(q, k, axis=0), np.repeat(t, k, axis=0)
        s0, s1 = st[i - 1], st[i]
        a = ((stamps - s0) / (s1 - s0).astype(np.float64))[:, None]
        return _slerp_many(q[i - 1], q[i], a), t[i - 1] + a * (t[i] - t[i - 1])


def _slerp_many(q0, q1, a):
    dot = np.sum(q0 * q1, axis=1)
    q1 = np.where(dot[:, None] < 0, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))[:, None]
    s = np.sin(theta)
    near = (dot > 0.9995)[:, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        s0 = np.where(near, 1 - a, np.sin((1 - a) * theta) / s)
        s1 = np.where(near, a, np.sin(a * theta) / s)
    q = s0 * q0 + s1 * q1
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _qmul_many(a, b):
    ax, ay, az, aw = a.T
    bx, by, bz, bw = b.T
    return np.stack([aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz], axis=1)


class TfBuffer:
    """The transform tree of a recording, looked up at any stamp.

    Examples
    --------
    >>> tf = TfBuffer()
    >>> tf.add("odom", "base_link", 0, (1, 0, 0), (0, 0, 0, 1))
    >>> tf.T_target_source("odom", "base_link", 0)[:3, 3].tolist()
    [1.0, 0.0, 0.0]
    """

    def __init__(self):
        self._edges: dict[str, _Edge] = {}
        self._chains: dict[tuple[str, str], object] = {}  # lookup plans (see _plan)

    # ------------------------------------------------------------------------------------------- filling
    def add(self, parent: str, child: str, stamp_ns: int, translation, rotation_xyzw, *,
            static: bool = False) -> None:
        """Add one transform ``T_parent_child`` (translation in metres, unit quaternion ``x y z w``)."""
        parent, child = normalize_frame(parent), normalize_frame(child)
        if not parent or not child or parent == child:
            raise InputError(f"TF transform needs two different frame names, got {parent!r} -> {child!r}")
        q = tuple(float(v) for v in rotation_xyzw)
        t = tuple(float(v) for v in translation)
        norm = math.sqrt(sum(v * v for v in q))
        if len(q) != 4 or len(t) != 3 or not (norm > 1e-9) or not all(map(math.isfinite, q + t)):
            raise InputError(f"TF {parent!r} -> {child!r}: bad transform t={t} q={q}")
        q = tuple(v / norm for v in q)
        edge = self._edges.get(child)
        if edge is None or edge.parent != parent or edge.static != static:
            # A frame has one parent; a new parent (or kind) replaces the old edge, as in tf2.
            edge = self._edges[child] = _Edge(parent, static)
            self._chains.clear()
        elif static:
            self._chains.clear()  # lookup plans hold static poses composed in advance
        edge.add(int(stamp_ns), (q, t))

    def add_message(self, msg, *, static: bool = False) -> None:
        """Add every transform of a ``tf2_msgs/TFMessage`` (from ``/tf``, or ``/tf_static`` with ``static``)."""
        for ts in msg.transforms:
            tr, rot = ts.transform.translation, ts.transform.rotation
            stamp = int(ts.header.stamp.sec) * 1_000_000_000 + int(ts.header.stamp.nanosec)
            self.add(ts.header.frame_id, ts.child_frame_id, stamp, (tr.x, tr.y, tr.z),
                     (rot.x, rot.y, rot.z, rot.w), static=static)

    def add_matrix(self, parent: str, child: str, stamp_ns: int, T_parent_child, *, static: bool = False) -> None:
        """Add one transform given as a 4x4 matrix."""
        T = np.asarray(T_parent_child, dtype=np.float64)
        self.add(parent, child, stamp_ns, T[:3, 3], matrix_to_quaternion(T[:3, :3]), static=static)

    # ------------------------------------------------------------------------------------------- queries
    @property
    def frames(self) -> dict[str, str]:
        """Every child frame and its parent."""
        return {c: e.parent for c, e in self._edges.items()}

    def __contains__(self, frame: str) -> bool:
        name = normalize_frame(frame)
        return name in self._edges or any(e.parent == name for e in self._edges.values())

    def is_static(self, child: str) -> bool:
        edge = self._edges.get(normalize_frame(child))
        return edge is not None and edge.static

    def time_range(self, child: str) -> tuple[int, int] | None:
        """First and last stamp (ns) of a moving frame's transforms; None for a static or root frame."""
        edge = self._edges.get(normalize_frame(child))
        if edge is None or edge.static:
            return None
        edge._sort()
        return edge.stamps[0], edge.stamps[-1]

    def _path(self, frame: str) -> list[str]:
        path = [frame]
        seen = {frame}
        while frame in self._edges:
            frame = self._edges[frame].parent
            if frame in seen:
                raise InputError(f"TF has a loop through frame {frame!r}")
            path.append(frame)
            seen.add(frame)
        return path

    def _chain(self, target: str, source: str) -> tuple[list[str], list[str]]:
        """Frames from source up to the common ancestor, and from target up to it (ancestor excluded)."""
        target, source = normalize_frame(target), normalize_frame(source)
        for f in (target, source):
            if f not in self:
                known = sorted(set(self._edges) | {e.parent for e in self._edges.values()})
                shown = ", ".join(known[:12]) + (" ..." if len(known) > 12 else "")
                raise InputError(f"unknown TF frame {f!r}; known frames: {shown or '(none)'}")
        up_s, up_t = self._path(source), self._path(target)
        on_t = {f: i for i, f in enumerate(up_t)}
        for i, f in enumerate(up_s):
            if f in on_t:
                return up_s[:i], up_t[:on_t[f]]
        raise InputError(f"TF frames {target!r} and {source!r} are not connected (their roots are "
                         f"{up_t[-1]!r} and {up_s[-1]!r})")

    def T_target_source(self, target: str, source: str, stamp_ns: int | None = None) -> np.ndarray:
        """Pose of ``source`` in ``target`` at a stamp: ``p_target = T @ p_source``, shape (4, 4).

        Parameters
        ----------
        target, source : str
            Frame names (a leading ``/`` is ignored).
        stamp_ns : int, optional
            Time in nanoseconds. None takes each moving edge's latest transform.

        Raises
        ------
        InputError
            If a frame is unknown, the frames are not connected, or the stamp is outside the time a moving edge
            of the chain covers (the message says by how much).
        """
        plan = self._chains.get((target, source))
        if plan is None:
            plan = self._plan(target, source)
        if plan.__class__ is np.ndarray:  # every edge static: one pose at any time
            return plan.copy()
        steps_s, steps_t, inv_t = plan
        stamp = None if stamp_ns is None else int(stamp_ns)
        a_source = None  # T_ancestor_source
        last = len(steps_s) - 1
        for k, (edge, item) in enumerate(steps_s):
            pose = item if edge is None else edge.interp(stamp, item)
            if a_source is None:
                a_source = pose
            elif k == last and inv_t is _IDENT:  # the source chain ends at the target
                return _compose_matrix(pose, a_source)
            else:
                a_source = _compose(pose, a_source)
        if a_source is None:
            a_source = _IDENT
        if inv_t is None:
            a_target = None
            for edge, item in steps_t:
                pose = item if edge is None else edge.interp(stamp, item)
                a_target = pose if a_target is None else _compose(pose, a_target)
            if a_target is None:
                return _to_matrix(a_source)
            inv_t = _inverse(a_target)
        return _compose_matrix(inv_t, a_source)

    def _plan(self, target: str, source: str):
        """How to look up ``(target, source)``: per side, the steps from the frame up to the common ancestor,
        ``(edge, child)`` for a moving edge and ``(None, pose)`` for a run of static edges composed once; and the
        target side's inverse when it is all static. A chain of static edges alone is its matrix."""
        up_s, up_t = self._chain(target, source)

        def steps(chain):
            out = []
            for child in chain:
                edge = self._edges[child]
                if not edge.static:
                    out.append((edge, child))
                elif out and out[-1][0] is None:
                    out[-1] = (None, _compose(edge.poses[-1], out[-1][1]))
                else:
                    out.append((None, edge.poses[-1]))
            return out

        steps_s, steps_t = steps(up_s), steps(up_t)
        inv_t = None
        if all(e is None for e, _ in steps_t):
            inv_t = _inverse(steps_t[0][1]) if steps_t else _IDENT
        if all(e is None for e, _ in steps_s):
            a_source = steps_s[0][1] if steps_s else _IDENT
            plan = _to_matrix(_compose(inv_t, a_source)) if inv_t is not None else None
            if plan is not None:
                plan.setflags(write=False)
                self._chains[(target, source)] = plan
                return plan
        plan = (steps_s, steps_t, inv_t)
        self._chains[(target, source)] = plan
        return plan

    def T_target_source_many(self, target: str, source: str, stamps_ns: Iterable[int]) -> np.ndarray:
        """:meth:`T_target_source` at many stamps at once, shape (K, 4, 4)."""
        stamps = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
        up_s, up_t = self._chain(target, source)
        k = stamps.shape[0]

        def compose_up(chain):
            q = np.tile([0.0, 0.0, 0.0, 1.0], (k, 1))
            t = np.zeros((k, 3))
            for child in chain:
                qe, te = self._edges[child].at_many(stamps, child)
                # (qe, te) @ (q, t)
                R = quaternion_to_matrix(qe)
                t = np.einsum("kij,kj->ki", R, t) + te
                q = _qmul_many(qe, q)
            return q, t

        qs, ts = compose_up(up_s)
        qt, tt = compose_up(up_t)
        Rt = quaternion_to_matrix(qt)
        out = np.zeros((k, 4, 4))
        out[:, 3, 3] = 1.0
        # inv(T_a_target) @ T_a_source
        out[:, :3, :3] = np.einsum("kji,kjl->kil", Rt, quaternion_to_matrix(qs))
        out[:, :3, 3] = np.einsum("kji,kj->ki", Rt, ts - tt)
        return out
