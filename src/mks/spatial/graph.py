"""The spatial proximity graph (SPG) of MKS section II-A, its neighbour lists and connected components.

Definition. For N rows with key vectors ``x_i`` (each key field divided by its scale), let ``d(i, j)`` be the
Euclidean distance and ``r_m(i)`` the m-th smallest distance from i to any other row. ``N_m(i)`` is every other
row at distance <= ``r_m(i)``: ties at the boundary are all in, so the graph is deterministic. The edge
``{i, j}`` exists iff ``d(i, j) <= T`` and (``j in N_m(i)`` or ``i in N_m(j)``). ``m = inf`` gives the radius
graph, ``T = inf`` the symmetric m-NN graph.

Representation. A symmetric :class:`scipy.sparse.csr_matrix` of shape (N, N), canonical (sorted, no duplicate
entries), whose *structure* is the edge set and whose data are the distances. Two rows at distance 0 (duplicate
points are normal) are joined by an **explicit zero** entry: it is an edge. Read edges from
``indptr``/``indices`` (or :func:`neighbor_lists`, :func:`edge_pattern`), never from ``data != 0``; do not call
``eliminate_zeros()`` and beware that sparse arithmetic (``G + H``, ``G.multiply``) drops explicit zeros.
:mod:`scipy.sparse.csgraph` and :func:`scipy.sparse.save_npz` keep them.

NaN. A row with NaN or inf in a key field has no defined distance: it is left out of the graph (an isolated node,
its row and column empty) and one :class:`ExcludedRowsWarning` counts such rows.

Coincident rows. Rows with equal key vectors are grouped first (one hash pass), and the graph is built over the
distinct locations, each weighted by how many rows it holds (the paper's "distinct node for each distinct feature
location"); the row graph is then expanded from it exactly. So many copies of one point cost one tree entry, not
a tie search among all of them. Every row of a location joins every other (distance 0 <= any radius): k copies
give k(k-1)/2 edges, which :data:`MAX_EDGES` bounds before any of it is allocated; :func:`location_graph` returns
the compact form, which has no such limit.
"""
from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from mks.errors import ConfigError, InputError
from mks.spatial import _assemble, _gridknn
from mks.spatial.kdtree import KDIndex, as_points, pair_distances, widen

__all__ = ["ExcludedRowsWarning", "MAX_EDGES", "MAX_EDGES_PER_ROW", "proximity_graph", "location_graph", "expand_locations",
           "frame_proximity_graph", "key_matrix", "default_key_fields",
           "neighbor_lists", "edge_pattern", "connected_components", "check_neighbors", "check_threshold",
           "out_sets", "symmetric_from_pairs", "union_graph"]

_TABLE_FORMATS = ("csv", "tsv", "npy")

#: Query rows per chunk of the SPG build (bounds the temporaries: about 2 MB per chunk at m = 12).
_SPG_CHUNK = 1 << 13

#: 3-D clouds of at least this many distinct points find their out-sets on a grid of cells (exact, like the
#: tree path, and with no tree to build: see :mod:`mks.spatial._gridknn`); smaller ones, and other dimensions,
#: through the k-d tree.
GRID_MIN_POINTS = 4096
#: ... unless the grid would be crowded (a dense clump among sparse points): the point-weighted mean number of
#: points in a query's cell above this many times its target.
GRID_MAX_CROWDING = 8.0

#: The default limit on the edges of a row graph (``max_edges="auto"``) is the larger of these two: 5e7 edges
#: (1.2 GB as CSR: int32 indices, float64 distances, both directions) and 64 edges per row (a 1M-point cloud with
#: m = 12 has about 7 per row, so large clouds are never refused, while a small file of coincident points is).
MAX_EDGES = 50_000_000
MAX_EDGES_PER_ROW = 64


class ExcludedRowsWarning(UserWarning):
    """Rows with NaN or inf key values were left out of a graph as isolated nodes."""


