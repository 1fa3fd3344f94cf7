"""Euclidean clustering and DBSCAN.

Oracles: brute-force pairwise distances with scipy's graph connected components (Euclidean), scikit-learn's
DBSCAN (core points, noise, clusters of core points), and the defining property of a border point.
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse.csgraph import connected_components
from scipy.spatial.distance import cdist
from sklearn.cluster import DBSCAN

from _organized_scene import same_partition
from mks.errors import InputError
from mks.geometry.clustering import EuclideanClustering, euclidean_clusters, pair_components


def _blobs(rng, n=300, k=4, spread=0.05):
    centres = rng.uniform(-1, 1, (k, 3))
    pts = np.concatenate([rng.normal(c, spread, (n, 3)) for c in centres] + [rng.uniform(-1.5, 1.5, (n // 3, 3))])
    return pts


@settings(max_examples=25)
@given(st.integers(0, 2**32 - 1), st.floats(0.02, 0.3))
def test_euclidean_matches_brute_force(seed, tol):
    rng = np.random.default_rng(seed)
    pts = _blobs(rng, n=60)
    labels = euclidean_clusters(pts, tolerance=tol)
    _, ref = connected_components(cdist(pts, pts) <= tol, directed=False)
    assert same_partition(labels, ref)
    sizes = np.bincount(labels)
    assert (np.diff(sizes) <= 0).all()  # numbered by decreasing size


def test_size_limits_drop_clusters():
    rng = np.random.default_rng(1)
    a = rng.normal(0, 0.01, (50, 3))
    b = rng.normal(1, 0.01, (20, 3))
    c = rng.normal(-1, 0.01, (5, 3))
    labels = euclidean_clusters(np.concatenate([a, b, c]), tolerance=0.05, min_size=10, max_size=30)
    assert (labels[:50] == -1).all() and (labels[50:70] == 0).all() and (labels[70:] == -1).all()


@pytest.mark.parametrize("eps,min_samples", [(0.05, 5), (0.08, 10), (0.03, 3), (0.2, 1)])
def test_dbscan_matches_sklearn(eps, min_samples):
    pts = _blobs(np.random.default_rng(7))
    mine = EuclideanClustering(tolerance=eps, dbscan=True, min_samples=min_samples).fit(pts)
    ref = DBSCAN(eps=eps, min_samples=min_samples).fit(pts)
    core = np.zeros(len(pts), bool)
    core[ref.core_sample_indices_] = True
    assert np.array_equal(mine.core_, core)
    assert np.array_equal(mine.labels_ < 0, ref.labels_ < 0)  # noise
    assert same_partition(np.where(core, mine.labels_, -1), np.where(core, ref.labels_, -1))
    # A border point joins the cluster of its nearest core point within eps.
    d = cdist(pts, pts[core])
    border = ~core & (mine.labels_ >= 0)
    nearest = np.flatnonzero(core)[d[border].argmin(1)]
    assert np.array_equal(mine.labels_[border], mine.labels_[nearest])
    assert (d[border].min(1) <= eps).all()


def test_condition_cuts_pairs():
    # Two touching rows of points; the condition forbids links between x < 0 and x >= 0.
    x = np.linspace(-1, 1, 41)
    pts = np.column_stack([x, np.zeros_like(x), np.zeros_like(x)])
    side = pts[:, 0] >= 0
    clus = EuclideanClustering(tolerance=0.06, condition=lambda i, j: side[i] == side[j])
    labels = clus.fit_predict(pts)
    assert len(np.unique(labels)) == 2 and len(np.unique(labels[side])) == 1


def test_pair_components_and_empty():
    assert pair_components(4, np.array([[0, 2], [3, 1]])).tolist() == [0, 1, 0, 1]
    assert pair_components(3, np.zeros((0, 2), int)).tolist() == [0, 1, 2]
    assert euclidean_clusters(np.zeros((0, 3))).size == 0


def test_bad_input():
    with pytest.raises(InputError, match="NaN"):
        euclidean_clusters(np.array([[0, 0, np.nan], [1, 1, 1.0]]))
    with pytest.raises(InputError, match="shape"):
        euclidean_clusters(np.zeros((5, 2)))
    with pytest.raises(InputError, match="tolerance"):
        EuclideanClustering(tolerance=0)
    with pytest.raises(InputError, match="min_size"):
        EuclideanClustering(min_size=5, max_size=2)
