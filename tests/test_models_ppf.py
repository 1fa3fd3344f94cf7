"""Point pair features: the feature's definition, the hash table, voting and detection on synthetic scenes.

Synthetic objects are meshes built here (a box with a cylinder and a sphere attached off-centre, so that no
symmetry hides the pose), sampled with their exact face normals; poses are known by construction.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation

from mks.errors import ConfigError, FormatError, InputError
from mks.frame import Frame
from mks.models.ppf import (MatchSettings, ModelSettings, PPFDetector, PPFModel, local_frames, planar_angles,
                            point_pair_features, quantize_features, voxel_subsample)
from mks.models.ppf.feature import pose_from_alignment, vector_angles
from mks.models.ppf.kernels import pair_feature
from mks.models.ppf.table import build_pair_table
from mks.models.ppf.cloud import convexity, orient_normals, view_direction
from mks.models.ppf.verify import suppress, view_coverage, visible_mask
from mks.transform import rotation_angle_deg, transform_points, transform_vectors

finite = st.floats(-10, 10, allow_nan=False, allow_infinity=False)
vec3 = arrays(np.float64, 3, elements=finite)


def _object_mesh(size=0.2):
    """An asymmetric solid: box + cylinder + sphere, ``size`` metres across (about)."""
    box = trimesh.creation.box(extents=(size, 0.6 * size, 0.4 * size))
    cyl = trimesh.creation.cylinder(radius=0.15 * size, height=0.5 * size)
    cyl.apply_translation((0.3 * size, 0.1 * size, 0.4 * size))
    ball = trimesh.creation.icosphere(subdivisions=2, radius=0.18 * size)
    ball.apply_translation((-0.35 * size, -0.2 * size, 0.25 * size))
    return trimesh.util.concatenate([box, cyl, ball])


def _sample(mesh, n, seed):
    pts, face = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(pts), np.asarray(mesh.face_normals[face])


def _pose(seed, trans=0.5):
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    T[:3, 3] = rng.uniform(-trans, trans, 3)
    return T


def _centroid_error(T, T_true, c):
    return float(np.linalg.norm((T[:3, :3] @ c + T[:3, 3]) - (T_true[:3, :3] @ c + T_true[:3, 3])))


@pytest.fixture(scope="module")
def mesh():
    return _object_mesh()


@pytest.fixture(scope="module")
def detector(mesh):
    return PPFDetector().fit(mesh)


# ------------------------------------------------------------------------------------------------- feature
def test_feature_definition_examples():
    """Oracle: hand-computed angles. The first case is PCL issue #4701's example (n1 = z, n2 = y, d = 40 x, all
    angles pi/2); the others pin down which vector each angle uses and that angles, not cosines, come back
    (PCL's computePPFPairFeature returns dot products, PCL issue #1171; PPFEstimation returns PFH's Darboux
    angles, PCL issue #1131)."""
    f = point_pair_features([10, 10, 10], [0, 0, 1], [50, 10, 10], [0, 1, 0])
    np.testing.assert_allclose(f, [40, np.pi / 2, np.pi / 2, np.pi / 2], atol=1e-12)
    # n1 along d, n2 against d, normals anti-parallel.
    f = point_pair_features([0, 0, 0], [1, 0, 0], [2, 0, 0], [-1, 0, 0])
    np.testing.assert_allclose(f, [2, 0, np.pi, np.pi], atol=1e-12)
    # 45 degrees between n1 and d, 135 between n2 and d, 90 between the normals.
    s = np.sqrt(0.5)
    f = point_pair_features([0, 0, 0], [s, s, 0], [0, 3, 0], [s, -s, 0])
    np.testing.assert_allclose(f, [3, np.pi / 4, 3 * np.pi / 4, np.pi / 2], atol=1e-12)
    # Angles need no unit vectors; nearly parallel vectors keep their precision (atan2, not arccos).
    assert vector_angles([1, 0, 0], [1, 1e-9, 0]) == pytest.approx(1e-9, rel=1e-6)


@given(p1=vec3, p2=vec3, n1=vec3, n2=vec3, seed=st.integers(0, 2**31))
@settings(max_examples=60, deadline=None)
def test_feature_properties(p1, p2, n1, n2, seed):
    """Oracles: arccos of the normalized dot product (where it is well conditioned); invariance under a rigid
    motion; swapping the points maps F to (|d|, pi - f3, pi - f2, f4); the numba kernel equals numpy."""
    d = p2 - p1
    if min(np.linalg.norm(n1), np.linalg.norm(n2), np.linalg.norm(d)) < 1e-3:
        return
    n1 = n1 / np.linalg.norm(n1)
    n2 = n2 / np.linalg.norm(n2)
    f = point_pair_features(p1, n1, p2, n2)
    assert np.all(f[1:] >= 0) and np.all(f[1:] <= np.pi)
    u = d / np.linalg.norm(d)
    ref = np.arccos(np.clip([n1 @ u, n2 @ u, n1 @ n2], -1, 1))
    np.testing.assert_allclose(f[1:], ref, atol=1e-6)
    assert f[0] == pytest.approx(np.linalg.norm(d))
    T = _pose(seed, trans=5.0)
    g = point_pair_features(transform_points(T, p1[None])[0], transform_vectors(T, n1[None])[0],
                            transform_points(T, p2[None])[0], transform_vectors(T, n2[None])[0])
    np.testing.assert_allclose(g, f, atol=1e-9)
    np.testing.assert_allclose(point_pair_features(p2, n2, p1, n1), [f[0], np.pi - f[2], np.pi - f[1], f[3]],
                               atol=1e-9)
    np.testing.assert_allclose(pair_feature(p1, n1, p2, n2), f, rtol=0, atol=1e-12)


def test_quantize_features():
    """Oracle: the key layout by hand; angle pi falls in the last bin; too long a pair gets -1."""
    step, bins, dbins = 0.1, 30, 21
    f = np.array([[0.25, 0.0, np.pi, np.pi / 2], [2.2, 0, 0, 0]])
    k = quantize_features(f, step, bins, dbins)
    assert k[0] == ((2 * bins + 0) * bins + 29) * bins + 15
    assert k[1] == -1


@given(n=arrays(np.float64, (20, 3), elements=st.floats(-1, 1)))
@settings(max_examples=40, deadline=None)
def test_local_frames_are_rotations_to_x(n):
    """Oracle: R n = e_x, R R^T = I, det R = +1 for every unit normal (including -z, the construction's edge)."""
    n = np.vstack([n, [[0, 0, -1], [0, 0, 1]]])
    keep = np.linalg.norm(n, axis=1) > 1e-3
    n = n[keep] / np.linalg.norm(n[keep], axis=1)[:, None]
    R = local_frames(n)
    np.testing.assert_allclose(np.einsum("nij,nj->ni", R, n), np.tile([1, 0, 0], (len(n), 1)), atol=1e-9)
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.tile(np.eye(3), (len(n), 1, 1)), atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)