# ---------------------------------------------------------------------------------------------- checks
def check_neighbors(m) -> float:
    """Validate m (an int >= 1, or inf); returns it as int or ``math.inf``."""
    if m is None:
        return math.inf
    try:
        mf = float(m)
    except (TypeError, ValueError):
        raise ConfigError(f"neighbors m must be an integer >= 1 or inf, got {m!r}") from None
    if math.isinf(mf) and mf > 0:
        return math.inf
    if not math.isfinite(mf) or mf < 1 or mf != int(mf):
        raise ConfigError(f"neighbors m must be an integer >= 1 or inf, got {m!r}")
    return int(mf)


def check_threshold(threshold) -> float:
    """Validate the distance threshold T (>= 0, may be inf)."""
    try:
        t = float(threshold)
    except (TypeError, ValueError):
        raise ConfigError(f"threshold T must be a number >= 0, got {threshold!r}") from None
    if math.isnan(t) or t < 0:
        raise ConfigError(f"threshold T must be >= 0, got {threshold!r}")
    return t


def _scale_vector(scale, k: int) -> np.ndarray | None:
    if scale is None:
        return None
    s = np.asarray(scale, dtype=np.float64)
    if s.ndim == 0:
        s = np.full(k, float(s))
    if s.shape != (k,):
        raise ConfigError(f"scale must be a number or have one entry per key column ({k}), got shape {s.shape}")
    if not (np.isfinite(s).all() and (s > 0).all()):
        raise ConfigError(f"every scale must be finite and > 0, got {s.tolist()}")
    return s


