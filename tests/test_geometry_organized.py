"""Organized connected components, comparators and multi-plane segmentation.

Oracles: scipy's graph connected components on the explicit pixel graph (brute force), scipy.ndimage.label for
label-equality regions, matplotlib's point-in-polygon, and the analytic planes of a ray-cast scene.
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage, sparse
from scipy.sparse.csgraph import connected_components as cs_components

from _organized_scene import TABLE_POINT, TABLE_UP, same_partition, tabletop
from mks.errors import InputError
from mks.frame import Frame
from mks.geometry.organized import (EDGE_CONCAVE, EDGE_DEPTH, EDGE_RGB, ConvexityComparator,
                                    EdgeAwareComparator, EuclideanComparator, LabelComparator, OrganizedView,
                                    PlaneComparator, RGBComparator, connected_components, organized_edges,
                                    relabel_by_size, segment_organized)
from mks.geometry.planes import PlaneSettings, in_convex_polygon, label_boundaries, segment_planes, with_normals


def _brute_components(valid, right, down):
    """Components by scipy.sparse.csgraph on the explicit edge list (the oracle)."""
    h, w = valid.shape
    idx = np.arange(h * w).reshape(h, w)
    r = right & valid[:, :-1] & valid[:, 1:]
    d = down & valid[:-1] & valid[1:]
    i = np.concatenate([idx[:, :-1][r], idx[:-1][d]])
    j = np.concatenate([idx[:, 1:][r], idx[1:][d]])
    g = sparse.coo_matrix((np.ones(i.size), (i, j)), shape=(h * w, h * w))
    _, lab = cs_components(g, directed=False)
    return np.where(valid.ravel(), lab, -1)


@settings(max_examples=40)
@given(st.integers(1, 9), st.integers(1, 9), st.integers(0, 2**32 - 1), st.floats(0.0, 1.0))
def test_connected_components_match_scipy_graph(h, w, seed, density):
    rng = np.random.default_rng(seed)
    valid = rng.random((h, w)) < 0.8
    right = rng.random((h, w - 1)) < density
    down = rng.random((h - 1, w)) < density
    lab = connected_components(valid, right, down).ravel()
    assert same_partition(lab, _brute_components(valid, right, down))
    # Numbered in raster order of the first pixel.
    first = [np.flatnonzero(lab == k)[0] for k in range(lab.max() + 1)]
    assert first == sorted(first)


def test_relabel_by_size_orders_and_drops():
    lab = np.array([0, 0, 1, 1, 1, 2, -1, 3, 3, 3])
    out = relabel_by_size(lab, min_size=2, max_size=3)
    # sizes: 0->2, 1->3, 2->1 (dropped), 3->3; equal sizes keep first-occurrence order
    assert out.tolist() == [2, 2, 0, 0, 0, -1, -1, 1, 1, 1]


def _steps_frame(depths, h=20):
    """Fronto-parallel strips at the given depths, side by side, each 10 columns wide."""
    w = 10 * len(depths)
    u, v = np.meshgrid(np.arange(w) - w / 2, np.arange(h) - h / 2)
    z = np.repeat(np.asarray(depths, float), 10)[None, :].repeat(h, 0)
    pts = np.stack([u * z / 500.0, v * z / 500.0, z], -1)
    return Frame.from_xyz(pts.astype(np.float32))


def test_euclidean_comparator_separates_depth_steps_and_scales_with_range():
    # A 5 cm step splits; the pixel spacing (2-4 mm) does not. Oracle: the construction of the strips.
    fr = _steps_frame([1.0, 1.05, 2.0, 2.004])
    lab = segment_organized(fr, EuclideanComparator(distance_threshold=0.01))
    strips = lab.reshape(20, 40)[0, ::10]
    assert len(set(strips[:2])) == 2 and strips[2] == strips[3]
    # Without depth scaling a 4 mm step at 2 m is also below the threshold; with 3 mm it splits.
    lab = segment_organized(fr, EuclideanComparator(distance_threshold=0.003, depth_dependent=False))
    assert len(np.unique(lab)) > 4


def test_euclidean_segments_match_brute_force_on_noisy_scene():
    fr, _ = tabletop(60, 80, 65.0, noise=0.002, seed=3)
    comp = EuclideanComparator(distance_threshold=0.02)
    view = OrganizedView(fr)
    right, down = comp.connect(view)
    # Oracle: the same predicate evaluated pair by pair in float64.
    p = np.asarray(fr.xyz, float).reshape(60, 80, 3)
    rng_ = np.linalg.norm(p, axis=2)
    d_r = np.linalg.norm(p[:, 1:] - p[:, :-1], axis=2) < 0.02 * 0.5 * (rng_[:, 1:] + rng_[:, :-1])
    d_d = np.linalg.norm(p[1:] - p[:-1], axis=2) < 0.02 * 0.5 * (rng_[1:] + rng_[:-1])
    valid = np.isfinite(p).all(2)
    assert np.array_equal(right & valid[:, 1:] & valid[:, :-1], d_r & valid[:, 1:] & valid[:, :-1])
    assert np.array_equal(down & valid[1:] & valid[:-1], d_d & valid[1:] & valid[:-1])
    lab = segment_organized(fr, comp)
    assert same_partition(lab, _brute_components(valid, d_r, d_d))


def test_label_comparator_matches_ndimage_label_and_excludes():
    rng = np.random.default_rng(0)
    labels = rng.integers(0, 3, (30, 40))
    fr = Frame.from_xyz(np.zeros((30, 40, 3), np.float32), fields={"label": labels.ravel().astype(np.uint32)})
    lab = segment_organized(fr, LabelComparator())
    # Oracle: ndimage.label (4-connectivity) of each label value separately.
    ref = np.full((30, 40), -1)
    nxt = 0
    for value in range(3):
        cc, n = ndimage.label(labels == value)
        ref[cc > 0] = cc[cc > 0] - 1 + nxt
        nxt += n
    assert same_partition(lab, ref.ravel())
    lab = segment_organized(fr, LabelComparator(exclude=(1,)))
    sizes = np.bincount(lab[lab >= 0])
    # Excluded pixels connect to nothing: they are singletons.
    assert (sizes[np.unique(lab[labels.ravel() == 1])] == 1).all()


def test_rgb_comparator_splits_colours():
    rgb = np.zeros((10, 20, 3), np.uint8)
    rgb[:, 10:] = (200, 30, 30)
    rgb[:, :10] = (205, 35, 30)  # within 20 of each other? no: (5, 5, 0) -> 7.1 < 20, same segment
    rgb[5:, :] = (30, 200, 30)
    fr = Frame.from_xyz(np.ones((10, 20, 3), np.float32), fields={"rgb": rgb.reshape(-1, 3)})
    lab = segment_organized(fr, RGBComparator(color_threshold=20)).reshape(10, 20)
    assert lab[0, 0] == lab[0, 19] and lab[0, 0] != lab[9, 0]
    assert len(np.unique(lab)) == 2


def test_plane_comparator_splits_two_planes_of_a_crease():
    # Two half-planes meeting at a 90 degree crease, with analytic normals. Oracle: the construction.
    h, w = 40, 60
    u, v = np.meshgrid(np.arange(w) - w / 2 + 0.5, np.arange(h) - h / 2 + 0.5)
    d = np.stack([u / 60, v / 60, np.ones_like(u)], -1)
    n1 = np.array([1.0, 0, -1]) / np.sqrt(2)
    n2 = np.array([-1.0, 0, -1]) / np.sqrt(2)
    t1 = (np.array([0, 0, 1.0]) @ n1) / (d @ n1)
    t2 = (np.array([0, 0, 1.0]) @ n2) / (d @ n2)
    left = u < 0
    t = np.where(left, t2, t1)
    pts = d * t[..., None]
    nrm = np.where(left[..., None], n2, n1)
    fr = Frame.from_xyz(pts.reshape(-1, 3).astype(np.float32), shape=(h, w), normals=nrm.reshape(-1, 3))
    lab = segment_organized(fr, PlaneComparator()).reshape(h, w)
    assert len(np.unique(lab)) == 2
    assert (lab[left] == lab[0, 0]).all() and (lab[~left] == lab[0, -1]).all()


def test_convexity_cuts_concave_crease_but_not_convex_one():
    # Oracle: a trough (its crease farthest from the camera, concave) splits at the crease; a ridge pointing at
    # the camera (convex) stays one piece.
    h, w = 20, 60
    u, v = np.meshgrid(np.arange(w) - w / 2 + 0.5, np.arange(h) - h / 2 + 0.5)
    x = u * 0.005
    y = v * 0.005
    for sign, parts in ((+1, 1), (-1, 2)):
        z = 1.0 + sign * np.abs(x)  # +: ridge (crease nearest the camera), -: trough
        pts = np.stack([x, y, z], -1)
        n = np.stack([sign * np.sign(x), np.zeros_like(x), -np.ones_like(x)], -1)
        n /= np.linalg.norm(n, axis=-1, keepdims=True)
        fr = Frame.from_xyz(pts.reshape(-1, 3).astype(np.float32), shape=(h, w), normals=n.reshape(-1, 3))
        lab = segment_organized(fr, [EuclideanComparator(0.05), ConvexityComparator()], min_size=5)
        assert len(np.unique(lab[lab >= 0])) == parts


def test_edges_and_edge_aware_comparator():
    fr = _steps_frame([1.0, 1.2])
    edges = organized_edges(fr, types=EDGE_DEPTH)
    cols = np.flatnonzero((edges & EDGE_DEPTH).any(axis=0))
    assert cols.tolist() == [9, 10]  # both sides of the jump
    lab = segment_organized(fr, EdgeAwareComparator(edges=edges), min_size=2).reshape(20, 20)
    assert lab[0, 0] != lab[0, -1] and (lab[:, 9:11] == -1).all()
    rgb = np.zeros((20, 20, 3), np.uint8)
    rgb[:, 15:] = 255
    fr = fr.with_fields({"rgb": rgb.reshape(-1, 3)})
    e = organized_edges(fr, types=EDGE_RGB)
    assert ((e & EDGE_RGB) != 0)[:, 14:16].all() and not ((e & EDGE_RGB) != 0)[:, :12].any()
    with pytest.raises(InputError, match="normals"):
        ConvexityComparator().connect(OrganizedView(fr))
    assert EDGE_CONCAVE not in np.unique(organized_edges(fr))  # no normals: no concave bit


def test_unorganized_and_bad_inputs_name_the_method():
    pts = np.random.default_rng(0).random((100, 3))
    with pytest.raises(InputError, match="organized segmentation needs an organized frame"):
        segment_organized(Frame.from_xyz(pts))
    nan = Frame.from_xyz(np.full((4, 5, 3), np.nan, np.float32))
    assert (segment_organized(nan) == -1).all()
    with pytest.raises(InputError, match="needs a colour field"):
        segment_organized(Frame.from_xyz(np.ones((4, 5, 3), np.float32)), RGBComparator())
    with pytest.raises(InputError, match="positive"):
        EuclideanComparator(distance_threshold=0)
    with pytest.raises(InputError, match="min_inliers"):
        segment_planes(nan)


@settings(max_examples=30)
@given(st.integers(0, 2**32 - 1), st.floats(0.0, 0.2))
def test_in_convex_polygon_matches_matplotlib(seed, margin):
    from matplotlib.path import Path
    from scipy.spatial import ConvexHull

    rng = np.random.default_rng(seed)
    p2 = rng.normal(size=(12, 2))
    poly = p2[ConvexHull(p2).vertices]
    q = rng.uniform(-3, 3, (500, 2))
    got = in_convex_polygon(np.c_[q, np.zeros(len(q))], np.c_[poly, np.zeros(len(poly))], np.array([0, 0, 1.0]),
                            margin=margin)
    if margin == 0:
        assert np.array_equal(got, Path(poly).contains_points(q))
    else:
        # Oracle: inside the polygon or within the margin of its boundary (distance to each edge segment).
        a, b = poly, np.roll(poly, -1, 0)
        ab = b - a
        t = np.clip(np.einsum("mki,ki->mk", q[:, None] - a, ab) / (ab * ab).sum(1), 0, 1)
        dist = np.linalg.norm(q[:, None] - (a + t[..., None] * ab), axis=2).min(1)
        ref = Path(poly).contains_points(q) | (dist <= margin)
        assert np.array_equal(got, ref)


def test_planes_of_ray_cast_scene():
    fr, ids = tabletop(240, 320, 260.0, noise=0.001, seed=1)
    labels, planes = segment_planes(fr, PlaneSettings(min_inliers=200))
    table = planes[0]
    # Oracle: the analytic table plane through TABLE_POINT with normal TABLE_UP.
    assert np.degrees(np.arccos(table.normal @ TABLE_UP)) < 0.5
    assert abs(table.distance(TABLE_POINT[None])[0]) < 0.003
    gt = ids == 0
    mine = labels == 0
    assert (gt & mine).sum() / (gt | mine).sum() > 0.95
    # Every other plane lies on one object; top faces are parallel to the table.
    for k, p in enumerate(planes[1:], 1):
        assert np.bincount(ids[labels == k] + 1).max() >= 0.95 * p.size
    tops = [p for p in planes[1:] if p.normal @ TABLE_UP > np.cos(np.deg2rad(2))]
    assert len(tops) >= 2
    # Boundaries: border pixels of each region, a subset of it; the hull contains the region's points.
    b = label_boundaries(labels.reshape(fr.shape))
    assert set(table.boundary) <= set(np.flatnonzero(mine)) and np.array_equal(np.sort(table.boundary),
                                                                                 np.flatnonzero(b.ravel() & mine))
    assert table.contains(np.asarray(fr.xyz, float)[table.indices], margin=1e-6).all()


def test_plane_refinement_and_merge_grow_regions():
    fr, ids = tabletop(240, 320, 260.0, noise=0.001, seed=1)
    fn, _ = with_normals(fr)
    plain, _ = segment_planes(fn, PlaneSettings(min_inliers=200, refine=False, merge=False))
    refined, _ = segment_planes(fn, PlaneSettings(min_inliers=200))
    gt = ids == 0
    iou = [((lab == 0) & gt).sum() / ((lab == 0) | gt).sum() for lab in (plain, refined)]
    assert iou[1] > iou[0]
    assert set(np.flatnonzero(plain == 0)) <= set(np.flatnonzero(refined == 0))