@given(seed=st.integers(0, 2**31))
@settings(max_examples=30, deadline=None)
def test_alignment_recovers_the_pose(seed):
    """Oracle: a known rigid motion. A model pair and its moved copy have equal features, and
    alpha = phi_scene - phi_model rebuilds exactly the motion."""
    rng = np.random.default_rng(seed)
    m = rng.normal(size=(2, 3))
    nm = rng.normal(size=(2, 3))
    nm /= np.linalg.norm(nm, axis=1)[:, None]
    T = _pose(seed + 1)
    s = transform_points(T, m)
    ns = transform_vectors(T, nm)
    np.testing.assert_allclose(point_pair_features(s[0], ns[0], s[1], ns[1]),
                               point_pair_features(m[0], nm[0], m[1], nm[1]), atol=1e-9)
    Rm, Rs = local_frames(nm[:1])[0], local_frames(ns[:1])[0]
    alpha = planar_angles(Rs, s[1] - s[0]) - planar_angles(Rm, m[1] - m[0])
    np.testing.assert_allclose(pose_from_alignment(s[0], Rs, m[0], Rm, alpha), T, atol=1e-9)


# ------------------------------------------------------------------------------------------- sampling, table
def test_voxel_subsample(rng):
    """Oracles: brute-force voxel centroids (grouping by floor division); with normal clustering a voxel on an
    edge keeps one point per face."""
    p = rng.uniform(0, 1, size=(2000, 3))
    out, _ = voxel_subsample(p, None, 0.25)
    cells = np.floor((p - p.min(axis=0)) / 0.25).astype(int)
    _, inv = np.unique(cells, axis=0, return_inverse=True)
    ref = np.array([p[inv.ravel() == k].mean(axis=0) for k in range(inv.max() + 1)])
    np.testing.assert_allclose(np.sort(out, axis=0), np.sort(ref, axis=0), atol=1e-12)
    # Two faces of a cube edge in one voxel: normals +x and +y.
    a = np.column_stack([np.zeros(50), rng.uniform(0, 0.1, 50), rng.uniform(0, 0.1, 50)])
    b = np.column_stack([rng.uniform(0, 0.1, 50), np.zeros(50), rng.uniform(0, 0.1, 50)])
    pts = np.vstack([a, b])
    nrm = np.vstack([np.tile([1.0, 0, 0], (50, 1)), np.tile([0, 1.0, 0], (50, 1))])
    q, nq = voxel_subsample(pts, nrm, 1.0, normal_angle_deg=30)
    assert len(q) == 2
    np.testing.assert_allclose(nq[np.argsort(nq[:, 0])], [[0, 1.0, 0], [1.0, 0, 0]], atol=1e-12)
    q1, _ = voxel_subsample(pts, nrm, 1.0, normal_angle_deg=180)
    assert len(q1) == 1


