"""FPFH and keypoints against brute-force implementations written here from the definitions."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, strategies as st
from scipy.spatial.transform import Rotation

from mks.errors import ConfigError, InputError
from mks.models.local import fpfh, iss_keypoints, pair_angles, spfh, uniform_keypoints


def _brute_pair(ps, ns, pt, nt):
    """Rusu et al. 2009, one pair at a time, in plain Python."""
    d = pt - ps
    dist = math.sqrt(float(d @ d))
    d = d / dist
    # The source is the point whose normal is closer to the joining line.
    if math.acos(min(1.0, abs(float(ns @ d)))) > math.acos(min(1.0, abs(float(nt @ d)))):
        ps, pt, ns, nt = pt, ps, nt, ns
        d = -d
    u = ns
    v = np.cross(u, d)
    v = v / np.linalg.norm(v)
    w = np.cross(u, v)
    return float(v @ nt), float(u @ d), math.atan2(float(w @ nt), float(u @ nt))


def _bin(x, lo, hi, bins):
    return min(bins - 1, max(0, int(math.floor((x - lo) / (hi - lo) * bins))))


def _brute_fpfh(p, n, radius, bins):
    N = len(p)
    spf = np.zeros((N, 3 * bins))
    nbrs = []
    for a in range(N):
        nb = [b for b in range(N) if b != a and np.linalg.norm(p[a] - p[b]) <= radius]
        nbrs.append(nb)
        for b in nb:
            al, ph, th = _brute_pair(p[a], n[a], p[b], n[b])
            spf[a, _bin(al, -1, 1, bins)] += 1
            spf[a, bins + _bin(ph, -1, 1, bins)] += 1
            spf[a, 2 * bins + _bin(th, -math.pi, math.pi, bins)] += 1
        if nb:
            spf[a] /= len(nb)
    out = np.zeros_like(spf)
    for a in range(N):
        out[a] = spf[a]
        for b in nbrs[a]:
            out[a] += spf[b] / np.linalg.norm(p[a] - p[b]) / len(nbrs[a])
        for c in range(3):
            s = out[a, c * bins:(c + 1) * bins].sum()
            if s > 0:
                out[a, c * bins:(c + 1) * bins] *= 100.0 / s
    return out


def _random_surface(rng, n=60):
    # A wavy patch with analytic normals: z = 0.02 sin(20 x) cos(15 y).
    xy = rng.uniform(-0.05, 0.05, (n, 2))
    z = 0.02 * np.sin(20 * xy[:, 0]) * np.cos(15 * xy[:, 1])
    gx = 0.4 * np.cos(20 * xy[:, 0]) * np.cos(15 * xy[:, 1])
    gy = -0.3 * np.sin(20 * xy[:, 0]) * np.sin(15 * xy[:, 1])
    nrm = np.column_stack([-gx, -gy, np.ones(n)])
    return np.column_stack([xy, z]), nrm / np.linalg.norm(nrm, axis=1, keepdims=True)


def test_pair_angles_match_brute_force_and_are_symmetric():
    rng = np.random.default_rng(0)
    p, n = _random_surface(rng, 40)
    i, j = np.triu_indices(40, 1)
    a = pair_angles(p[i], n[i], p[j], n[j])
    b = pair_angles(p[j], n[j], p[i], n[i])
    brute = np.array([_brute_pair(p[x], n[x], p[y], n[y]) for x, y in zip(i, j)])
    for k in range(3):
        np.testing.assert_allclose(a[k], brute[:, k], atol=1e-9)
        np.testing.assert_allclose(b[k], brute[:, k], atol=1e-9)


def test_fpfh_matches_brute_force():
    rng = np.random.default_rng(1)
    p, n = _random_surface(rng, 80)
    got = fpfh(p, n, radius=0.03, bins=5)
    np.testing.assert_allclose(got, _brute_fpfh(p, n, 0.03, 5), atol=1e-9)
    sub = np.array([3, 17, 40])
    np.testing.assert_allclose(fpfh(p, n, radius=0.03, bins=5, queries=sub), got[sub], atol=1e-12)


def test_spfh_rows_sum_to_one_per_angle():
    rng = np.random.default_rng(2)
    p, n = _random_surface(rng, 50)
    s = spfh(p, n, radius=0.04, bins=11)
    has = s[:, :11].sum(axis=1) > 0
    for c in range(3):
        np.testing.assert_allclose(s[has, c * 11:(c + 1) * 11].sum(axis=1), 1.0)


@given(st.integers(0, 2 ** 31 - 1))
def test_fpfh_is_invariant_to_rigid_motion(seed):
    rng = np.random.default_rng(seed)
    p, n = _random_surface(rng, 50)
    R = Rotation.random(random_state=rng).as_matrix()
    t = rng.uniform(-1, 1, 3)
    a = fpfh(p, n, radius=0.035, bins=11)
    b = fpfh(p @ R.T + t, n @ R.T, radius=0.035, bins=11)
    # A value on a bin edge may fall either way after rounding: compare bin mass, allowing rare edge moves.
    assert np.abs(a - b).max() < 1e-6 or np.mean(np.abs(a - b) > 1e-6) < 0.02


def test_fpfh_against_open3d():
    """Open3D's FPFH (after PCL) from this module's SPFH: the same pair angles up to Open3D's conventions."""
    o3d = pytest.importorskip("open3d")
    from scipy.spatial import cKDTree

    rng = np.random.default_rng(3)
    p, n = _random_surface(rng, 300)
    r = 0.02
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(p))
    pc.normals = o3d.utility.Vector3dVector(n)
    ref = np.asarray(o3d.pipelines.registration.compute_fpfh_feature(
        pc, o3d.geometry.KDTreeSearchParamRadius(r)).data).T
    s = 100.0 * spfh(p, n, radius=r, bins=11)
    # Open3D orders the angles theta, alpha, phi and takes v = d x n_s (this module n_s x d), which negates
    # alpha and theta and so reverses their bins.
    s = np.hstack([s[:, 22:33][:, ::-1], s[:, 0:11][:, ::-1], s[:, 11:22]])
    tree = cKDTree(p)
    expect = np.zeros_like(s)
    for a in range(len(p)):
        nb = [b for b in tree.query_ball_point(p[a], r) if b != a]
        if not nb:
            continue
        # Open3D: neighbours weighted by 1 / squared distance, each angle scaled to 100, plus the point's own.
        acc = sum(s[b] / np.sum((p[a] - p[b]) ** 2) for b in nb)
        for c in range(3):
            part = acc[c * 11:(c + 1) * 11]
            acc[c * 11:(c + 1) * 11] = 100.0 * part / part.sum()
        expect[a] = acc + s[a]
    np.testing.assert_allclose(ref, expect, atol=1e-6)


