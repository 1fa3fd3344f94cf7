"""Regression tests of the degenerate-geometry findings of the fuzz audit: coincident points, one-cell grids,
huge or non-finite extents and far outliers finish with a result (equal to the definition) or one clean error,
within bounded memory.

Oracles: the same algorithm on the same points without the coincident-point reduction (which is exactly the
definition, feasible on small inputs), brute-force neighbourhoods, peak memory from tracemalloc, and an
address-space cap in a subprocess for the cases that used to take gigabytes.
"""
from __future__ import annotations

import tracemalloc
import warnings

import numpy as np
import pytest
import scipy.spatial.distance as ssd

import _hostile as H
import mks.geometry.clustering as clustering
import mks.io
from mks.errors import InputError
from mks.frame import Frame
from mks.geometry.clustering import EuclideanClustering, coincident_groups
from mks.geometry.ground import GroundFilter
from mks.geometry.normals import neighbourhood_covariances


def _peak_mb(fn):
    tracemalloc.start()
    try:
        out = fn()
    finally:
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
    return out, peak / 2**20


def _without_reduction(monkeypatch, fn):
    with monkeypatch.context() as m:
        m.setattr(clustering, "coincident_groups", lambda p: None)
        return fn()


def _repeated(rng, n_loc=40, n=160, step=0.01):
    base = rng.integers(0, 6, (n_loc, 3)) * step
    return base[rng.integers(0, n_loc, n)].astype(np.float64)


# ------------------------------------------------------------------------------------ coincident points
@pytest.mark.parametrize("dbscan", [False, True])
def test_clustering_with_coincident_points_equals_the_definition(monkeypatch, dbscan):
    rng = np.random.default_rng(5)
    for _ in range(25):
        pts = _repeated(rng)
        kw = dict(tolerance=0.015, dbscan=dbscan, min_samples=int(rng.integers(2, 9)))
        a = EuclideanClustering(**kw).fit(pts)
        b = _without_reduction(monkeypatch, lambda: EuclideanClustering(**kw).fit(pts))
        np.testing.assert_array_equal(a.labels_, b.labels_)
        np.testing.assert_array_equal(a.core_, b.core_)


def test_euclidean_clustering_of_20000_identical_points():
    pts = np.zeros((20000, 3))
    labels, peak = _peak_mb(lambda: EuclideanClustering(tolerance=0.02).fit_predict(pts))
    assert (labels == 0).all() and peak < 100
    pts = np.r_[np.zeros((20000, 3)), np.ones((10, 3))]
    labels = EuclideanClustering(tolerance=0.02, dbscan=True, min_samples=11).fit_predict(pts)
    assert (labels[:20000] == 0).all() and (labels[20000:] == -1).all()


def test_radius_normals_with_coincident_points_equal_brute_force():
    rng = np.random.default_rng(2)
    pts = _repeated(rng, step=0.02) + rng.normal(0, 1e-3, 3)
    r = 0.025
    got = neighbourhood_covariances(pts, radius=r)
    D = ssd.cdist(pts, pts)
    for i in range(0, len(pts), 7):
        nb = pts[D[i] <= r]
        if len(nb) < 3:
            assert np.isnan(got[i]).all()
            continue
        C = np.cov(nb.T, bias=True)
        np.testing.assert_allclose(got[i], C[[0, 0, 0, 1, 1, 2], [0, 1, 2, 1, 2, 2]], atol=1e-12)


def test_radius_normals_of_20000_identical_points():
    from mks.geometry.normals import estimate_normals

    frame = Frame.from_xyz(np.zeros((20000, 3), np.float32))
    out, peak = _peak_mb(lambda: estimate_normals(frame, radius=0.05))
    assert out.n == 20000 and peak < 200


def test_coincident_groups_contract():
    assert coincident_groups(np.random.default_rng(0).normal(size=(50, 3))) is None
    pts = np.array([[1.0, 2, 3], [0, 0, 0], [1, 2, 3], [-0.0, 0, 0]])
    loc, first, inv = coincident_groups(pts)
    np.testing.assert_array_equal(first, [0, 1])
    np.testing.assert_array_equal(inv, [0, 1, 0, 1])
    np.testing.assert_array_equal(loc[inv], pts + 0.0)


@pytest.mark.slow
def test_100000_identical_points_in_bounded_memory(tmp_path):
    # segment (euclidean) and normals (radius) on 100,000 identical points under a 1.6 GB address-space cap.
    p = tmp_path / "same.npz"
    mks.io.write(Frame.from_xyz(np.zeros((100_000, 3), np.float32)), p)
    code = ("import sys, numpy as np, mks.io\n"
            "from mks.geometry.clustering import EuclideanClustering\n"
            "from mks.geometry.normals import estimate_normals\n"
            f"f = mks.io.read({str(p)!r})\n"
            "assert (EuclideanClustering(tolerance=0.02).fit_predict(f.xyz) == 0).all()\n"
            "assert estimate_normals(f, radius=0.05).n == 100000\n"
            "print('ok')\n")
    proc = H.run_capped(["-c", code], timeout=120)
    assert proc.returncode == 0 and "ok" in proc.stdout, proc.stderr[-2000:]


