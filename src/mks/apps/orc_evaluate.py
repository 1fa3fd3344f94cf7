"""The ORC demo's evaluation: what each segment is (class, size, the simulator's true object) and how far a
detected pose lies from the simulator's ground truth."""
from __future__ import annotations

import numpy as np

from mks.apps.orc_detect import SEARCH_REJECTIONS
from mks.transform import rotation_angle_deg, transform_points

__all__ = ["classification_accuracy", "describe_segments", "evaluate_detections", "evaluate_object",
           "pose_error", "symmetric_pose_error"]


def describe_segments(acquired, classes: list[str]) -> list[dict]:
    """One entry per segment of the classified frame.

    Parameters
    ----------
    acquired : Acquired
    classes : list of str
        The classifier's class names, by index.

    Returns
    -------
    list of dict
        ``segment``, ``class`` (majority vote of its points, None when unclassified), ``confidence`` (largest),
        ``points``, ``centroid_world`` (metres) and ``true_object`` (the simulator's majority label, or None).
    """
    classified = acquired.classified
    seg = np.asarray(classified["segment"])
    cls_idx = np.asarray(classified["class"])
    conf = np.asarray(classified["confidence"]) if "confidence" in classified else np.zeros(classified.n)
    xyz_world = transform_points(acquired.T_world_frame, np.asarray(classified.xyz, dtype=np.float64))
    true_names = [o.name for o in acquired.truth.objects]
    out = []
    for sid in np.unique(seg[seg >= 0]):
        rows = seg == sid
        c = int(np.bincount(cls_idx[rows][cls_idx[rows] >= 0]).argmax()) if (cls_idx[rows] >= 0).any() else -1
        gt = np.asarray(classified["object"])[rows] if "object" in classified else np.array([-1])
        gt = gt[gt >= 0]
        gt_name = true_names[int(np.bincount(gt).argmax())] if gt.size else None
        p = xyz_world[rows]
        out.append({
            "segment": int(sid), "class": classes[c] if c >= 0 else None,
            "confidence": float(conf[rows].max()) if rows.any() else 0.0, "points": int(rows.sum()),
            "centroid_world": p.mean(axis=0).tolist(), "true_object": gt_name,
        })
    return out


def pose_error(T_est: np.ndarray, T_true: np.ndarray, model_points: np.ndarray) -> dict:
    """Rotation error (degrees) and the distance between the model centroid under both poses (metres).

    Parameters
    ----------
    T_est, T_true : ndarray, shape (4, 4)
        Estimated and true ``T_world_object``.
    model_points : ndarray, shape (M, 3)
        The model's points, whose centroid is compared.
    """
    c = model_points.mean(axis=0)
    t_err = float(np.linalg.norm(transform_points(T_est, c[None])[0] - transform_points(T_true, c[None])[0]))
    return {"rotation_deg": rotation_angle_deg(T_est, T_true), "translation_m": t_err}


def evaluate_detections(detections, acquired, target: str, model_points: np.ndarray) -> list[dict]:
    """Report entries of the detections, in the world frame, with their error where the simulator knows the truth.

    Parameters
    ----------
    detections : list of mks.models.ppf.Detection
        In the classified frame; occlusion-aware ones carry ``plain_score`` and ``occlusion``.
    acquired : Acquired
    target : str
        The object's name in the scene and its class.
    model_points : ndarray, shape (M, 3)
        The PPF model's points (model frame).

    Returns
    -------
    list of dict
        ``name``, ``class``, ``T_world_object``, ``score``, ``detector_score`` (the plain score),
        ``inlier_fraction``, ``verification`` (the occlusion-aware counts) and ``error`` when known.
    """
    names = [o.name for o in acquired.truth.objects]
    truth = acquired.truth.object(target) if target in names else None
    out = []
    for d in detections:
        T_world_object = acquired.T_world_frame @ np.asarray(d.T_scene_model)
        entry = {"object": target, "found": True,
                 "name": target, "class": target, "T_world_object": T_world_object.tolist(), "score": d.score,
                 "detector_score": d.score if d.plain_score is None else d.plain_score,
                 "inlier_fraction": d.inlier_fraction, "verification": d.occlusion}
        if truth is not None:
            entry["error"] = pose_error(T_world_object, np.asarray(truth.T_world_object), model_points)
        out.append(entry)
    return out


def symmetric_pose_error(T_est: np.ndarray, T_true: np.ndarray, model_points: np.ndarray, axis: np.ndarray
                         ) -> dict:
    """:func:`pose_error` for an object symmetric about ``axis`` (model frame): ``rotation_deg`` is the angle
    between the estimated and the true axis (as directed vectors: an object turned end to end is wrong), also
    given as ``axis_deg``; ``full_rotation_deg`` is the rotation error with the turn about the axis counted, and
    ``adds_m`` the ADD-S (mean distance from each moved model point to the nearest truly placed one, metres)."""
    from scipy.spatial import cKDTree

    out = pose_error(T_est, T_true, model_points)
    a = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    ae, at = np.asarray(T_est)[:3, :3] @ a, np.asarray(T_true)[:3, :3] @ a
    out["full_rotation_deg"] = out["rotation_deg"]
    out["axis_deg"] = out["rotation_deg"] = float(np.degrees(np.arccos(np.clip(ae @ at, -1.0, 1.0))))
    moved, truth = transform_points(T_est, model_points), transform_points(T_true, model_points)
    out["adds_m"] = float(cKDTree(truth).query(moved)[0].mean())
    return out


def evaluate_object(outcome, acquired, name: str, cls: str, model_points: np.ndarray,
                    axis: np.ndarray | None = None) -> dict:
    """The report entry of one posed object: ``object``, ``class``, ``found`` and, when found,
    ``T_world_object``, ``score`` and ``error`` (``rotation_deg``, ``translation_m``; with ``axis``, a
    symmetric object's: ``rotation_deg`` about that axis, see :func:`symmetric_pose_error`) where the simulator knows the truth; when not found, the
    best rejected hypothesis's ``best_rejected_score`` (None when none was verified) and the ``reason`` it was
    rejected (:data:`mks.apps.orc_detect.SEARCH_REJECTIONS`)."""
    names = [o.name for o in acquired.truth.objects]
    truth = acquired.truth.object(name) if name in names else None
    if not outcome.detections:
        b = outcome.best_rejected
        return {"object": name, "class": cls, "found": False,
                "best_rejected_score": None if b is None else float(b.score),
                "reason": "no pose hypothesis could be verified" if b is None else
                SEARCH_REJECTIONS[getattr(b, "reason", "") or "score"], "searched": outcome.searched}
    d = outcome.detections[0]
    T = acquired.T_world_frame @ np.asarray(d.T_scene_model)
    entry = {"object": name, "class": cls, "found": True, "T_world_object": T.tolist(), "score": float(d.score),
             "searched": outcome.searched}
    if truth is not None:
        T_true = np.asarray(truth.T_world_object)
        entry["error"] = (pose_error(T, T_true, model_points) if axis is None
                          else symmetric_pose_error(T, T_true, model_points, axis))
    return entry


def classification_accuracy(segments: list[dict], acquired) -> dict:
    """Per-segment class accuracy against the simulator: ``accuracy`` (segments whose class is their true
    object's class, over segments with a true object; None when there is none) and ``segments`` (that count)."""
    classes = {o.name: o.cls for o in acquired.truth.objects}
    judged = [o for o in segments if o.get("true_object") in classes]
    right = sum(o["class"] == classes[o["true_object"]] for o in judged)
    return {"accuracy": right / len(judged) if judged else None, "segments": len(judged)}
