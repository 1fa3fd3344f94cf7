"""RANSAC shapes against synthetic ground truth (known models, noise and outliers) and PCL's plane test."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mks.errors import InputError
from mks.frame import Frame
from mks.geometry.ransac import (_required_iterations, extract_models, fit_circle, fit_cylinder, fit_line,
                                 fit_plane, fit_sphere, ransac, residuals)

NOISE = 0.002


def _basis(a):
    a = np.asarray(a, float) / np.linalg.norm(a)
    u = np.cross(a, [1, 0, 0] if abs(a[0]) < 0.9 else [0, 1, 0])
    u /= np.linalg.norm(u)
    return a, u, np.cross(a, u)


def _outliers(rng, n, box=1.0):
    pts = rng.uniform(-box, box, size=(n, 3))
    nrm = rng.normal(size=(n, 3))
    return pts, nrm / np.linalg.norm(nrm, axis=1, keepdims=True)


def _plane(rng, n, normal, d):
    a, u, v = _basis(normal)
    xy = rng.uniform(-1, 1, size=(n, 2))
    pts = -d * a + xy[:, :1] * u + xy[:, 1:] * v + rng.normal(scale=NOISE, size=(n, 1)) * a
    return pts, np.broadcast_to(a, pts.shape).copy()


def _sphere(rng, n, c, r):
    q = rng.normal(size=(n, 3))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return np.asarray(c) + (r + rng.normal(scale=NOISE, size=(n, 1))) * q, q


def _cylinder(rng, n, p, axis, r):
    a, u, v = _basis(axis)
    th = rng.uniform(0, 2 * np.pi, n)
    rad = np.cos(th)[:, None] * u + np.sin(th)[:, None] * v
    t = rng.uniform(-0.5, 0.5, size=(n, 1))
    return np.asarray(p) + (r + rng.normal(scale=NOISE, size=(n, 1))) * rad + t * a, rad


def _mix(rng, inl, n_out):
    (p, nrm), (po, no) = inl, _outliers(rng, n_out)
    return np.vstack([p, po]), np.vstack([nrm, no]), len(p)


def _recall(res, n_true):
    return np.isin(np.arange(n_true), res.inliers).mean()


def test_plane_known_model(rng):
    """Oracle: ground truth plane n.x + d = 0 with 2 mm noise and 40% outliers."""
    n_true = np.array([0.2, -0.3, 1.0]) / np.linalg.norm([0.2, -0.3, 1.0])
    pts, nrm, k = _mix(rng, _plane(rng, 3000, n_true, 0.5), 2000)
    res = fit_plane(pts, threshold=0.01)
    assert res.kind == "plane" and res.model[3] >= 0
    assert abs(abs(res.model[:3] @ n_true) - 1) < 1e-4
    assert abs(abs(res.model[3]) - 0.5) < 1e-3
    assert _recall(res, k) > 0.99
    assert res.rmse == pytest.approx(NOISE, rel=0.1)
    # MSAC cost as defined: sum over all points of min(r^2, t^2).
    r = residuals("plane", res.model, pts)
    assert res.cost == pytest.approx(np.minimum(r ** 2, 0.01 ** 2).sum(), rel=1e-9)
    np.testing.assert_array_equal(res.inliers, np.flatnonzero(r <= 0.01))


def test_sphere_known_model(rng):
    """Oracle: ground truth sphere centre and radius."""
    pts, _, k = _mix(rng, _sphere(rng, 2000, [0.1, 0.2, 0.3], 0.3), 1500)
    res = fit_sphere(pts, threshold=0.01)
    np.testing.assert_allclose(res.model, [0.1, 0.2, 0.3, 0.3], atol=1e-3)
    assert _recall(res, k) > 0.99


def test_cylinder_known_model_with_normals(rng):
    """Oracle: ground truth axis, axis point and radius; the sampler needs the normals."""
    axis = np.array([1.0, 1.0, 0.2]) / np.linalg.norm([1.0, 1.0, 0.2])
    pts, nrm, k = _mix(rng, _cylinder(rng, 2000, [0.5, 0.0, 1.0], axis, 0.2), 1500)
    res = fit_cylinder(pts, normals=nrm, threshold=0.01)
    p, a, r = res.model[:3], res.model[3:6], res.model[6]
    assert abs(abs(a @ axis) - 1) < 1e-4 and abs(r - 0.2) < 1e-3
    assert np.linalg.norm(np.cross(p - [0.5, 0, 1], axis)) < 1e-3  # p lies on the true axis
    assert abs(p @ a) < 1e-9  # the canonical axis point is the one nearest the origin
    assert _recall(res, k) > 0.99
    with pytest.raises(InputError, match="needs normals"):
        fit_cylinder(pts)
    # Normals from a frame.
    res2 = fit_cylinder(Frame.from_xyz(pts, normals=nrm), threshold=0.01)
    assert abs(res2.model[6] - 0.2) < 1e-3


def test_line_and_circle_known_models(rng):
    """Oracle: ground truth line (point, direction) and 3-D circle (centre, normal, radius)."""
    a, u, v = _basis([1, 1, 0.2])
    t = np.linspace(-1, 1, 600)[:, None]
    line = [0.1, 0.2, 0.3] + t * a + rng.normal(scale=NOISE, size=(600, 3))
    pts = np.vstack([line, _outliers(rng, 600)[0]])
    res = fit_line(pts, threshold=0.01)
    assert abs(abs(res.model[3:] @ a) - 1) < 1e-4
    assert np.linalg.norm(np.cross(res.model[:3] - [0.1, 0.2, 0.3], a)) < 1e-3
    assert _recall(res, 600) > 0.97
    th = rng.uniform(0, 2 * np.pi, 600)
    circ = [0.2, 0.1, 0.5] + 0.3 * (np.cos(th)[:, None] * u + np.sin(th)[:, None] * v)
    circ += rng.normal(scale=NOISE, size=circ.shape)
    pts = np.vstack([circ, _outliers(rng, 600)[0]])
    res = fit_circle(pts, threshold=0.01)
    np.testing.assert_allclose(res.model[:3], [0.2, 0.1, 0.5], atol=1e-3)
    assert abs(abs(res.model[3:6] @ a) - 1) < 1e-4 and abs(res.model[6] - 0.3) < 1e-3
    assert _recall(res, 600) > 0.97


@settings(max_examples=25)
@given(seed=st.integers(0, 2**31), outlier_frac=st.floats(0.0, 0.6))
def test_plane_property(seed, outlier_frac):
    """Oracle: ground truth; any plane under any fraction of outliers up to 60% is recovered."""
    rng = np.random.default_rng(seed)
    normal = rng.normal(size=3)
    n_in = 800
    pts, _, k = _mix(rng, _plane(rng, n_in, normal, rng.uniform(-1, 1)), int(n_in * outlier_frac / (1 - outlier_frac)))
    res = fit_plane(pts, threshold=0.01, seed=seed)
    assert abs(abs(res.model[:3] @ (normal / np.linalg.norm(normal))) - 1) < 1e-3
    assert _recall(res, k) > 0.98


def test_seeded_deterministic_and_adaptive(rng):
    """Oracle: definition: the same seed gives the same result; the iteration count follows the
    Fischler-Bolles formula log(1 - p) / log(1 - w^m), so easy data stops far below max_iterations."""
    pts, _, _ = _mix(rng, _plane(rng, 3000, [0, 0, 1], 0.2), 300)
    a = fit_plane(pts, seed=3)
    b = fit_plane(pts, seed=3)
    np.testing.assert_array_equal(a.model, b.model)
    np.testing.assert_array_equal(a.inliers, b.inliers)
    assert a.iterations < 100
    assert _required_iterations(0.5, 3, 0.99) == pytest.approx(math.log(0.01) / math.log(1 - 0.125))
    assert _required_iterations(0.0, 3, 0.99) == math.inf
    hard, _, _ = _mix(rng, _plane(rng, 300, [0, 0, 1], 0.2), 2700)
    assert fit_plane(hard, max_iterations=5000).iterations > a.iterations


def test_normal_angle_consistency(rng):
    """Oracle: construction. A wall crossing the floor has points within the distance threshold of the floor
    plane near the crossing; with max_normal_angle those (perpendicular normals) are not inliers."""
    floor, fn = _plane(rng, 3000, [0, 0, 1], 0.0)
    yz = rng.uniform(-1, 1, size=(1500, 2))
    wall = np.column_stack([np.zeros(1500), yz[:, 0], 0.5 * (yz[:, 1] + 1) * 0.5])  # x = 0, z in [0, 0.5]
    wn = np.tile([1.0, 0, 0], (1500, 1))
    pts, nrm = np.vstack([floor, wall]), np.vstack([fn, wn])
    plain = fit_plane(pts, threshold=0.01)
    strict = fit_plane(pts, threshold=0.01, normals=nrm, max_normal_angle=np.radians(20))
    wall_rows = np.arange(3000, 4500)
    assert np.isin(wall_rows, plain.inliers).sum() > 0
    assert np.isin(wall_rows, strict.inliers).sum() == 0
    assert _recall(strict, 3000) > 0.99
    with pytest.raises(InputError, match="not defined for a line"):
        fit_line(pts, normals=nrm, max_normal_angle=0.1)


def test_extract_models_box_corner(rng):
    """Oracle: ground truth. Three perpendicular planes of 3000, 2000 and 1000 points are extracted largest
    first, with disjoint inliers; min_inliers stops before the outliers make a model."""
    p1, _ = _plane(rng, 3000, [0, 0, 1], 0.0)
    p2, _ = _plane(rng, 2000, [1, 0, 0], -2.5)
    p3, _ = _plane(rng, 1000, [0, 1, 0], 3.0)
    pts = np.vstack([p1, p2, p3, _outliers(rng, 300, box=4)[0], [[np.nan] * 3]])
    models = extract_models(pts, "plane", threshold=0.01, min_inliers=500)
    assert len(models) == 3
    for res, n_true in zip(models, ([0, 0, 1], [1, 0, 0], [0, 1, 0])):
        assert abs(abs(res.model[:3] @ n_true) - 1) < 1e-4
    sizes = [m.inlier_count for m in models]
    assert sizes == sorted(sizes, reverse=True)
    allin = np.concatenate([m.inliers for m in models])
    assert len(np.unique(allin)) == len(allin)
    assert len(pts) - 1 not in set(allin.tolist())
    assert len(extract_models(pts, "plane", threshold=0.01, min_inliers=500, max_models=2)) == 2


def test_pcl_sac_plane_test(shared_data):
    """Oracle: PCL's test_sample_consensus_plane: threshold 0.03, more than 2000 inliers, coefficients
    divided by d within 0.1 of (-0.8964, -0.5868, -1.208), and inliers 20, 30, 50 projected onto the refined
    plane within 1e-3 of PCL's projections."""
    mks_io = pytest.importorskip("mks.io")
    fr = mks_io.read(shared_data / "pcl" / "sac_plane_test.pcd")
    res = fit_plane(fr, threshold=0.03)
    assert res.inlier_count > 2000
    np.testing.assert_allclose(res.model[:3] / res.model[3], [-0.8964, -0.5868, -1.208], atol=0.1)
    X = fr.xyz.astype(np.float64)
    n, d = res.model[:3], res.model[3]
    for i, ref in ((20, (1.1266, 0.0152, -0.0156)), (30, (1.1843, -0.0635, -0.0201)),
                   (50, (1.0749, -0.0586, 0.0587))):
        assert i in set(res.inliers.tolist())
        np.testing.assert_allclose(X[i] - (X[i] @ n + d) * n, ref, atol=1e-3)


