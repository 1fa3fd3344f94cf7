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


def _l_shape():
    """A bar with a block at one end: its end-to-end half turns are no symmetry."""
    bar = trimesh.creation.box(extents=(0.3, 0.06, 0.06))
    block = trimesh.creation.box(extents=(0.06, 0.06, 0.1))
    block.apply_translation([0.12, 0.0, 0.08])
    return trimesh.util.concatenate([bar, block])


def _seen(mesh, vp, seed):
    """Surface points of ``mesh`` whose faces turn to the viewpoint ``vp``."""
    pts, idx = trimesh.sample.sample_surface(mesh, 20000, seed=seed)
    return pts[np.einsum("ij,ij->i", vp - pts, mesh.face_normals[idx]) > 0]


def test_the_occlusion_aware_flip_test_refuses_a_pose_whose_flip_explains_the_scene_as_well():
    """Oracle: construction. The scene is the L-shaped model's surface seen from above; the right pose's flips
    (half turns that are no symmetry) explain it worse, so the pose is kept, with the best flip's score beside
    its own. When the scene also holds a copy turned over about its longest axis in the same place, that
    flip explains the scene as well: which way up the object lies is a guess, and the pose is refused with
    reason ``flip``."""
    from mks.models.ppf import Detection
    from mks.models.ppf.detector import model_flips
    from mks.models.ppf.occlusion import OcclusionScorer

    mesh = _l_shape()
    det = PPFDetector(match_settings=MatchSettings(min_occlusion_flip_margin=0.03)).fit(mesh)
    m = det.model_
    vp = np.array([0.05, -0.2, 1.5])
    flips = [F for F in model_flips(m.dense_points)
             if _mean_nearest(m.dense_points, F) > 0.5 * det.match_settings.inlier_distance * m.step]
    assert flips  # the L has flips that are no symmetry
    seen = _seen(mesh, vp, 3)
    one = Detection(np.eye(4), 0.0, 0.0, 1, flipped=tuple(flips))
    kept, rejected = det._occlusion_verify([one], None, 0.5, OcclusionScorer(seen, vp))
    assert len(kept) == 1 and rejected is None
    d = kept[0]
    assert d.score > 0.9 and d.occlusion["flip_score"] < d.score - det.match_settings.min_occlusion_flip_margin
    F = flips[-1]  # about the axis of largest spread (near the bar's)
    turned = mesh.copy()
    turned.apply_transform(F)
    both = np.vstack([seen, _seen(turned, vp, 4)])
    one = Detection(np.eye(4), 0.0, 0.0, 1, flipped=(F,))
    kept, rejected = det._occlusion_verify([one], None, 0.5, OcclusionScorer(both, vp))
    assert kept == [] and rejected.reason == "flip"
    assert rejected.occlusion["flip_score"] > rejected.score - det.match_settings.min_occlusion_flip_margin
    off = PPFDetector(match_settings=MatchSettings(min_occlusion_flip_margin=0.0)).fit(m)
    kept, _ = off._occlusion_verify([one], None, 0.5, OcclusionScorer(both, vp))
    assert len(kept) == 1  # the test disabled: the guess is reported
    with pytest.raises(ConfigError, match="min_occlusion_flip_margin"):
        MatchSettings(min_occlusion_flip_margin=-0.1)


@pytest.mark.parametrize("field, value", [("violation_penalty", -1.0), ("violation_penalty", float("nan")),
                                          ("violation_penalty", "2"), ("explain_silhouette", 1)])
def test_bad_violation_settings_name_the_field(field, value):
    with pytest.raises(ConfigError, match=field):
        MatchSettings(**{field: value})


def test_the_violation_penalty_reaches_the_detector_score():
    """Oracle: construction. Half of the L-shape is seen above a floor; where the other half would be, the sensor
    saw the floor: those model points are violations, and each also takes ``violation_penalty`` explained points
    off the detector's score."""
    from mks.models.ppf import Detection
    from mks.models.ppf.occlusion import OcclusionScorer

    mesh = _l_shape()
    vp = np.array([0.05, -0.2, 1.5])
    seen = _seen(mesh, vp, 3)
    half = seen[seen[:, 0] < np.median(seen[:, 0])]
    u = np.linspace(-0.6, 0.6, 300)
    x, y = np.meshgrid(u, u)
    floor = np.column_stack([x.ravel(), y.ravel(), np.full(x.size, -0.3)])
    scorer = OcclusionScorer(np.vstack([half, floor]), vp)
    one = Detection(np.eye(4), 0.9, 0.9, 1)
    plain = PPFDetector().fit(mesh)
    base = plain._occlusion_rescore(scorer, one)
    o = base.occlusion
    assert o["violations"] > 0.2 * o["counted"]
    harsh = PPFDetector(match_settings=MatchSettings(violation_penalty=2.0))
    harsh.model_ = plain.model_
    d = harsh._occlusion_rescore(scorer, one)
    assert d.occlusion["violations"] == o["violations"] and d.occlusion["explained"] == o["explained"]
    assert d.score == pytest.approx(max(o["explained"] - 2 * o["violations"], 0) / o["counted"])
    assert d.score < base.score == pytest.approx(o["explained"] / o["counted"])
    # The same pose against a cap on the fraction seen through: refused above it, whatever its score.
    frac = o["violations"] / o["counted"]
    for cap, kept_one in ((frac - 0.01, False), (frac + 0.01, True), (1.0, True)):
        capped = PPFDetector(match_settings=MatchSettings(max_violation_fraction=cap))
        capped.model_ = plain.model_
        kept, rejected = capped._occlusion_verify([one], None, 0.0, scorer)
        assert (len(kept) == 1) == kept_one
        assert kept_one or rejected.reason == "seen_through"
    with pytest.raises(ConfigError, match="max_violation_fraction"):
        MatchSettings(max_violation_fraction=1.5)


def _mean_nearest(points, F):
    """Mean distance from the points moved by ``F`` to the nearest of the points (0 for a symmetry)."""
    from scipy.spatial import cKDTree

    return float(cKDTree(points).query((F[:3, :3] @ points.T).T + F[:3, 3])[0].mean())
