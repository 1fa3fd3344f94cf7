"""Tests of the shape descriptors (CSH, PPF histogram, ESF-style) in mks.models.descriptors."""
from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.distance import pdist
from scipy.spatial.transform import Rotation

import _shape_samples as shapes
from mks.errors import ConfigError, InputError
from mks.frame import Frame
from mks.models import descriptors as D

FAST = {"n_points": 300, "max_pairs": 4000}


def _l1(a, b) -> float:
    return float(np.abs(a - b).sum())


# ------------------------------------------------------------------------------------ bin definitions
def _brute_csh(seg: D.PreparedSegment, s: D.CSHSettings) -> np.ndarray:
    """CSH straight from the documented bin definition, one pair at a time (oracle)."""
    h = np.zeros(s.length)
    m = len(seg.points)
    for i, j in itertools.combinations(range(m), 2):
        d = math.dist(seg.points[i], seg.points[j])
        u = d / seg.extent if s.distance == "normalized" else d / s.max_distance
        db = min(int(u * s.n_distance_bins), s.n_distance_bins - 1)
        c = float(np.dot(seg.normals[i], seg.normals[j]))
        cr = float(np.linalg.norm(np.cross(seg.normals[i], seg.normals[j])))
        ang = math.atan2(cr, c if s.oriented else abs(c))
        top = math.pi if s.oriented else math.pi / 2
        ab = min(int(ang / top * s.n_angle_bins), s.n_angle_bins - 1)
        combo = {2: 0, 1: 1, 0: 2}[int(seg.flat[i]) + int(seg.flat[j])]
        h[(combo * s.n_distance_bins + db) * s.n_angle_bins + ab] += 1
    return h / h.sum()


