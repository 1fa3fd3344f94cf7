"""SPG build (m = 12, T = inf and finite) for 100k and 1M uniform random 3-D points, against raw k-NN peers.

Peers: scipy cKDTree (build + k-NN query, alone, with symmetric CSR assembly, and with the queries issued in the
tree's leaf order), pykdtree, scikit-learn ``kneighbors_graph`` and Open3D's tensor KNN (build + query). The input
is shuffled (uniform random), so query order matters: mks queries cell by cell. Every implementation may use all
the machine's cores (workers=-1, n_jobs=-1; pykdtree and Open3D use their OpenMP default), and each row says how
many threads that is. The finite threshold is 0.7 x the expected 12-NN radius of a uniform cloud, so that many
rows have fewer than 12 neighbours within T.

Targets: mks SPG <= 1.0 x the fastest raw k-NN peer in the same case; peak memory <= 1.2 x the raw k-NN result
arrays (N x (m + 1) distances and indices, float64 and int64).
"""
from __future__ import annotations

import math
import os
import tracemalloc

import numpy as np

from bench.harness import Measurement, measure, optional_import

M = 12


def _threshold(n: int) -> float:
    return 0.7 * (M / (4.0 / 3.0 * math.pi * n)) ** (1.0 / 3.0)


def _scipy_csr(X, T):
    """The obvious scipy SPG: cKDTree k-NN (k = m + 1), a directed CSR, then G.maximum(G.T)."""
    import scipy.sparse as sp
    from scipy.spatial import cKDTree

    n = len(X)
    d, i = cKDTree(X).query(X, M + 1, distance_upper_bound=T, workers=-1)
    d, i = d[:, 1:], i[:, 1:]
    ok = i < n
    rows = np.repeat(np.arange(n), ok.sum(axis=1))
    G = sp.csr_matrix((d[ok], (rows, i[ok])), shape=(n, n))
    return G.maximum(G.T)  # note: drops zero-distance edges and ties beyond the m-th


def _tree_order_query(X, T):
    """Raw k-NN with the queries issued in the tree's own leaf order (the locality trick mks uses), unpermuted."""
    from scipy.spatial import cKDTree

    tree = cKDTree(X)
    d, i = tree.query(X[tree.indices], M + 1, distance_upper_bound=T, workers=-1)
    out_d, out_i = np.empty_like(d), np.empty_like(i)
    out_d[tree.indices], out_i[tree.indices] = d, i
    return out_d, out_i


def _peak_bytes(fn) -> int:
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


#: What limits the targets that a run may miss, from ``python -m bench spg --profile`` (printed with every run).
ANALYSIS = [
    "target SPG <= 1.0 x the fastest raw k-NN: 3-D clouds of 4096 distinct points or more now find their "
    "out-sets on a grid of cells (mks.spatial._gridknn: Morton-sorted cells, a hash table of the occupied "
    "ones, the k-th candidate pruning the cells, the scan stopping once min(r_m, T) is covered; exact, rows with "
    "ties at the radius rescanned inclusively, far outliers left to the tree), so no tree is built; the union "
    "assembly then starts from the grid's storage positions (no relabelling pass). Computing the edge distances "
    "from the grid's sorted copy of the points, where a row's "
    "neighbours lie nearby in memory, saved about 0.4 s of CPU at 1M but kept that copy through the assembly "
    "(peak memory 1.25 x instead of 1.14 x the k-NN arrays at 100k), so it is not done. CPU time on one thread (numba and the trees limited to 1 thread, "
    "load average 9-11 on 2 cores, so +-20 %): 100k, T = inf: mks 0.30 s (k-d tree path 0.40 s), cKDTree "
    "build + query in tree order 0.32 s, pykdtree 0.31 s; T = 0.7 x the 12-NN radius: 0.19 s (0.32 s) against "
    "0.16 s; 1M, T = inf: 4.0 s (5.8 s) against 4.9 s; finite T: 2.5 s (4.2 s) against 2.0 s. So T = inf is at "
    "or under 1.0 x by CPU, the small T is about 1.2 x: there the tree's bound prunes as well as the grid and "
    "the rest is the union assembly (a transpose, sorted merges, the permutation back to input numbering with "
    "the distances), which a raw k-NN does not do: 1.0 x needs that assembly fused into the scan too (each row's "
    "reversed set gathered from the neighbouring cells instead of a global transpose and permutation). "
    "Wall times on 2 threads move between quiet runs by more than these margins: at 100k, T = inf, pykdtree took "
    "223 ms in one run and 152 ms in the next (mks 229 ms and 188 ms), so that row is met or missed by the run, "
    "while the finite-T and 1M rows came in at 0.84-0.98 x. The profile (python -m bench spg --profile, 100k, T ="
    " inf, 0.165 s in process) gives the grid scan 58 %, the permutation back to input numbering 10 %, the "
    "union's degree and fill passes 9 %, the edge distances 6 %, the rest 17 %: under 1.0 x of pykdtree on every "
    "run needs the permutation and union fused into the scan, as above.",
    "target peak memory <= 1.2 x the raw k-NN result arrays: the out-sets are one (N, m) int32 buffer compacted "
    "once, the union and permutation run in place where they can (numbers below; the grid's and numba's "
    "temporaries are allocated by numba and not traced, like the trees' C memory).",
]


