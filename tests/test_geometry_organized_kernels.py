"""The numba kernels of the organized pipeline against the step-by-step numpy / scipy computations they replace.

Oracles: scipy's chessboard distance transform (window sizes), cumulative sums and the two-pass integral image,
LAPACK's eigh, the comparators' own numpy ``connect`` methods, a stable argsort, and a box-wise
``ndimage.label`` region growing (plane refinement).
"""
from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import ndimage

from _organized_scene import tabletop
from mks.geometry import _organized_kernels as ok
from mks.geometry.normals import eig_sym3, estimate_normals, organized_covariances, organized_normals
from mks.geometry.organized import (EuclideanComparator, OrganizedView, PlaneComparator, comparator_graph,
                                    neighbour_pairs)
from mks.geometry.planes import label_boundaries


def _depth_image(seed, h=17, w=23):
    rng = np.random.default_rng(seed)
    z = 0.8 + 0.6 * rng.random((h, w)).cumsum(axis=1) / w
    z[:, w // 2:] += rng.choice([0.0, 0.3])  # a step
    z[rng.random((h, w)) < 0.1] = np.nan
    return z


def _window_sizes_reference(z, window, max_window, depth_dependent=True, max_depth_change=0.02):
    valid = np.isfinite(z)
    zz = np.where(valid, z, 0.0)
    r = np.rint(window * zz) if depth_dependent else np.full(z.shape, float(window))
    r = np.clip(r, 1, max_window)
    edge = np.zeros(z.shape, dtype=bool)
    with np.errstate(invalid="ignore"):
        dzx = np.abs(np.diff(z, axis=1)) > max_depth_change * np.fmin(z[:, 1:], z[:, :-1])
        dzy = np.abs(np.diff(z, axis=0)) > max_depth_change * np.fmin(z[1:], z[:-1])
    edge[:, 1:] |= dzx
    edge[:, :-1] |= dzx
    edge[1:] |= dzy
    edge[:-1] |= dzy
    if edge.any():
        dist = ndimage.distance_transform_cdt(~edge, metric="chessboard")
        r = np.minimum(r, np.maximum(dist, 1))
    return r.astype(np.int64)


@settings(max_examples=25)
@given(st.integers(0, 2**32 - 1), st.integers(1, 6), st.booleans())
def test_window_sizes_match_scipy_distance_transform(seed, window, depth_dependent):
    z = _depth_image(seed)
    got = ok.window_sizes(z, window, 1.0, 2 * window, depth_dependent, 0.02)
    assert np.array_equal(got, _window_sizes_reference(z, window, 2 * window, depth_dependent))


@settings(max_examples=20)
@given(st.integers(0, 2**32 - 1), st.integers(1, 6))
def test_integral_moments_match_cumulative_sums(seed, nblocks):
    rng = np.random.default_rng(seed)
    h, w = 13, 9
    img = rng.normal(size=(h, w, 3))
    valid = rng.random((h, w)) < 0.8
    centre = img.reshape(-1, 3).mean(axis=0)
    got = ok.integral_moments(img, valid, centre, nblocks)
    p = np.where(valid[..., None], img - centre, 0.0)
    x, y, z = p[..., 0], p[..., 1], p[..., 2]
    ch = np.stack([valid.astype(float), x, y, z, x * x, x * y, x * z, y * y, y * z, z * z], axis=-1)
    ref = np.zeros((h + 1, w + 1, 10))
    ref[1:, 1:] = ch.cumsum(axis=0).cumsum(axis=1)
    np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
    if nblocks == 1:  # one block: row prefix sums, then column prefix sums, in order
        ref[1:, 1:] = ch.cumsum(axis=1).cumsum(axis=0)
        assert np.array_equal(got, ref)


def test_organized_normals_equal_covariances_then_eigen_solver():
    fr, _ = tabletop(60, 80, 65.0, noise=0.002, seed=5)
    img = np.asarray(fr.xyz, dtype=np.float64).reshape(60, 80, 3)
    nrm, curv = organized_normals(img, window=3, max_window=6)
    cov = organized_covariances(img, window=3, max_window=6)
    evals, ref = eig_sym3(cov)
    flip = np.einsum("ij,ij->i", ref, -img.reshape(-1, 3)) < 0
    ref[flip] *= -1
    assert np.array_equal(np.isnan(nrm[:, 0]), np.isnan(ref[:, 0]))
    good = ~np.isnan(ref[:, 0])
    assert good.mean() > 0.5
    np.testing.assert_allclose(nrm[good], ref[good], atol=2e-6)  # float32 rounding of the same normal
    ref_curv = np.minimum(evals[:, 0] / evals.sum(axis=1), 1.0)
    np.testing.assert_allclose(curv[good], ref_curv[good], rtol=1e-4, atol=1e-7)
    # The frame API uses the fused pass: same normals.
    out = estimate_normals(fr, window=3, max_window=6)
    assert np.array_equal(np.asarray(out["normal_z"]), nrm[:, 2], equal_nan=True)


@settings(max_examples=60)
@given(st.integers(0, 2**32 - 1), st.floats(1e-8, 1.0), st.floats(1e-6, 1e3))
def test_smallest_eigenpair_matches_lapack(seed, flatness, scale):
    rng = np.random.default_rng(seed)
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    lam = np.sort(np.array([flatness, 0.5 + rng.random(), 1.0 + rng.random()]))
    a = scale * (q * lam) @ q.T
    l0, tr, vx, vy, vz = ok._eig_small.py_func(a[0, 0], a[0, 1], a[0, 2], a[1, 1], a[1, 2], a[2, 2])
    w, v = np.linalg.eigh(a)
    assert abs(l0 - w[0]) <= 1e-12 * scale * lam[2] + 1e-9 * w[0]
    assert np.isclose(tr, np.trace(a), rtol=1e-12)
    gap = (lam[1] - lam[0]) / lam[2]
    assert abs(abs(np.dot([vx, vy, vz], v[:, 0])) - 1.0) < 1e-10 / gap ** 2


def test_eigen_solver_degenerate_inputs():
    nan = ok._eig_small.py_func(np.nan, 0, 0, 1, 0, 1)
    assert all(np.isnan(nan))
    assert all(np.isnan(ok._eig_small.py_func(0, 0, 0, 0, 0, 0)))
    iso = ok._eig_small.py_func(2.0, 0, 0, 2.0, 0, 2.0)
    assert iso == (2.0, 6.0, 0.0, 0.0, 1.0)
    # A double smallest root (a line): Newton's method is slow there, the trigonometric fallback takes over.
    l0, tr, vx, vy, vz = ok._eig_small.py_func(1.0, 0, 0, 1e-9, 0, 1e-9)
    assert np.isclose(l0, 1e-9, rtol=1e-6) and abs(vx) < 1e-6


def test_plane_and_euclidean_graphs_equal_the_comparators():
    fr, _ = tabletop(120, 160, 130.0, noise=0.002, seed=4)
    fr = estimate_normals(fr, window=3)
    view = OrganizedView(fr)
    h, w = fr.shape
    cols = [np.asarray(fr[c], dtype=np.float32) for c in ("x", "y", "z")]
    xyz, r2, valid = ok.centred_planes(*cols, np.asarray(fr.sensor_origin, float), h, w)
    assert np.array_equal(valid, view.valid) and np.array_equal(r2, view.range2, equal_nan=True)
    comp = PlaneComparator()
    right, down = comparator_graph(view, [comp])
    nrm = [np.ascontiguousarray(fr[c], dtype=np.float32) for c in ("normal_x", "normal_y", "normal_z")]
    part, r_k, d_k = ok.plane_graph(xyz, r2, valid, *nrm, np.float32(np.cos(comp.angular_threshold)),
                                    np.float32(comp.distance_threshold), True)
    assert np.array_equal(r_k, right) and np.array_equal(d_k, down)
    assert np.array_equal(part, view.valid & np.isfinite(view.normals[0]))
    # Euclidean comparator between the pixels of a mask, cut across a stack level.
    rng = np.random.default_rng(0)
    take = valid & (rng.random((h, w)) < 0.9)
    levels = rng.integers(0, 3, (2, h * w)).astype(np.int8)
    e_r, e_d = ok.euclid_graph(xyz, r2, take, np.float32(0.01), True, levels)
    ref_r, ref_d = EuclideanComparator().connect(view)
    (ta, tb), (tc, td) = neighbour_pairs(take)
    ref_r, ref_d = ref_r & ta & tb, ref_d & tc & td
    for code in levels:
        (a, b), (c, d) = neighbour_pairs(code.reshape(h, w))
        ref_r &= (a * b) != 2
        ref_d &= (c * d) != 2
    assert np.array_equal(e_r, ref_r) and np.array_equal(e_d, ref_d)


@settings(max_examples=20)
@given(st.integers(0, 2**32 - 1))
def test_group_rows_is_a_stable_argsort(seed):
    lab = np.random.default_rng(seed).integers(-1, 5, 200).astype(np.int32)
    order, starts = ok.group_rows(lab, 5)
    ref = np.argsort(lab, kind="stable")
    ref = ref[lab[ref] >= 0]
    assert np.array_equal(order, ref)
    assert np.array_equal(np.diff(starts), np.bincount(lab[lab >= 0], minlength=5))


def test_label_boundaries_match_shifted_comparisons():
    lab = np.random.default_rng(1).integers(-1, 3, (15, 20))
    edge = np.zeros(lab.shape, dtype=bool)
    edge[0, :] = edge[-1, :] = edge[:, 0] = edge[:, -1] = True
    dx, dy = lab[:, 1:] != lab[:, :-1], lab[1:] != lab[:-1]
    edge[:, 1:] |= dx
    edge[:, :-1] |= dx
    edge[1:] |= dy
    edge[:-1] |= dy
    assert np.array_equal(label_boundaries(lab), edge & (lab >= 0))


def _refine_reference(lab, ok_mask, margin):
    """Box-wise growth by ndimage.label (4-connectivity), plane by plane: the oracle of ``refine_planes``."""
    lab = lab.copy()
    h, w = lab.shape
    boxes = ndimage.find_objects(lab + 1)
    for k, box in enumerate(boxes):
        if box is None:
            continue
        rs = slice(max(box[0].start - margin, 0), min(box[0].stop + margin, h))
        cs = slice(max(box[1].start - margin, 0), min(box[1].stop + margin, w))
        sub = lab[rs, cs]
        mine = sub == k
        comp, _ = ndimage.label((ok_mask[rs, cs] & (sub < 0)) | mine)
        touched = np.zeros(int(comp.max()) + 1, dtype=bool)
        touched[comp[mine]] = True
        touched[0] = False
        sub[touched[comp] & (sub < 0)] = k
    return lab


@settings(max_examples=30)
@given(st.integers(0, 2**32 - 1), st.integers(0, 4))
def test_refine_planes_matches_boxwise_labelling(seed, margin):
    rng = np.random.default_rng(seed)
    h, w = 24, 30
    lab = np.full((h, w), -1, dtype=np.int32)
    for k in range(3):
        r, c = rng.integers(0, h - 4), rng.integers(0, w - 4)
        lab[r:r + 4, c:c + 4] = np.where(lab[r:r + 4, c:c + 4] < 0, k, lab[r:r + 4, c:c + 4])
    # The refinement tests plane distance against a budget: make "on the model" a random mask by giving each
    # pixel a distance of 0 (on) or 1 (off) to every plane z = 0 and a budget of 0.5.
    on = rng.random((h, w)) < 0.6
    pts = np.zeros((h * w, 3))
    pts[:, 2] = np.where(on.ravel(), 0.0, 1.0)
    models = np.tile([0.0, 0.0, 1.0, 0.0], (3, 1))
    nrm = np.tile(np.float32([0.0, 0.0, 1.0]), (h * w, 1))
    r2 = np.ones((h, w), np.float32)
    got = lab.copy()
    ok.refine_planes(got, pts, nrm[:, 0], nrm[:, 1], nrm[:, 2], r2, models, ok.label_boxes(lab, 3, margin), 0.5,
                     0.9)
    assert np.array_equal(got, _refine_reference(lab, on, margin))