@pytest.mark.slow
def test_spg_of_identical_points_is_bounded(tmp_path):
    # The SPG contract on coincident rows: the graph equals the definition (all ties inclusive), or, when it
    # would not fit, one line and exit 2 -- within the memory cap, never a hang.
    small = tmp_path / "s.npz"
    mks.io.write(Frame.from_xyz(np.zeros((300, 3), np.float32)), small)
    proc = H.run_cli(["spg", str(small), "-m", "8", "--json"])
    assert proc.returncode == 0, proc.stderr[-2000:]
    import json

    nbrs = json.loads(proc.stdout)["neighbors"]
    assert all(sorted(nb) == [j for j in range(300) if j != i] for i, nb in enumerate(nbrs))
    big = tmp_path / "b.npz"
    mks.io.write(Frame.from_xyz(np.zeros((100_000, 3), np.float32)), big)
    proc = H.run_cli(["spg", str(big), "-m", "8"], timeout=60)
    if proc.returncode != 0:
        H.one_line_error(proc)


# ----------------------------------------------------------------------------------------------- ground
def test_ground_one_cell_grid():
    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 0.3, (40, 3))
    g = GroundFilter(cell=1.0).fit(pts)
    assert g.dem_.shape == (1, 1) and g.ground_.shape == (40,)
    line = np.c_[rng.uniform(0, 20, 40), rng.uniform(0, 0.3, 40), np.zeros(40)]
    assert GroundFilter(cell=1.0).fit(line).ground_.all()


def test_ground_huge_extent_refused_before_allocation():
    # Coordinates of 1e30 (int64 overflow of the cell index before): isolated points leave the grid, with a
    # warning; a genuinely wide cloud is refused before the grid is allocated.
    pts = np.array([[0.0, 0, 0], [1e30, 1e30, 0], [2e30, 3e29, 0], [5e29, 5e29, 0], [1, 1, 0], [0, 1, 0]])
    with pytest.warns(UserWarning, match="from the bulk"):
        g, peak = _peak_mb(lambda: GroundFilter().fit(pts))
    assert peak < 20 and g.dem_.size <= 4 and not g.ground_[1:4].any()
    pts = np.array([[0.0, 0, 0], [1e4, 1e4, 0], [2e4, 0, 0], [5e3, 1.5e4, 0]] * 5)
    with pytest.raises(InputError, match="larger cell"):
        GroundFilter(cell=0.05).fit(pts)
    with pytest.raises(InputError):
        GroundFilter().fit(np.array([[0.0, 0, 0], [np.inf, 0, 0], [1, 1, 0]]))
    wide = np.c_[np.linspace(0, 1e5, 20000), np.linspace(0, 1e5, 20000) % 7, np.zeros(20000)]
    with pytest.raises(InputError, match="larger cell"):
        GroundFilter(cell=0.01, max_window=5.0).fit(wide)
    with pytest.raises(InputError, match="opening steps"):  # once a hang: 1800² disk filters
        GroundFilter(cell=0.01).fit(pts)


def test_ground_cell_far_below_the_point_spacing():
    rng = np.random.default_rng(4)
    pts = np.c_[rng.uniform(0, 40, (3000, 2)), rng.normal(0, 0.05, 3000)]
    _, peak = _peak_mb(lambda: pytest.raises(InputError, GroundFilter(cell=0.05).fit, pts))
    assert peak < 300


def test_ground_far_outlier_does_not_size_the_grid():
    rng = np.random.default_rng(1)
    pts = np.c_[rng.uniform(0, 60, (5000, 2)), rng.normal(0, 0.05, 5000)]
    pts = np.r_[pts, [[10_000.0, 10_000.0, 0.0]]]
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        g, peak = _peak_mb(lambda: GroundFilter(cell=1.0).fit(pts))
    assert any("from the bulk of the cloud" in str(w.message) for w in caught)
    assert peak < 400 and not g.ground_[-1] and g.ground_[:-1].mean() > 0.95
    # The result on the bulk is the result without the outlier (oracle: the same filter on the clean cloud).
    clean = GroundFilter(cell=1.0).fit(pts[:-1])
    np.testing.assert_array_equal(g.ground_[:-1], clean.ground_)


def test_ground_cli_far_outlier_in_capped_subprocess(tmp_path):
    rng = np.random.default_rng(3)
    pts = np.c_[rng.uniform(0, 40, (3000, 2)), rng.normal(0, 0.05, 3000)]
    p = tmp_path / "far.npz"
    mks.io.write(Frame.from_xyz(np.r_[pts, [[10_000.0, 10_000.0, 0.0]]].astype(np.float32)), p)
    # Once 298 GiB; now the far point leaves the grid and the nearly empty 0.05 m grid is refused in one line.
    proc = H.run_cli(["ground", str(p), str(tmp_path / "o.npz"), "--cell", "0.05"], timeout=120)
    H.one_line_error(proc, "larger cell")
    proc = H.run_cli(["ground", str(p), str(tmp_path / "o.npz"), "--cell", "1"], timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