def run(quick: bool = False):
    from scipy.spatial import cKDTree
    from sklearn.neighbors import kneighbors_graph

    from mks.spatial.graph import proximity_graph

    pykdtree = optional_import("pykdtree.kdtree")
    o3d = optional_import("open3d")
    rows: list[Measurement] = []
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    notes: list[str] = [f"threads: every row may use all {cores} cores (mks workers=-1: tree queries on {cores} "
                        f"threads, graph assembly in parallel where the work is per row); load average at start "
                        + " ".join(f"{v:.1f}" for v in os.getloadavg())]
    th = f"{cores} threads"
    notes += ANALYSIS
    sizes = [20_000] if quick else [100_000, 1_000_000]
    rng = np.random.default_rng(0)
    proximity_graph(rng.random((2000, 3)), m=M)  # compile the numba kernels outside the timings
    for n in sizes:
        X = rng.random((n, 3))
        repeat, warmup = (3, 1) if n <= 100_000 else (2, 0)
        for label, T in (("T=inf", math.inf), (f"T={_threshold(n):.4g}", _threshold(n))):
            case = f"SPG {n // 1000}k pts, m={M}, {label}"
            kw = dict(repeat=repeat, warmup=warmup)
            rows.append(measure(case, "mks proximity_graph",
                                lambda: proximity_graph(X, m=M, threshold=T, workers=-1), is_mks=True, note=th, **kw))
            rows.append(measure(case, "scipy cKDTree build+query (raw k-NN)",
                                lambda: cKDTree(X).query(X, M + 1, distance_upper_bound=T, workers=-1), note=th, **kw))
            rows.append(measure(case, "scipy cKDTree + CSR assembly", lambda: _scipy_csr(X, T), note=th, **kw))
            rows.append(measure(case, "scipy cKDTree build+query in tree order (raw k-NN)",
                                lambda: _tree_order_query(X, T), note=th, **kw))
            if pykdtree is not None:
                rows.append(measure(case, "pykdtree build+query (raw k-NN)",
                                    lambda: pykdtree.KDTree(X).query(
                                        X, M + 1, distance_upper_bound=None if math.isinf(T) else T),
                                    note=f"OpenMP, {cores} threads", **kw))
            else:
                rows.append(measure(case, "pykdtree", None, note="not installed"))
            if math.isinf(T):
                rows.append(measure(case, "sklearn kneighbors_graph",
                                    lambda: kneighbors_graph(X, M, mode="distance", n_jobs=-1), note=th, **kw))
            if o3d is not None:
                def o3d_knn():
                    nns = o3d.core.nns.NearestNeighborSearch(o3d.core.Tensor(X))
                    if math.isinf(T):
                        nns.knn_index()
                        return nns.knn_search(o3d.core.Tensor(X), M + 1)
                    nns.hybrid_index(T)
                    return nns.hybrid_search(o3d.core.Tensor(X), T, M + 1)
                rows.append(measure(case, "Open3D NearestNeighborSearch (raw k-NN)", o3d_knn,
                                    note="default threads", **kw))
            else:
                rows.append(measure(case, "Open3D", None, note="not installed"))
            G = proximity_graph(X, m=M, threshold=T)
            csr = G.data.nbytes + G.indices.nbytes + G.indptr.nbytes
            peak = _peak_bytes(lambda: proximity_graph(X, m=M, threshold=T))
            knn = n * (M + 1) * (8 + 8)
            notes.append(f"{case}: {G.nnz // 2} edges; peak traced memory {peak / 2**20:.1f} MiB = "
                         f"{peak / knn:.2f} x the raw k-NN result arrays ({knn / 2**20:.1f} MiB) = "
                         f"{peak / csr:.2f} x the CSR result ({csr / 2**20:.1f} MiB); trees' C memory not traced")
            del G
    return rows, notes


def profile_case(quick: bool = False):
    """The SPG of 100k (quick: 20k) uniform points, m = 12, T = inf."""
    from mks.spatial.graph import proximity_graph

    X = np.random.default_rng(0).random((20_000 if quick else 100_000, 3))
    return f"SPG {len(X)} pts, m={M}, T=inf", lambda: proximity_graph(X, m=M)