def test_pair_table_matches_brute_force(rng):
    """Oracle: every ordered pair's key from the numpy feature and quantizer; the table holds exactly those
    (key, reference) entries, and its planar angles are those of planar_angles."""
    p = rng.uniform(-0.1, 0.1, size=(60, 3))
    n = rng.normal(size=(60, 3))
    n /= np.linalg.norm(n, axis=1)[:, None]
    step, dbins, bins, min_angle = 0.02, 21, 30, math.radians(20)
    table = build_pair_table(p, n, distance_step=step, distance_bins=dbins, angle_bins=bins,
                             min_normal_angle=min_angle)
    i, j = np.nonzero(~np.eye(60, dtype=bool))
    f = point_pair_features(p[i], n[i], p[j], n[j])
    key = quantize_features(f, step, bins, dbins)
    keep = (key >= 0) & (f[:, 3] >= min_angle)
    expected = sorted(zip(key[keep].tolist(), i[keep].tolist()))
    phi = planar_angles(local_frames(n)[i[keep]], p[j[keep]] - p[i[keep]])
    got = []
    for s, k in enumerate(table.keys):
        lo, hi = table.offsets[s], table.offsets[s + 1]
        got += [(int(k), int(r)) for r in table.reference[lo:hi]]
    assert sorted(got) == expected
    assert table.n_entries == keep.sum()
    np.testing.assert_allclose(np.sort(table.phi), np.sort(phi), atol=1e-6)
    ref, ph = table.lookup(int(table.keys[0]))
    assert len(ref) == table.offsets[1] and table.lookup(-5)[0].size == 0
    # A cap keeps at most that many pairs per key, all of them from the full table.
    capped = build_pair_table(p, n, distance_step=step, distance_bins=dbins, angle_bins=bins,
                              min_normal_angle=min_angle, max_bin_pairs=2)
    counts = np.diff(table.offsets)
    assert np.array_equal(capped.keys, table.keys)
    assert np.array_equal(np.diff(capped.offsets), np.minimum(counts, 2))
    full = {(int(k), int(r), float(f)) for k, r, f in zip(np.repeat(table.keys, counts), table.reference, table.phi)}
    kept = zip(np.repeat(capped.keys, np.diff(capped.offsets)), capped.reference, capped.phi)
    assert all((int(k), int(r), float(f)) in full for k, r, f in kept)


# ----------------------------------------------------------------------------------------------- detection
def test_detects_known_pose_with_exact_normals(detector, mesh):
    """Oracle: ground truth by construction. The scene is an independent sampling of the mesh, moved by a known
    pose, on a table plane, with exact normals (kept as they are)."""
    T = _pose(3, trans=0.1)
    p, n = _sample(mesh, 10000, seed=11)
    rng = np.random.default_rng(5)
    table = np.column_stack([rng.uniform(-0.3, 0.3, (8000, 2)), np.full(8000, -0.25)])
    scene = np.vstack([np.hstack([transform_points(T, p), transform_vectors(T, n)]),
                       np.hstack([table, np.tile([0, 0, 1.0], (8000, 1))])])
    res = detector.detect(scene, orient_normals=False)
    assert len(res.instances) >= 1
    best = res.instances[0]
    assert rotation_angle_deg(best.T_scene_model, T) < 2
    assert _centroid_error(best.T_scene_model, T, detector.model_.centroid) < 0.02 * detector.model_.diameter
    assert best.score > 0.9 and best.inlier_fraction > 0.9
    assert set(res.seconds) == {"train", "match", "refine"}
    counts = detector.vote_counts_
    assert counts["pairs"] > 0 and counts["retrieved"] >= counts["lookups"] > 0
    assert detector.detect(scene, orient_normals=False, min_score=1.0).instances == []