def test_bad_input(rng):
    with pytest.raises(InputError, match="at least 3 points"):
        fit_plane(np.zeros((2, 3)))
    with pytest.raises(InputError, match="no finite points"):
        fit_plane(np.full((10, 3), np.nan))
    with pytest.raises(InputError, match="degenerate"):
        fit_plane(np.outer(np.linspace(0, 1, 50), [1, 2, 3]))  # collinear
    with pytest.raises(InputError, match="degenerate"):
        fit_sphere(np.column_stack([rng.uniform(size=(50, 2)), np.zeros(50)]))  # coplanar
    with pytest.raises(InputError, match="unknown model kind"):
        ransac(np.zeros((5, 3)), "torus")
    with pytest.raises(InputError, match="threshold"):
        fit_plane(rng.normal(size=(10, 3)), threshold=0)
    with pytest.raises(InputError, match="confidence"):
        fit_plane(rng.normal(size=(10, 3)), confidence=1.0)
    with pytest.raises(InputError, match="shape"):
        fit_plane(np.zeros((10, 2)))
    # Radius limits that exclude every sample sphere: a clear error, not a wrong sphere.
    pts, _ = _sphere(rng, 500, [0, 0, 0], 0.3)
    with pytest.raises(InputError, match="radius limits"):
        fit_sphere(pts, radius_limits=(0.0, 0.1), threshold=0.005, max_iterations=200)
    assert abs(fit_sphere(pts, radius_limits=(0.2, 0.4)).model[3] - 0.3) < 1e-3


