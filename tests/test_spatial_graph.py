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
    key_matrix, location_graph, neighbor_lists, proximity_graph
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


# ------------------------------------------------------------------------------------- coincident rows
def _brute_rows_from_locations(H, node, n):
    """The row adjacency that a location graph stands for (same location, or adjacent locations)."""
    A = np.zeros((n, n), dtype=bool)
    ok = node >= 0
    same = (node[:, None] == node[None, :]) & ok[:, None] & ok[None, :]
    A |= same
    Hd = _adjacency(H)
    for i in np.flatnonzero(ok):
        A[i, ok] |= Hd[node[i], node[ok]]
    np.fill_diagonal(A, False)
    return A


def test_heavily_duplicated_cloud_equals_brute_force(rng):
    """120 locations, each repeated 1-12 times in shuffled order: the graph equals the definition for m below,
    at and above the copy counts (ties at distance 0 all in), with and without T."""
    base = rng.random((120, 3))
    base[:10, 0] = 0.0
    X = np.repeat(base, rng.integers(1, 13, size=120), axis=0)
    X = X[rng.permutation(len(X))]
    X[(X[:, 0] == 0.0) & (rng.random(len(X)) < 0.5), 0] = -0.0  # negative zeros are the same location
    for m, T in ((1, math.inf), (5, 0.12), (12, math.inf), (30, 0.12)):
        A, D = brute_spg(X, m, T)
        G = proximity_graph(X, m=m, threshold=T)
        assert np.array_equal(_adjacency(G), A), (m, T)
        assert np.array_equal(G.toarray()[A], D[A])
        H, node, mult = location_graph(X, m=m, threshold=T)
        assert np.array_equal(_brute_rows_from_locations(H, node, len(X)), A)
        assert mult.sum() == len(X) and len(mult) == 120


def test_identical_points_are_one_location_and_a_complete_graph():
    """1500 copies of one point: every pair is an edge (distance 0 <= r_m = 0), built without tie searches."""
    X = np.full((1500, 3), 0.25)
    G = proximity_graph(X, m=8)
    assert G.nnz == 1500 * 1499 and np.all(G.data == 0.0)
    assert neighbor_lists(G)[7].tolist() == [j for j in range(1500) if j != 7]
    H, node, mult = location_graph(X, m=8)
    assert H.shape == (1, 1) and H.nnz == 0 and mult.tolist() == [1500] and np.all(node == 0)


def test_100k_identical_points_refused_before_allocation_and_compact_form_exact():
    """100,000 copies of one point: the row graph would have 5e9 edges, refused at once with a clear error;
    the location graph is exact and tiny."""
    X = np.zeros((100_000, 3))
    with pytest.raises(InputError, match=r"4,999,950,000 edges.*max_edges"):
        proximity_graph(X, m=8)
    H, node, mult = location_graph(X, m=8)
    assert H.shape == (1, 1) and mult.tolist() == [100_000] and np.all(node == 0)
    # Two far-apart groups of copies and a threshold: still compact, each group its own component.
    Y = np.concatenate([X, np.ones((50_000, 3))])
    H, node, mult = location_graph(Y, m=8, threshold=0.5)
    assert H.nnz == 0 and mult.tolist() == [100_000, 50_000]


def test_max_edges_limit_applies_to_radius_graphs_and_validates():
    X = np.arange(200, dtype=float)[:, None]
    assert proximity_graph(X, m=math.inf, max_edges=None).nnz == 200 * 199
    with pytest.raises(InputError, match="max_edges=100"):
        proximity_graph(X, m=math.inf, max_edges=100)
    with pytest.raises(InputError, match="max_edges=100"):
        proximity_graph(X, m=math.inf, threshold=50.0, max_edges=100)
    assert proximity_graph(X, m=math.inf, threshold=1.0, max_edges=199).nnz == 2 * 199
    for bad in (-1, 1.5, "x"):
        with pytest.raises(ConfigError, match="max_edges"):
            proximity_graph(X, max_edges=bad)


@seed(8)
@given(X=point_sets(), m=st.sampled_from([1, 2, 4, math.inf]), T=st.sampled_from([math.inf, 0.0, 1.0, 2.0]))
def test_location_graph_stands_for_the_row_graph(X, m, T):
    """The compact graph expands to exactly the definition's row graph."""
    H, node, mult = location_graph(X, m=m, threshold=T)
    A, _ = brute_spg(X, m, T)
    assert np.array_equal(_brute_rows_from_locations(H, node, len(X)), A)
    if len(mult):
        assert np.all(H.data > 0)


def test_auto_edge_limit_grows_with_the_rows(monkeypatch):
    """``max_edges="auto"`` allows MAX_EDGES_PER_ROW per row above MAX_EDGES: big clouds pass, dense cliques don't."""
    import mks.spatial.graph as graph

    monkeypatch.setattr(graph, "MAX_EDGES", 10)
    monkeypatch.setattr(graph, "MAX_EDGES_PER_ROW", 2)
    line = np.arange(100, dtype=float)[:, None]
    assert proximity_graph(line, m=1).nnz == 2 * 99  # 99 edges <= 2 per row
    with pytest.raises(InputError, match="max_edges=40"):
        proximity_graph(np.zeros((20, 2)), m=1)  # 190 edges among 20 copies > 40