def _range_view(meshes, eye, half=0.6, n=220, seed=0, noise=0.001):
    """A simulated range scan: the first hits of an n x n grid of rays from ``eye`` towards the square of
    half-width ``half`` on z = 0 (embree ray casting through trimesh), with Gaussian range noise."""
    scene = trimesh.util.concatenate(meshes)
    g = np.linspace(-half, half, n)
    gx, gy = np.meshgrid(g, g)
    target = np.column_stack([gx.ravel() + eye[0], gy.ravel() + eye[1], np.zeros(gx.size)])
    d = target - eye
    d /= np.linalg.norm(d, axis=1)[:, None]
    hits, ray, _ = scene.ray.intersects_location(np.tile(eye, (len(d), 1)), d, multiple_hits=False)
    rng = np.random.default_rng(seed)
    return hits + d[ray] * rng.normal(scale=noise, size=(len(hits), 1))


def test_two_instances_and_limits(detector, mesh):
    """Oracle: ground truth by construction: two copies at known poses on a table, seen by a simulated range
    scan from a known sensor position (estimated normals, 1 mm noise); K=1 keeps the better one only."""
    poses = []
    for k, shift in enumerate(([-0.15, 0.0, 0.12], [0.2, 0.05, 0.12])):
        T = _pose(21 + k, 0.0)
        T[:3, 3] = shift
        poses.append(T)
    parts = [mesh.copy().apply_transform(T) for T in poses]
    parts.append(trimesh.creation.box(extents=(1.2, 1.2, 0.02)).apply_translation((0, 0, -0.06)))
    eye = np.array([0.1, -0.3, 1.0])
    T_sensor = np.eye(4)
    T_sensor[:3, 3] = eye
    scene = Frame.from_xyz(_range_view(parts, eye), T_frame_sensor=T_sensor)
    res = detector.detect(scene)
    assert len(res.instances) == 2
    c = detector.model_.centroid
    for T in poses:
        errs = [(rotation_angle_deg(d.T_scene_model, T), _centroid_error(d.T_scene_model, T, c))
                for d in res.instances]
        assert any(r < 5 and ce < 0.05 * detector.model_.diameter for r, ce in errs)
    assert res.instances[0].score >= res.instances[1].score >= 0.5
    assert len(detector.detect(scene, instances=1).instances) == 1


def test_save_load_round_trip(tmp_path, detector):
    """Oracle: the saved and reloaded model equals the original array by array and detects identically; the
    file is a plain NPZ (loads with allow_pickle=False)."""
    path = tmp_path / "m.npz"
    detector.model_.save(path)
    with np.load(path, allow_pickle=False) as z:
        assert "table_keys" in z.files
    m2 = PPFModel.load(path)
    m1 = detector.model_
    for name in ("points", "normals", "dense_points", "dense_normals"):
        np.testing.assert_array_equal(getattr(m1, name), getattr(m2, name))
    for name in ("keys", "offsets", "reference", "phi", "slots"):
        np.testing.assert_array_equal(getattr(m1.table, name), getattr(m2.table, name))
    assert m2.settings == m1.settings and m2.diameter == m1.diameter and m2.coverage == m1.coverage
    scaled = m2.scaled(1000.0)
    assert scaled.diameter == pytest.approx(1000 * m1.diameter)
    assert scaled.table.distance_step == pytest.approx(1000 * m1.table.distance_step)


def test_bad_model_files(tmp_path):
    """Oracle: each malformed file raises FormatError naming it."""
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"not a zip")
    with pytest.raises(FormatError, match="junk.npz"):
        PPFModel.load(junk)
    other = tmp_path / "other.npz"
    np.savez(other, a=np.zeros(3))
    with pytest.raises(FormatError, match="no valid header"):
        PPFModel.load(other)
    bad = tmp_path / "bad.npz"
    np.savez(bad, header=np.array('{"format": "mks-ppf-model", "version": 99}'))
    with pytest.raises(FormatError, match="version"):
        PPFModel.load(bad)


def test_bad_inputs(detector):
    """Oracle: the documented errors for unusable inputs and settings."""
    with pytest.raises(InputError, match="before fit"):
        PPFDetector().detect(np.zeros((10, 3)))
    with pytest.raises(InputError, match="shape"):
        detector.detect(np.zeros((10, 4)))
    with pytest.raises(InputError, match="finite"):
        detector.detect(np.full((10, 3), np.nan))
    with pytest.raises(InputError, match="at least 10"):
        PPFDetector().fit(np.zeros((5, 3)))
    with pytest.raises(InputError, match="diameter is 0"):
        PPFDetector().fit(np.zeros((50, 3)))
    with pytest.raises(ConfigError, match="alpha_bins"):
        MatchSettings(alpha_bins=100)
    with pytest.raises(ConfigError, match="sampling_step"):
        ModelSettings(sampling_step=0)
    with pytest.raises(ConfigError, match="min_score"):
        detector.detect(np.zeros((10, 3)), min_score=2)
    with pytest.raises(ConfigError, match="viewpoint"):
        detector.detect(np.zeros((10, 3)), viewpoint="sensor")


