"""PPF detection in simulated RGB-D tabletop scenes: several real meshes on a table, occluding each other, seen
by the simulated Kinect-class camera with its default noise and dropouts (issue 5, "synthetic scenes").

Oracle: the scene's ground truth ``T_world_object``. The captured frame is in "world", so a detection's
``T_scene_model`` is compared with ``T_world_object`` directly. Success (issue 5): rotation error < 5 degrees (up
to the object's symmetries) and centroid error < 5 % of the model diameter, with default detector settings.
Figures are in ``docs/detection.md`` ("Simulated tabletop scenes").
"""
from __future__ import annotations

import logging

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from mks.io import read_mesh
from mks.paths import allowed_paths
from mks.models.ppf import PPFDetector
from mks.sim import RGBDCamera, Scene, look_at, parse_scene
from mks.transform import rotation_angle_deg

SEED = 0
_FLIPS = tuple(Rotation.from_rotvec(np.pi * np.eye(3)[i]).as_matrix() for i in range(3))
# name: (file in meshes/, scale to metres, symmetry). Symmetry: None, a unit axis (a surface of revolution about
# it), or rotations about the model centroid that map the surface (nearly) onto itself. Checked below: the fuze
# bottle is a surface of revolution about its z axis; box.STL is a thin-walled hollow box, whose 180-degree flips
# differ only in its holes and bosses. Teapot and Suzanne are compared strictly (the teapot's spout and handle
# break its near-symmetry about z; no detection came out flipped).
OBJECTS = {
    "box": ("box.STL", 0.03, _FLIPS),                  # 0.28 m; placed first: it needs the most room
    "teapot": ("teapot.stl", 0.004, None),             # 0.25 m
    "suzanne": ("suzanne.ply", 0.08, None),            # 0.22 m
    "fuze": ("fuze.ply", 1.0, (0.0, 0.0, 1.0)),      # 0.22 m bottle, already in metres
}
# Two views from the long side of the table, about 1 m away, looking down 20-25 degrees; the central 320 x 240
# pixels of the Kinect image (fx = 525 px), which covers the table region of the objects.
EYES = ([-0.8, -0.25, 1.2], [-0.55, 0.6, 1.15])
TARGET = [0.0, 0.0, 0.8]
CAMERA = RGBDCamera(width=320, height=240)
# (object, view) pairs that fail with default settings, with the reason measured on this seed (see the docs).
KNOWN_FAILURES = {
    ("box", 1): "38 % hidden: the right pose (2.2 deg, 1.8 %) scores 0.71 (occlusion-aware), below the default "
                "min_occlusion_score 0.9, and its 180-degree flips fit as closely (min_flip_margin)",
    ("suzanne", 0): "54 % hidden: the right pose (0.5 deg, 0.2 %) scores 0.86, below min_occlusion_score",
    ("suzanne", 1): "the right pose (0.2 deg, 0.1 %) scores 0.85, below min_occlusion_score",
}


def scene_on_table(shared_data, seed: int = SEED) -> Scene:
    """A 1.0 x 0.7 m table top (a box primitive, top at z = 0.75 m) with the meshes placed at random (seeded)
    yaw and position in its central 0.5 x 0.44 m, resting on it, 5 mm apart."""
    doc = {"scene": {"name": "ppf_tabletop"},
           "object": [{"name": "table", "primitive": "box", "size": [1.0, 0.7, 0.04], "pose": {"translation": [0, 0, 0.73]}}]}
    for name, (file, scale, _) in OBJECTS.items():
        doc["object"].append({"name": name, "mesh": str(shared_data / "meshes" / file), "scale": scale,
                              "place": {"on": "table", "region": [-0.25, 0.25, -0.22, 0.22], "gap": 0.005}})
    with allowed_paths([shared_data / "meshes"]):
        return parse_scene(doc, seed=seed)


def rotation_error_deg(T, T_true, symmetry=None) -> float:
    """Geodesic rotation error, the smallest over the symmetric equivalents of ``T_true``. For a surface of
    revolution about an axis it is the angle between the two poses' images of the axis (swing-twist)."""
    R, R_true = np.asarray(T)[:3, :3], np.asarray(T_true)[:3, :3]
    if symmetry is None:
        return rotation_angle_deg(R, R_true)
    if isinstance(symmetry[0], np.ndarray):
        return min(rotation_angle_deg(R, R_true @ S) for S in ((np.eye(3),) + tuple(symmetry)))
    a = np.asarray(symmetry, dtype=np.float64)
    return float(np.degrees(np.arccos(np.clip(float((R @ a) @ (R_true @ a)), -1.0, 1.0))))


def centroid_error(T, T_true, c) -> float:
    return float(np.linalg.norm((T[:3, :3] @ c + T[:3, 3]) - (T_true[:3, :3] @ c + T_true[:3, 3])))


@pytest.fixture(scope="module")
def meshes(shared_data):
    logging.getLogger("trimesh").setLevel(logging.CRITICAL)  # fuze.ply names a texture image that is not shipped
    return {name: read_mesh(shared_data / "meshes" / file) for name, (file, _, _) in OBJECTS.items()}


@pytest.fixture(scope="module")
def world(shared_data, meshes):
    scene = scene_on_table(shared_data)
    frames = [CAMERA.capture(scene, look_at(eye, TARGET), seed=k) for k, eye in enumerate(EYES)]
    return scene, frames


@pytest.fixture(scope="module")
def detectors(meshes):
    """One detector per object, trained from its mesh with default settings."""
    return {name: PPFDetector().fit(meshes[name], scale=scale) for name, (_, scale, _) in OBJECTS.items()}


