"""The verification defaults of PPFDetector: 180-degree flips, the ambiguity test, the occlusion-aware default."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from mks.errors import ConfigError
from mks.frame import Frame
from mks.models.ppf import MatchSettings, PPFDetector
from mks.models.ppf.detector import model_flips


def test_flips_are_half_turns_about_the_principal_axes(rng):
    pts = rng.normal(size=(500, 3)) * [0.3, 0.1, 0.02] + [1.0, 2.0, 3.0]
    c = pts.mean(axis=0)
    _, vecs = np.linalg.eigh(np.cov((pts - c).T))
    flips = model_flips(pts)
    assert len(flips) == 3
    for k, F in enumerate(flips):
        R = F[:3, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(R) == pytest.approx(1.0)
        np.testing.assert_allclose(F @ F, np.eye(4), atol=1e-12)  # a half turn twice is none
        np.testing.assert_allclose(F[:3, :3] @ c + F[:3, 3], c, atol=1e-12)  # the centroid stays
        np.testing.assert_allclose(R @ vecs[:, k], vecs[:, k], atol=1e-12)  # about its own axis
        assert np.trace(R) == pytest.approx(-1.0)  # by pi


def _floor(n=120, size=1.2):
    g = np.linspace(-size / 2, size / 2, n)
    X, Y = np.meshgrid(g, g)
    p = np.column_stack([X.ravel(), Y.ravel(), np.zeros(X.size)])
    return p


def test_ambiguity_test_refuses_a_close_rival_at_the_same_place():
    """Rivals by construction: the same place turned by 90 degrees (a different surface) refuses an instance
    that leads by less than the margin; a half turn of a box (the same surface), or a copy two diameters away,
    is no rival."""
    from mks.models.ppf import Detection

    det = PPFDetector(match_settings=MatchSettings(min_margin=0.1)).fit(trimesh.creation.box(extents=(0.3, 0.1,
                                                                                                       0.05)))
    c = det.model_.centroid

    def pose(deg, shift=0.0):
        a = np.radians(deg)
        T = np.eye(4)
        T[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
        T[:3, 3] = c - T[:3, :3] @ c + [shift, 0, 0]
        return T

    best = Detection(pose(0), 0.9, 0.9, 10)
    for rival, score, kept in ((pose(90), 0.85, False), (pose(90), 0.75, True), (pose(180), 0.89, True),
                               (pose(90, shift=2 * det.model_.diameter), 0.89, True)):
        found, rejected = det._unambiguous([best], None, 1, [Detection(rival, score, score, 5)])
        assert (found == [best]) is kept, (rival, score)
        if not kept:
            assert rejected == dataclasses.replace(best, reason="ambiguous")


def test_auto_verification_follows_the_viewpoint():
    box = trimesh.creation.box(extents=(0.2, 0.12, 0.08))
    pts, idx = trimesh.sample.sample_surface(box, 6000, seed=1)
    T = np.eye(4)
    T[:3, 3] = [0.1, -0.05, 0.04]
    top = pts[box.face_normals[idx] @ [0, 0, 1] > -0.5] + T[:3, 3]  # what a sensor above sees
    floor = _floor(80)
    under = np.all(np.abs(floor[:, :2] - T[:2, 3]) < [0.11, 0.07], axis=1)  # hidden by the box
    scene = np.vstack([top, floor[~under]])
    det = PPFDetector().fit(box)
    seen = det.detect(Frame.from_xyz(scene, T_frame_sensor=_sensor([0.3, -0.4, 1.0])), min_score=0.5)
    assert seen.verification == "occlusion"
    blind = det.detect(scene, viewpoint=None, min_score=0.4)  # no viewpoint: the hidden bottom counts
    assert blind.verification == "plain"
    for res in (seen, blind):
        assert res.instances, res.best_rejected
        assert np.linalg.norm(res.instances[0].T_scene_model[:3, 3] - T[:3, 3]) < 0.01
    with pytest.raises(ConfigError):
        MatchSettings(min_margin=2.0)
    with pytest.raises(ConfigError):
        MatchSettings(flip_check="yes")


def _sensor(eye):
    T = np.eye(4)
    T[:3, 3] = eye
    return T