# ------------------------------------------------------------------------------------------ out-sets
def out_sets(index, queries: np.ndarray, self_ids: np.ndarray, m: float, T: float, *, workers: int = 1,
             ordered: bool = False, weights: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each query row (an indexed point ``self_ids[q]``), the ids j != self with ``d <= min(r_m, T)``.

    ``index`` is any object with exact ``knn(Q, k, upper_bound=)`` and ``radius(Q, r)`` methods
    (:class:`~mks.spatial.kdtree.KDIndex`, :class:`~mks.spatial.dynamic.DynamicIndex`).
    ``weights`` (int, one per indexed point): each indexed point stands for that many coincident rows, so
    ``r_m`` is the m-th smallest distance to another *row* (a point's own other copies are at distance 0).
    Indexed points must then be distinct.

    Returns
    -------
    counts : ndarray of int64, shape (Q,)
    ids : ndarray of int64
        Concatenated out-sets in query order (each set in no particular order).
    r : ndarray of float64, shape (Q,)
        Each row's radius ``min(r_m, T)``: a point p joins the row's set iff ``d(row, p) <= r``.
    """
    q = len(queries)
    if q == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0)
    if math.isinf(m):
        r = np.full(q, T)
        indptr, ids, _ = index.radius(queries, r, workers=workers)
        rows = np.repeat(np.arange(q), np.diff(indptr))
        keep = ids != self_ids[rows]
        return np.bincount(rows[keep], minlength=q).astype(np.int64), ids[keep], r
    k = int(m) + 2
    D, I = index.knn(queries, k, upper_bound=T, workers=workers, reorder=not ordered)
    if weights is None:
        # The (m+1)-th smallest distance counting the point itself (at 0) is the m-th smallest to another point,
        # whichever of several duplicates the index returned first.
        r = np.minimum(D[:, k - 2], T)
    else:
        r = np.minimum(_weighted_radius(D, I, self_ids, weights, m), T)
    complete = (I[:, k - 1] < 0) | (D[:, k - 1] > r)
    mask = (D <= r[:, None]) & (I != self_ids[:, None]) & (I >= 0)
    counts = mask.sum(axis=1).astype(np.int64)
    if complete.all():
        return counts, I[mask], r
    # Ties at the boundary: fetch every point within the radius.
    inc = np.flatnonzero(~complete)
    indptr, ids, _ = index.radius(queries[inc], r[inc], workers=workers)
    rows = np.repeat(inc, np.diff(indptr))
    keep = ids != self_ids[rows]
    counts[inc] = np.bincount(rows[keep], minlength=q)[inc]
    mask[inc] = False
    qrow = np.concatenate([np.nonzero(mask)[0], rows[keep]])
    flat = np.concatenate([I[mask], ids[keep]])
    order = np.argsort(qrow, kind="stable")
    return counts, flat[order], r


def _weighted_radius(D, I, self_ids, weights, m) -> np.ndarray:
    """The m-th smallest distance from each query to another row when indexed point j holds ``weights[j]`` rows."""
    other = (I >= 0) & (I != self_ids[:, None])
    w = np.where(other, weights[np.maximum(I, 0)], 0)
    cum = np.cumsum(w, axis=1) + (weights[self_ids] - 1)[:, None]
    reached = cum >= m
    col = reached.argmax(axis=1)
    # Reached at the query's own column (distance 0) when its own copies already number m or more.
    return np.where(reached.any(axis=1), D[np.arange(len(D)), col], np.inf)


# -------------------------------------------------------------------------------------------- graphs
def proximity_graph(X, *, m=12, threshold: float = math.inf, scale=None, workers: int = 1,
                    backend: str = "auto", max_edges="auto") -> sp.csr_matrix:
    """The spatial proximity graph of the rows of X.

    Parameters
    ----------
    X : array_like, shape (N, k)
        Key vectors (any units; divided by ``scale``). Rows with NaN or inf are left out (isolated nodes)
        with an :class:`ExcludedRowsWarning`.
    m : int or inf
        Number of nearest neighbours (ties at the m-th distance all included). ``inf``: radius graph (with
        ``threshold=inf`` too, the complete graph: N^2 edges).
    threshold : float
        Distance threshold T >= 0 on scaled distances; ``inf``: no threshold.
    scale : float or array_like, shape (k,), optional
        Divisor per key column, so that columns of different units mix.
    workers : int
        Threads for the k-d tree queries (-1: all cores).
    backend : {"auto", "scipy", "pykdtree"}
        k-NN candidate tree (see :class:`~mks.spatial.kdtree.KDIndex`); the graph does not depend on it.
    max_edges : int, "auto" or None
        Refuse (before allocating it) a graph of more undirected edges than this; None: no limit; "auto": the
        larger of :data:`MAX_EDGES` and :data:`MAX_EDGES_PER_ROW` per row. Large counts come from many
        coincident rows (k copies of a point are k(k-1)/2 edges) or a wide radius graph.

    Returns
    -------
    scipy.sparse.csr_matrix, shape (N, N), float64
        Symmetric and canonical; structure = edges, data = scaled distances, explicit zeros for distance 0.

    Raises
    ------
    ConfigError
        m < 1, T < 0, a bad scale or a bad ``max_edges``.
    InputError
        X is not a numeric (N, k) array, or has no columns; or the graph has more than ``max_edges`` edges.
    """
    m = check_neighbors(m)
    T = check_threshold(threshold)
    n, P, rows = _finite_scaled(X, scale, stacklevel=3)
    max_edges = _check_max_edges(max_edges, n)
    if n == 0:
        return sp.csr_matrix((0, 0), dtype=np.float64)
    G = _graph_of_points(P, m, T, workers, backend, max_edges)
    if rows is not None:
        G = _expand(G, rows, n)
    return G


def _check_max_edges(max_edges, n: int):
    if max_edges is None:
        return None
    if isinstance(max_edges, str) and max_edges == "auto":
        return max(MAX_EDGES, MAX_EDGES_PER_ROW * n)
    try:
        v = float(max_edges)
    except (TypeError, ValueError):
        raise ConfigError(f"max_edges must be an integer >= 0, 'auto' or None, got {max_edges!r}") from None
    if math.isinf(v) and v > 0:
        return None
    if not math.isfinite(v) or v < 0 or v != int(v):
        raise ConfigError(f"max_edges must be an integer >= 0, 'auto' or None, got {max_edges!r}")
    return int(v)


def _finite_scaled(X, scale, stacklevel):
    """``(n, P, rows)``: scaled finite rows P (C-contiguous) and their row numbers (None when all are finite)."""
    X = as_points(X, name="X", allow_nonfinite=True)
    n, k = X.shape
    s = _scale_vector(scale, k)
    Xs = X / s if s is not None else X
    if n == 0:
        return 0, Xs, None
    if k == 0:
        raise InputError("X has no key columns")
    finite = np.isfinite(Xs).all(axis=1)
    if finite.all():
        return n, np.ascontiguousarray(Xs), None
    rows = np.flatnonzero(finite)
    first = int(np.flatnonzero(~finite)[0])
    warnings.warn(f"{n - rows.size} row(s) with NaN or inf key values left out of the graph as isolated nodes "
                  f"(first: row {first})", ExcludedRowsWarning, stacklevel=stacklevel)
    return n, np.ascontiguousarray(Xs[rows]), rows


def _locations(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(group, first)``: the distinct location of each row and the first row of each location."""
    bits = np.ascontiguousarray(P + 0.0).view(np.uint64)  # + 0.0 turns -0.0 into 0.0
    return _assemble.group_rows(bits)


def _too_many(edges: int, max_edges: int | None, what: str) -> None:
    if max_edges is not None and edges > max_edges:
        gib = edges * 2 * 12 / 2**30
        raise InputError(f"the proximity graph would have {edges:,} edges ({gib:.1f} GiB as CSR), more than "
                         f"max_edges={max_edges:,}; {what}. Raise max_edges, lower m or T, or use "
                         f"mks.spatial.graph.location_graph for the graph over distinct locations")


def _graph_of_points(P: np.ndarray, m: float, T: float, workers: int, backend: str,
                     max_edges: int | None = None) -> sp.csr_matrix:
    n = len(P)
    if n < 2:
        return sp.csr_matrix((n, n), dtype=np.float64)
    group, first = _locations(P)
    if len(first) == n:
        del group, first
        return _distinct_graph(P, None, m, T, workers, backend, max_edges, n)
    U = np.ascontiguousarray(P[first])
    mult = np.bincount(group, minlength=len(first)).astype(np.int64)
    H = _distinct_graph(U, mult, m, T, workers, backend, max_edges, n)
    return expand_locations(P, H, group, mult, max_edges=max_edges)


def _distinct_graph(P: np.ndarray, mult: np.ndarray | None, m: float, T: float, workers: int, backend: str,
                    max_edges: int | None, n_rows: int) -> sp.csr_matrix:
    """The SPG of distinct points P, each standing for ``mult`` rows (None: one each) of ``n_rows`` in all."""
    n = len(P)
    if n < 2:
        return sp.csr_matrix((n, n), dtype=np.float64)
    if not (math.isinf(m) or m >= n_rows - 1) and P.shape[1] == 3 and n >= GRID_MIN_POINTS:
        G = _grid_graph(P, mult, int(m), T, workers, backend, max_edges if mult is None else None)
        if G is not None:
            return G
    index = KDIndex(P, backend=backend)
    if math.isinf(m) or m >= n_rows - 1:
        if math.isinf(T):
            edges = n_rows * (n_rows - 1) // 2
        else:
            w = None if mult is None else (mult.astype(np.float64),) * 2
            pairs = index.tree.count_neighbors(index.tree, float(widen(T)), weights=w)
            edges = int(round((float(pairs) - n_rows) / 2))
        _too_many(edges, max_edges, f"about {edges:,} pairs of the {n_rows:,} rows lie within T={T}")
        i, j, d = index.pairs_within(T)
        return symmetric_from_pairs(i, j, d, n)
    # Query cell by cell: neighbouring queries touch the same tree nodes (3-5x faster on shuffled clouds).
    order = index.tree_order.astype(np.int64)
    counts, didx = _collect_out_sets(index, P, order, m, T, workers, mult)
    del index
    # Handed over in a list that the callee empties, so that the buffer is freed as soon as it is used up.
    box = [didx]
    del didx
    return _union(P, order, counts, box, max_edges if mult is None else None)


def _grid_graph(P, mult, m: int, T: float, workers: int, backend: str, max_edges) -> sp.csr_matrix | None:
    """The SPG of distinct 3-D points through the grid k-NN; None where the grid would be crowded."""
    grid = _gridknn.build(P, m + 2, max_radius=T)
    if grid is None or not grid.suitable(m + 2, max_crowding=GRID_MAX_CROWDING):
        return None
    n = len(P)
    itype = np.int32 if n < 2**31 - 1 else np.int64
    counts, local, far = _gridknn.spg_out_sets(grid, m, T, mult, itype)
    order = grid.order
    if far.size:  # rows far from every other: their out-sets from the tree, merged in storage order
        index = KDIndex(P, backend=backend)
        rows = order[far]
        c, ids, _ = out_sets(index, P[rows], rows, m, T, workers=workers, weights=mult)
        pos = np.empty(n, dtype=np.int64)
        pos[order] = np.arange(n)
        owner = np.concatenate([np.repeat(np.arange(n), counts), np.repeat(far, c)])  # far rows hold 0 so far
        counts[far] = c
        flat = np.concatenate([local, pos[ids].astype(itype)])
        local = flat[np.argsort(owner, kind="stable")]
        del flat, owner, index
    del grid  # its sorted copy of the points is not kept through the assembly (peak memory)
    return _union(P, order, counts, [local], max_edges, local_ids=True)


def _collect_out_sets(index, P, order, m, T, workers, mult) -> tuple[np.ndarray, np.ndarray]:
    """Out-set sizes and the concatenated out-sets of the rows in ``order``."""
    n = len(P)
    itype = np.int32 if n < 2**31 - 1 else np.int64
    counts = np.empty(n, dtype=np.int64)
    # The out-sets go straight into one buffer (about m per row; doubled when ties need more), and the queries
    # run in small chunks: the temporaries of a chunk are then a few MB, below the result's own size.
    didx = np.empty(n * min(int(m) + 1, n), dtype=itype)
    used = 0
    for s in range(0, n, _SPG_CHUNK):
        sel = order[s:s + _SPG_CHUNK]
        c, ids, _ = out_sets(index, P[sel], sel, m, T, workers=workers, ordered=True, weights=mult)
        counts[s:s + len(sel)] = c
        if used + len(ids) > len(didx):
            grown = np.empty(max(2 * len(didx), used + len(ids)), dtype=itype)
            grown[:used] = didx[:used]
            didx = grown
        didx[used:used + len(ids)] = ids
        used += len(ids)
        del c, ids
    return counts, didx[:used]


def expand_locations(P: np.ndarray, H: sp.csr_matrix, group: np.ndarray, mult: np.ndarray, *,
                     max_edges="auto") -> sp.csr_matrix:
    """The row graph of a location graph: rows i != j are joined iff they share a location or their locations
    are joined in H.

    Parameters
    ----------
    P : ndarray, shape (N, k)
        Scaled key vectors of the rows (for the distances).
    H : csr_matrix, shape (L, L)
        Graph between distinct locations (see :func:`location_graph`).
    group : ndarray of int, shape (N,)
        Location of each row, in 0..L-1.
    mult : ndarray of int, shape (L,)
        Rows per location.
    max_edges : int, "auto" or None
        Refuse more undirected edges than this before allocating them (see :func:`proximity_graph`).
    """
    n = len(P)
    max_edges = _check_max_edges(max_edges, n)
    hptr, hidx = H.indptr.astype(np.int64), H.indices.astype(np.int64)
    deg = _assemble.expand_degrees(group, mult, hptr, hidx)
    nnz = int(deg.sum())
    big = int(mult.max()) if len(mult) else 0
    _too_many(nnz // 2, max_edges, f"{n - len(mult):,} of the {n:,} rows repeat another row's key values "
                                   f"(up to {big:,} copies of one location)")
    ptype = np.int32 if max(nnz, n) < 2**31 - 1 else np.int64
    indptr = np.zeros(n + 1, dtype=ptype)
    np.cumsum(deg, out=indptr[1:])
    del deg
    members = np.argsort(group, kind="stable").astype(ptype)
    mptr = np.zeros(len(mult) + 1, dtype=np.int64)
    np.cumsum(mult, out=mptr[1:])
    indices = np.empty(nnz, dtype=ptype)
    _assemble.expand_fill(mptr, members, hptr, hidx, indptr, indices)
    return _csr(_edge_distances(P, indptr, indices), indices, indptr, n)


def location_graph(X, *, m=12, threshold: float = math.inf, scale=None, workers: int = 1,
                   backend: str = "auto") -> tuple[sp.csr_matrix, np.ndarray, np.ndarray]:
    """The SPG in compact form: one node per distinct location (the paper's "distinct node for each distinct
    feature location"), so that any number of coincident rows costs O(distinct locations).

    The row graph of :func:`proximity_graph` is exactly: rows i != j are joined iff
    ``node[i] == node[j]`` (distance 0) or ``{node[i], node[j]}`` is an edge of H (:func:`expand_locations`
    builds it). A location's radius counts all rows, its own copies included, so H is *not* the SPG of the
    distinct locations alone.

    Parameters
    ----------
    X, m, threshold, scale, workers, backend
        As for :func:`proximity_graph`.

    Returns
    -------
    H : scipy.sparse.csr_matrix, shape (L, L), float64
        Symmetric, canonical, data = scaled distances between locations (all > 0).
    node : ndarray of int64, shape (N,)
        Location of each row (numbered in order of first occurrence); -1 for rows with NaN or inf.
    multiplicity : ndarray of int64, shape (L,)
        Rows per location.
    """
    m = check_neighbors(m)
    T = check_threshold(threshold)
    n, P, rows = _finite_scaled(X, scale, stacklevel=3)
    node = np.full(n, -1, dtype=np.int64)
    if len(P) == 0:
        return sp.csr_matrix((0, 0), dtype=np.float64), node, np.zeros(0, np.int64)
    group, first = _locations(P)
    mult = np.bincount(group, minlength=len(first)).astype(np.int64)
    H = _distinct_graph(np.ascontiguousarray(P[first]), mult, m, T, workers, backend, None, len(P))
    node[slice(None) if rows is None else rows] = group
    return H, node, mult


def union_graph(P: np.ndarray, order: np.ndarray, counts: np.ndarray, didx: np.ndarray, *,
                max_edges: int | None = None) -> sp.csr_matrix:
    """The symmetric graph ``j in O(i) or i in O(j)`` from directed sets stored in the row order ``order``.

    Parameters
    ----------
    P : ndarray, shape (n, k)
        Scaled key vectors (for the distances).
    order : ndarray of int, shape (n,)
        ``order[p]`` is the row whose directed set is the p-th stored one.
    counts : ndarray of int, shape (n,)
        Size of each stored set.
    didx : ndarray of int
        The sets, concatenated (row numbers, no self, no repeats).
    max_edges : int or None
        Refuse more undirected edges than this before allocating them.
    """
    itype = np.int32 if len(P) < 2**31 - 1 else np.int64
    return _union(P, order, counts, [np.array(didx, dtype=itype)], max_edges)


def _union(P, order, counts, box: list, max_edges, local_ids: bool = False) -> sp.csr_matrix:
    """:func:`union_graph` on the out-sets ``box.pop()`` (overwritten, and released as soon as used).

    ``local_ids``: the sets already hold storage positions (``p`` for the row ``order[p]``), not row numbers.
    """
    n = len(P)
    order = np.asarray(order, dtype=np.int64)
    itype = np.int32 if n < 2**31 - 1 else np.int64
    pos = np.empty(n, dtype=itype)
    pos[order] = np.arange(n, dtype=itype)
    # Work in the storage (locality) numbering: a row's neighbours are then stored nearby, which keeps the
    # merges in cache; map back to input numbering once at the end (relabelled in place: no second copy).
    local = box.pop()
    if not local_ids:
        _assemble.relabel(local, pos)
    dptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(counts, out=dptr[1:])
    # The reversed sets in one scatter pass, then each row's union as a merge of two sorted lists, in parallel.
    rptr, ridx = _assemble.transpose_sets(dptr, local)
    deg = _assemble.union_sorted_degree(dptr, local, rptr, ridx)
    nnz = int(deg.sum())
    _too_many(nnz // 2, max_edges, f"that is {nnz / max(n, 1):.0f} neighbours per row over {n:,} rows")
    ptype = np.int32 if max(nnz, n) < 2**31 - 1 else np.int64
    indptr_loc = np.zeros(n + 1, dtype=ptype)
    np.cumsum(deg, out=indptr_loc[1:])
    idx_loc = np.empty(nnz, dtype=ptype)
    _assemble.union_sorted_fill(dptr, local, rptr, ridx, indptr_loc, idx_loc)
    del local, dptr, rptr, ridx
    indptr = np.zeros(n + 1, dtype=ptype)
    np.cumsum(deg[pos], out=indptr[1:])
    del deg
    indices = np.empty(nnz, dtype=ptype)
    _assemble.permute_rows(order, pos, indptr_loc, idx_loc, indptr, indices)
    del idx_loc, indptr_loc
    data = _edge_distances(P, indptr, indices)
    return _csr(data, indices, indptr, n)


def _edge_distances(P: np.ndarray, indptr: np.ndarray, indices: np.ndarray) -> np.ndarray:
    data = np.empty(len(indices), dtype=np.float64)
    if P.shape[1] < 8:
        _assemble.row_distances(P, indptr, indices, data)
    else:
        rows = np.repeat(np.arange(len(indptr) - 1), np.diff(indptr))
        data[:] = pair_distances(P, rows, indices)
    return data


def _csr(data, indices, indptr, n) -> sp.csr_matrix:
    G = sp.csr_matrix((data, indices, indptr), shape=(n, n), copy=False)
    G.has_sorted_indices = True  # built sorted and duplicate-free
    G.has_canonical_format = True
    return G


def symmetric_from_pairs(i: np.ndarray, j: np.ndarray, d: np.ndarray, n: int) -> sp.csr_matrix:
    """The symmetric canonical CSR graph of undirected edges ``(i[e], j[e])`` (distinct, i != j) with weight d."""
    rows = np.concatenate([i, j]).astype(np.int64)
    cols = np.concatenate([j, i]).astype(np.int64)
    data = np.concatenate([d, d]).astype(np.float64)
    order = np.lexsort((cols, rows))
    itype = np.int32 if max(n, len(rows)) < 2**31 - 1 else np.int64
    indptr = np.zeros(n + 1, dtype=itype)
    np.cumsum(np.bincount(rows, minlength=n), out=indptr[1:])
    return _csr(data[order], cols[order].astype(itype), indptr, n)


def _expand(G: sp.csr_matrix, rows: np.ndarray, n: int) -> sp.csr_matrix:
    """Place a graph over the kept rows back into the (n, n) graph of all rows (left-out rows empty)."""
    counts = np.zeros(n, dtype=np.int64)
    counts[rows] = np.diff(G.indptr)
    indptr = np.zeros(n + 1, dtype=G.indptr.dtype)
    np.cumsum(counts, out=indptr[1:])
    indices = rows[G.indices].astype(G.indices.dtype)  # rows is increasing, so rows stay sorted
    return _csr(G.data, indices, indptr, n)


# ------------------------------------------------------------------------------------ frame wrapper
def default_key_fields(frame) -> list[str]:
    """The default key fields of a frame.

    Feature tables (read from CSV/TSV/NPY, or any frame with a don't-care entry or without x y z): every field
    that holds no don't-care value in any row. Point clouds: ``x y z``.
    """
    is_table = frame.meta.get("format") in _TABLE_FORMATS or bool(frame.dont_care) or not frame.has_xyz
    if is_table:
        dc = frame.dont_care
        return [name for name in frame.names if name not in dc]
    return ["x", "y", "z"]


def key_matrix(frame, fields: Sequence[str] | None = None, scale: Mapping[str, float] | None = None
               ) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """The key columns of a frame, with one scale per column.

    Parameters
    ----------
    frame : mks.frame.Frame
    fields : sequence of str, optional
        Key fields; default :func:`default_key_fields`. A field of ``count`` components gives that many columns.
    scale : mapping of str to float, optional
        Divisor per key field (default 1).

    Returns
    -------
    X : ndarray, shape (N, k), float64 (unscaled)
    col_scale : ndarray, shape (k,)
    fields : list of str

    Raises
    ------
    InputError
        An unknown key field, or a don't-care value in a key field (naming the first row).
    ConfigError
        A scale for a field that is not a key field, or a scale <= 0.
    """
    names = list(default_key_fields(frame) if fields is None else fields)
    if not names:
        raise InputError(f"no key fields: every field holds a don't-care value; fields are {frame.names}")
    unknown = [f for f in names if f not in frame]
    if unknown:
        raise InputError(f"unknown key field(s) {unknown}; the fields are {frame.names}")
    if len(set(names)) != len(names):
        raise InputError(f"key fields repeat a name: {names}")
    scale = dict(scale or {})
    extra = [f for f in scale if f not in names]
    if extra:
        raise ConfigError(f"scale given for field(s) {extra} that are not key fields {names}")
    cols, col_scale = [], []
    for name in names:
        dc = frame.dont_care.get(name)
        if dc is not None and dc.any():
            row = int(np.flatnonzero(dc)[0])
            raise InputError(f"key field {name!r} holds a don't-care value ('*') in {int(dc.sum())} row(s) "
                             f"(first: row {row}); only model rows may, and not in their key fields")
        arr = np.asarray(frame[name], dtype=np.float64)
        arr = arr.reshape(len(arr), int(np.prod(arr.shape[1:])))
        s = float(scale.get(name, 1.0))
        if not (math.isfinite(s) and s > 0):
            raise ConfigError(f"scale of field {name!r} must be finite and > 0, got {s}")
        cols.append(arr)
        col_scale += [s] * arr.shape[1]
    X = np.concatenate(cols, axis=1) if cols else np.zeros((frame.n, 0))
    return X, np.asarray(col_scale), names


def frame_proximity_graph(frame, *, fields: Sequence[str] | None = None, scale: Mapping[str, float] | None = None,
                          m=12, threshold: float = math.inf, workers: int = 1,
                          max_edges="auto") -> sp.csr_matrix:
    """The SPG of a frame's rows over its key fields (see :func:`key_matrix`, :func:`proximity_graph`)."""
    X, col_scale, _ = key_matrix(frame, fields, scale)
    return proximity_graph(X, m=m, threshold=threshold, scale=col_scale, workers=workers, max_edges=max_edges)


# ------------------------------------------------------------------------------------------ helpers
def edge_pattern(G: sp.spmatrix) -> sp.csr_matrix:
    """The edge structure of a graph as a boolean CSR matrix (True for every stored entry, zeros included)."""
    G = sp.csr_matrix(G)
    return sp.csr_matrix((np.ones(len(G.indices), dtype=bool), G.indices, G.indptr), shape=G.shape)


def neighbor_lists(G: sp.spmatrix) -> list[np.ndarray]:
    """For each row, its neighbours in ascending index order (explicit zero-distance edges included)."""
    G = sp.csr_matrix(G)
    if not G.has_sorted_indices:
        G = G.copy()
        G.sort_indices()
    if G.shape[0] == 0:
        return []
    return np.split(G.indices.astype(np.int64), G.indptr[1:-1])


def connected_components(G: sp.spmatrix) -> tuple[int, np.ndarray]:
    """Connected components of the SPG: ``(n_components, labels)``, labels in order of first row."""
    if G.shape[0] == 0:
        return 0, np.zeros(0, dtype=np.int64)
    n, labels = csgraph.connected_components(edge_pattern(G), directed=False)
    # Relabel so that component ids follow the first row of each component (deterministic).
    first = np.full(n, len(labels))
    np.minimum.at(first, labels, np.arange(len(labels)))
    rank = np.empty(n, dtype=np.int64)
    rank[np.argsort(first)] = np.arange(n)
    return int(n), rank[labels]