# --------------------------------------------------------------------------------------- verification
def test_visibility_of_two_spheres():
    """Oracle: geometry. Seen from far along +z, a sphere shows the cap facing the sensor at less than the
    maximum incidence (75 degrees); a second sphere right behind it is hidden, except for the rim that sticks
    out."""
    ball = trimesh.creation.icosphere(subdivisions=4, radius=0.1)
    p, n = np.asarray(ball.vertices), np.asarray(ball.vertex_normals)
    eye = np.array([0, 0, 10.0])
    vis = visible_mask(p, n, eye, step=0.01)
    cos_incidence = np.einsum("ij,ij->i", n, eye - p) / np.linalg.norm(eye - p, axis=1)
    np.testing.assert_array_equal(vis, cos_incidence > np.cos(np.radians(75)))
    behind = p + [0, 0, -0.5]
    both = visible_mask(np.vstack([p, behind]), np.vstack([n, n]), eye, step=0.01)
    assert both[: len(p)].sum() == vis.sum()
    assert both[len(p):].sum() < 0.05 * len(p)


def test_suppress():
    """Oracle: by hand: hypotheses sharing most scene inliers with a better one are dropped."""
    inl = [np.arange(0, 100), np.arange(10, 110), np.arange(200, 260), np.array([], dtype=int)]
    assert suppress(np.array([0.9, 0.95, 0.5, 0.99]), inl, 300, max_overlap=0.5) == [1, 2]


def test_view_coverage():
    """Oracle: geometry. From a viewpoint at distance D a sphere of radius R shows the cap where the incidence
    is below 75 degrees: polar angles with (D cos t - R) / |e - p| > cos 75, a fraction (1 - cos t_max) / 2 of its
    area (the views sit at 10 R + step); a model that is itself such a cap shows all of it."""
    ball = trimesh.creation.icosphere(subdivisions=4, radius=0.1)
    p, n = np.asarray(ball.vertices), np.asarray(ball.vertex_normals)
    R, D = 0.1, 10 * 0.1 + 0.01
    t = np.linspace(0, np.pi, 100001)
    seen = (D * np.cos(t) - R) / np.sqrt(D * D - 2 * D * R * np.cos(t) + R * R) > np.cos(np.radians(75))
    expected = (1 - np.cos(t[seen].max())) / 2
    assert view_coverage(p, n, 0.01, n_views=200) == pytest.approx(expected, abs=0.02)
    cap = n[:, 2] > np.cos(np.radians(60))
    assert view_coverage(p[cap], n[cap], 0.01, n_views=200) > 0.95


def test_orient_normals(rng):
    """Oracle: construction. A dome seen from +z, normals with random signs: without a viewpoint they turn
    towards +z (the side from which the dome is convex; the origin, inside the dome, loses), with a viewpoint
    below towards it. A bumpy plane 1 m below the origin gets one consistent side. Normals all over a sphere have
    no view direction."""
    xy = rng.uniform(-1, 1, size=(2000, 2))
    dome = np.column_stack([xy, 0.3 * (1 - (xy ** 2).sum(axis=1))])
    n = np.column_stack([0.6 * xy, np.ones(2000)])
    n /= np.linalg.norm(n, axis=1)[:, None]
    signs = rng.choice([-1.0, 1.0], size=(2000, 1))
    out, chosen, direction = orient_normals(dome, n * signs, None)
    np.testing.assert_allclose(out, n)
    assert chosen is None and direction[2] > 0.9
    assert convexity(dome, n) == pytest.approx(-convexity(dome, -n)) and convexity(dome, n) > 0.02
    out, chosen, direction = orient_normals(dome, n * signs, np.array([0.0, 0.0, -5.0]))
    np.testing.assert_allclose(out, -n)
    assert chosen is None and direction is None
    bumpy = np.column_stack([xy, 0.05 * np.sin(3 * xy[:, 0]) - 1.0])
    nb = np.column_stack([-0.15 * np.cos(3 * xy[:, 0]), np.zeros(2000), np.ones(2000)])
    nb /= np.linalg.norm(nb, axis=1)[:, None]
    out, _, _ = orient_normals(bumpy, nb * signs, None)
    assert np.allclose(out, nb) or np.allclose(out, -nb)
    ball = trimesh.creation.icosphere(subdivisions=3)
    assert view_direction(np.asarray(ball.vertices), np.asarray(ball.vertex_normals)) is None
