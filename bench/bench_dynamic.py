"""Dynamic index: 100k mixed single-point inserts and deletes on a 1M-point index, then k-NN after the churn.

Cases:
- churn throughput: 100k operations, half single-point inserts of new uniform points, half deletes of random live
  ids, on an index bulk-loaded with 1M points (mks ``DynamicIndex``). Peer: rebuilding a scipy cKDTree is the
  only static alternative; its cost per operation is one build (reported once, as the "static rebuild" row).
- single-point inserts: 100k ``insert`` calls into the churned index (target >= 100k inserts/s).
- k-NN after churn: 100k random queries, k = 12, on the churned index against a fresh cKDTree and a fresh mks
  ``KDIndex`` built on the surviving points (target <= 2 x the fresh static tree).
- incremental SPG: 2k, 5k and 10k mixed single-point operations (2%, 5% and 10% churn) on a 100k-node
  ``DynamicProximityGraph`` (m = 12), committed, against rebuilding the SPG from scratch once (medians of
  three rounds; the numba thread count is in the row).
"""
from __future__ import annotations

import os
import time

import numpy as np

from bench.harness import Measurement, measure


#: What limits the incremental-SPG targets, from ``python -m bench dynamic --profile`` (printed with every run).
ANALYSIS = [
    "target >= 20,000 SPG operations/s and beating a rebuild up to 10 % churn: each node keeps a row of its "
    "m + 4 nearest neighbours (all within a radius rho_i) in flat arrays; an insert enters the rows whose "
    "radius reaches it and a delete leaves the rows that hold it (both found by one stab query on a hashed "
    "grid of cells ~ rho / 2), and only rows left with fewer than m nodes are searched again. The profile "
    "(python -m bench dynamic --profile: 10,000 operations, 10 % churn, 0.41 s under load) gives the stab "
    "queries 40 %, the k-NN searches of the new points and short rows 21 %, the Python insert/delete calls "
    "13 %, row updates, the grid rebuild and sorting the rest; the stab and k-NN kernels are bound by cache "
    "misses on the grid (about 80 cell lookups per query). Beyond this: a dense (array) grid where the "
    "extent allows; callers that pass arrays (insert(P), delete(ids)) skip the per-call Python cost.",
]


