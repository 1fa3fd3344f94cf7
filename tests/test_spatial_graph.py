"""SPG and static k-d index against brute force (hypothesis), plus the graph's representation decisions.

Oracle: ``tests/_spatial_oracle.py`` builds the SPG straight from its definition with an O(N^2) distance matrix;
scipy's cKDTree for raw neighbour sets."""
from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import given, seed, strategies as st
from scipy.sparse import csgraph

from _spatial_oracle import brute_distances, brute_spg
from mks.errors import ConfigError, InputError
from mks.frame import Frame
from mks.spatial.graph import ExcludedRowsWarning, connected_components, edge_pattern, frame_proximity_graph, \
    key_matrix, neighbor_lists, proximity_graph
from mks.spatial.kdtree import KDIndex


def _adjacency(G):
    A = np.zeros(G.shape, dtype=bool)
    for i, nb in enumerate(neighbor_lists(G)):
        A[i, nb] = True
    return A


@st.composite
def point_sets(draw):
    n = draw(st.integers(0, 30))
    k = draw(st.integers(1, 4))
    grid = draw(st.booleans())  # small integer grids: many duplicates and exact distance ties
    if grid:
        vals = st.integers(0, 3).map(float)
    else:
        vals = st.floats(-10, 10, allow_nan=False, width=32).map(float)
    X = np.array(draw(st.lists(st.lists(vals, min_size=k, max_size=k), min_size=n, max_size=n)),
                 dtype=np.float64).reshape(n, k)
    if n and draw(st.booleans()):  # explicit duplicate rows
        X = np.concatenate([X, X[: draw(st.integers(1, n))]])
    return X


@seed(3)
@given(X=point_sets(), m=st.sampled_from([1, 2, 3, 5, 12, math.inf]),
       T=st.sampled_from([math.inf, 0.0, 0.5, 1.0, 1.5, 3.0]),
       scaled=st.booleans())
def test_spg_equals_brute_force(X, m, T, scaled):
    """Edges and weights equal the definition for any m, T, scale, with duplicates and ties."""
    scale = np.linspace(0.5, 2.0, X.shape[1]) if scaled else None
    G = proximity_graph(X, m=m, threshold=T, scale=scale)
    A, D = brute_spg(X, m, T, scale)
    assert G.shape == (len(X), len(X))
    assert np.array_equal(_adjacency(G), A)
    assert np.array_equal(G.toarray()[A], D[A])  # exact same distances
    assert G.has_canonical_format and (G != G.T).nnz == 0


def test_spg_larger_random_cloud_equals_brute_force(rng):
    """600 random 3-D points, m = 12, with and without threshold (the kNN code path with chunked queries)."""
    X = rng.random((600, 3))
    for T in (math.inf, 0.08):
        A, D = brute_spg(X, 12, T)
        G = proximity_graph(X, m=12, threshold=T)
        assert np.array_equal(_adjacency(G), A)
        assert np.array_equal(G.toarray()[A], D[A])


def test_zero_distance_edges_are_explicit():
    """Duplicates give explicit zero entries: counted in nnz, kept by csgraph and by save/load_npz."""
    X = np.array([[0.0, 0.0], [0.0, 0.0], [5.0, 5.0], [5.0, 5.0]])
    G = proximity_graph(X, m=1)
    assert G.nnz == 4 and np.all(G.data == 0.0)
    assert [nb.tolist() for nb in neighbor_lists(G)] == [[1], [0], [3], [2]]
    assert connected_components(G)[0] == 2
    assert csgraph.connected_components(G, directed=False)[0] == 2  # scipy counts explicit zeros as edges
    assert edge_pattern(G).nnz == 4


def test_save_npz_roundtrip_keeps_zero_edges(tmp_path):
    X = np.array([[1.0], [1.0], [2.0]])
    G = proximity_graph(X, m=1)
    sp.save_npz(tmp_path / "g.npz", G)
    H = sp.load_npz(tmp_path / "g.npz")
    assert H.nnz == G.nnz and np.array_equal(H.indices, G.indices) and np.array_equal(H.data, G.data)


