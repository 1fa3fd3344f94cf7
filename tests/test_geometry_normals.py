"""Normals, curvature and the flat class, against analytic surfaces, brute-force PCA, LAPACK and PCL's own normals."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from mks.errors import InputError
from mks.frame import Frame
from mks.geometry.normals import (eig_sym3, estimate_normals, estimate_normals_array, flat_mask,
                                  neighbourhood_covariances, plane_rms)


def _angles_deg(a, b, signed=True):
    d = np.einsum("ij,ij->i", a, b)
    if not signed:
        d = np.abs(d)
    return np.degrees(np.arccos(np.clip(d, -1, 1)))


def _render(h=120, w=160, f=130.0, noise=0.0, seed=0):
    """Pinhole render (camera at the origin looking along +z) of a sphere in front of a tilted plane.

    Returns the (h, w, 3) image, the analytic unit normals pointing at the camera, and the sphere / plane masks.
    """
    u, v = np.meshgrid(np.arange(w) - w / 2 + 0.5, np.arange(h) - h / 2 + 0.5)
    d = np.stack([u / f, v / f, np.ones_like(u)], -1)
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    c, r = np.array([0.1, 0.0, 1.5]), 0.25
    b = d @ c
    disc = b * b - (c @ c - r * r)
    ts = np.where(disc > 0, b - np.sqrt(np.maximum(disc, 0)), np.inf)
    n = np.array([0.0, 0.5, 1.0]) / np.linalg.norm([0.0, 0.5, 1.0])
    tp = (np.array([0, 0, 2.0]) @ n) / (d @ n)
    tp = np.where((tp > 0) & (np.abs(d[..., 0]) < 0.45), tp, np.inf)  # plane cut off left and right: NaN there
    t = np.minimum(ts, tp)
    pts = d * t[..., None]
    pts[~np.isfinite(t)] = np.nan
    if noise:
        pts += np.random.default_rng(seed).normal(scale=noise, size=pts.shape)
    sphere = (ts < tp).ravel()
    plane = (tp < ts).ravel()
    flat_pts = pts.reshape(-1, 3)
    truth = np.full_like(flat_pts, np.nan)
    truth[sphere] = (flat_pts[sphere] - c) / r
    truth[plane] = -n
    return pts, truth, sphere, plane


# ------------------------------------------------------------------------------------------ eigen solver
@settings(max_examples=60)
@given(st.integers(0, 2**32 - 1), st.floats(1e-6, 1e3))
def test_eig_sym3_matches_lapack(seed, scale):
    """Oracle: numpy.linalg.eigh (LAPACK) on random symmetric positive semi-definite matrices."""
    rng = np.random.default_rng(seed)
    a = rng.normal(size=(50, 3, 3)) * scale
    C = a @ a.transpose(0, 2, 1)
    C[:5] = np.outer([1, 2, 3], [1, 2, 3]) * scale  # rank one
    evals, v0 = eig_sym3(C.reshape(-1, 9)[:, [0, 1, 2, 4, 5, 8]])
    w, V = np.linalg.eigh(C)
    # The closed form is exact to ~sqrt(eps) of the largest eigenvalue near repeated roots, better elsewhere.
    np.testing.assert_allclose(evals, np.maximum(w, 0), atol=1e-7 * np.abs(w).max())
    np.testing.assert_allclose(evals[:, 0], np.maximum(w[:, 0], 0), atol=1e-12 * np.abs(w).max())
    # Unique smallest eigenvector where the gap is large enough.
    gap = (w[:, 1] - w[:, 0]) > 1e-6 * w[:, 2]
    np.testing.assert_allclose(np.abs(np.einsum("ni,ni->n", v0[gap], V[gap, :, 0])), 1.0, atol=1e-6)


def test_eig_sym3_degenerate_rows():
    """Oracle: definition. Zero and NaN matrices give NaN; isotropic ones a deterministic unit vector."""
    evals, v = eig_sym3(np.array([[0.0] * 6, [np.nan] * 6, [2.0, 0, 0, 2.0, 0, 2.0]]))
    assert np.isnan(v[0]).all() and np.isnan(v[1]).all()
    np.testing.assert_allclose(evals[2], [2, 2, 2])
    np.testing.assert_allclose(np.linalg.norm(v[2]), 1.0)


# ----------------------------------------------------------------------------------------- unorganized
def test_knn_matches_brute_force_pca(rng):
    """Oracle: brute force: sort all distances, take the k nearest, numpy covariance and eigh."""
    pts = rng.normal(size=(400, 3)) * [1.0, 0.5, 0.1]
    k = 12
    normals, curv, evals = estimate_normals_array(pts, k=k, viewpoint=(0, 0, 10), return_eigenvalues=True)
    for i in rng.choice(len(pts), 8, replace=False):
        nb = pts[np.argsort(np.linalg.norm(pts - pts[i], axis=1))[:k]]
        w, V = np.linalg.eigh(np.cov(nb.T, bias=True))
        np.testing.assert_allclose(evals[i], w, atol=1e-12)
        assert abs(abs(normals[i] @ V[:, 0]) - 1) < 1e-8
        assert normals[i] @ (np.array([0, 0, 10]) - pts[i]) >= 0
        np.testing.assert_allclose(curv[i], w[0] / w.sum(), atol=1e-10)


@pytest.mark.parametrize("mode", ["radius", "hybrid"])
def test_radius_matches_brute_force(rng, mode):
    """Oracle: brute force radius neighbourhoods (with max_nn: the nearest max_nn inside the radius)."""
    pts = rng.uniform(-1, 1, size=(300, 3))
    r, cap = 0.5, 10
    kw = dict(radius=r, max_nn=cap if mode == "hybrid" else None)
    cov = neighbourhood_covariances(pts, **kw)
    for i in rng.choice(len(pts), 8, replace=False):
        d = np.linalg.norm(pts - pts[i], axis=1)
        order = np.argsort(d)
        sel = order[d[order] <= r]
        if mode == "hybrid":
            sel = sel[:cap]
        C = np.cov(pts[sel].T, bias=True)
        np.testing.assert_allclose(cov[i], C[[0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]], atol=1e-12)


def test_sphere_normals_analytic(rng):
    """Oracle: a sphere's normal is radial; oriented toward a viewpoint at the centre they point inward."""
    p = rng.normal(size=(5000, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    pts = 0.2 * p + [1, 2, 3]
    normals, curv = estimate_normals_array(pts, k=16, viewpoint=(1, 2, 3))
    assert np.percentile(_angles_deg(normals, -p), 99) < 3.0
    # Surface variation of a small cap of a sphere is small but positive.
    assert 0 < np.median(curv) < 0.01


def test_plane_and_cylinder_normals_analytic(rng):
    """Oracle: a plane's normal is constant; a cylinder's is radial and perpendicular to its axis."""
    xy = rng.uniform(-1, 1, size=(3000, 2))
    plane = np.column_stack([xy, 0.3 * xy[:, 0] + 0.001 * rng.normal(size=3000)])
    n_true = np.array([-0.3, 0, 1]) / np.linalg.norm([-0.3, 0, 1])
    normals, curv = estimate_normals_array(plane, k=30, viewpoint=(0, 0, 5))
    assert np.percentile(_angles_deg(normals, np.broadcast_to(n_true, normals.shape)), 95) < 2.0
    th = rng.uniform(0, 2 * np.pi, 6000)
    zc = rng.uniform(-0.5, 0.5, 6000)
    radial = np.column_stack([np.cos(th), np.sin(th), np.zeros_like(th)])
    cyl = 0.3 * radial + np.column_stack([np.zeros((6000, 2)), zc])
    normals, _ = estimate_normals_array(cyl, k=16, radius=None, viewpoint=(0, 0, 0.0))
    # Viewpoint on the axis: normals point inward.
    assert np.percentile(_angles_deg(normals, -radial), 99) < 3.0


def test_nan_rows_stay_nan_and_others_unaffected(rng):
    """Oracle: the same cloud without its NaN rows (NaN points are nobody's neighbour)."""
    pts = rng.normal(size=(200, 3))
    with_nan = pts.copy()
    with_nan[::7] = np.nan
    n1, c1 = estimate_normals_array(with_nan, k=10)
    keep = np.isfinite(with_nan).all(axis=1)
    n2, c2 = estimate_normals_array(pts[keep], k=10)
    assert np.isnan(n1[~keep]).all() and np.isnan(c1[~keep]).all()
    np.testing.assert_allclose(n1[keep], n2, atol=1e-9)
    np.testing.assert_allclose(c1[keep], c2, atol=1e-12)


def test_too_few_neighbours_gives_nan():
    """Oracle: definition: a radius neighbourhood of fewer than 3 points has no normal."""
    pts = np.array([[0, 0, 0], [0.01, 0, 0], [5, 5, 5], [5.01, 5, 5], [5, 5.01, 5]], float)
    n, c = estimate_normals_array(pts, radius=0.1)
    assert np.isnan(n[:2]).all()
    np.testing.assert_allclose(np.abs(n[2:, 2]), 1.0)


def test_bad_input_errors():
    with pytest.raises(InputError, match="shape"):
        estimate_normals_array(np.zeros((4, 2)))
    with pytest.raises(InputError, match="k must"):
        estimate_normals_array(np.zeros((4, 3)), k=2)
    with pytest.raises(InputError, match="radius"):
        estimate_normals_array(np.zeros((4, 3)), radius=-1.0)
    with pytest.raises(InputError, match="all 3 points are NaN"):
        estimate_normals(Frame.from_xyz(np.full((3, 3), np.nan)))
    with pytest.raises(InputError, match="empty"):
        estimate_normals(Frame.from_xyz(np.zeros((0, 3))))
    with pytest.raises(InputError, match="only to organized"):
        estimate_normals(Frame.from_xyz(np.zeros((5, 3))), window=3)


def test_frame_api_uses_sensor_origin(rng):
    """Oracle: definition: normals point toward ``frame.sensor_origin`` unless a viewpoint is given."""
    xy = rng.uniform(-1, 1, size=(500, 2))
    pts = np.column_stack([xy, np.zeros(500)])
    T = np.eye(4)
    T[2, 3] = -3.0
    fr = Frame.from_xyz(pts, T_frame_sensor=T)
    out = estimate_normals(fr, k=10)
    assert {"normal_x", "normal_y", "normal_z", "curvature"} <= set(out.names)
    assert out["normal_x"].dtype == np.float32
    np.testing.assert_allclose(out.normals[:, 2], -1.0, atol=1e-6)
    out = estimate_normals(fr, k=10, viewpoint=(0, 0, 3))
    np.testing.assert_allclose(out.normals[:, 2], 1.0, atol=1e-6)


def test_pcl_stored_normals(shared_data):
    """Oracle: the normals PCL stored in sac_plane_test.pcd (radius 0.02 PCA, viewpoint at the origin)."""
    mks_io = pytest.importorskip("mks.io")
    fr = mks_io.read(shared_data / "pcl" / "sac_plane_test.pcd")
    ref = fr.normals.astype(np.float64)
    out = estimate_normals(fr.without_fields("normal_x", "normal_y", "normal_z", "curvature"), radius=0.02)
    ours = out.normals.astype(np.float64)
    # PCL leaves a normal undefined exactly where the neighbourhood has fewer than 3 points.
    np.testing.assert_array_equal(np.isnan(ours).any(axis=1), np.isnan(ref).any(axis=1))
    ok = ~np.isnan(ref).any(axis=1)
    d = np.einsum("ij,ij->i", ours[ok], ref[ok])
    assert np.mean(d > 0.999) > 0.99  # same direction and orientation
    np.testing.assert_allclose(out["curvature"][ok], fr["curvature"][ok], atol=0.005)


# ------------------------------------------------------------------------------------------- organized
def test_organized_normals_analytic():
    """Oracle: analytic normals of a rendered sphere and plane; NaN pixels stay NaN, the layout is kept."""
    img, truth, sphere, plane = _render(noise=0.0005)
    fr = Frame.from_xyz(img)
    out = estimate_normals(fr)
    assert out.shape == fr.shape
    nrm = out.normals.astype(np.float64)
    invalid = ~np.isfinite(img.reshape(-1, 3)).all(axis=1)
    assert invalid.any() and np.isnan(nrm[invalid]).all()
    ang_p = _angles_deg(nrm[plane], truth[plane])
    ang_s = _angles_deg(nrm[sphere], truth[sphere])
    assert np.nanmedian(ang_p) < 1.0 and np.nanmedian(ang_s) < 3.0
    assert np.mean(np.isfinite(ang_s)) > 0.95
    # Depth discontinuities limit the windows: plane pixels next to the sphere stay close to the plane normal.
    assert np.nanpercentile(ang_p, 90) < 3.0


def test_organized_respects_sensor_pose():
    """Oracle: moving the frame (and its sensor pose) rotates the normals the same way."""
    img, _, _, _ = _render(h=60, w=80, f=65.0)
    fr = Frame.from_xyz(img)
    base = estimate_normals(fr).normals.astype(np.float64)
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [20, -30, 50], degrees=True).as_matrix()
    T[:3, 3] = [1, 2, 3]
    moved = estimate_normals(fr.transformed(T)).normals.astype(np.float64)
    ok = np.isfinite(base).all(axis=1)
    np.testing.assert_allclose(moved[ok], base[ok] @ T[:3, :3].T, atol=1e-4)


def test_organized_all_nan_raises():
    with pytest.raises(InputError, match="NaN"):
        estimate_normals(Frame.from_xyz(np.full((4, 5, 3), np.nan)))


# ------------------------------------------------------------------------------------------------ flat
def test_flat_mask_plane_vs_small_sphere(rng):
    """Oracle: geometry: a plane with 0.1 mm noise is flat at 0.5 mm; on a 2 cm sphere sampled by 300 points,
    30 neighbours span a cap about 4 mm high, whose RMS distance to a plane is over 1 mm: not flat."""
    xy = rng.uniform(-0.5, 0.5, size=(2000, 2))
    plane = np.column_stack([xy, 0.0001 * rng.normal(size=2000)])
    p = rng.normal(size=(300, 3))
    sphere = 0.02 * p / np.linalg.norm(p, axis=1, keepdims=True) + [2, 0, 0]
    pts = np.vstack([plane, sphere, [[np.nan] * 3]])
    flat = flat_mask(pts, k=30, tolerance=0.0005)
    assert flat[:2000].mean() > 0.99
    assert flat[2000:2300].mean() < 0.01
    assert not flat[-1]
    # RMS plane distance of the plane neighbourhoods is about the noise level.
    rms = plane_rms(plane, k=30)
    assert 0.00006 < np.median(rms) < 0.00014
    # max_curvature alone can also reject: 0 tolerance on curvature leaves nothing flat.
    assert not flat_mask(pts, k=30, tolerance=1.0, max_curvature=0.0)[:2000].any()


def test_flat_mask_organized():
    """Oracle: the rendered plane is flat; the flat mask of a frame keeps its row count."""
    img, _, sphere, plane = _render(noise=0.0003)
    flat = flat_mask(Frame.from_xyz(img), k=None, tolerance=0.001)
    assert flat.shape == (img.shape[0] * img.shape[1],)
    assert flat[plane].mean() > 0.95
    with pytest.raises(InputError, match="tolerance"):
        flat_mask(img.reshape(-1, 3), tolerance=-1)



def test_organized_covariances_equal_brute_force_windows(rng):
    """The integral-image kernel gives each pixel's window covariance (depth-dependent windows, holes, depth
    steps) as a direct sum over the window does, and NaN exactly where the window is too empty."""
    from mks.geometry.normals import organized_covariances, organized_window_sizes

    h, w = 23, 31
    img = np.dstack([*np.meshgrid(np.linspace(-0.3, 0.3, w), np.linspace(-0.2, 0.2, h)),
                     1.0 + 0.5 * rng.random((h, w))])
    img[:, 20:, 2] += 0.4  # a depth step: windows must not cross it
    img[rng.random((h, w)) < 0.15] = np.nan
    cov = organized_covariances(img, window=2, max_window=4, min_valid=0.3)
    valid = np.isfinite(img).all(axis=2)
    rng_img = np.where(valid, np.linalg.norm(np.where(valid[..., None], img, 0.0), axis=2), np.nan)
    r = organized_window_sizes(rng_img, window=2, max_window=4)
    for i in range(h):
        for j in range(w):
            k = r[i, j]
            win = img[max(i - k, 0):i + k + 1, max(j - k, 0):j + k + 1].reshape(-1, 3)
            win = win[np.isfinite(win).all(axis=1)]
            got = cov[i * w + j]
            if not valid[i, j] or len(win) < max(3, 0.3 * (2 * k + 1) ** 2):
                assert np.isnan(got).all()
                continue
            c = np.cov(win.T, bias=True)
            assert np.allclose(got, c[[0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]], rtol=1e-9, atol=1e-12)
