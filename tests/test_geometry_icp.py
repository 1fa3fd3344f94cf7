"""ICP pose refinement: recovers known rigid transforms (seeded property test) and PCL's bun0 -> bun4 pose."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from mks.errors import InputError
from mks.frame import Frame
from mks.geometry.icp import icp, kabsch
from mks.transform import invert, rotation_angle_deg, transform_points

# PCL's registration test pose (see ../shared/data/README.md).
T_BUN4_BUN0 = np.array([[0.825336, 0, -0.564642, 0.037267], [0, 1, 0, 0],
                        [0.564642, 0, 0.825336, 0.038325], [0, 0, 0, 1]])


def _surface(n, seed, half=0.3):
    """Points on a bumpy, asymmetric height field (constrains all six degrees of freedom), metres."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-half, half, size=(n, 2))
    z = 0.04 * np.sin(20 * xy[:, 0]) * np.cos(14 * xy[:, 1]) + 0.3 * xy[:, 0] ** 2 + 0.1 * xy[:, 0] * xy[:, 1]
    return np.column_stack([xy, z])


def _pose(rot_deg, trans, seed):
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(np.radians(rot_deg) * axis / np.linalg.norm(axis)).as_matrix()
    d = rng.normal(size=3)
    T[:3, 3] = trans * d / np.linalg.norm(d)
    return T


def test_kabsch_exact(rng):
    """Oracle: a known pose applied to random points is recovered exactly."""
    p = rng.normal(size=(50, 3))
    T = _pose(70, 1.0, 3)
    np.testing.assert_allclose(kabsch(p, transform_points(T, p)), T, atol=1e-10)
    with pytest.raises(InputError, match="at least 3"):
        kabsch(p[:2], p[:2])


@settings(max_examples=10)
@given(seed=st.integers(0, 10_000), rot=st.floats(0, 12), trans=st.floats(0, 0.04),
       method=st.sampled_from(["point_to_point", "point_to_plane"]))
def test_recovers_random_rigid_transform(seed, rot, trans, method):
    """Oracle: ground truth: the target is the source moved by a known pose, sampled independently (densely,
    so that the nearest-point bias of point-to-point stays well below the tolerance, and over a larger area, so
    that the source's border has counterparts)."""
    src = _surface(1500, seed)
    T = _pose(rot, trans, seed + 1)
    tgt = transform_points(T, _surface(16000, seed + 2, half=0.4))
    res = icp(src, tgt, method=method, max_iterations=100, trim_fraction=0.95)
    assert rotation_angle_deg(res.T_target_source, T) < 0.5
    assert np.linalg.norm(res.T_target_source[:3, 3] - T[:3, 3]) < 0.004
    assert res.rmse < 0.005 and res.fitness == pytest.approx(0.95, abs=0.01)


@pytest.mark.parametrize("method", ["point_to_point", "point_to_plane"])
def test_exact_correspondences_converge_exactly(method):
    """Oracle: ground truth: with the target equal to the moved source, ICP reaches the pose to 1e-6."""
    src = _surface(800, 7)
    T = _pose(8, 0.02, 8)
    res = icp(src, transform_points(T, src), method=method, max_iterations=100, trim_fraction=1.0,
              tolerance=1e-9)
    assert res.converged
    np.testing.assert_allclose(res.T_target_source, T, atol=1e-6)
    assert res.rmse < 1e-6 and res.inlier_count == 800


def test_trimming_tolerates_partial_overlap(rng):
    """Oracle: ground truth. Half of the source has no counterpart in the target; trimmed ICP still finds the
    pose, ordinary (untrimmed) ICP is pulled off it."""
    src = _surface(2000, 11)
    T = _pose(6, 0.03, 12)
    tgt_local = _surface(4000, 13)
    tgt = transform_points(T, tgt_local[tgt_local[:, 0] < 0.05])  # target covers only part of the source
    trimmed = icp(src, tgt, method="point_to_plane", trim_fraction=0.5, max_iterations=60)
    plain = icp(src, tgt, method="point_to_plane", trim_fraction=1.0, max_iterations=60)
    assert rotation_angle_deg(trimmed.T_target_source, T) < 0.5
    assert np.linalg.norm(trimmed.T_target_source[:3, 3] - T[:3, 3]) < 0.005
    err_plain = np.linalg.norm(plain.T_target_source[:3, 3] - T[:3, 3])
    assert err_plain > 2 * np.linalg.norm(trimmed.T_target_source[:3, 3] - T[:3, 3])


def test_max_correspondence_distance_and_nan(rng):
    """Oracle: definition. NaN source rows are skipped (inliers index the input), far pairs rejected."""
    src = _surface(500, 21)
    src[::10] = np.nan
    T = _pose(3, 0.01, 22)
    tgt = transform_points(T, _surface(8000, 23, half=0.4))
    tgt = np.vstack([tgt, [[5.0, 5.0, 5.0]]])
    res = icp(src, tgt, method="point_to_plane", max_correspondence_distance=0.05, trim_fraction=1.0,
              max_iterations=60)
    assert rotation_angle_deg(res.T_target_source, T) < 0.5
    assert np.isfinite(src[res.inliers]).all()
    assert len(tgt) - 1 not in set(res.correspondences.tolist())
    d = np.linalg.norm(transform_points(res.T_target_source, src[res.inliers]) - tgt[res.correspondences], axis=1)
    np.testing.assert_allclose(np.sqrt(np.mean(d ** 2)), res.rmse, rtol=1e-9)


@pytest.mark.parametrize("method", ["point_to_point", "point_to_plane"])
def test_pcl_bunny_registration(shared_data, method):
    """Oracle: PCL's registration test: bun0 -> bun4 pose, each entry within 0.1 (we ask 0.05)."""
    mks_io = pytest.importorskip("mks.io")
    bun0 = mks_io.read(shared_data / "pcl" / "bun0.pcd")
    bun4 = mks_io.read(shared_data / "pcl" / "bun4.pcd")
    res = icp(bun0, bun4, method=method, max_iterations=100)
    assert np.abs(res.T_target_source - T_BUN4_BUN0).max() < 0.05
    # The inverse problem, with the normals stored in bun0 as target normals.
    back = icp(bun4, bun0, method=method, max_iterations=100)
    assert np.abs(invert(back.T_target_source) - T_BUN4_BUN0).max() < 0.05


def test_frames_and_init(rng):
    """Oracle: ground truth; a good T_init needs fewer iterations than identity."""
    src = _surface(800, 31)
    T = _pose(10, 0.03, 32)
    tgt = Frame.from_xyz(transform_points(T, _surface(1500, 33)))
    near = icp(Frame.from_xyz(src), tgt, T_init=_pose(0.5, 0.001, 34) @ T, max_iterations=60)
    far = icp(Frame.from_xyz(src), tgt, max_iterations=60)
    assert rotation_angle_deg(near.T_target_source, T) < 0.5
    assert near.iterations <= far.iterations


def test_bad_input():
    pts = _surface(50, 1)
    with pytest.raises(InputError, match="method"):
        icp(pts, pts, method="gicp")
    with pytest.raises(InputError, match="trim_fraction"):
        icp(pts, pts, trim_fraction=0)
    with pytest.raises(InputError, match="at least 3 finite"):
        icp(np.full((10, 3), np.nan), pts)
    with pytest.raises(InputError, match="shape"):
        icp(pts[:, :2], pts)
    with pytest.raises(InputError, match="target_normals"):
        icp(pts, pts, target_normals=np.zeros((3, 3)))
    with pytest.raises(InputError, match="T_init"):
        icp(pts, pts, T_init=np.zeros((4, 4)))
