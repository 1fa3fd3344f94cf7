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
"""
from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from mks.errors import ConfigError, InputError
from mks.spatial import _assemble
from mks.spatial.kdtree import CHUNK, KDIndex, as_points, pair_distances

__all__ = ["ExcludedRowsWarning", "proximity_graph", "frame_proximity_graph", "key_matrix", "default_key_fields",
           "neighbor_lists", "edge_pattern", "connected_components", "check_neighbors", "check_threshold",
           "out_sets", "symmetric_from_pairs", "union_graph"]

_TABLE_FORMATS = ("csv", "tsv", "npy")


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
             ordered: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For each query row (an indexed point ``self_ids[q]``), the ids j != self with ``d <= min(r_m, T)``.

    ``index`` is any object with exact ``knn(Q, k, upper_bound=)`` and ``radius(Q, r)`` methods
    (:class:`~mks.spatial.kdtree.KDIndex`, :class:`~mks.spatial.dynamic.DynamicIndex`).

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
    # The (m+1)-th smallest distance counting the point itself (at 0) is the m-th smallest to another point,
    # whichever of several duplicates the index returned first.
    r = np.minimum(D[:, k - 2], T)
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


# -------------------------------------------------------------------------------------------- graphs
def proximity_graph(X, *, m=12, threshold: float = math.inf, scale=None, workers: int = 1,
                    backend: str = "auto") -> sp.csr_matrix:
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

    Returns
    -------
    scipy.sparse.csr_matrix, shape (N, N), float64
        Symmetric and canonical; structure = edges, data = scaled distances, explicit zeros for distance 0.

    Raises
    ------
    ConfigError
        m < 1, T < 0 or a bad scale.
    InputError
        X is not a numeric (N, k) array, or has no columns.
    """
    m = check_neighbors(m)
    T = check_threshold(threshold)
    X = as_points(X, name="X", allow_nonfinite=True)
    n, k = X.shape
    s = _scale_vector(scale, k)
    Xs = X / s if s is not None else X
    if n == 0:
        return sp.csr_matrix((0, 0), dtype=np.float64)
    if k == 0:
        raise InputError("X has no key columns")
    finite = np.isfinite(Xs).all(axis=1)
    rows = None
    if not finite.all():
        rows = np.flatnonzero(finite)
        bad = n - rows.size
        first = int(np.flatnonzero(~finite)[0])
        warnings.warn(f"{bad} row(s) with NaN or inf key values left out of the graph as isolated nodes "
                      f"(first: row {first})", ExcludedRowsWarning, stacklevel=2)
        P = np.ascontiguousarray(Xs[rows])
    else:
        P = np.ascontiguousarray(Xs)
    G = _graph_of_points(P, m, T, workers, backend)
    if rows is not None:
        G = _expand(G, rows, n)
    return G


def _graph_of_points(P: np.ndarray, m: float, T: float, workers: int, backend: str) -> sp.csr_matrix:
    n = len(P)
    if n < 2:
        return sp.csr_matrix((n, n), dtype=np.float64)
    index = KDIndex(P, backend=backend)
    if math.isinf(m) or m >= n - 1:
        i, j, d = index.pairs_within(T)
        return symmetric_from_pairs(i, j, d, n)
    # Query cell by cell: neighbouring queries touch the same tree nodes (3-5x faster on shuffled clouds).
    order = index.tree_order.astype(np.int64)
    itype = np.int32 if n < 2**31 - 1 else np.int64
    counts = np.empty(n, dtype=np.int64)
    chunks = []
    for s in range(0, n, CHUNK):
        sel = order[s:s + CHUNK]
        c, ids, _ = out_sets(index, P[sel], sel, m, T, workers=workers, ordered=True)
        counts[s:s + len(sel)] = c
        chunks.append(ids.astype(itype))
    didx = np.concatenate(chunks) if chunks else np.empty(0, itype)
    del chunks
    return union_graph(P, order, counts, didx)


def union_graph(P: np.ndarray, order: np.ndarray, counts: np.ndarray, didx: np.ndarray) -> sp.csr_matrix:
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
    """
    n = len(P)
    order = np.asarray(order, dtype=np.int64)
    pos = np.empty(n, dtype=np.int64)
    pos[order] = np.arange(n)
    itype = np.int32 if n < 2**31 - 1 else np.int64
    # Work in the storage (locality) numbering: a row's neighbours are then stored nearby, which keeps the
    # membership scans in cache; map back to input numbering once at the end.
    local = pos[didx].astype(itype)
    del didx
    dptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(counts, out=dptr[1:])
    deg = _assemble.union_degree(dptr, local)
    nnz = int(deg.sum())
    ptype = np.int32 if max(nnz, n) < 2**31 - 1 else np.int64
    indptr_loc = np.zeros(n + 1, dtype=ptype)
    np.cumsum(deg, out=indptr_loc[1:])
    idx_loc = np.empty(nnz, dtype=ptype)
    _assemble.union_fill(dptr, local.astype(ptype, copy=False), indptr_loc, idx_loc)
    del local, dptr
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
                          m=12, threshold: float = math.inf, workers: int = 1) -> sp.csr_matrix:
    """The SPG of a frame's rows over its key fields (see :func:`key_matrix`, :func:`proximity_graph`)."""
    X, col_scale, _ = key_matrix(frame, fields, scale)
    return proximity_graph(X, m=m, threshold=threshold, scale=col_scale, workers=workers)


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
