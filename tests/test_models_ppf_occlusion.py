"""Occlusion-aware verification. Oracle: scenes whose occlusion and free space are known by construction."""
from __future__ import annotations

import numpy as np
import pytest

from mks.models.ppf.occlusion import occlusion_aware_score
from mks.errors import InputError


def _square(z: float, n: int = 40, half: float = 0.1) -> np.ndarray:
    u = np.linspace(-half, half, n)
    x, y = np.meshgrid(u, u)
    return np.column_stack([x.ravel(), y.ravel(), np.full(x.size, z)])


MODEL = _square(1.0)
NORMALS = np.tile([0.0, 0.0, -1.0], (len(MODEL), 1))  # facing the sensor at the origin
VP = np.zeros(3)


def test_model_that_is_the_scene_scores_one():
    v = occlusion_aware_score(np.eye(4), MODEL, NORMALS, MODEL, VP, inlier_distance=0.005)
    assert v["score"] == 1.0 and v["occluded"] == 0 and v["violations"] == 0 and v["counted"] == len(MODEL)


def test_points_behind_an_occluder_do_not_count():
    # A wall at 0.5 m hides the whole model: nothing can be said, so nothing is counted.
    wall = _square(0.5, n=80, half=0.06)
    v = occlusion_aware_score(np.eye(4), MODEL, NORMALS, wall, VP, inlier_distance=0.005)
    hidden = np.abs(MODEL[:, :2]).max(axis=1) <= 0.06 * 2 * 0.98  # rays through the wall (it is at half range)
    assert v["occluded"] >= hidden.sum() * 0.95
    assert v["counted"] == len(MODEL) - v["occluded"]


def test_a_model_floating_in_front_of_what_was_seen_violates_free_space():
    far = _square(2.0, n=80, half=0.2)
    v = occlusion_aware_score(np.eye(4), MODEL, NORMALS, far, VP, inlier_distance=0.005)
    assert v["violations"] == v["counted"] == len(MODEL)
    assert v["score"] == 0.0


def test_a_silhouette_point_near_the_scene_is_explained_only_when_asked():
    # The scene is the model's square (spacing 5.1 mm) before a far wall, the model a little wider: one rim lies
    # 3 mm beyond the square's edge, within the inlier distance, while its rays pass beside it to the wall.
    rim = np.linspace(-0.1, 0.1, 12)
    wider = np.vstack([MODEL, np.column_stack([np.full(12, 0.103), rim, np.ones(12)]),
                       np.column_stack([np.full(12, 0.13), rim, np.ones(12)])])
    normals = np.tile([0.0, 0.0, -1.0], (len(wider), 1))
    scene = np.vstack([MODEL, _square(2.0, n=200, half=0.4)])
    kw = dict(inlier_distance=0.005, angular_radius=np.radians(0.5))
    # By default both rims saw through to the wall: violations.
    v = occlusion_aware_score(np.eye(4), wider, normals, scene, VP, **kw)
    assert v["explained"] == len(MODEL) and v["violations"] == 24 and v["counted"] == len(wider)
    # explain_silhouette: the rim 3 mm beyond the edge is explained; the one 30 mm beyond still saw through.
    v = occlusion_aware_score(np.eye(4), wider, normals, scene, VP, explain_silhouette=True, **kw)
    assert v["explained"] == len(MODEL) + 12 and v["violations"] == 12
    assert v["score"] == pytest.approx((len(MODEL) + 12) / len(wider))
    w = occlusion_aware_score(np.eye(4), wider, normals, scene, VP, explain_silhouette=True, violation_penalty=2.0,
                              **kw)
    assert w["score"] == pytest.approx((len(MODEL) + 12 - 2 * 12) / len(wider))


def test_a_bad_violation_penalty_is_refused():
    with pytest.raises(InputError, match="violation_penalty"):
        occlusion_aware_score(np.eye(4), MODEL, NORMALS, MODEL, VP, inlier_distance=0.005, violation_penalty=-1)


def test_back_faces_are_not_counted_and_pose_is_applied():
    T = np.eye(4)
    T[2, 3] = 1.0  # model 1 m farther: the scene (at 1 m) now occludes it
    v = occlusion_aware_score(T, MODEL, NORMALS, MODEL, VP, inlier_distance=0.005)
    assert v["counted"] == 0 and v["occluded"] == len(MODEL)
    v = occlusion_aware_score(np.eye(4), MODEL, -NORMALS, MODEL, VP, inlier_distance=0.005)
    assert v["facing"] == 0 and v["counted"] == 0


def test_empty_scene_is_a_clear_error():
    with pytest.raises(InputError, match="non-empty"):
        occlusion_aware_score(np.eye(4), MODEL, NORMALS, np.full((3, 3), np.nan), VP, inlier_distance=0.005)