def _churn_round(graph, rng, sops):
    """``sops`` single-point operations (half inserts of new uniform points, half deletes of random live
    nodes), then commit; returns the wall time."""
    adds = rng.random((sops // 2, 3))
    kill = rng.choice(graph.ids, sops // 2, replace=False).tolist()
    t0 = time.perf_counter()
    for o in range(sops // 2):
        graph.insert(adds[o])
        graph.delete(kill[o])
    graph.commit()
    return time.perf_counter() - t0


def run(quick: bool = False):
    from scipy.spatial import cKDTree

    from mks.spatial.dynamic import DynamicIndex, DynamicProximityGraph
    from mks.spatial.graph import proximity_graph
    from mks.spatial.kdtree import KDIndex

    rows: list[Measurement] = []
    notes: list[str] = list(ANALYSIS)
    notes.append(f"load average at start: {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs (shared machine)")
    n, ops, nq = (100_000, 10_000, 10_000) if quick else (1_000_000, 100_000, 100_000)
    rng = np.random.default_rng(1)
    X = rng.random((n, 3))
    index = DynamicIndex(3)
    t0 = time.perf_counter()
    index.insert_batch(X)
    notes.append(f"bulk load of {n} points: {time.perf_counter() - t0:.2f} s")
    new = rng.random((ops, 3))
    is_insert = rng.random(ops) < 0.5
    victims = rng.permutation(n)[: int((~is_insert).sum())]

    def churn():
        v = 0
        for o in range(ops):
            if is_insert[o]:
                index.insert(new[o])
            else:
                index.delete(int(victims[v]))
                v += 1

    t0 = time.perf_counter()
    churn()
    el = time.perf_counter() - t0
    case = f"{ops // 1000}k mixed insert/delete on {n // 1000}k index"
    rows.append(Measurement(case, "mks DynamicIndex", el, 1, f"{ops / el:,.0f} ops/s", is_mks=True))
    rows.append(measure(case, "scipy cKDTree rebuild (one build, per operation)", lambda: cKDTree(index.points()),
                        repeat=1, warmup=0))
    extra = rng.random((ops, 3))

    def inserts():
        for p in extra:
            index.insert(p)

    t0 = time.perf_counter()
    inserts()
    el = time.perf_counter() - t0
    rows.append(Measurement(f"{ops // 1000}k single-point inserts", "mks DynamicIndex.insert", el, 1,
                            f"{ops / el:,.0f} inserts/s", is_mks=True))
    notes.append(f"after churn: {index.n_trees} trees, {index._nbuf} buffered, {len(index)} live points")
    Q = rng.random((nq, 3))
    live = index.points()
    case = f"k-NN k=12, {nq // 1000}k queries after churn"
    rows.append(measure(case, "mks DynamicIndex.knn (after churn)", lambda: index.knn(Q, 12), repeat=3,
                        is_mks=True))
    static = cKDTree(live)
    rows.append(measure(case, "scipy cKDTree (fresh, surviving points)", lambda: static.query(Q, 12), repeat=3))
    fresh = KDIndex(live)
    rows.append(measure(case, "mks KDIndex (fresh, exact)", lambda: fresh.knn(Q, 12), repeat=3))
    D, I = index.knn(Q[:2000], 12)
    d, i = static.query(Q[:2000], 12)
    notes.append(f"k-NN after churn equals the fresh tree's distances on 2000 queries: "
                 f"{bool(np.allclose(D, d, rtol=1e-12, atol=0))}")

    # Incremental SPG maintenance: single-point inserts and deletes, then the graph brought up to date
    # (commit), against rebuilding it from scratch, at 2%, 5% and 10% churn; each the median of 3 rounds.
    import statistics

    import numba

    threads = numba.get_num_threads()
    ns = 20_000 if quick else 100_000
    graph = DynamicProximityGraph(3, m=12)
    graph.insert(rng.random((ns, 3)))
    graph.commit()
    warm = DynamicProximityGraph(3, m=12)  # loads the compiled kernels outside the timed rounds
    warm.insert(rng.random((2000, 3)))
    warm.commit()
    _churn_round(warm, rng, 200)
    for pct in (2, 5, 10):
        sops = ns * pct // 100
        times, rebuilds, same = [], [], True
        for _ in range(1 if quick else 3):
            times.append(_churn_round(graph, rng, sops))
            G, ids = graph.to_csr()
            survivors = graph.index.points()
            t0 = time.perf_counter()
            S = proximity_graph(survivors, m=12)
            rebuilds.append(time.perf_counter() - t0)
            same &= bool(np.array_equal(G.indptr, S.indptr) and np.array_equal(G.indices, S.indices)
                         and np.array_equal(G.data, S.data))
        el, rb = statistics.median(times), statistics.median(rebuilds)
        case = f"SPG upkeep, {sops} ops on {ns // 1000}k nodes ({pct}% churn), then commit"
        rows.append(Measurement(case, f"mks DynamicProximityGraph ({sops / el:,.0f} ops/s, {threads} threads)",
                                el, len(times), is_mks=True))
        rows.append(Measurement(case, f"mks proximity_graph rebuild (once, {threads} threads)", rb,
                                len(rebuilds)))
        notes.append(f"{case}: {sops / el:,.0f} ops/s, {el / rb:.2f}x a rebuild; incremental CSR structure and "
                     f"weights equal the rebuilt graph after every round: {same}")
        t0 = time.perf_counter()
        graph.to_csr()
        notes.append(f"{case}: reading the graph out as CSR (to_csr) {time.perf_counter() - t0:.3f} s")
    return rows, notes


def profile_case(quick: bool = False):
    """10,000 single-point operations (10 % churn) on a 100k-node incremental SPG, then commit."""
    from mks.spatial.dynamic import DynamicProximityGraph

    rng = np.random.default_rng(1)
    ns = 20_000 if quick else 100_000
    graph = DynamicProximityGraph(3, m=12)
    graph.insert(rng.random((ns, 3)))
    graph.commit()
    _churn_round(graph, rng, 200)  # loads the compiled kernels
    return f"SPG upkeep, {ns // 10} ops then commit", lambda: _churn_round(graph, rng, ns // 10)