def _unit_rows(v):
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@given(seed=st.integers(0, 2**16), n=st.integers(1, 300), with_normals=st.booleans(),
       angle=st.floats(0.0, 1.5), nan_every=st.integers(0, 7))
@settings(max_examples=60, deadline=None)
def test_plane_inlier_pass_matches_numpy(seed, n, with_normals, angle, nan_every):
    """The compiled inlier pass against numpy's residuals and normal angles (oracle), NaN normals included."""
    from mks.geometry.ransac import _inlier_mask, _Plane

    rng = np.random.default_rng(seed)
    pts = rng.normal(scale=0.05, size=(n, 3))
    nrm = _unit_rows(rng.normal(size=(n, 3)))
    if nan_every:
        nrm[::nan_every] = np.nan
    m = np.r_[_unit_rows(rng.normal(size=(1, 3)))[0], rng.normal(scale=0.02)]
    t = 0.03
    inl, cost = _inlier_mask(_Plane, m, pts, nrm if with_normals else None, t, angle if with_normals else None)
    r = np.abs(pts @ m[:3] + m[3])
    want = r <= t
    if with_normals:
        with np.errstate(invalid="ignore"):
            ang = np.arccos(np.clip(np.abs(nrm @ m[:3]), 0.0, 1.0))
        near = np.abs(np.abs(nrm @ m[:3]) - np.cos(angle)) < 1e-12  # either answer is right at the boundary
        want &= ang <= angle
        inl, want = inl[~near], want[~near]
    assert np.array_equal(inl, want)
    if not with_normals:
        assert cost == pytest.approx(np.where(want, r * r, t * t).sum(), rel=1e-12)
