"""Recordings for the rerun viewer (``.rrd`` files; needs the optional extra ``mks[viz]``, i.e. ``rerun-sdk``).

A :class:`Recorder` writes one recording: clouds (coloured by a field), detection boxes with their axes and
labels, sensor poses and text, each stage of a pipeline at its own step of the ``stage`` timeline. Open the file
with ``rerun OUT.rrd``.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from mks.errors import InputError
from mks.viz.scene import Box, point_colors, up_vector

AXIS_COLORS = np.array([[230, 40, 40], [40, 200, 40], [40, 90, 230]], dtype=np.uint8)


def _rerun():
    try:
        import rerun
    except ImportError:
        raise InputError("writing a rerun recording needs rerun-sdk: pip install 'mks[viz]'") from None
    return rerun


class Recorder:
    """Write a rerun recording to ``path`` (refused if it exists, unless ``force``).

    Parameters
    ----------
    path : path-like
        The ``.rrd`` file.
    force : bool
        Replace an existing file.
    application : str
        The recording's application id, shown by the viewer.
    up : ndarray, shape (3,), optional
        The scene's up axis in world coordinates (:func:`mks.viz.scene.up_vector`): ``-y`` for a camera frame
        makes the viewer use the optical convention (x right, y down, z forward); default z up.
    """

    def __init__(self, path: str | os.PathLike, *, force: bool = False, application: str = "mks",
                 up: np.ndarray | None = None):
        from mks.io import check_output_path

        rr = _rerun()
        self.path = check_output_path(path, force=force)
        if self.path.suffix.lower() != ".rrd":
            raise InputError(f"{path}: a rerun recording is a .rrd file")
        self._rr = rr
        self._rec = rr.RecordingStream(application)
        self._tmp = self.path.with_name(f".{self.path.name}.part")
        self._rec.save(str(self._tmp))
        self._step = 0
        self._stages: list[str] = []
        camera = up is not None and np.allclose(up, [0.0, -1.0, 0.0])
        self._rec.log("world", rr.ViewCoordinates.RDF if camera else rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)

    def stage(self, name: str) -> None:
        """Start the next step of the ``stage`` timeline; what is logged next belongs to stage ``name``."""
        self._rec.set_time("stage", sequence=len(self._stages))
        self._stages.append(name)
        self._rec.log("stages", self._rr.TextLog(f"stage {len(self._stages) - 1}: {name}"))

    def log_frame(self, entity: str, frame, *, color_by: str | None = None, radius: float | None = None) -> None:
        """Log a frame's finite points under ``world/ENTITY`` with colours, and its sensor pose."""
        if not frame.has_xyz:
            raise InputError(f"{entity}: a frame without x y z cannot be drawn")
        colors, _ = point_colors(frame, color_by)
        ok = frame.finite_mask()
        kw = {}
        if radius is not None:
            kw["radii"] = radius
        self._rec.log(f"world/{entity}/points", self._rr.Points3D(np.asarray(frame.xyz)[ok], colors=colors[ok], **kw))
        self.log_pose(f"{entity}/sensor", frame.T_frame_sensor)

    def log_points(self, entity: str, points: np.ndarray, *, color=(0, 0, 0), radius: float | None = None) -> None:
        """Log bare points (such as a model in its found pose) in one colour."""
        pts = np.asarray(points, dtype=np.float64)
        pts = pts[np.isfinite(pts).all(axis=1)]
        kw = {"radii": radius} if radius is not None else {}
        self._rec.log(f"world/{entity}", self._rr.Points3D(pts, colors=np.tile(np.asarray(color, np.uint8),
                                                                                  (len(pts), 1)), **kw))

    def log_pose(self, entity: str, T: np.ndarray, *, length: float = 0.1) -> None:
        """Log a pose as a transform of ``world/ENTITY`` with its x (red), y (green), z (blue) axes."""
        T = np.asarray(T, dtype=np.float64)
        self._rec.log(f"world/{entity}", self._rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
        self._rec.log(f"world/{entity}/axes", self._rr.Arrows3D(origins=np.zeros((3, 3)),
                                                                 vectors=np.eye(3) * length, colors=AXIS_COLORS))

    def log_boxes(self, entity: str, boxes: list[Box]) -> None:
        """Log detection boxes with their labels, each with its pose axes."""
        rr = self._rr
        if not boxes:
            self._rec.log(f"world/{entity}", rr.Clear(recursive=True))
            return
        for i, box in enumerate(boxes):
            T = np.asarray(box.T_scene_box, dtype=np.float64)
            self._rec.log(f"world/{entity}/{i}", rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
            self._rec.log(f"world/{entity}/{i}/box", rr.Boxes3D(centers=[box.center], half_sizes=[box.half_size],
                                                                labels=[box.label], colors=[[255, 140, 0]]))
            length = float(max(np.max(box.half_size), 1e-3))
            self._rec.log(f"world/{entity}/{i}/axes", rr.Arrows3D(origins=np.zeros((3, 3)),
                                                                   vectors=np.eye(3) * length, colors=AXIS_COLORS))

    def log_text(self, text: str) -> None:
        self._rec.log("stages", self._rr.TextLog(text))

    def close(self) -> Path:
        """Finish the file and move it into place; returns its path."""
        self._rec.flush()
        self._rec.disconnect()
        os.replace(self._tmp, self.path)
        return self.path

    @property
    def stages(self) -> list[str]:
        return list(self._stages)


def record_frames(path, frames: list[tuple[str, object]], *, color_by: str | None = None, boxes: list[Box] = (),
                  force: bool = False) -> Path:
    """Write a recording of named frames and detection boxes (what ``mks view --rrd`` writes)."""
    rec = Recorder(path, force=force, up=up_vector(frames[0][1]) if frames else None)
    rec.stage("view")
    for name, frame in frames:
        rec.log_frame(name, frame, color_by=color_by)
        up = up_vector(frame)
        rec.log_text(f"{name}: {frame.n} rows, up axis {np.round(up, 3).tolist()}")
    if boxes:
        rec.log_boxes("detections", list(boxes))
    return rec.close()