def test_fpfh_bad_input():
    with pytest.raises(InputError):
        fpfh(np.zeros((4, 3)), np.zeros((3, 3)), radius=0.1)
    with pytest.raises(InputError):
        fpfh(np.full((4, 3), np.nan), np.zeros((4, 3)), radius=0.1)
    with pytest.raises(ConfigError):
        fpfh(np.zeros((4, 3)), np.zeros((4, 3)), radius=-1)
    with pytest.raises(InputError):
        fpfh(np.zeros((4, 3)), np.zeros((4, 3)), radius=1, queries=np.array([7]))


def test_uniform_keypoints_one_real_point_per_voxel():
    rng = np.random.default_rng(4)
    p = rng.uniform(0, 1, (2000, 3))
    kp = uniform_keypoints(p, 0.25)
    cells = np.floor((p - p.min(axis=0)) / 0.25).astype(int)
    assert len(kp) == len(np.unique(cells, axis=0))
    assert len(np.unique(cells[kp], axis=0)) == len(kp)
    # Each keypoint is its voxel's point nearest the voxel centroid (brute force).
    for k in kp[:20]:
        same = np.flatnonzero((cells == cells[k]).all(axis=1))
        c = p[same].mean(axis=0)
        assert same[np.argmin(np.linalg.norm(p[same] - c, axis=1))] == k


def test_iss_keypoints_brute_force_and_edges():
    rng = np.random.default_rng(5)
    faces = []
    for axis in range(3):
        for side in (0.0, 1.0):
            f = rng.uniform(0, 1, (350, 3))
            f[:, axis] = side
            faces.append(f)
    p = np.vstack(faces)
    kp = iss_keypoints(p, salient_radius=0.15, nms_radius=0.3, gamma_21=0.9, gamma_32=0.9)
    assert len(kp) > 0
    # On a cube's surface the three-dimensional neighbourhoods are those at its edges and corners.
    off_edge = np.sort(np.abs(p[kp] - np.round(p[kp])), axis=1)[:, 1]
    assert np.all(off_edge < 0.2)
    # Brute force of the candidate test and suppression.
    lam = []
    for a in range(len(p)):
        nb = p[np.linalg.norm(p - p[a], axis=1) <= 0.15]
        ev = np.sort(np.linalg.eigvalsh(np.cov(nb.T, bias=True)))[::-1] if len(nb) >= 3 else np.zeros(3)
        ok = len(nb) >= 5 and ev[1] < 0.9 * ev[0] and ev[2] < 0.9 * ev[1] and ev[2] > 1e-9 * ev.sum()
        lam.append(ev[2] if ok else -np.inf)
    lam = np.array(lam)
    expect = [a for a in range(len(p)) if np.isfinite(lam[a])
              and lam[a] >= lam[np.linalg.norm(p - p[a], axis=1) <= 0.3].max() - 1e-15]
    assert set(kp.tolist()) == set(expect)