def pose_errors(det, T, T_true, symmetry) -> tuple[float, float]:
    """(rotation error in degrees up to symmetry, centroid error relative to the model diameter)."""
    model = det.model_
    return (rotation_error_deg(T, T_true, symmetry),
            centroid_error(T, T_true, model.centroid) / model.diameter)


@pytest.fixture(scope="module")
def results(world, detectors):
    """Every object detected in every view (defaults): (rotation error, centroid error) of the best instance."""
    scene, frames = world
    out = {}
    for name, (_, _, symmetry) in OBJECTS.items():
        T_true = scene.object(name).T_world_object
        for k, frame in enumerate(frames):
            res = detectors[name].detect(frame)
            out[name, k] = (pose_errors(detectors[name], res.instances[0].T_scene_model, T_true, symmetry)
                            if res.instances else (np.inf, np.inf))
    return out


def _surface_shift(mesh, R, percentile) -> float:
    """A percentile of the distances from the surface rotated by R about its centroid to the surface, relative to
    the mesh's size (its bounding-box diagonal)."""
    p = np.asarray(trimesh.sample.sample_surface(mesh, 6000, seed=0)[0])
    c = np.asarray(mesh.centroid)
    return float(np.percentile(cKDTree(p).query((p - c) @ R.T + c)[0], percentile) / mesh.scale)


def test_symmetries(meshes):
    """Oracle: brute-force nearest neighbours on surface samples. The fuze bottle's rotations about z move 99 %
    of its surface by less than 2 % of its size (sampling spacing and scan noise); the box's 180-degree flips
    move 90 % of it by less than 2.5 % (its holes and bosses are the rest). Rotations outside move far more."""
    fuze, box = meshes["fuze"], meshes["box"]
    for deg in (45, 90, 180):
        assert _surface_shift(fuze, Rotation.from_euler("z", deg, degrees=True).as_matrix(), 99) < 0.02
    assert _surface_shift(fuze, Rotation.from_euler("x", 90, degrees=True).as_matrix(), 99) > 0.1
    for S in _FLIPS:
        assert _surface_shift(box, S, 90) < 0.025
    assert _surface_shift(box, Rotation.from_euler("z", 90, degrees=True).as_matrix(), 90) > 0.1


def hidden_fractions(scene, eyes=EYES) -> dict:
    """Per object and view, the fraction of its ideal-camera pixels that other objects hide."""
    ideal = CAMERA.ideal()
    out = {}
    for k, eye in enumerate(eyes):
        T = look_at(eye, TARGET)
        ids = ideal.capture(scene, T)["object"]
        for name in OBJECTS:
            alone = Scene([scene.object("table"), scene.object(name)])
            unoccluded = int((ideal.capture(alone, T)["object"] == 1).sum())
            out[name, k] = 1.0 - int((ids == scene.index(name)).sum()) / max(unoccluded, 1)
    return out


def test_scene_has_occlusion_and_noise(world):
    """Oracle: the simulator's per-pixel object ids and its ideal (noise-free) camera. Every object is seen in
    every view, at least two objects lose a fifth of their view to others, and the depth noise is present."""
    scene, frames = world
    hidden = hidden_fractions(scene)
    for k, frame in enumerate(frames):
        for name in OBJECTS:
            assert (frame["object"] == scene.index(name)).sum() > 500, (name, k)
    assert sum(max(hidden[n, k] for k in range(len(EYES))) > 0.2 for n in OBJECTS) >= 2, hidden
    clean = CAMERA.ideal().capture(scene, look_at(EYES[0], TARGET))
    both = np.isfinite(frames[0]["z"]) & np.isfinite(clean["z"])
    dz = np.linalg.norm(frames[0].xyz[both] - clean.xyz[both], axis=1)
    assert 1e-4 < np.median(dz) < 1e-2


@pytest.mark.parametrize("name,view", [
    pytest.param(n, k, marks=pytest.mark.xfail(reason=KNOWN_FAILURES[n, k], strict=False))
    if (n, k) in KNOWN_FAILURES else (n, k)
    for n in OBJECTS for k in range(len(EYES))])
def test_detects_pose_in_simulated_tabletop(results, name, view):
    """Oracle: the scene's ground-truth pose. Best instance, default settings: rotation < 5 deg (up to
    symmetry), centroid < 5 % of the diameter."""
    rot, cen = results[name, view]
    assert rot < 5.0 and cen < 0.05, (name, view, rot, cen)


def test_known_failures_are_rejected_right_poses(world, detectors):
    """Oracle: ground truth. The failures stated in the docs are what they say: nothing is reported, the best
    rejected hypothesis is the right pose and its score is below the default threshold; with the score threshold
    off, the best instance (if any passes the other tests) is that right pose. No wrong pose is reported."""
    scene, frames = world
    for name, view in KNOWN_FAILURES:
        det = detectors[name]
        res = det.detect(frames[view])
        assert res.instances == [] and res.best_rejected is not None
        T_true = scene.object(name).T_world_object
        rot, cen = pose_errors(det, res.best_rejected.T_scene_model, T_true, OBJECTS[name][2])
        assert rot < 5.0 and cen < 0.05 and res.best_rejected.score < det.match_settings.min_occlusion_score
        for best in det.detect(frames[view], min_score=0.0).instances[:1]:
            rot, cen = pose_errors(det, best.T_scene_model, T_true, OBJECTS[name][2])
            assert rot < 5.0 and cen < 0.05 and best.score < det.match_settings.min_occlusion_score
