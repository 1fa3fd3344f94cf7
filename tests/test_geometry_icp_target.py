"""ICP's prepared target and compiled point-to-plane step. Oracles: the plain call on the same inputs, and the
point-to-plane step written out with numpy's least squares and scipy's rotation vector."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from mks.errors import InputError
from mks.geometry.icp import IcpTarget, _point_to_plane_step, icp, icp_target
from mks.spatial.kdtree import build_tree


def _surface(n, seed):
    rng = np.random.default_rng(seed)
    xy = rng.uniform(-0.3, 0.3, size=(n, 2))
    z = 0.04 * np.sin(20 * xy[:, 0]) * np.cos(14 * xy[:, 1]) + 0.3 * xy[:, 0] ** 2
    return np.column_stack([xy, z])


def _normals(p):
    # Analytic normals of the height field above.
    x, y = p[:, 0], p[:, 1]
    dzdx = 0.04 * 20 * np.cos(20 * x) * np.cos(14 * y) + 0.6 * x
    dzdy = -0.04 * 14 * np.sin(20 * x) * np.sin(14 * y)
    n = np.column_stack([-dzdx, -dzdy, np.ones_like(x)])
    return n / np.linalg.norm(n, axis=1)[:, None]


@given(seed=st.integers(0, 2**31 - 1))
def test_point_to_plane_step_equals_least_squares(seed):
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(50, 3))
    n = rng.normal(size=(50, 3))
    n /= np.linalg.norm(n, axis=1)[:, None]
    p = q + rng.normal(0, 0.01, (50, 3))
    # The oracle: minimise sum(((R p + t - q) . n)^2) linearised about the centroid of p.
    c = p.mean(axis=0)
    A = np.hstack([np.cross(p - c, n), n])
    b = -np.einsum("ij,ij->i", p - q, n)
    x = np.linalg.lstsq(A, b, rcond=None)[0]
    R = Rotation.from_rotvec(x[:3]).as_matrix()
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = c - R @ c + x[3:]
    np.testing.assert_allclose(_point_to_plane_step(p, q, n), T, atol=1e-9)


@pytest.mark.parametrize("method", ["point_to_plane", "point_to_point"])
def test_prepared_target_gives_the_plain_result(method):
    tgt = _surface(3000, 1)
    nrm = _normals(tgt)
    tgt[5] = np.nan  # a NaN row: dropped, and the result's correspondences still count input rows
    src = _surface(400, 2)
    T0 = np.eye(4)
    T0[:3, :3] = Rotation.from_euler("xyz", [3, -2, 4], degrees=True).as_matrix()
    T0[:3, 3] = [0.01, -0.02, 0.005]
    kw = dict(T_init=T0, method=method, max_iterations=20, max_correspondence_distance=0.05)
    plain = icp(src, tgt, target_normals=nrm, **kw)
    target = icp_target(tgt, target_normals=nrm, method=method)
    assert isinstance(target, IcpTarget) and len(target.points) == len(tgt) - 1
    prepared = icp(src, target, **kw)
    np.testing.assert_array_equal(prepared.T_target_source, plain.T_target_source)
    np.testing.assert_array_equal(prepared.correspondences, plain.correspondences)
    assert 5 not in prepared.correspondences
    # The same target serves again, with another start.
    again = icp(src, target, **{**kw, "T_init": np.eye(4)})
    assert again.inlier_count > 0


def test_prepared_target_with_a_tree_and_bad_uses():
    tgt = _surface(500, 3)
    tree = build_tree(tgt)
    target = icp_target(tgt, target_normals=_normals(tgt), tree=tree)
    assert target.tree is tree  # a clean target keeps the caller's tree
    with pytest.raises(InputError):
        icp(_surface(50, 4), icp_target(tgt, method="point_to_point"), method="point_to_plane")
    with pytest.raises(InputError):
        icp_target(np.full((10, 3), np.nan), method="point_to_point")
