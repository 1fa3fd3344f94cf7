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
