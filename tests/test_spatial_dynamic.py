"""Dynamic index and incremental SPG under random churn, against brute force and fresh static builds.

Oracles: brute-force (distance, id) order over the surviving points; :func:`proximity_graph` rebuilt from scratch
on the surviving points; the SPG definition (``tests/_spatial_oracle.py``)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, seed, settings, strategies as st

from _spatial_oracle import brute_spg
from mks.errors import InputError
from mks.spatial.dynamic import DynamicIndex, DynamicProximityGraph
from mks.spatial.graph import neighbor_lists, proximity_graph
from mks.spatial.kdtree import KDIndex


@st.composite
def churn(draw):
    dim = draw(st.integers(1, 3))
    grid = draw(st.booleans())
    val = st.integers(0, 3).map(float) if grid else st.floats(0, 3, allow_nan=False, width=32).map(float)
    ops = []
    for _ in range(draw(st.integers(1, 25))):
        kind = draw(st.sampled_from(["one", "batch", "delete", "delete"]))
        if kind == "delete":
            ops.append(("delete", draw(st.integers(0, 10**6)), draw(st.integers(1, 4))))
        else:
            n = 1 if kind == "one" else draw(st.integers(0, 7))
            pts = draw(st.lists(st.lists(val, min_size=dim, max_size=dim), min_size=n, max_size=n))
            ops.append((kind, np.array(pts, dtype=np.float64).reshape(n, dim), 0))
    return dim, ops


def _apply(index, graph, ops_step, live, rng_pick):
    kind, arg, count = ops_step
    if kind == "delete":
        if not live:
            return
        ids = sorted(live)
        pick = [ids[(arg + 7 * t) % len(ids)] for t in range(min(count, len(ids)))]
        pick = sorted(set(pick))
        if len(pick) == 1 and rng_pick:
            index.delete(pick[0])  # the single-id path
        else:
            index.delete(np.array(pick))
        if graph is not None:
            graph.delete(np.array(pick))
        for i in pick:
            del live[i]
    else:
        if kind == "one":
            ids = [index.insert(arg[0])]
        else:
            ids = index.insert_batch(arg).tolist()
        if graph is not None:
            assert graph.insert(arg).tolist() == ids
        for i, p in zip(ids, arg):
            live[i] = p


@seed(11)
@given(case=churn(), buffer_size=st.integers(1, 6), k=st.integers(1, 6))
def test_dynamic_knn_and_radius_equal_static(case, buffer_size, k):
    """After every operation, k-NN and radius answers equal brute force and a fresh static KDIndex."""
    dim, ops = case
    index = DynamicIndex(dim, buffer_size=buffer_size)
    live: dict[int, np.ndarray] = {}
    for t, op in enumerate(ops):
        _apply(index, None, op, live, rng_pick=t % 2 == 0)
        ids = np.array(sorted(live), dtype=np.int64)
        assert index.ids.tolist() == ids.tolist() and len(index) == len(ids)
        if not len(ids):
            continue
        X = np.array([live[i] for i in ids]).reshape(-1, dim)
        Q = np.concatenate([X[:2], X[:2] + 0.3])
        D, I = index.knn(Q, k)
        sD, sI = KDIndex(X).knn(Q, k)
        assert np.array_equal(D, sD)
        assert np.array_equal(I, np.where(sI >= 0, ids[np.maximum(sI, 0)], -1))
        indptr, J, _ = index.radius(Q, 1.0)
        sptr, sJ, _ = KDIndex(X).radius(Q, 1.0)
        assert np.array_equal(indptr, sptr) and np.array_equal(J, ids[sJ])


@seed(12)
@given(case=churn(), m=st.sampled_from([1, 2, 4, math.inf]), T=st.sampled_from([math.inf, 0.0, 1.0, 2.0]))
def test_dynamic_spg_equals_static_rebuild(case, m, T):
    """The incrementally maintained SPG equals proximity_graph of the surviving points after every step."""
    dim, ops = case
    graph = DynamicProximityGraph(dim, m=m, threshold=T, buffer_size=3)
    index = DynamicIndex(dim)
    live: dict[int, np.ndarray] = {}
    for op in ops:
        _apply(index, graph, op, live, rng_pick=False)
        G, ids = graph.to_csr()
        assert ids.tolist() == sorted(live)
        X = np.array([live[i] for i in ids.tolist()]).reshape(-1, dim)
        S = proximity_graph(X, m=m, threshold=T)
        assert np.array_equal(G.indptr, S.indptr) and np.array_equal(G.indices, S.indices)
        assert np.array_equal(G.data, S.data)
        if len(ids):
            j = len(ids) // 2
            assert graph.neighbors(int(ids[j])).tolist() == ids[neighbor_lists(S)[j]].tolist()


def test_dynamic_spg_larger_churn_against_definition(rng):
    """300 points with 200 mixed single operations (stabbing search, radius retuning), m = 6."""
    graph = DynamicProximityGraph(3, m=6, buffer_size=16)
    P0 = rng.random((300, 3))
    live = {int(i): p for i, p in zip(graph.insert(P0), P0)}
    for t in range(200):
        if t % 2:
            p = rng.random(3) * 1.2
            live[int(graph.insert(p)[0])] = p
        else:
            victim = int(rng.choice(sorted(live)))
            graph.delete(victim)
            del live[victim]
    G, ids = graph.to_csr()
    X = np.array([live[i] for i in ids.tolist()])
    A, _ = brute_spg(X, 6)
    got = np.zeros_like(A)
    for r, nb in enumerate(neighbor_lists(G)):
        got[r, nb] = True
    assert np.array_equal(got, A)


def test_stable_ids_and_errors():
    index = DynamicIndex(2, buffer_size=2)
    assert index.insert([0.0, 0.0]) == 0
    assert index.insert_batch(np.ones((3, 2))).tolist() == [1, 2, 3]
    index.delete(1)
    assert index.insert([5.0, 5.0]) == 4  # ids are never reused
    assert 1 not in index and 4 in index
    with pytest.raises(InputError, match="not a live point"):
        index.delete(1)
    with pytest.raises(InputError, match="not a live point"):
        index.delete(np.array([99]))
    with pytest.raises(InputError, match="shape"):
        index.insert([1.0, 2.0, 3.0])
    with pytest.raises(InputError, match="NaN"):
        index.insert([np.nan, 0.0])
    with pytest.raises(InputError):
        DynamicIndex(0)
    empty = DynamicIndex(3)
    D, I = empty.knn(np.zeros((2, 3)), 3)
    assert np.all(I == -1) and np.all(np.isinf(D))


def test_big_batch_path_with_masked_dead_points(rng):
    """Big tree + big query batch takes the masked pykdtree path; answers still equal a fresh static index."""
    pytest.importorskip("pykdtree")
    index = DynamicIndex(3, buffer_size=64)
    X = np.round(rng.random((70_000, 3)) * 40) / 40  # lattice: ties and duplicates
    index.insert_batch(X)
    index.delete(rng.permutation(70_000)[:5000])
    for p in rng.random((300, 3)):
        index.insert(p)
    ids = index.ids
    Q = rng.random((4096, 3))
    D, I = index.knn(Q, 8)
    sD, sI = KDIndex(index.points(), backend="scipy").knn(Q, 8)
    assert np.array_equal(D, sD) and np.array_equal(I, ids[sI])


def test_batched_changes_equal_rebuild_with_transient_points_and_duplicates(rng):
    """Changes recorded between queries are applied together: points inserted and deleted in one batch, copies
    of live points and deletes of old points give the graph of the survivors (and ids stay insertion numbers)."""
    graph = DynamicProximityGraph(3, m=5, buffer_size=8)
    P0 = np.round(rng.random((400, 3)) * 8) / 8  # a lattice: ties and duplicates
    live = {int(i): p for i, p in zip(graph.insert(P0), P0)}
    for step in range(6):
        for t in range(40):
            p = P0[rng.integers(len(P0))] if t % 3 == 0 else np.round(rng.random(3) * 8) / 8
            i = int(graph.insert(p)[0])
            assert i == 400 + 40 * step + t  # insertion numbers, transient ones included
            live[i] = p
            if t % 4 == 1:  # transient: gone before the batch is applied
                graph.delete(i)
                del live[i]
            victim = int(rng.choice(sorted(live)))
            graph.delete(victim)
            del live[victim]
        assert len(graph) == len(live)
        with pytest.raises(InputError, match="not a live point"):
            graph.delete(victim)
        G, ids = graph.to_csr()
        assert ids.tolist() == sorted(live)
        S = proximity_graph(np.array([live[i] for i in ids.tolist()]), m=5)
        assert np.array_equal(G.indptr, S.indptr) and np.array_equal(G.indices, S.indices)
        assert np.array_equal(G.data, S.data)


# ------------------------------------------------------------------------- incremental rows (local repair)
def _check_against_rebuild(graph, live, dim, m, T):
    G, ids = graph.to_csr()
    assert ids.tolist() == sorted(live)
    X = np.array([live[i] for i in ids.tolist()], dtype=np.float64).reshape(-1, dim)
    S = proximity_graph(X, m=m, threshold=T)
    assert np.array_equal(G.indptr, S.indptr) and np.array_equal(G.indices, S.indices)
    assert np.array_equal(G.data, S.data)
    return G, ids, S


@st.composite
def local_churn(draw):
    """A start set big enough that small batches take the local-repair path, then batches of 1-6 changes."""
    dim = draw(st.integers(1, 3))
    lattice = draw(st.booleans())
    if lattice:  # ties and duplicates everywhere
        val = st.integers(0, 4).map(lambda v: v / 4)
    else:
        val = st.floats(0, 1, allow_nan=False, width=32).map(float)
    point = st.lists(val, min_size=dim, max_size=dim)
    start = draw(st.lists(point, min_size=24, max_size=60))
    batches = []
    for _ in range(draw(st.integers(1, 8))):
        batch = []
        for _ in range(draw(st.integers(1, 6))):
            if draw(st.booleans()):
                batch.append(("insert", draw(point)))
            else:
                batch.append(("delete", draw(st.integers(0, 10**6))))
        batches.append(batch)
    return dim, np.array(start, dtype=np.float64).reshape(-1, dim), batches


@seed(18)
@settings(max_examples=40)
@given(case=local_churn(), m=st.sampled_from([1, 2, 5, 12, 100, math.inf]),
       T=st.sampled_from([math.inf, 0.0, 0.25, 0.6]), slack=st.integers(0, 3))
def test_local_repair_equals_static_build_after_every_batch(case, m, T, slack):
    """Batches of single inserts and deletes (some points inserted and deleted in one batch, copies of live
    points, lattice ties, m above N): after every batch the CSR structure and weights equal a fresh build."""
    dim, start, batches = case
    graph = DynamicProximityGraph(dim, m=m, threshold=T, slack=slack)
    live = {int(i): p for i, p in zip(graph.insert(start), start)}
    graph.commit()
    for batch in batches:
        for kind, arg in batch:
            if kind == "insert":
                p = np.array(arg, dtype=np.float64)
                live[int(graph.insert(p)[0])] = p
            elif live:
                keys = sorted(live)
                victim = keys[arg % len(keys)]
                graph.delete(victim)
                del live[victim]
        G, ids, S = _check_against_rebuild(graph, live, dim, m, T)
        if len(ids):
            j = len(ids) // 3
            assert graph.neighbors(int(ids[j])).tolist() == ids[neighbor_lists(S)[j]].tolist()


def test_local_repair_long_stream_with_clusters_and_outliers(rng):
    """3,000 nodes (a dense cluster, a sparse cloud and far outliers with big radii), 12 batches of single
    operations, m = 6 and a finite T: every batch equals the static build; the grid is rebuilt and retuned."""
    dense = rng.normal(0.0, 0.05, (2000, 3))
    sparse = rng.random((960, 3)) * 4
    outliers = rng.random((40, 3)) * 60 - 30
    P = np.concatenate([dense, sparse, outliers])
    graph = DynamicProximityGraph(3, m=6, threshold=1.5, slack=2)
    live = {int(i): p for i, p in zip(graph.insert(P), P)}
    graph.commit()
    for step in range(12):
        for t in range(60):
            kind = t % 3
            p = (rng.normal(0.0, 0.05, 3) if kind == 0 else rng.random(3) * 4 if kind == 1
                 else rng.random(3) * 60 - 30)
            live[int(graph.insert(p)[0])] = p
            victim = int(rng.choice(sorted(live)))
            graph.delete(victim)
            del live[victim]
        _check_against_rebuild(graph, live, 3, 6, 1.5)


def test_local_repair_with_many_copies_widens_rows(rng):
    """Forty copies of one point among 400 lattice points: rows must hold whole tie groups (wider than
    m + slack), inserts of more copies and deletes keep the graph equal to the static build."""
    P = np.round(rng.random((400, 2)) * 6) / 6
    P[:40] = [0.5, 0.5]
    graph = DynamicProximityGraph(2, m=3, slack=1)
    live = {int(i): p for i, p in zip(graph.insert(P), P)}
    graph.commit()
    for step in range(5):
        for t in range(8):
            p = np.array([0.5, 0.5]) if t % 2 else np.round(rng.random(2) * 6) / 6
            live[int(graph.insert(p)[0])] = p
            victim = int(rng.choice(sorted(live)))
            graph.delete(victim)
            del live[victim]
        _check_against_rebuild(graph, live, 2, 3, math.inf)
    assert graph._width > 4  # the tie groups widened the rows


def test_local_repair_wide_keys_use_numpys_summation(rng):
    """Nine key columns: distances are summed in numpy's pairwise order, so the weights stay bit-identical."""
    P = rng.random((200, 9))
    graph = DynamicProximityGraph(9, m=4, scale=np.linspace(0.5, 2.0, 9))
    live = {int(i): p for i, p in zip(graph.insert(P), P)}
    graph.commit()
    for step in range(2):
        for t in range(10):
            p = rng.random(9)
            live[int(graph.insert(p)[0])] = p
            victim = int(rng.choice(sorted(live)))
            graph.delete(victim)
            del live[victim]
        G, ids = graph.to_csr()
        X = np.array([live[i] for i in ids.tolist()])
        S = proximity_graph(X, m=4, scale=np.linspace(0.5, 2.0, 9))
        assert np.array_equal(G.indptr, S.indptr) and np.array_equal(G.indices, S.indices)
        assert np.array_equal(G.data, S.data)


def test_single_point_insert_checks_and_slack_error():
    graph = DynamicProximityGraph(3, m=2)
    with pytest.raises(InputError, match="NaN"):
        graph.insert(np.array([0.0, np.nan, 1.0]))
    with pytest.raises(InputError):
        DynamicProximityGraph(3, slack=-1)
    assert graph.insert(np.zeros(3)).tolist() == [0]
    assert len(graph) == 1
    graph.delete(0)
    assert len(graph) == 0 and graph.to_csr()[0].shape == (0, 0)


def test_kernel_distances_bit_identical_to_numpy(rng):
    """The compiled distance sums squares in numpy's order for every width (plain below 8 columns, pairwise
    from 8), so the incremental graph's weights and ties match the static builder's exactly."""
    from mks.spatial._incremental import pair_dist

    for dim in range(1, 20):
        X = rng.normal(size=(40, dim)) * 10.0 ** rng.integers(-3, 4, size=dim)
        for i, j in rng.integers(0, 40, size=(30, 2)):
            diff = X[j] - X[i]
            assert pair_dist(X, int(i), int(j)) == np.sqrt((diff * diff).sum(-1)), dim
