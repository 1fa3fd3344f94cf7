"""The PPF detector's segment test (``MatchSettings.min_segment_explained``), against brute-force re-computation
and scenes built so that which poses explain their segments is known."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial.distance import cdist

from mks.errors import ConfigError
from mks.models.ppf import Detection, MatchSettings, PPFDetector
from mks.transform import transform_points


def _l_shape():
    """A bar with a block at one end."""
    bar = trimesh.creation.box(extents=(0.3, 0.06, 0.06))
    block = trimesh.creation.box(extents=(0.06, 0.06, 0.1))
    block.apply_translation([0.12, 0.0, 0.08])
    return trimesh.util.concatenate([bar, block])


def _surface(mesh, n, seed, shift=(0.0, 0.0, 0.0)):
    return trimesh.sample.sample_surface(mesh, n, seed=seed)[0] + np.asarray(shift)


def _scene():
    """The L at the origin, a long bar 0.25 m beside it (along x, as long as three of the L's bars) and a cube."""
    long_bar = trimesh.creation.box(extents=(0.9, 0.06, 0.06))
    cube = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    return np.vstack([_surface(_l_shape(), 3000, 1), _surface(long_bar, 6000, 2, (0.1, 0.25, 0.0)),
                      _surface(cube, 1500, 3, (-0.35, -0.3, 0.0))])


def _detector(**match):
    return PPFDetector(match_settings=MatchSettings(min_segment_explained=0.85, **match)).fit(_l_shape())


_LABELS: dict = {}


def _components(scene, gap):
    """Connected components of the graph joining every pair closer than ``gap`` (all pairs, in blocks)."""
    key = (scene.shape, float(scene.sum()), gap)
    if key not in _LABELS:
        rows, cols = [], []
        for start in range(0, len(scene), 2000):
            r, c = np.nonzero(cdist(scene[start:start + 2000], scene) < gap)
            rows.append(r + start)
            cols.append(c)
        r, c = np.concatenate(rows), np.concatenate(cols)
        graph = coo_matrix((np.ones(len(r)), (r, c)), shape=(len(scene), len(scene)))
        _LABELS[key] = connected_components(graph, directed=False)[1]
    return _LABELS[key]


def _brute_force(det, T, scene):
    """The segment test's fraction from its definition: clusters as the components of the graph joining points
    closer than the gap (all pairs), near points by all distances to the moved dense model."""
    ms, m = det.match_settings, det.model_
    labels = _components(scene, ms.segment_gap * m.step)
    near = cdist(scene, transform_points(T, m.dense_points)).min(axis=1) <= ms.inlier_distance * m.step
    if not near.any():
        return 0.0
    counts = np.bincount(labels[near], minlength=labels.max() + 1)
    own = counts >= ms.segment_share * near.sum()
    return float(near[np.isin(labels, np.nonzero(own)[0])].sum() / np.isin(labels, np.nonzero(own)[0]).sum())


DET = _detector()
SCENE = _scene()


@settings(max_examples=20, deadline=None)
@given(st.floats(-np.pi, np.pi), st.floats(-0.4, 0.4), st.floats(-0.4, 0.4), st.floats(-0.05, 0.05))
def test_segment_explained_matches_a_brute_force_count(angle, x, y, z):
    T = np.eye(4)
    T[:3, :3] = [[np.cos(angle), -np.sin(angle), 0.0], [np.sin(angle), np.cos(angle), 0.0], [0.0, 0.0, 1.0]]
    T[:3, 3] = [x, y, z]
    found, rejected, _ = DET._segment_test([Detection(T, 0.9, 0.9, 1)], None, [], SCENE, None)
    d = found[0] if found else rejected
    assert d.segment_explained == pytest.approx(_brute_force(DET, T, SCENE), abs=1e-12)
    assert bool(found) == (d.segment_explained >= DET.match_settings.min_segment_explained)
    assert found or d.reason == "segment"


def test_a_pose_on_a_patch_of_a_larger_object_is_refused_and_is_no_rival():
    """By construction: the L at its own place explains its whole cluster; the L slid onto the long bar (its
    bar along the long one) explains a third of that bar, and is refused (reason ``segment``) and dropped from
    the rivals of the ambiguity test; NaN rows in the scene are ignored."""
    right = Detection(np.eye(4), 0.9, 0.9, 10)
    T_bar = np.eye(4)
    T_bar[:3, 3] = [0.1, 0.25, 0.0]
    patch = Detection(T_bar, 0.95, 0.95, 12)
    scene = np.vstack([SCENE, np.full((3, 3), np.nan)])
    found, rejected, rivals = DET._segment_test([patch, right], None, [patch, right], scene, None)
    assert [d.T_scene_model is right.T_scene_model for d in found] == [True]
    assert found[0].segment_explained > 0.95
    assert rejected.reason == "segment" and rejected.segment_explained < 0.5
    assert rejected.segment_explained == pytest.approx(_brute_force(DET, T_bar, SCENE), abs=1e-12)
    assert len(rivals) == 1 and rivals[0].segment_explained == found[0].segment_explained
    # The refused pose scores higher: without the segment test it would be the ambiguity test's rival.
    kept, why = DET._unambiguous(found, rejected, 1, rivals)
    assert len(kept) == 1 and why is rejected


def test_the_detector_reports_the_segment_fraction_and_refuses_patches():
    """End to end on the constructed scene (no viewpoint, plain verification): with the segment test the L is
    found at its place, its ``segment_explained`` in the JSON; on the scene without the L, nothing is reported,
    while the detector with the test off, asked for its best hypotheses, reports poses on the long bar or the
    cube, each of which explains less than the minimum of its segments."""
    res = DET.detect(SCENE, viewpoint=None, min_score=0.5)
    assert res.instances, res.best_rejected
    d = res.instances[0]
    assert np.linalg.norm(d.T_scene_model[:3, 3]) < 0.01
    assert d.to_json()["segment_explained"] == d.segment_explained >= 0.85
    without = SCENE[3000:]
    # Half the L (its bar, not its block) fits along the long bar: a plain score near 0.25.
    refused = DET.detect(without, viewpoint=None, min_score=0.2)
    assert not refused.instances and refused.best_rejected.reason == "segment"
    assert refused.to_json()["best_rejected"]["reason"] == "segment"
    off = PPFDetector(match_settings=MatchSettings(min_margin=0.0, min_slide_drop=0.0)).fit(DET.model_)
    guesses = off.detect(without, viewpoint=None, min_score=0.2, instances=3).instances
    assert guesses  # the segment test is what refuses them
    for g in guesses:
        assert "segment_explained" not in g.to_json()
        assert _brute_force(DET, np.asarray(g.T_scene_model), without) < 0.85


@pytest.mark.parametrize("field, value", [("min_segment_explained", -0.1), ("min_segment_explained", 1.5),
                                          ("segment_gap", 0.0), ("segment_share", 0.0), ("segment_share", 2.0)])
def test_bad_segment_settings_name_the_field(field, value):
    with pytest.raises(ConfigError, match=field):
        MatchSettings(**{field: value})