def _random_prepared(rng, m=40) -> D.PreparedSegment:
    pts = rng.normal(size=(m, 3)) * 0.1
    nrm = rng.normal(size=(m, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    return D.PreparedSegment(pts, nrm, rng.random(m) < 0.5, float(pdist(pts).max()))


@pytest.mark.parametrize("distance,oriented", [("normalized", False), ("absolute", True)])
def test_csh_matches_brute_force_bins(rng, distance, oriented):
    # Oracle: a pair-by-pair loop written from the bin definition in docs/classification.md.
    seg = _random_prepared(rng)
    s = D.CSHSettings(n_distance_bins=5, n_angle_bins=4, distance=distance, max_distance=0.2, oriented=oriented)
    np.testing.assert_allclose(D.csh(None, s, prepared=seg), _brute_csh(seg, s), atol=1e-12)


def _brute_ppf(seg: D.PreparedSegment, s: D.PPFSettings) -> np.ndarray:
    """Unoriented PPF histogram from its definition (oracle): sorted normal-to-line angles."""
    A, h = s.n_angle_bins, np.zeros(s.length)
    q = lambda x, top, n: min(int(x / top * n), n - 1)  # noqa: E731
    for i, j in itertools.combinations(range(len(seg.points)), 2):
        d = seg.points[j] - seg.points[i]
        ln = np.linalg.norm(d)
        ang = lambda u, v: math.acos(min(1.0, abs(float(np.dot(u, v))) / np.linalg.norm(u) / np.linalg.norm(v)))  # noqa: E731,E501
        a1, a2 = sorted([ang(seg.normals[i], d), ang(seg.normals[j], d)])
        a3 = ang(seg.normals[i], seg.normals[j])
        key = ((q(ln / seg.extent, 1, s.n_distance_bins) * A + q(a1, math.pi / 2, A)) * A
               + q(a2, math.pi / 2, A)) * A + q(a3, math.pi / 2, A)
        h[key] += 1
    return h / h.sum()


def test_ppf_matches_brute_force_bins(rng):
    # Oracle: the 4-D point pair feature of Drost et al. computed pair by pair with acos.
    seg = _random_prepared(rng, 30)
    s = D.PPFSettings(n_distance_bins=4, n_angle_bins=3)
    got = D.ppf_histogram(None, s, prepared=seg)
    want = _brute_ppf(seg, s)
    # acos and atan2 may place a value lying on a bin edge differently: allow one pair of 435.
    assert _l1(got, want) <= 2 / 435 + 1e-12


def test_plane_is_all_flat_flat_and_parallel(rng):
    # Oracle: on a flat noiseless square every point is flat and every pair of normals is parallel.
    pts = np.column_stack([rng.random((600, 2)) * 0.3, np.zeros(600)])
    h = D.csh(pts, D.CSHSettings(n_points=300, n_distance_bins=4, n_angle_bins=3))
    layout = h.reshape(3, 4, 3)
    assert layout[0, :, 0].sum() == pytest.approx(1.0)


def test_sphere_is_non_flat_with_spread_angles(rng):
    # Oracle: a 3 cm sphere bends ~2 mm within 30 anchors, so no anchor is flat at 0.5 mm tolerance, and its
    # normals take every direction, so every angle bin is used.
    pts = shapes.sphere(rng, radius=0.03, n=2000, noise=0.0)
    h = D.csh(pts, D.CSHSettings(n_points=300, flat_tolerance=0.0005, n_distance_bins=4, n_angle_bins=3))
    layout = h.reshape(3, 4, 3)
    assert layout[2].sum() == pytest.approx(1.0)
    assert (layout[2].sum(axis=0) > 0.1).all()


# ------------------------------------------------------------------------------------------- invariance
@settings(max_examples=8, deadline=None)
@given(st.integers(0, 2**32 - 1), st.sampled_from(["csh", "ppf", "esf"]))
def test_rigid_motion_invariance(seed, descriptor):
    # Oracle: distances, angles between normals and neighbourhood planarity do not change under a rigid motion,
    # and the anchor draw depends only on distances, so the descriptor must be the same (up to bin-edge ties).
    rng = np.random.default_rng(seed)
    pts = np.concatenate([shapes.box(rng, (0.2, 0.1, 0.1), 700), shapes.cylinder(rng, n=700) + (0.3, 0, 0)])
    R = Rotation.random(random_state=rng).as_matrix()
    moved = pts @ R.T + rng.uniform(-3, 3, 3)
    params = {"n_points": 300, "n_triplets": 1500} if descriptor == "esf" else FAST
    a = D.describe(pts, descriptor, params)
    b = D.describe(moved, descriptor, params)
    assert _l1(a, b) < 2e-3 * (4 if descriptor == "esf" else 1)


def test_oriented_descriptor_moves_with_frame(rng):
    # Oracle: Frame.transformed moves the sensor origin with the points, so oriented normals (toward the sensor)
    # turn with the cloud and the oriented CSH is unchanged.
    pts = shapes.cylinder(rng, n=1200) + (0, 0, 1.0)
    frame = Frame.from_xyz(pts)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [30, -50, 70], degrees=True).as_matrix()
    T[:3, 3] = (1.0, -2.0, 0.5)
    params = {**FAST, "oriented": True}
    a = D.describe(frame, "csh", params)
    b = D.describe(frame.transformed(T), "csh", params)
    assert _l1(a, b) < 2e-3


# ---------------------------------------------------------------------------------------------- density
def test_density_robustness(rng):
    # Oracle: the same box sampled evenly and with one half 8x denser is still far closer to itself than to a
    # cylinder of similar size; without the density-compensated draw the uneven sample drifts further.
    size = (0.2, 0.15, 0.1)
    even = shapes.box(rng, size, 3000)
    dense = shapes.box(rng, size, 12000)
    uneven = np.concatenate([dense[dense[:, 0] < 0], even[even[:, 0] >= 0]])
    cyl = shapes.cylinder(rng, 0.06, 0.2, 3000)
    s = D.CSHSettings(n_points=500)
    h_even, h_uneven, h_cyl = D.csh(even, s), D.csh(uneven, s), D.csh(cyl, s)
    assert _l1(h_even, h_uneven) < 0.3 * _l1(h_even, h_cyl)
    # Counts are normalized: histograms of 3000 and ~7500 points both sum to 1.
    assert h_even.sum() == pytest.approx(1.0) and h_uneven.sum() == pytest.approx(1.0)


def test_anchor_draw_evens_out_density(rng):
    # Oracle: with probability ∝ 1 / density, the share of anchors on a region follows its area, not its point
    # count. Left and right halves have equal area but 9:1 point counts.
    left = np.column_stack([rng.uniform(-1, 0, 9000), rng.uniform(0, 1, 9000), np.zeros(9000)])
    right = np.column_stack([rng.uniform(0, 1, 1000), rng.uniform(0, 1, 1000), np.zeros(1000)])
    pts = np.concatenate([left, right])
    idx = D.draw_anchors(pts, 500, seed=3)
    assert len(np.unique(idx)) == 500
    share_left = float((pts[idx, 0] < 0).mean())
    assert 0.4 < share_left < 0.65  # a uniform draw would give 0.9; kNN densities are noisy


def test_anchor_draw_is_seeded_and_rotation_free(rng):
    # Oracle: the draw uses only neighbour distances and the seed.
    pts = rng.random((5000, 3))
    R = Rotation.random(random_state=rng).as_matrix()
    a = D.draw_anchors(pts, 300, seed=5)
    np.testing.assert_array_equal(a, D.draw_anchors(pts @ R.T + 7, 300, seed=5))
    assert not np.array_equal(a, D.draw_anchors(pts, 300, seed=6))
    np.testing.assert_array_equal(D.draw_anchors(pts[:200], 300), np.arange(200))


# ---------------------------------------------------------------------------------------- small pieces
@settings(max_examples=25, deadline=None)
@given(st.integers(2, 2500), st.integers(0, 2**32 - 1), st.booleans())
def test_segment_extent_is_the_diameter(n, seed, planar):
    # Oracle: scipy's pdist over all pairs.
    pts = np.random.default_rng(seed).normal(size=(n, 3))
    if planar:
        pts[:, 2] = 0.0
    assert D.segment_extent(pts) == pytest.approx(pdist(pts).max(), rel=1e-12)


def test_sample_pairs_all_or_drawn():
    # Oracle: combinatorics: m (m - 1) / 2 distinct unordered pairs; drawn pairs never pair a point with itself.
    i, j = D.sample_pairs(30, 1000)
    assert len(i) == 435 and len(set(zip(i.tolist(), j.tolist()))) == 435 and (i < j).all()
    i, j = D.sample_pairs(1000, 5000, seed=1)
    assert len(i) == 5000 and (i != j).all() and i.max() < 1000 and j.max() < 1000


def test_esf_on_a_plane_sees_only_on_surface_lines(rng):
    # Oracle: every segment between two points of a filled convex square lies in the square, so every side is
    # "on" (D2 mass only in the first histogram, every ratio 1 in the last ratio bin, D3 all "on").
    pts = np.column_stack([rng.random((4000, 2)) * 0.3, np.zeros(4000)])
    s = D.ESFSettings(n_points=800, n_bins=8, n_triplets=1000)
    h = D.esf(pts, s).reshape(10, 8)
    assert h[0].sum() == pytest.approx(1.0)
    assert h[3, -1] == pytest.approx(1.0)
    assert h[7].sum() == pytest.approx(1.0)
    # Corner angles of a triangle sum to 180 degrees: the mean angle is 60 degrees, bin 2.67 of 8 on [0, 180].
    centres = (np.arange(8) + 0.5) * 180 / 8
    assert (h[4] * centres).sum() / h[4].sum() == pytest.approx(60, abs=6)


def test_esf_sees_gaps(rng):
    # Oracle: two parallel squares 0.3 m apart: sides joining them leave the surface, so "off" or "mixed" sides
    # must make up about half of all sides (a random side joins the two sheets with probability 1/2).
    a = np.column_stack([rng.random((2000, 2)) * 0.2, np.zeros(2000)])
    pts = np.concatenate([a, a + (0, 0, 0.3)])
    h = D.esf(pts, D.ESFSettings(n_points=600, n_bins=8, n_triplets=2000)).reshape(10, 8)
    assert 0.35 < h[1:3].sum() < 0.65


def test_describe_concatenates_and_lengths():
    rng = np.random.default_rng(0)
    pts = shapes.box(rng, n=800)
    both = D.describe(pts, "csh+esf", {"n_points": 200, "n_bins": 4, "n_triplets": 300})
    assert both.shape == (D.descriptor_length("csh+esf", {"n_bins": 4}),) == (144 + 40,)
    assert both[:144].sum() == pytest.approx(1.0)
    np.testing.assert_array_equal(both[:144], D.describe(pts, "csh", {"n_points": 200}))
    many = D.describe_many([pts, pts[:400]], "ppf", FAST)
    assert many.shape == (2, 625)


def test_nan_rows_are_dropped(rng):
    # Oracle: a descriptor of the finite rows alone.
    pts = shapes.box(rng, n=600)
    with_nan = np.concatenate([pts, np.full((50, 3), np.nan)])
    np.testing.assert_array_equal(D.describe(with_nan, "csh", FAST), D.describe(pts, "csh", FAST))


# --------------------------------------------------------------------------------------------- errors
@pytest.mark.parametrize("cloud,match", [
    (np.zeros((5, 3)), "finite points"),
    (np.zeros((50, 3)), "one location"),
    (np.zeros((50, 2)), r"shape \(N, 3\)"),
    (np.full((40, 3), np.nan), "0 finite points"),
    ("text", "array of numbers|shape"),
])
def test_bad_clouds(cloud, match):
    with pytest.raises(InputError, match=match):
        D.describe(cloud, "csh")


@pytest.mark.parametrize("descriptor,params,match", [
    ("fpfh", None, "unknown descriptor"),
    ("csh+csh", None, "twice"),
    ("csh", {"n_bins": 4}, "unknown setting"),
    ("csh", {"n_angle_bins": 0}, "n_angle_bins"),
    ("csh", {"n_angle_bins": 2.5}, "n_angle_bins"),
    ("csh", {"distance": "relative"}, "distance"),
    ("csh", {"flat_tolerance": -1}, "flat_tolerance"),
    ("esf", {"occupancy_factor": float("nan")}, "occupancy_factor"),
    ("ppf", {"oriented": "yes"}, "oriented"),
])
def test_bad_settings(descriptor, params, match):
    with pytest.raises(ConfigError, match=match):
        D.make_settings(descriptor, params)


def test_parse_params():
    got = D.parse_params("csh+esf", {"n_angle_bins": "8", "oriented": "true", "distance": "absolute",
                                     "flat_tolerance": "0.003", "n_bins": "16"})
    assert got == {"n_angle_bins": 8, "oriented": True, "distance": "absolute", "flat_tolerance": 0.003,
                   "n_bins": 16}
    with pytest.raises(ConfigError, match="n_angle_bins"):
        D.parse_params("csh", {"n_angle_bins": "eight"})
    with pytest.raises(ConfigError, match="unknown setting"):
        D.parse_params("csh", {"colour": "red"})
