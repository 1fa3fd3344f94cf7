"""Filters against brute force (Python dictionaries, full distance matrices) and PCL's definitions."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.distance import cdist

from mks.errors import InputError
from mks.frame import Frame
from mks.geometry.filters import (crop_box, crop_box_mask, pass_through, radius_outlier_removal,
                                  remove_non_finite, statistical_outlier_mask, statistical_outlier_removal,
                                  voxel_down_sample)


def _frame(rng, n=500, nan_every=0):
    pts = rng.uniform(-1, 1, size=(n, 3))
    if nan_every:
        pts[::nan_every] = np.nan
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return Frame.from_xyz(pts, normals=nrm.astype(np.float32), fields={
        "intensity": rng.uniform(0, 100, n).astype(np.float32),
        "label": rng.integers(0, 5, n).astype(np.uint32),
        "rgb": rng.integers(0, 256, (n, 3)).astype(np.uint8)})


def _brute_voxels(pts, size, origin):
    groups = {}
    for i, p in enumerate(pts):
        if np.isfinite(p).all():
            groups.setdefault(tuple(np.floor((p - origin) / size).astype(int)), []).append(i)
    return groups


@settings(max_examples=30)
@given(seed=st.integers(0, 2**31), size=st.floats(0.05, 1.5), mode=st.sampled_from(["centroid", "nearest"]))
def test_voxel_matches_brute_force(seed, size, mode):
    """Oracle: brute force: group points by floor((p - origin) / size) in a dict; centroid = mean of the group,
    representative = member nearest the centroid; labels picked from it, intensity and colour averaged."""
    rng = np.random.default_rng(seed)
    fr = _frame(rng, 300, nan_every=11)
    out, index, inverse = voxel_down_sample(fr, size, mode=mode, origin=(-1, -1, -1), return_inverse=True)
    pts = fr.xyz.astype(np.float64)
    groups = _brute_voxels(pts, size, np.array([-1.0, -1, -1]))
    assert out.n == len(groups) == len(index)
    got = {tuple(np.floor((pts[i] - (-1)) / size).astype(int)): r for r, i in enumerate(index)}
    assert set(got) == set(groups)
    for key, members in groups.items():
        r = got[key]
        assert index[r] in members
        assert set(np.flatnonzero(inverse == r)) == set(members)
        cen = pts[members].mean(axis=0)
        d = np.linalg.norm(pts[members] - cen, axis=1)
        assert np.linalg.norm(pts[index[r]] - cen) <= d.min() + 1e-12
        assert out["label"][r] == fr["label"][index[r]]
        if mode == "centroid":
            np.testing.assert_allclose(out.xyz[r], cen, atol=1e-6)
            np.testing.assert_allclose(out["intensity"][r], fr["intensity"][members].mean(), rtol=1e-5)
            np.testing.assert_array_equal(out["rgb"][r], np.rint(fr["rgb"][members].mean(axis=0)))
            if len(members) == 1 or np.linalg.norm(fr.normals[members].sum(axis=0)) > 1e-3:
                np.testing.assert_allclose(np.linalg.norm(out.normals[r]), 1.0, atol=1e-5)
        else:
            np.testing.assert_array_equal(out.xyz[r], fr.xyz[index[r]])
            np.testing.assert_array_equal(out["intensity"][r], fr["intensity"][index[r]])
    assert (inverse[~fr.finite_mask()] == -1).all()
    np.testing.assert_array_equal(out.source_index, index)


def test_voxel_min_points_and_errors(rng):
    """Oracle: brute force group sizes."""
    fr = _frame(rng, 400)
    out, index = voxel_down_sample(fr, 0.5, min_points=4)
    groups = _brute_voxels(fr.xyz.astype(np.float64), 0.5, fr.xyz.astype(np.float64).min(axis=0))
    assert out.n == sum(len(m) >= 4 for m in groups.values())
    for bad in (0.0, -1.0, np.nan, np.inf):
        with pytest.raises(InputError, match="voxel size"):
            voxel_down_sample(fr, bad)
    with pytest.raises(InputError, match="mode"):
        voxel_down_sample(fr, 0.1, mode="median")
    empty, idx = voxel_down_sample(Frame.from_xyz(np.full((5, 3), np.nan)), 0.1)
    assert empty.n == 0 and idx.shape == (0,)


def test_voxel_organized_input_gives_unorganized(rng):
    pts = rng.uniform(0, 1, size=(4, 5, 3))
    pts[0, 0] = np.nan
    out, index = voxel_down_sample(Frame.from_xyz(pts), 10.0)
    assert not out.is_organized and out.n == 1
    np.testing.assert_allclose(out.xyz[0], np.nanmean(pts.reshape(-1, 3), axis=0), atol=1e-6)


def test_statistical_outliers_brute_force(rng):
    """Oracle: PCL's definition computed with a full distance matrix: mean distance to the k nearest others,
    kept when <= mean + std_ratio * std over all points."""
    pts = np.vstack([rng.normal(size=(300, 3)) * 0.1, rng.uniform(-3, 3, size=(15, 3)), [[np.nan] * 3]])
    k, ratio = 8, 1.0
    keep = statistical_outlier_mask(pts, k=k, std_ratio=ratio)
    p = pts[:-1]
    D = np.sort(cdist(p, p), axis=1)[:, 1:k + 1].mean(axis=1)
    np.testing.assert_array_equal(keep[:-1], D <= D.mean() + ratio * D.std())
    assert not keep[-1]
    assert keep[:300].mean() > 0.9 and keep[300:315].mean() < 0.2
    fr = Frame.from_xyz(pts)
    out, index = statistical_outlier_removal(fr, k=k, std_ratio=ratio)
    np.testing.assert_array_equal(index, np.flatnonzero(keep))
    np.testing.assert_array_equal(out.xyz, fr.xyz[index])


def test_radius_outliers_brute_force(rng):
    """Oracle: count other points within the radius from a full distance matrix."""
    pts = rng.uniform(0, 1, size=(400, 3))
    out, index = radius_outlier_removal(Frame.from_xyz(pts), radius=0.1, min_neighbors=3)
    counts = (cdist(pts, pts) <= 0.1).sum(axis=1) - 1
    np.testing.assert_array_equal(index, np.flatnonzero(counts >= 3))
    with pytest.raises(InputError, match="radius"):
        radius_outlier_removal(Frame.from_xyz(pts), radius=0)


def test_crop_box_and_pose(rng):
    """Oracle: definition: the box test in the box frame, computed by hand for a rotated box."""
    fr = _frame(rng, 1000, nan_every=50)
    out, index = crop_box(fr, (-0.5, -0.5, -0.2), (0.5, 0.5, 0.2))
    p = fr.xyz.astype(np.float64)
    with np.errstate(invalid="ignore"):
        expect = np.flatnonzero((np.abs(p[:, :2]) <= 0.5).all(axis=1) & (np.abs(p[:, 2]) <= 0.2))
    np.testing.assert_array_equal(index, expect)
    c, s = np.cos(0.5), np.sin(0.5)
    T = np.array([[c, -s, 0, 0.1], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
    inside = crop_box_mask(p, (-0.3, -0.1, -1), (0.3, 0.1, 1), T_frame_box=T)
    local = (p - T[:3, 3]) @ T[:3, :3]
    with np.errstate(invalid="ignore"):
        ref = (np.abs(local[:, 0]) <= 0.3) & (np.abs(local[:, 1]) <= 0.1)
    np.testing.assert_array_equal(inside, ref)
    outside = crop_box_mask(p, (-0.3, -0.1, -1), (0.3, 0.1, 1), T_frame_box=T, negative=True)
    np.testing.assert_array_equal(outside, ~ref & fr.finite_mask())
    with pytest.raises(InputError, match="exceeds"):
        crop_box(fr, (1, 0, 0), (0, 1, 1))


def test_pass_through_and_non_finite(rng):
    """Oracle: definition (PCL PassThrough): limits inclusive, NaN never kept; index maps to input rows."""
    fr = _frame(rng, 300, nan_every=7)
    out, index = pass_through(fr, "intensity", 20, 60)
    v = fr["intensity"]
    expect = np.flatnonzero((v >= 20) & (v <= 60) & fr.finite_mask())
    np.testing.assert_array_equal(index, expect)
    _, index = pass_through(fr, "z", 0.0, np.inf, negative=True)
    with np.errstate(invalid="ignore"):
        np.testing.assert_array_equal(index, np.flatnonzero(fr["z"] < 0))
    _, index = pass_through(fr, "rgb", 0, 100, component=1)
    np.testing.assert_array_equal(index, np.flatnonzero((fr["rgb"][:, 1] <= 100) & fr.finite_mask()))
    with pytest.raises(InputError, match="no field"):
        pass_through(fr, "nope", 0, 1)
    with pytest.raises(InputError, match="component"):
        pass_through(fr, "rgb", 0, 1)
    clean, index = remove_non_finite(fr)
    np.testing.assert_array_equal(index, np.flatnonzero(fr.finite_mask()))
    assert clean.finite_mask().all()
    # Chains compose source_index back to the first input.
    sub, idx2 = crop_box(clean, (-0.5,) * 3, (0.5,) * 3)
    np.testing.assert_array_equal(sub.source_index, index[idx2])


def test_voxel_far_coordinates_fallback():
    """Oracle: brute force grouping; coordinates spanning more than 2**20 voxels use the row-wise fallback."""
    pts = np.array([[0.0, 0, 0], [0.0004, 0, 0], [5000.0, 0, 0], [5000.0004, 0, 0], [0.002, 0, 0]])
    out, index, inverse = voxel_down_sample(Frame.from_xyz(pts), 0.001, return_inverse=True)
    assert out.n == 3
    assert inverse[0] == inverse[1] and inverse[2] == inverse[3] and len(set(inverse.tolist())) == 3
