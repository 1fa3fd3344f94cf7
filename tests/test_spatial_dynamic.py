"""Dynamic index and incremental SPG under random churn, against brute force and fresh static builds.

Oracles: brute-force (distance, id) order over the surviving points; :func:`proximity_graph` rebuilt from scratch
on the surviving points; the SPG definition (``tests/_spatial_oracle.py``)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, seed, strategies as st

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
