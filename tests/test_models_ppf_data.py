"""PPF detection against the ground truth in ../shared/data (see its README.md), with default settings only.

Success is the issue's criterion: rotation error < 5 degrees and centroid error < 5 % of the model diameter.
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

import mks.io
from mks.models.ppf import PPFDetector
from mks.transform import invert, rotation_angle_deg, transform_points

# PCL's registration test pose T(bun0 -> bun4), from the data README.
T_BUN4_BUN0 = np.array([[0.825336, 0, -0.564642, 0.037267], [0, 1, 0, 0],
                        [0.564642, 0, 0.825336, 0.038325], [0, 0, 0, 1]])


def _random_pose(seed):
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    T[:3, 3] = rng.uniform(-1, 1, 3)
    return T


def _assert_success(det, instance, T_true):
    m = det.model_
    T = instance.T_scene_model
    c = m.centroid
    centroid_error = np.linalg.norm((T[:3, :3] @ c + T[:3, 3]) - (T_true[:3, :3] @ c + T_true[:3, 3]))
    assert rotation_angle_deg(T, T_true) < 5.0
    assert centroid_error < 0.05 * m.diameter


def _bun_conf(shared_data):
    conf = {}
    for line in (shared_data / "bunny" / "bun.conf").read_text().splitlines():
        parts = line.split()
        if parts and parts[0] == "bmesh":
            conf[parts[1]] = np.array([float(v) for v in parts[2:]])
    return conf


def T_mesh_scan(entry, *, transpose=True):
    """The README's convention: the scan lands on the mesh by p = R(q)^T p_scan + t (q as x y z w)."""
    R = Rotation.from_quat(entry[3:]).as_matrix()
    T = np.eye(4)
    T[:3, :3] = R.T if transpose else R
    T[:3, 3] = entry[:3]
    return T


@pytest.fixture(scope="module")
def milk(shared_data):
    return (mks.io.read(shared_data / "pcl" / "milk.pcd"),
            mks.io.read(shared_data / "pcl" / "milk_cartoon_all_small_clorox.pcd"))


@pytest.fixture(scope="module")
def milk_detector(milk):
    return PPFDetector().fit(milk[0])


def test_milk_in_kinect_scene_exactly_one(milk, milk_detector, shared_data):
    """Oracle: the data README: the model was cut from the scene, so its pose is the identity, and PCL's test
    expects exactly one instance. The instance's scene inliers are the model's own points (PCL's index list)."""
    res = milk_detector.detect(milk[1])
    assert len(res.instances) == 1
    _assert_success(milk_detector, res.instances[0], np.eye(4))
    assert res.instances[0].inlier_fraction > 0.9
    # The explained scene points lie on the listed model pixels.
    idx = np.loadtxt(shared_data / "pcl" / "milk_instance_indices_in_pcl_test_scene.txt", dtype=np.int64).ravel()
    on_model = cKDTree(milk[1].xyz[idx]).query(transform_points(res.instances[0].T_scene_model,
                                                                milk_detector.model_.dense_points))[0]
    assert np.median(on_model) < 0.5 * milk_detector.model_.step


def test_milk_under_random_rigid_transforms(milk, milk_detector):
    """Oracle: ground truth composed with seeded random rigid transforms A: moving the scene by A gives
    T_scene_model = A; moving the model by A gives its inverse."""
    A = _random_pose(101)
    res = milk_detector.detect(milk[1].transformed(A))
    assert len(res.instances) == 1
    _assert_success(milk_detector, res.instances[0], A)
    B = _random_pose(202)
    det = PPFDetector().fit(milk[0].transformed(B))
    res = det.detect(milk[1])
    assert len(res.instances) == 1
    _assert_success(det, res.instances[0], invert(B))


def test_milk_in_unorganized_scene(milk, milk_detector):
    """Oracle: the README's identity pose, with the scene's organization and sensor pose dropped (a plain list of
    points, as from a laser scanner saved in its own frame): normal signs and visibility then come from the
    viewpoint heuristics alone, and still exactly one instance passes."""
    res = milk_detector.detect(milk[1].finite().without_fields("rgb", "alpha"))
    assert len(res.instances) == 1
    _assert_success(milk_detector, res.instances[0], np.eye(4))


def test_bun0_in_bun4(shared_data):
    """Oracle: PCL's registration ground truth T(bun0 -> bun4) from the data README (two partial scans)."""
    det = PPFDetector().fit(mks.io.read(shared_data / "pcl" / "bun0.pcd"))
    res = det.detect(mks.io.read(shared_data / "pcl" / "bun4.pcd"))
    assert len(res.instances) >= 1
    _assert_success(det, res.instances[0], T_BUN4_BUN0)


def test_bun_conf_convention(shared_data):
    """Oracle: the README's registration (median error 0.5 mm): with p = R^T p_scan + t the scans land on the
    mesh within 1 mm (median), the other reading of the quaternion does not for the 45-degree scan."""
    conf = _bun_conf(shared_data)
    mesh = mks.io.read_mesh(shared_data / "bunny" / "bun_zipper_res2.ply")
    tree = cKDTree(mks.io.sample_mesh(mesh, 100_000, seed=0).xyz)
    for name in ("bun000.ply", "bun045.ply"):
        scan = mks.io.read(shared_data / "bunny" / name).xyz[::10]
        assert np.median(tree.query(transform_points(T_mesh_scan(conf[name]), scan))[0]) < 0.001
    scan = mks.io.read(shared_data / "bunny" / "bun045.ply").xyz[::10]
    wrong = T_mesh_scan(conf["bun045.ply"], transpose=False)
    assert np.median(tree.query(transform_points(wrong, scan))[0]) > 0.005


def test_bunny_scans_against_mesh(shared_data):
    """Oracle: bun.conf's registration poses: the mesh's pose in each scan is T_scan_mesh = inv(T_mesh_scan)."""
    conf = _bun_conf(shared_data)
    det = PPFDetector().fit(mks.io.read_mesh(shared_data / "bunny" / "bun_zipper_res2.ply"))
    for name in ("bun000.ply", "bun045.ply"):
        res = det.detect(mks.io.read(shared_data / "bunny" / name))
        assert len(res.instances) >= 1
        _assert_success(det, res.instances[0], invert(T_mesh_scan(conf[name])))
        assert res.instances[0].score > 0.7