def test_ties_at_mth_distance_all_included():
    """Centre of a square: its 4 corners tie at the 1st distance, so m = 1 links all of them."""
    X = np.array([[0.0, 0.0], [1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    assert neighbor_lists(proximity_graph(X, m=1))[0].tolist() == [1, 2, 3, 4]


def test_empty_and_single_inputs():
    assert proximity_graph(np.zeros((0, 3))).shape == (0, 0)
    assert proximity_graph(np.zeros((1, 3))).nnz == 0
    assert neighbor_lists(proximity_graph(np.zeros((0, 2)))) == []
    assert connected_components(proximity_graph(np.zeros((0, 2))))[0] == 0


def test_nan_rows_are_isolated_with_a_counting_warning():
    """Decision: rows with NaN/inf keys are left out (isolated), with one warning that counts them."""
    X = np.array([[0.0], [np.nan], [0.1], [np.inf], [0.2]])
    with pytest.warns(ExcludedRowsWarning, match="2 row"):
        G = proximity_graph(X, m=1)
    assert [nb.tolist() for nb in neighbor_lists(G)] == [[2], [], [0, 4], [], [2]]


@pytest.mark.parametrize("kw", [{"m": 0}, {"m": -3}, {"m": 1.5}, {"m": "x"}, {"threshold": -0.1},
                                {"threshold": math.nan}, {"scale": [1.0, 0.0]}, {"scale": [1.0, 2.0, 3.0]}])
def test_bad_settings(kw):
    with pytest.raises(ConfigError):
        proximity_graph(np.zeros((3, 2)), **kw)


def test_bad_arrays():
    with pytest.raises(InputError, match="shape"):
        proximity_graph(np.zeros(5))
    with pytest.raises(InputError, match="numeric"):
        proximity_graph(np.array([["a"]]))


def test_frame_key_fields_and_scales():
    """Defaults: tables use the fields without don't care; point clouds x y z. Scales divide per field."""
    f = Frame({"x": [0.0, 1.0, 5.0], "y": [0.0, 0.0, 0.0], "z": [0.0, 0.0, 0.0], "t": [0.0, 100.0, 100.0]})
    assert key_matrix(f)[2] == ["x", "y", "z"]
    table = f.with_meta(meta={"format": "csv"})
    assert key_matrix(table)[2] == ["x", "y", "z", "t"]
    X, s, names = key_matrix(f, ["x", "t"], {"t": 100.0})
    assert names == ["x", "t"] and s.tolist() == [1.0, 100.0]
    G = frame_proximity_graph(f, fields=["x", "t"], scale={"t": 100.0}, m=1)
    A, _ = brute_spg(X, 1, math.inf, s)
    assert np.array_equal(_adjacency(G), A)
    with pytest.raises(InputError, match="unknown key field"):
        key_matrix(f, ["x", "nope"])
    with pytest.raises(ConfigError, match="not key fields"):
        key_matrix(f, ["x"], {"t": 2.0})
    dc = Frame({"a": [np.nan, 1.0], "b": [1.0, 2.0]}, dont_care={"a": [True, False]})
    assert key_matrix(dc)[2] == ["b"]
    with pytest.raises(InputError, match="don't-care"):
        key_matrix(dc, ["a", "b"])


@seed(5)
@given(X=point_sets(), k=st.integers(1, 8), ub=st.sampled_from([math.inf, 0.0, 1.0, 2.5]))
def test_kdindex_knn_exact_with_ties_by_index(X, k, ub):
    """k-NN equals the brute-force (distance, index) order, within the bound."""
    if len(X) == 0:
        return
    Q = np.concatenate([X[:3], X[:3] + 0.25])
    D, I = KDIndex(X).knn(Q, k, upper_bound=ub)
    diff = X[None, :, :] - Q[:, None, :]
    BD = np.sqrt((diff * diff).sum(-1))
    for q in range(len(Q)):
        order = np.lexsort((np.arange(len(X)), BD[q]))
        order = order[BD[q][order] <= ub][:k]
        got = I[q][I[q] >= 0]
        assert got.tolist() == order.tolist()
        assert np.array_equal(D[q][:len(got)], BD[q][order])


@seed(6)
@given(X=point_sets(), r=st.sampled_from([0.0, 0.5, 1.0, 2.0, math.inf]))
def test_kdindex_radius_and_pairs_exact(X, r):
    if len(X) == 0:
        return
    idx = KDIndex(X)
    indptr, I, D = idx.radius(X, r)
    BD = brute_distances(X)
    for q in range(len(X)):
        exp = np.flatnonzero(BD[q] <= r)
        exp = exp[np.lexsort((exp, BD[q][exp]))]
        assert I[indptr[q]:indptr[q + 1]].tolist() == exp.tolist()
    i, j, d = idx.pairs_within(r)
    iu, ju = np.nonzero(np.triu(BD <= r, 1))
    assert sorted(zip(i.tolist(), j.tolist())) == sorted(zip(iu.tolist(), ju.tolist()))


def test_kdindex_knn_matches_scipy(rng):
    """On random data (no ties) the neighbour sets equal cKDTree's."""
    from scipy.spatial import cKDTree

    X = rng.random((2000, 3))
    D, I = KDIndex(X).knn(X[:300], 7)
    d, i = cKDTree(X).query(X[:300], 7)
    assert np.array_equal(I, i) and np.allclose(D, d, rtol=1e-12, atol=0)


def test_numba_distances_bit_identical_to_numpy(rng):
    """The assembly kernels' distances equal numpy's bit for bit (for fewer than 8 columns)."""
    from mks.spatial import _assemble
    from mks.spatial.kdtree import exact_distances

    for k in range(1, 8):
        X = rng.normal(size=(200, k)) * 10 ** rng.uniform(-3, 3, size=k)
        idx = rng.integers(-1, 200, size=(50, 9))
        out = np.empty(idx.shape)
        _assemble.knn_distances(X, X[:50], idx, out)
        assert np.array_equal(out, exact_distances(X, X[:50], idx))


def test_backends_give_identical_graphs(rng):
    """pykdtree and cKDTree candidates give the same graph (ties and duplicates included)."""
    pytest.importorskip("pykdtree")
    X = np.round(rng.random((20000, 3)) * 30) / 30  # a coarse lattice: many ties and duplicates
    for T in (math.inf, 0.05):
        a = proximity_graph(X, m=12, threshold=T, backend="pykdtree")
        b = proximity_graph(X, m=12, threshold=T, backend="scipy")
        assert np.array_equal(a.indptr, b.indptr) and np.array_equal(a.indices, b.indices)
        assert np.array_equal(a.data, b.data)
    sub = X[:1500]
    A, D = brute_spg(sub, 12, math.inf)
    assert np.array_equal(_adjacency(proximity_graph(sub, m=12, backend="pykdtree")), A)


def test_masked_knn_equals_knn_on_the_rest(rng):
    pytest.importorskip("pykdtree")
    X = np.round(rng.random((3000, 2)) * 20) / 20
    mask = rng.random(3000) < 0.4
    keep = np.flatnonzero(~mask)
    D, I = KDIndex(X, backend="pykdtree").knn(X[:400], 6, mask=mask)
    d, i = KDIndex(X[keep], backend="scipy").knn(X[:400], 6)
    assert np.array_equal(D, d) and np.array_equal(I, keep[i])
    with pytest.raises(InputError, match="pykdtree"):
        KDIndex(X, backend="scipy").knn(X[:2], 2, mask=mask)
