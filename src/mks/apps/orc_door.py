"""The ORC demo's door and door handle: :func:`mks.models.door.detect_door` on the fused head cloud (the wall lies
beyond the work space the other objects are cut from), and their report entries with errors against the
simulator's truth."""
from __future__ import annotations

import numpy as np

from mks.models.door import DoorGeometry, DoorSettings, detect_door, handle_offset, handle_points

__all__ = ["door_entries", "true_handle_pose"]


def true_handle_pose(T_world_door: np.ndarray, viewpoint_world: np.ndarray,
                     geometry: DoorGeometry = DoorGeometry()) -> np.ndarray:
    """``T_world_handle`` of the true door's handle on the face that looks towards the viewpoint."""
    T = np.asarray(T_world_door, dtype=np.float64)
    face = 1 if T[:3, 1] @ (np.asarray(viewpoint_world) - T[:3, 3]) > 0 else -1
    return T @ handle_offset(geometry, face)


def door_entries(points_world: np.ndarray, viewpoint_world: np.ndarray, truth=None, *, name: str = "door",
                 geometry: DoorGeometry = DoorGeometry(), settings: DoorSettings = DoorSettings()) -> list[dict]:
    """Report entries of the door (``object`` ``name``) and its handle (``name + "_handle"``).

    Parameters
    ----------
    points_world : ndarray, shape (N, 3)
        The head's cloud in the world frame (z up), metres.
    viewpoint_world : ndarray, shape (3,)
        The sensor's position in the world.
    truth : mks.sim.scene.Scene, optional
        The simulated scene; when it holds an object ``name``, each found entry gets its ``error``.

    Returns
    -------
    list of dict
        Two entries: ``object``, ``class``, ``found``, and when found ``T_world_object``, ``score``, ``error``
        (``rotation_deg``, ``translation_m``), else ``best_rejected_score`` and ``reason``.
    """
    from mks.apps.orc_evaluate import pose_error

    res = detect_door(points_world, viewpoint=viewpoint_world, up=(0.0, 0.0, 1.0), geometry=geometry,
                      settings=settings)
    T_true = None
    if truth is not None and name in [o.name for o in truth.objects]:
        T_true = np.asarray(truth.object(name).T_world_object, dtype=np.float64)
    g = geometry
    # The leaf's box corners (their centroid is the leaf's centre) and the handle's surface.
    leaf = np.array([[x, y, z] for x in (0.0, g.width) for y in (-g.thickness / 2, g.thickness / 2)
                     for z in (0.0, g.height)])
    lever = handle_points(g, spacing=0.004)
    out = []
    for obj, found, T, score, pts, T_ref in (
            (name, res.door_found, res.T_scene_door, res.door_score, leaf, T_true),
            (f"{name}_handle", res.handle_found, res.T_scene_handle, res.handle_score, lever,
             None if T_true is None else true_handle_pose(T_true, viewpoint_world, g))):
        if not found:
            out.append({"object": obj, "class": obj, "found": False, "best_rejected_score": float(score),
                        "reason": res.reason, "searched": "wall depth profile"})
            continue
        entry = {"object": obj, "class": obj, "found": True, "T_world_object": np.asarray(T).tolist(),
                 "score": float(score), "searched": "wall depth profile"}
        if T_ref is not None:
            entry["error"] = pose_error(np.asarray(T), T_ref, pts)
        out.append(entry)
    return out
