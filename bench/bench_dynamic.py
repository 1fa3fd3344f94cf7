"""Dynamic index: 100k mixed single-point inserts and deletes on a 1M-point index, then k-NN after the churn.

Cases:
- churn throughput: 100k operations, half single-point inserts of new uniform points, half deletes of random live
  ids, on an index bulk-loaded with 1M points (mks ``DynamicIndex``). Peer: rebuilding a scipy cKDTree is the
  only static alternative; its cost per operation is one build (reported once, as the "static rebuild" row).
- single-point inserts: 100k ``insert`` calls into the churned index (target >= 100k inserts/s).
- k-NN after churn: 100k random queries, k = 12, on the churned index against a fresh cKDTree and a fresh mks
  ``KDIndex`` built on the surviving points (target <= 2 x the fresh static tree).
- incremental SPG: 2k and 10k mixed single-point operations (2% and 10% churn) on a 100k-node
  ``DynamicProximityGraph`` (m = 12), committed, against rebuilding the SPG from scratch once.
"""
from __future__ import annotations

import time

import numpy as np

from bench.harness import Measurement, measure


#: What limits the incremental-SPG targets, from ``python -m bench dynamic --profile`` (printed with every run).
ANALYSIS = [
    "target >= 20,000 SPG operations/s and beating a rebuild up to 10 % churn: inserts and deletes are recorded "
    "and applied in one batch at the next query or commit; a batch costs the out-sets of about m + 1 nodes per "
    "changed point (exact k-NN on the dynamic index). By the profile (2,000 operations) the tree queries are "
    "about a quarter of the time; merging the per-tree answers, the tie checks and the dict of per-node out-sets "
    "the rest. At 10 % churn about 70 % of the nodes are reverse neighbours of a changed point, so an update "
    "costs about a rebuild through a slower (multi-tree) index. To get there: out-sets in flat arrays and the "
    "k-NN lists updated in place (an insert merges p into the stored m + 1 neighbours; only a delete needs a "
    "new query), in one compiled kernel.",
]


def run(quick: bool = False):
    from scipy.spatial import cKDTree

    from mks.spatial.dynamic import DynamicIndex, DynamicProximityGraph
    from mks.spatial.graph import proximity_graph
    from mks.spatial.kdtree import KDIndex

    rows: list[Measurement] = []
    notes: list[str] = list(ANALYSIS)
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
    # (commit), against rebuilding it from scratch, at 2% and 10% churn.
    ns = 20_000 if quick else 100_000
    P = rng.random((ns, 3))
    graph = DynamicProximityGraph(3, m=12)
    graph.insert(P)
    graph.commit()
    for sops in ([400, 2_000] if quick else [2_000, 10_000]):
        adds = rng.random((sops // 2, 3))
        kill = rng.choice(graph.ids, sops // 2, replace=False)

        def spg_churn():
            for o in range(sops // 2):
                graph.insert(adds[o])
                graph.delete(int(kill[o]))
            graph.commit()

        t0 = time.perf_counter()
        spg_churn()
        el = time.perf_counter() - t0
        case = f"SPG upkeep, {sops} ops on {ns // 1000}k nodes ({100 * sops / ns:.0f}% churn), then commit"
        rows.append(Measurement(case, "mks DynamicProximityGraph", el, 1, f"{sops / el:,.0f} ops/s",
                                is_mks=True))
        t0 = time.perf_counter()
        G, ids = graph.to_csr()
        notes.append(f"{case}: reading the graph out as CSR (to_csr) {time.perf_counter() - t0:.2f} s")
        survivors = graph.index.points()
        rows.append(measure(case, "mks proximity_graph rebuild (once)", lambda: proximity_graph(survivors, m=12),
                            repeat=1, warmup=0))
        S = proximity_graph(survivors, m=12)
        notes.append(f"{case}: incremental SPG equals the rebuilt one: "
                     f"{bool((G != S).nnz == 0 and G.nnz == S.nnz)}")
    return rows, notes


def profile_case(quick: bool = False):
    """2000 single-point operations on a 100k-node incremental SPG, then commit."""
    from mks.spatial.dynamic import DynamicProximityGraph

    rng = np.random.default_rng(1)
    graph = DynamicProximityGraph(3, m=12)
    graph.insert(rng.random((20_000 if quick else 100_000, 3)))
    graph.commit()

    def fn():
        adds = rng.random((1000, 3))
        kill = rng.choice(graph.ids, 1000, replace=False)
        for o in range(1000):
            graph.insert(adds[o])
            graph.delete(int(kill[o]))
        graph.commit()
    return "SPG upkeep, 2000 ops then commit", fn
