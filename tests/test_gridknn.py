"""The grid k-NN of 3-D clouds (SPG out-sets, normals) against brute force and the k-d tree paths.

Oracles: ``tests/_spatial_oracle.py`` (the SPG from its definition, O(N^2) distances with the same formula),
a full sort of all distances for k-NN, and the k-d tree code paths of the same functions (forced by raising
the grid's size threshold). Hypothesis draws clouds with duplicates, exact ties (small integer grids), flat
and clustered layouts, far outliers and tiny sizes.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, seed, strategies as st

from _spatial_oracle import brute_distances, brute_spg
from mks.geometry import normals as normals_mod
from mks.geometry.normals import estimate_normals_array, neighbourhood_covariances
from mks.spatial import _gridknn, graph
from mks.spatial.graph import location_graph, neighbor_lists, proximity_graph


def _adjacency(G):
    A = np.zeros(G.shape, dtype=bool)
    for i, nb in enumerate(neighbor_lists(G)):
        A[i, nb] = True
    return A


def _tree_only(fn, *args, **kw):
    """Call fn with the grid paths switched off (the k-d tree oracle)."""
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(graph, "GRID_MIN_POINTS", 10**12)
        mp.setattr(normals_mod, "GRID_MIN_POINTS", 10**12)
        return fn(*args, **kw)


def _grid_always(fn, *args, **kw):
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(graph, "GRID_MIN_POINTS", 0)
        mp.setattr(normals_mod, "GRID_MIN_POINTS", 0)
        return fn(*args, **kw)


def _same_csr(A, B):
    return (A.shape == B.shape and np.array_equal(A.indptr, B.indptr) and np.array_equal(A.indices, B.indices)
            and np.array_equal(A.data, B.data))


@st.composite
def clouds(draw):
    n = draw(st.integers(2, 40))
    kind = draw(st.sampled_from(["grid", "float", "flat", "clustered", "outlier"]))
    if kind == "grid":  # exact distance ties everywhere
        X = np.array(draw(st.lists(st.lists(st.integers(0, 3).map(float), min_size=3, max_size=3),
                                   min_size=n, max_size=n)))
    else:
        X = np.array(draw(st.lists(st.lists(st.floats(-5, 5, allow_nan=False, width=32).map(float), min_size=3,
                                            max_size=3), min_size=n, max_size=n)))
        if kind == "flat":
            X[:, 2] = 0.0
        elif kind == "clustered":
            X[: n // 2] *= 1e-4
        elif kind == "outlier":
            X[0] = [1e4, -1e4, 3e3]
    X = X.reshape(n, 3)
    if draw(st.booleans()):
        X = np.concatenate([X, X[: draw(st.integers(1, n))]])
    return X


@seed(18)
@given(X=clouds(), m=st.sampled_from([1, 2, 3, 5, 12]), T=st.sampled_from([math.inf, 0.0, 1.0, 2.5]))
def test_grid_spg_equals_definition(X, m, T):
    """Edges and weights equal the brute-force definition with the grid path forced, ties inclusive."""
    G = _grid_always(proximity_graph, X, m=m, threshold=T)
    A, D = brute_spg(X, m, T)
    assert np.array_equal(_adjacency(G), A)
    assert np.array_equal(G.toarray()[A], D[A])
    assert G.has_canonical_format and (G != G.T).nnz == 0


@seed(19)
@given(X=clouds(), m=st.sampled_from([1, 3, 12]))
def test_grid_location_graph_equals_tree_path(X, m):
    """The compact form (weighted radii over distinct locations) is the same through the grid and the tree."""
    H, node, mult = _grid_always(location_graph, X, m=m)
    H2, node2, mult2 = _tree_only(location_graph, X, m=m)
    assert _same_csr(H, H2) and np.array_equal(node, node2) and np.array_equal(mult, mult2)


@pytest.mark.parametrize("layout", ["uniform", "plane", "quantized", "clump", "outliers"])
def test_grid_spg_identical_to_tree_path_mid_size(rng, layout):
    """6000 points of several layouts, m = 12 with and without T: bit-identical CSR to the k-d tree path."""
    n = 6000
    X = rng.random((n, 3))
    if layout == "plane":
        X[:, 2] = 0.5
    elif layout == "quantized":
        X = np.round(X * 40) / 40  # a lattice: exact distance ties everywhere, some duplicates
    elif layout == "clump":
        X[: n // 2] = 0.3 + 1e-4 * X[: n // 2]
    elif layout == "outliers":
        X[:5] = [[50, 50, 50], [-40, 0, 0], [0, 80, 0], [3, 3, -60], [50, 50, 49]]
    for T in (math.inf, 0.03):
        G = proximity_graph(X, m=12, threshold=T)
        R = _tree_only(proximity_graph, X, m=12, threshold=T)
        assert _same_csr(G, R)


def test_grid_knn_exact_against_brute_force(rng):
    """k-NN distances equal a full sort; ties at the k-th distance go to the lower input row."""
    for X in (rng.random((1500, 3)), np.round(rng.random((1500, 3)) * 6) / 6):
        grid = _gridknn.build(X, 10)
        D2, I, ok = _gridknn.knn(grid, 10)
        assert ok.all()
        rows = grid.order
        D = brute_distances(X)
        for p in rng.choice(len(X), 60, replace=False):
            i = rows[p]
            want = np.lexsort((np.arange(len(X)), D[i]))[:10]  # by distance, then row
            got = rows[I[p]]
            np.testing.assert_array_equal(np.sqrt(D2[p]), D[i, want])
            np.testing.assert_array_equal(got, want)


def test_grid_unsuitable_clouds_fall_back(rng):
    """Coincident points crowd one cell: the grid says so and the callers use the tree, staying exact."""
    X = np.concatenate([np.zeros((5000, 3)), rng.random((100, 3))])
    grid = _gridknn.build(X, 16)
    assert grid is None or not grid.suitable(16)
    cov = neighbourhood_covariances(X, k=16)
    ref = _tree_only(neighbourhood_covariances, X, k=16)
    np.testing.assert_array_equal(np.isnan(cov), np.isnan(ref))
    # identical points: tree fallback; covariance of 16 copies of the origin is zero
    np.testing.assert_allclose(cov[:5000], 0.0, atol=1e-15)
    np.testing.assert_allclose(cov, ref, rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize("layout", ["uniform", "sphere", "outliers"])
def test_grid_normals_identical_to_tree_path(rng, layout):
    """Without distance ties the grid path gives bit-identical covariances (same neighbours, same order)."""
    n = 8000
    if layout == "sphere":
        X = rng.normal(size=(n, 3))
        X /= np.linalg.norm(X, axis=1, keepdims=True)
    else:
        X = rng.random((n, 3)) * [1.0, 1.0, 0.05]
    if layout == "outliers":
        X[:3] = [[40.0, 0, 0], [0, -30.0, 0], [0, 0, 25.0]]
    cov = neighbourhood_covariances(X, k=16)
    ref = _tree_only(neighbourhood_covariances, X, k=16)
    np.testing.assert_allclose(cov, ref, rtol=1e-12, atol=1e-15)
    nrm, curv = estimate_normals_array(X, k=16)
    nrm_t, curv_t = _tree_only(estimate_normals_array, X, k=16)
    assert np.all(np.abs(np.einsum("ij,ij->i", nrm, nrm_t)) > 1 - 1e-9)


def test_grid_normals_brute_force_pca_with_nan_rows(rng):
    """Brute-force PCA oracle on the grid path; NaN rows stay NaN and are nobody's neighbour."""
    X = rng.normal(size=(600, 3)) * [1.0, 0.5, 0.1]
    X[[5, 77]] = np.nan
    nrm, curv, evals = _grid_always(estimate_normals_array, X, k=12, return_eigenvalues=True)
    assert np.isnan(nrm[[5, 77]]).all()
    fin = np.flatnonzero(np.isfinite(X).all(axis=1))
    for i in rng.choice(fin, 8, replace=False):
        d = np.linalg.norm(X[fin] - X[i], axis=1)
        nb = X[fin[np.argsort(d)[:12]]]
        w, V = np.linalg.eigh(np.cov(nb.T, bias=True))
        np.testing.assert_allclose(evals[i], w, atol=1e-12)
        assert abs(abs(nrm[i] @ V[:, 0]) - 1) < 1e-8


def test_grid_tiny_and_degenerate_clouds():
    """Two points, one axis of extent (a line), and all points equal: exact or refused, never wrong."""
    line = np.c_[np.linspace(0, 1, 50), np.zeros(50), np.zeros(50)]
    G = _grid_always(proximity_graph, line, m=2)
    A, D = brute_spg(line, 2)
    assert np.array_equal(_adjacency(G), A) and np.array_equal(G.toarray()[A], D[A])
    two = np.array([[0.0, 0, 0], [1.0, 1, 1]])
    G = _grid_always(proximity_graph, two, m=5)
    assert G.nnz == 2
    assert _gridknn.build(np.ones((10, 3)), 4) is None  # no extent: no grid
