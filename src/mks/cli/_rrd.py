"""``--rrd OUT.rrd`` for ``mks demo`` and ``mks run``: each stage of a run as a step of a rerun recording."""
from __future__ import annotations

import numpy as np


def _box_of_points(pts: np.ndarray, label: str):
    from mks.viz.scene import Box

    pts = pts[np.isfinite(pts).all(axis=1)]
    if not len(pts):
        return None
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    T = np.eye(4)
    T[:3, 3] = (lo + hi) / 2
    return Box(T, np.maximum((hi - lo) / 2, 1e-3), label=label)


def record_demo_rrd(path, result, *, force: bool = False) -> None:
    """The demo's stages: the fused cloud, its segments, the classified objects, the detections, the timings."""
    from mks.viz.rrd import Recorder
    from mks.viz.scene import Box

    frame = result.frame
    T = np.eye(4) if result.T_world_frame is None else np.asarray(result.T_world_frame, dtype=np.float64)
    world = frame.transformed(T, frame_id="world") if frame.n else frame
    rec = Recorder(path, force=force, application="mks demo")
    rec.stage("acquire and fuse")
    rec.log_frame("cloud", world, color_by="rgb" if "rgb" in world else None)
    rec.stage("segment")
    rec.log_frame("cloud", world, color_by="segment" if "segment" in world else None)
    rec.stage("classify")
    seg = np.asarray(world["segment"]) if "segment" in world else np.full(world.n, -1)
    xyz = np.asarray(world.xyz, dtype=np.float64)
    objects = [b for o in result.report.get("objects", [])
               if (b := _box_of_points(xyz[seg == o["segment"]], f"{o.get('class') or '?'} (segment {o['segment']})"))]
    rec.log_boxes("objects", objects)
    rec.stage("detect")
    dets = []
    for k, d in enumerate(result.report.get("detections", [])):
        if d.get("T_world_object") is None:  # searched for, not found
            rec.log_text(f"{d.get('object') or d.get('name', 'object')}: not found")
            continue
        Td = np.asarray(d["T_world_object"], dtype=np.float64)
        near = min(objects, key=lambda b: np.linalg.norm(b.scene_center - Td[:3, 3]), default=None)
        half = near.half_size if near is not None else np.full(3, 0.1)
        score = d.get("score")
        dets.append(Box(Td, half, np.linalg.inv(Td)[:3, :3] @ (near.scene_center - Td[:3, 3]) if near else np.zeros(3),
                        f"{d.get('class') or d.get('name', 'object')} {k}"
                        + (f" (score {float(score):.3g})" if score is not None else "")))
    rec.log_boxes("detections", dets)
    if result.drill_points_world is not None:
        rec.log_points("model_in_found_pose", np.asarray(result.drill_points_world), color=(0, 0, 0))
    rec.stage("report")
    for name, secs in (result.report.get("seconds") or {}).items():
        if isinstance(secs, (int, float)):
            rec.log_text(f"{name}: {secs:.2f} s")
    rec.close()


def record_run_rrd(path, kernel, result, *, force: bool = False) -> None:
    """A task's stages: each sensor of its plan (inputs first) with its frame, then the matches of each model."""
    from mks.sensors.logical import LogicalSensor
    from mks.viz.rrd import Recorder
    from mks.viz.scene import Box

    rec = Recorder(path, force=force, application="mks run")
    for name in result.plan:
        sensor = kernel.sensors.get(name)
        rec.stage(name)
        if not isinstance(sensor, LogicalSensor):
            continue
        frame = kernel.acquire(name)
        if frame.has_xyz and frame.schema["x"].count == 1 and frame.n:
            rec.log_frame(name, frame)
        else:
            rec.log_text(f"{name}: {frame.n} rows ({', '.join(frame.names[:6])})")
    for k, p in enumerate(result.passes):
        rec.stage(f"pass {k}")
        rec.log_text(f"pass {k}: {p.acquired_points} points acquired")
        if p.request.roi is not None:
            lo, hi = (np.asarray(v, dtype=np.float64) for v in p.request.roi)
            T = np.eye(4)
            T[:3, 3] = (lo + hi) / 2
            rec.log_boxes("roi", [Box(T, (hi - lo) / 2, label=f"region of interest, pass {k}")])
    rec.stage("matches")
    for model, items in result.matches.items():
        boxes, points = [], []
        for i, item in enumerate(items):
            if "T_scene_model" in item:  # a detected object: its pose as a labelled box with axes
                score = item.get("score")
                boxes.append(Box(np.asarray(item["T_scene_model"], dtype=np.float64), np.full(3, 0.05),
                                 label=f"{model} {i}" + (f" ({float(score):.3g})" if score is not None else "")))
            elif "position" in item or "centroid" in item:
                points.append(np.asarray(item.get("position", item.get("centroid")), dtype=np.float64)[:3])
            elif all(c in item for c in "xyz"):  # a matched feature vector: one point per row
                points.append(np.array([float(item["x"]), float(item["y"]), float(item["z"])]))
        if boxes:
            rec.log_boxes(f"matches/{model}", boxes)
        if points:
            rec.log_points(f"matches/{model}/points", np.array(points), color=(255, 140, 0))
        rec.log_text(f"model {model}: {len(items)} match(es)")
    rec.close()
