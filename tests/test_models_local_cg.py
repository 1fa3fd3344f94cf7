"""Correspondence grouping: matching, geometric consistency, RANSAC, and detection on real scans with ground truth."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from mks.errors import ConfigError, InputError
from mks.models.local import (CGDetector, CGSettings, Correspondences, geometric_consistency_groups,
                              match_descriptors, ransac_pose)
from mks.transform import rotation_angle_deg

T_BUN4_BUN0 = np.array([[0.825336, 0, -0.564642, 0.037267], [0, 1, 0, 0],
                        [0.564642, 0, 0.825336, 0.038325], [0, 0, 0, 1]])


def _rigid(rng):
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    T[:3, 3] = rng.uniform(-1, 1, 3)
    return T


def test_match_descriptors_is_brute_force_nearest():
    rng = np.random.default_rng(0)
    md, sd = rng.normal(size=(50, 8)), rng.normal(size=(30, 8))
    c = match_descriptors(md, sd)
    D = np.linalg.norm(sd[:, None] - md[None], axis=-1)
    assert sorted(c.scene.tolist()) == list(range(30))
    np.testing.assert_array_equal(c.model, D.argmin(axis=1)[c.scene])
    assert np.all(np.diff(c.distance) >= 0)
    r = match_descriptors(md, sd, ratio=0.8, limit=5)
    srt = np.sort(D, axis=1)
    passing = np.flatnonzero(srt[:, 0] <= 0.8 * srt[:, 1])
    assert set(r.scene.tolist()) <= set(passing.tolist()) and len(r) == min(5, len(passing))


def test_geometric_consistency_finds_the_true_group_and_ransac_its_pose():
    rng = np.random.default_rng(1)
    model = rng.uniform(-0.1, 0.1, (200, 3))
    T = _rigid(rng)
    scene = np.vstack([model @ T[:3, :3].T + T[:3, 3], rng.uniform(-1, 1, (300, 3))])
    true_m = rng.choice(200, 40, replace=False)
    wrong_m = rng.integers(0, 200, 160)
    wrong_s = rng.integers(200, 500, 160)
    m = np.concatenate([true_m, wrong_m])
    s = np.concatenate([true_m, wrong_s])
    order = rng.permutation(len(m))
    corr = Correspondences(m[order], s[order], np.arange(len(m), dtype=float))
    groups = geometric_consistency_groups(model, scene, corr, consensus=0.005, min_size=5)
    assert groups
    best = groups[0]
    truth = set(np.flatnonzero(corr.scene < 200).tolist())
    assert truth <= set(best.tolist()) and len(set(best.tolist()) - truth) <= 2
    T_est, ok = ransac_pose(model[corr.model[best]], scene[corr.scene[best]], inlier_distance=0.002)
    assert rotation_angle_deg(T_est, T) < 1e-6
    np.testing.assert_allclose(T_est[:3, 3], T[:3, 3], atol=1e-9)
    assert ok.sum() >= 40


def test_grouping_and_ransac_bad_input():
    c = Correspondences(np.arange(3), np.arange(3), np.zeros(3))
    with pytest.raises(ConfigError):
        geometric_consistency_groups(np.zeros((3, 3)), np.zeros((3, 3)), c, consensus=0)
    assert geometric_consistency_groups(np.zeros((3, 3)), np.zeros((3, 3)), c, consensus=1, min_size=5) == []
    with pytest.raises(InputError):
        ransac_pose(np.zeros((2, 3)), np.zeros((2, 3)), inlier_distance=1)
    with pytest.raises(InputError):
        match_descriptors(np.zeros((3, 4)), np.zeros((3, 5)))
    with pytest.raises(ConfigError):
        CGSettings(keypoints="sift")
    with pytest.raises(ConfigError):
        CGSettings(min_group=2)
    with pytest.raises(InputError):
        CGDetector().detect(np.zeros((10, 3)))


def _errors(T, T_true, model):
    c = model.centroid
    return rotation_angle_deg(T, T_true), float(np.linalg.norm(T[:3, :3] @ c + T[:3, 3] - T_true[:3, :3] @ c
                                                               - T_true[:3, 3]))


def test_cg_bun0_into_bun4_published_pose(shared_data):
    import mks.io

    det = CGDetector().fit(mks.io.read(shared_data / "pcl" / "bun0.pcd"))
    res = det.detect(mks.io.read(shared_data / "pcl" / "bun4.pcd"))
    assert res.instances, "no instance of bun0 in bun4"
    rot, cen = _errors(res.instances[0].T_scene_model, T_BUN4_BUN0, det.model_)
    # PCL's registration test accepts 0.1 per matrix element; the pose here is far closer.
    assert rot < 3.0 and cen < 0.05 * det.model_.diameter
    np.testing.assert_allclose(res.instances[0].T_scene_model, T_BUN4_BUN0, atol=0.1)
    out = res.to_json()
    assert {"instances", "seconds"} <= set(out) and set(out["seconds"]) == {"train", "match", "refine"}
    assert set(out["instances"][0]) == {"T_scene_model", "score", "inlier_fraction"}
    # Nothing passes a score of 1: the best hypothesis comes back as rejected.
    none = det.detect(mks.io.read(shared_data / "pcl" / "bun4.pcd"), min_score=1.0)
    assert none.instances == [] and none.best_rejected is not None
    assert abs(none.best_rejected.score - res.instances[0].score) < 0.05


def test_cg_iss_keypoints_bun0_into_bun4(shared_data):
    import mks.io

    det = CGDetector(CGSettings(keypoints="iss")).fit(mks.io.read(shared_data / "pcl" / "bun0.pcd"))
    res = det.detect(mks.io.read(shared_data / "pcl" / "bun4.pcd"), min_score=0.0)
    assert res.instances
    rot, cen = _errors(res.instances[0].T_scene_model, T_BUN4_BUN0, det.model_)
    assert rot < 5.0 and cen < 0.05 * det.model_.diameter


@pytest.mark.slow
def test_cg_milk_in_moved_kinect_scene(shared_data):
    """PCL's milk carton in its scene moved by a random rigid motion: the pose is that motion."""
    import mks.io

    rng = np.random.default_rng(11)
    A = _rigid(rng)
    scene = mks.io.read(shared_data / "pcl" / "milk_cartoon_all_small_clorox.pcd").transformed(A)
    det = CGDetector().fit(mks.io.read(shared_data / "pcl" / "milk.pcd"))
    res = det.detect(scene)
    assert len(res.instances) == 1  # PCL's own test expects exactly one instance
    rot, cen = _errors(res.instances[0].T_scene_model, A, det.model_)
    assert rot < 2.0 and cen < 0.005


def test_cli_detect_method_cg(shared_data, tmp_path, capsys):
    import json

    from mks.cli import main

    pcl = shared_data / "pcl"
    out = tmp_path / "cg.json"
    assert main(["detect", "--method", "cg", "--model", str(pcl / "bun0.pcd"), "--scene", str(pcl / "bun4.pcd"),
                 "--json", str(out)]) == 0
    got = json.loads(out.read_text())
    assert {"instances", "seconds"} <= set(got)
    T = np.array(got["instances"][0]["T_scene_model"])
    np.testing.assert_allclose(T, T_BUN4_BUN0, atol=0.1)
    # The JSON is not overwritten without --force.
    assert main(["detect", "--method", "cg", "--model", str(pcl / "bun0.pcd"), "--scene", str(pcl / "bun4.pcd"),
                 "--json", str(out)]) == 2
