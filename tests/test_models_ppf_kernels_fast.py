"""The fast paths of PPF detection against their oracles: the hash-grid nearest neighbour against cKDTree, the
cosine bin table against the arc tangent it replaces, the counting-sort voxel order against a stable argsort,
and the occlusion-aware scorer (grids) against the same counts computed with k-d trees."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial import cKDTree

from mks.models.ppf.kernels import _angle, _bin_range, cos_bin_table, grid_index, nearest_within, radius_grid
from mks.models.ppf.occlusion import OcclusionScorer
from mks.models.ppf.sampling import _group_order


@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 400), radius=st.floats(0.01, 0.5),
       cell_factor=st.sampled_from([0.3, 1.0, 2.5]))
def test_nearest_within_equals_ckdtree(seed, n, radius, cell_factor):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-1, 1, (n, 3))
    # Queries near points, far away, and exact duplicates of points (distance 0).
    q = np.vstack([pts[: n // 2] + rng.normal(0, radius, (n // 2, 3)), rng.uniform(-3, 3, (20, 3)), pts[:3]])
    grid = radius_grid(pts, radius * cell_factor)
    d, i = nearest_within(grid, q, radius)
    d0, i0 = cKDTree(pts).query(q, distance_upper_bound=radius)
    assert np.array_equal(np.isfinite(d), np.isfinite(d0))
    hit = np.isfinite(d0)
    np.testing.assert_allclose(d[hit], d0[hit], rtol=0, atol=1e-12)
    # Ties aside (random points have none), the same neighbour; misses are len(points), as in scipy.
    assert np.array_equal(i, i0)


def test_nearest_within_nan_queries_and_degenerate_grids():
    pts = np.zeros((5, 3))
    grid = radius_grid(pts, 0.1)
    d, i = nearest_within(grid, np.array([[np.nan, 0, 0], [0.0, 0, 0], [1e300, 0, 0]]), 0.1)
    assert np.isinf(d[0]) and i[0] == 5 and d[1] == 0 and i[1] == 0 and np.isinf(d[2])
    assert radius_grid(np.zeros((0, 3)), 0.1) is None
    # Too many cells for int64 keys: no grid (callers fall back to a tree).
    assert radius_grid(np.array([[0.0, 0, 0], [1e7, 1e7, 1e7]]), 1e-3) is None


def test_grid_index_is_a_stable_sort_by_cell():
    rng = np.random.default_rng(3)
    pts = rng.uniform(0, 1, (5000, 3))
    order, keys, start, end, origin, dims, cell = grid_index(pts, 0.07)
    ijk = np.floor((pts - (pts.min(axis=0) - 1e-9)) / 0.07).astype(np.int64)
    key = (ijk[:, 0] * dims[1] + ijk[:, 1]) * dims[2] + ijk[:, 2]
    assert np.array_equal(order, np.argsort(key, kind="stable"))
    assert np.array_equal(keys, np.unique(key))
    assert np.array_equal(end - start, np.bincount(np.searchsorted(keys, key)))


@pytest.mark.parametrize("angle_bins,spread", [(30, 0.25), (7, 0.0), (12, 0.4)])
def test_cos_bin_table_gives_the_arc_tangent_bins(angle_bins, spread):
    tab = cos_bin_table(angle_bins, spread)
    rng = np.random.default_rng(angle_bins)
    a = rng.normal(size=(20000, 3))
    b = rng.normal(size=(20000, 3))
    a /= np.linalg.norm(a, axis=1)[:, None]
    # Angles close to every bin edge and spread threshold, where a table could go wrong.
    marks = np.concatenate([np.arange(angle_bins + 1.0), np.arange(angle_bins) + spread,
                            np.arange(angle_bins) + 1 - spread]) * math.pi / angle_bins
    near = np.clip(np.repeat(marks, 40) + rng.normal(0, 1e-6, 40 * len(marks)), 0, math.pi)
    axis = np.cross(a[: len(near)], rng.normal(size=(len(near), 3)))
    axis /= np.linalg.norm(axis, axis=1)[:, None]
    b[: len(near)] = (np.cos(near)[:, None] * a[: len(near)] + np.sin(near)[:, None] * axis) * 0.3
    scale = angle_bins / math.pi
    half = 0.5 * len(tab)
    used = 0
    for u, v in zip(a, b):
        c = float(u @ v) / float(np.linalg.norm(v))
        k = min(int((min(max(c, -1.0), 1.0) + 1.0) * half), len(tab) - 1)
        want = _bin_range(_angle(u[0], u[1], u[2], v[0], v[1], v[2]) * scale, angle_bins, spread, False)
        if tab[k] >= 0:
            used += 1
            assert (tab[k] >> 2, tab[k] & 3) == want
    assert used > 0.9 * (len(a) - len(near))  # away from the edges the table decides nearly every pair


def test_group_order_is_a_stable_argsort():
    rng = np.random.default_rng(5)
    inv = rng.integers(0, 50, 3000)
    # Groups numbered in order of first appearance, as voxel_keys numbers them.
    _, first, inverse = np.unique(inv, return_index=True, return_inverse=True)
    rank = np.empty(len(first), np.int64)
    rank[np.argsort(first, kind="stable")] = np.arange(len(first))
    inv = rank[inverse]
    order, bounds = _group_order(inv, int(inv.max()) + 1)
    assert np.array_equal(order, np.argsort(inv, kind="stable"))
    assert np.array_equal(np.diff(bounds), np.bincount(inv))


def _tree_scores(scene, vp, T, mp, mn, inlier, depth_margin, angular_radius, silhouette):
    """The occlusion-aware counts computed with k-d trees, as the scorer defines them."""
    rel = scene - vp
    rng_s = np.linalg.norm(rel, axis=1)
    ray_tree = cKDTree(rel / rng_s[:, None])
    p = mp @ T[:3, :3].T + T[:3, 3]
    n = mn @ T[:3, :3].T
    to_vp = vp - p
    rng_m = np.linalg.norm(to_vp, axis=1)
    facing = np.einsum("ij,ij->i", n, to_vp) > 0
    dist, j = ray_tree.query(-to_vp / rng_m[:, None], distance_upper_bound=angular_radius)
    observed = facing & np.isfinite(dist)
    r = np.where(observed, rng_s[np.minimum(j, len(scene) - 1)], np.nan)
    with np.errstate(invalid="ignore"):
        occluded = observed & (r < rng_m - depth_margin)
        violation = observed & (r > rng_m + depth_margin)
    counted = facing & ~occluded
    d, _ = cKDTree(scene).query(p[counted], distance_upper_bound=inlier)
    near = np.isfinite(d)
    seen_through = violation[counted] & ~near if silhouette else violation[counted]
    return int(counted.sum()), int((near & ~seen_through).sum()), int(occluded.sum()), int(seen_through.sum())


@pytest.mark.parametrize("silhouette", [False, True])
@pytest.mark.parametrize("with_tree", [False, True])
def test_occlusion_scorer_matches_the_tree_computation(with_tree, silhouette):
    rng = np.random.default_rng(11)
    # A scene of a wall, a box in front of it and clutter; the model is a patch of the box and its copy moved.
    u = np.linspace(-0.5, 0.5, 120)
    x, y = np.meshgrid(u, u)
    wall = np.column_stack([x.ravel(), y.ravel(), np.full(x.size, 2.0)])
    box = np.column_stack([x.ravel() * 0.3, y.ravel() * 0.3, np.full(x.size, 1.2)])
    scene = np.vstack([wall, box, rng.uniform(-0.5, 0.5, (500, 3)) + [0, 0, 1.5]])
    mp = box[::7] + rng.normal(0, 0.001, (len(box[::7]), 3))
    mn = np.tile([0.0, 0.0, -1.0], (len(mp), 1))
    vp = np.zeros(3)
    scorer = OcclusionScorer(scene, vp, depth_margin=0.02, angular_radius=math.radians(0.5),
                             tree=cKDTree(scene) if with_tree else None)
    seen_through = []
    for shift in ([0, 0, 0], [0.05, 0, 0], [0, 0, -0.3], [0, 0, 0.5]):
        T = np.eye(4)
        T[:3, 3] = shift
        v = scorer.score(T, mp, mn, inlier_distance=0.004, explain_silhouette=silhouette)
        counted, explained, occluded, violations = _tree_scores(scene, vp, T, mp, mn, 0.004, 0.02,
                                                                math.radians(0.5), silhouette)
        assert (v["counted"], v["explained"], v["occluded"], v["violations"]) == \
            (counted, explained, occluded, violations)
        assert v["score"] == pytest.approx(explained / counted)
        # Each violation also takes ``violation_penalty`` explained points off, never below zero.
        for penalty in (0.5, 3.0, 1e3):
            w = scorer.score(T, mp, mn, inlier_distance=0.004, violation_penalty=penalty,
                             explain_silhouette=silhouette)
            assert w["score"] == pytest.approx(max(explained - penalty * violations, 0.0) / counted)
        seen_through.append(violations)
    # Floating in front of the box always sees through; in place, only the wall's rays beside the box points do
    # (the wall behind the box is in this scene), and explain_silhouette explains those.
    assert seen_through[2] > 0 and (seen_through[0] == 0) == silhouette
