"""A dynamic point index and an incrementally maintained SPG (MKS section V, after Overmars and van Leeuwen).

:class:`DynamicIndex` is the logarithmic method (Bentley-Saxe): static k-d trees
(:class:`~mks.spatial.kdtree.KDIndex`) of sizes about ``buffer_size * 2**level``, at most one per level, plus a
buffer of the newest points (queried through a small tree rebuilt only when it changed). An insert goes to the buffer; a full buffer becomes a level-0 tree and
equal levels merge like a binary counter, so each point is rebuilt O(log n) times. A delete only marks the point
dead; a tree whose dead points outnumber its live ones is rebuilt. Queries visit the largest tree first and the
smaller ones with the distance bound found so far, so the extra trees cost little.

Ids are stable: the i-th inserted point has id i forever (deleted ids are never reused). Answers are exact and
deterministic (ties by id) and equal those of a fresh static index over the surviving points.

:class:`DynamicProximityGraph` keeps, for each live node i, a row of its nearest neighbours (every node within a
radius ``rho_i``, at least m of them or all within T) in flat arrays, so that ``O(i)``, the nodes within
``min(r_m(i), T)``, is a prefix of the row; the SPG edge {i, j} exists iff ``j in O(i)`` or ``i in O(j)``.
Inserting or deleting p changes only the rows with ``d(i, p) <= rho_i``; an insert is merged into them, a delete
removes p from them and only a row left too short is searched again (:mod:`mks.spatial._incremental`,
``docs/spatial.md``).
"""
from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from mks.errors import InputError
from mks.spatial import _incremental as _inc
from mks.spatial.graph import _scale_vector, check_neighbors, check_threshold, union_graph
from mks.spatial.kdtree import CHUNK, REORDER_MIN, KDIndex, as_points, locality_order, sort_rows, \
    widen

__all__ = ["DynamicIndex", "DynamicProximityGraph"]

#: The "m" of a radius graph (m = inf) in the compiled kernels: no row ever reaches it.
_NO_M = 1 << 62
#: Grid cells per cell side c (the bound on the radii of all but the big nodes): finer cells, read only where
#: they come within c of the query, read fewer points than cells of side c.
_SUB = 2


class _Block:
    __slots__ = ("ids", "index", "dead", "_batch", "_mask", "_mask_dead")

    def __init__(self, ids: np.ndarray, points: np.ndarray, leafsize: int):
        self.ids = ids  # ascending, so the tree's ties-by-local-index are ties-by-id
        # Median splits query faster but build slower: worth it only for the big, rarely rebuilt trees.
        # cKDTree: its per-call cost is low, which single-point queries need.
        self.index = KDIndex(points, leafsize=leafsize, balanced=len(ids) >= 1 << 16, backend="scipy")
        self.dead = 0
        self._batch = None
        self._mask = None
        self._mask_dead = -1

    def batch_index(self, alive: np.ndarray):
        """For big query batches on a big tree: a pykdtree index (built once) and the mask of dead points, so
        that dead points cost nothing. ``(None, None)`` where pykdtree is missing."""
        if self._batch is None:
            try:
                self._batch = KDIndex(self.index.points, backend="pykdtree")
            except InputError:
                self._batch = False
        if self._batch is False:
            return None, None
        if self._mask_dead != self.dead:
            self._mask = ~alive[self.ids]
            self._mask_dead = self.dead
        return self._batch, (self._mask if self.dead else None)


class DynamicIndex:
    """Points with stable ids under insert and delete, with exact k-NN and radius queries.

    Parameters
    ----------
    dim : int
        Number of coordinates per point.
    buffer_size : int
        Points kept in the brute-force buffer before they become a tree.
    leafsize : int
        Bucket size of the trees.
    """

    def __init__(self, dim: int, *, buffer_size: int = 1024, leafsize: int = 16):
        if int(dim) < 1:
            raise InputError(f"dim must be >= 1, got {dim}")
        if int(buffer_size) < 1:
            raise InputError(f"buffer_size must be >= 1, got {buffer_size}")
        self.dim = int(dim)
        self.buffer_size = int(buffer_size)
        self.leafsize = int(leafsize)
        self._X = np.empty((1024, self.dim))
        self._alive = np.zeros(1024, dtype=bool)
        self._level = np.full(1024, -2, dtype=np.int16)  # -1 buffer, >= 0 tree level, -2 unused/dead
        self._next = 0
        self._n_alive = 0
        self._buf = np.empty(self.buffer_size, dtype=np.int64)
        self._nbuf = 0
        self._levels: list[_Block | None] = []
        self._buf_block: _Block | None = None  # the buffer as a small tree, built on demand for queries
        self._merged: _Block | None = None  # all trees but the largest as one, for large query batches

    # ------------------------------------------------------------------------------------------ state
    def __len__(self) -> int:
        return self._n_alive

    def __contains__(self, i) -> bool:
        return 0 <= int(i) < self._next and bool(self._alive[int(i)])

    @property
    def ids(self) -> np.ndarray:
        """Ids of the live points, ascending."""
        return np.flatnonzero(self._alive[:self._next])

    def points(self, ids=None) -> np.ndarray:
        """Coordinates of live points (all of them, in id order, by default), shape (n, dim)."""
        ids = self.ids if ids is None else self._check_ids(ids)
        return self._X[ids].copy()

    @property
    def n_trees(self) -> int:
        return sum(b is not None for b in self._levels)

    def _grow(self, need: int) -> None:
        cap = len(self._alive)
        if need <= cap:
            return
        new = max(need, 2 * cap)
        X = np.empty((new, self.dim))
        X[:self._next] = self._X[:self._next]
        self._X = X
        self._alive = np.concatenate([self._alive, np.zeros(new - cap, dtype=bool)])
        self._level = np.concatenate([self._level, np.full(new - cap, -2, dtype=np.int16)])

    def _check_ids(self, ids) -> np.ndarray:
        arr = np.atleast_1d(np.asarray(ids))
        if arr.dtype.kind not in "iu":
            raise InputError(f"ids must be integers, got dtype {arr.dtype}")
        arr = arr.astype(np.int64)
        bad = (arr < 0) | (arr >= self._next)
        if not bad.any():
            bad = ~self._alive[arr]
        if bad.any():
            raise InputError(f"id {int(arr[np.flatnonzero(bad)[0]])} is not a live point of the index")
        return arr

    # ----------------------------------------------------------------------------------------- insert
    def insert(self, point) -> int:
        """Insert one point; returns its id."""
        p = np.asarray(point, dtype=np.float64)
        if p.shape != (self.dim,):
            raise InputError(f"point must have shape ({self.dim},), got {p.shape}")
        values = p.tolist()
        if not all(map(math.isfinite, values)):  # cheaper than numpy for a handful of numbers
            raise InputError(f"point holds NaN or inf: {values}")
        i = self._next
        if i >= len(self._alive):
            self._grow(i + 1)
        self._X[i] = p
        self._alive[i] = True
        self._level[i] = -1
        self._next = i + 1
        self._n_alive += 1
        self._buf[self._nbuf] = i
        self._nbuf += 1
        self._buf_block = self._merged = None
        if self._nbuf == self.buffer_size:
            self._flush()
        return i

    def insert_batch(self, points) -> np.ndarray:
        """Insert many points; returns their ids (consecutive)."""
        P = as_points(points, name="points", dim=self.dim)
        n = len(P)
        start = self._next
        if n == 0:
            return np.zeros(0, np.int64)
        self._grow(start + n)
        ids = np.arange(start, start + n, dtype=np.int64)
        self._X[start:start + n] = P
        self._alive[start:start + n] = True
        self._next += n
        self._n_alive += n
        if self._nbuf + n < self.buffer_size:
            self._buf[self._nbuf:self._nbuf + n] = ids
            self._level[ids] = -1
            self._nbuf += n
            self._buf_block = self._merged = None
        else:
            level = max(0, int(math.ceil(math.log2(max(n, 1) / self.buffer_size))))
            self._merge_into(ids, level)
        return ids

    def _flush(self) -> None:
        ids = self._buf[:self._nbuf].copy()
        self._nbuf = 0
        self._buf_block = self._merged = None
        self._merge_into(ids, 0)

    def _merge_into(self, ids: np.ndarray, level: int) -> None:
        # Binary-counter carry: merge with every occupied level from ``level`` up, then rebuild once.
        parts = [ids]
        while level < len(self._levels) and self._levels[level] is not None:
            blk = self._levels[level]
            parts.append(blk.ids[self._alive[blk.ids]] if blk.dead else blk.ids)
            self._levels[level] = None
            level += 1
        merged = np.sort(np.concatenate(parts)) if len(parts) > 1 else ids
        while len(self._levels) <= level:
            self._levels.append(None)
        self._levels[level] = _Block(merged, self._X[merged], self.leafsize)
        self._level[merged] = level
        self._merged = None

    # ----------------------------------------------------------------------------------------- delete
    def delete(self, ids) -> None:
        """Delete points by id (one id or an array); an unknown or already deleted id is an error."""
        if isinstance(ids, (int, np.integer)):
            self._delete_one(int(ids))
            return
        arr = np.unique(self._check_ids(ids))
        levels = self._level[arr]
        self._alive[arr] = False
        self._level[arr] = -2
        self._n_alive -= len(arr)
        inbuf = arr[levels == -1]
        if inbuf.size:
            buf = self._buf[:self._nbuf]
            keep = buf[~np.isin(buf, inbuf)]
            self._nbuf = len(keep)
            self._buf[:self._nbuf] = keep
            self._buf_block = self._merged = None
        for lev, cnt in zip(*np.unique(levels[levels >= 0], return_counts=True)):
            self._mark_dead(int(lev), int(cnt))

    def _delete_one(self, i: int) -> None:
        if not (0 <= i < self._next and self._alive[i]):
            raise InputError(f"id {i} is not a live point of the index")
        lev = int(self._level[i])
        self._alive[i] = False
        self._level[i] = -2
        self._n_alive -= 1
        if lev == -1:
            nb = self._nbuf
            at = int(np.flatnonzero(self._buf[:nb] == i)[0])
            self._buf[at] = self._buf[nb - 1]
            self._nbuf = nb - 1
            self._buf_block = self._merged = None
        else:
            self._mark_dead(lev, 1)

    def _mark_dead(self, lev: int, count: int) -> None:
        self._merged = None
        blk = self._levels[lev]
        blk.dead += count
        if 2 * blk.dead > len(blk.ids):  # mostly dead: rebuild from the live points
            live = blk.ids[self._alive[blk.ids]]
            self._levels[lev] = _Block(live, self._X[live], self.leafsize) if live.size else None

    # ---------------------------------------------------------------------------------------- queries
    def _blocks_by_size(self, n_queries: int = 1) -> list[_Block]:
        blocks = sorted((b for b in self._levels if b is not None), key=lambda b: -len(b.ids))
        if self._nbuf:
            if self._buf_block is None:
                ids = np.sort(self._buf[:self._nbuf])
                self._buf_block = _Block(ids, self._X[ids], self.leafsize)
            blocks.append(self._buf_block)
        if len(blocks) > 2:
            # A big query batch pays each small tree's per-query cost: one tree of all small ones (cached until
            # the next change) is cheaper once the batch outgrows its build cost (~1/4 query per point).
            small = sum(len(b.ids) - b.dead for b in blocks[1:])
            if self._merged is not None or 4 * n_queries * (len(blocks) - 2) >= small:
                if self._merged is None:
                    ids = np.sort(np.concatenate([b.ids[self._alive[b.ids]] for b in blocks[1:]]))
                    self._merged = _Block(ids, self._X[ids], self.leafsize)
                blocks = [blocks[0], self._merged]
        return blocks

    def knn(self, queries, k: int, *, upper_bound: float = math.inf, workers: int = 1, reorder: bool = True
            ) -> tuple[np.ndarray, np.ndarray]:
        """The k nearest live points of each query row, exactly; see :meth:`KDIndex.knn`. Returns (D, ids)."""
        Q = as_points(queries, name="queries", dim=self.dim)
        k = int(k)
        D = np.full((len(Q), k), np.inf)
        I = np.full((len(Q), k), -1, dtype=np.int64)
        if k <= 0 or len(Q) == 0 or self._n_alive == 0:
            return D, I
        if reorder and len(Q) >= REORDER_MIN:  # same answers; consecutive queries then share tree nodes
            order = locality_order(Q)
            Q = Q[order]
        else:
            order = None
        blocks = self._blocks_by_size(len(Q))
        for s in range(0, len(Q), CHUNK):
            D[s:s + CHUNK], I[s:s + CHUNK] = self._knn_chunk(Q[s:s + CHUNK], k, float(upper_bound), blocks,
                                                             workers)
        if order is not None:
            D[order], I[order] = D.copy(), I.copy()
        return D, I

    def _knn_chunk(self, Q, k, upper_bound, blocks, workers):
        parts_D, parts_I = [], []
        ub = upper_bound
        lim = None
        qtree = None
        for b, blk in enumerate(blocks):
            if b == 0:
                d, i = self._block_knn(blk, Q, k, ub, workers)
                # The largest tree's k-th distances bound the answer: the other trees are searched only
                # that far, which makes them cheap.
                lim = np.minimum(d[:, k - 1], upper_bound)
                ub = min(upper_bound, float(lim.max()))
            elif len(Q) >= REORDER_MIN and math.isfinite(ub):
                # Many queries, a small tree: one dual-tree join finds all (query, point) pairs within the
                # bound, instead of paying a tree query per row.
                if qtree is None:
                    qtree = cKDTree(Q)
                d, i = self._join(qtree, Q, blk, lim, ub)
            else:
                d, i = self._block_knn(blk, Q, k, ub, workers)
                used = (i >= 0).any(axis=0)
                d, i = d[:, used], i[:, used]
            parts_D.append(d)
            parts_I.append(i)
        if len(parts_D) == 1:
            return parts_D[0], parts_I[0]
        D, I = sort_rows(np.concatenate(parts_D, axis=1), np.concatenate(parts_I, axis=1))
        return D[:, :k].copy(), I[:, :k].copy()

    def _join(self, qtree, Q, blk, lim, ub):
        """Live points of ``blk`` within ``lim[q]`` of each query row q, padded to a (Q, width) array."""
        pairs = qtree.sparse_distance_matrix(blk.index.tree, float(widen(ub)), output_type="ndarray")
        rows = pairs["i"].astype(np.int64)
        g = blk.ids[pairs["j"]]
        diff = self._X[g] - Q[rows]
        d = np.sqrt((diff * diff).sum(axis=-1))
        keep = self._alive[g] & (d <= lim[rows])
        rows, g, d = rows[keep], g[keep], d[keep]
        counts = np.bincount(rows, minlength=len(Q))
        width = int(counts.max()) if counts.size else 0
        D = np.full((len(Q), width), np.inf)
        I = np.full((len(Q), width), -1, dtype=np.int64)
        if width:
            order = np.argsort(rows, kind="stable")
            rows, g, d = rows[order], g[order], d[order]
            col = np.arange(len(rows)) - np.repeat(np.cumsum(counts) - counts, counts)
            D[rows, col] = d
            I[rows, col] = g
        return D, I

    def _block_knn(self, blk, Q, k, ub, workers):
        size = len(blk.ids)
        if len(Q) >= 4096 and size >= 1 << 16:
            index, mask = blk.batch_index(self._alive)
            if index is not None:
                d, i = index.knn(Q, k, upper_bound=ub, workers=workers, mask=mask, reorder=False)
                return d, np.where(i >= 0, blk.ids[np.maximum(i, 0)], -1)
        # Over-fetch by the expected number of dead points; rows that still fall short are asked again.
        slack = 0 if blk.dead == 0 else int(math.ceil(k * blk.dead / max(size - blk.dead, 1))) + 1
        kb = min(size, k + slack)
        outD = np.full((len(Q), k), np.inf)
        outI = np.full((len(Q), k), -1, dtype=np.int64)
        pending = np.arange(len(Q))
        while pending.size:
            d, i = blk.index.knn(Q[pending], kb, upper_bound=ub, workers=workers, reorder=False)
            g = np.where(i >= 0, blk.ids[np.maximum(i, 0)], -1)
            live = (g >= 0) & self._alive[np.maximum(g, 0)]
            if not live.all():
                # Drop dead entries, keeping the (distance, id) order of the rest (a stable bool sort).
                order = np.argsort(~live, axis=1, kind="stable")
                d = np.take_along_axis(np.where(live, d, np.inf), order, axis=1)
                g = np.take_along_axis(np.where(live, g, -1), order, axis=1)
            ok = (live.sum(axis=1) >= k) | (i[:, -1] < 0) | (kb >= size)
            w = min(k, kb)
            outD[pending[ok], :w] = d[ok, :w]
            outI[pending[ok], :w] = g[ok, :w]
            pending = pending[~ok]
            kb = min(2 * kb, size)
        return outD, outI

    def radius(self, queries, r, *, workers: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All live points within ``r`` of each query row, exactly; see :meth:`KDIndex.radius`."""
        Q = as_points(queries, name="queries", dim=self.dim)
        r = np.broadcast_to(np.asarray(r, dtype=np.float64), (len(Q),))
        if np.any(r < 0) or np.isnan(r).any():
            raise InputError("radius must be >= 0")
        rows, ids, dists = [], [], []
        for blk in self._blocks_by_size(len(Q)):
            indptr, i, d = blk.index.radius(Q, r, workers=workers)
            g = blk.ids[i]
            live = self._alive[g]
            rows.append(np.repeat(np.arange(len(Q)), np.diff(indptr))[live])
            ids.append(g[live])
            dists.append(d[live])
        rows = np.concatenate(rows) if rows else np.zeros(0, np.int64)
        ids = np.concatenate(ids) if ids else np.zeros(0, np.int64)
        dists = np.concatenate(dists) if dists else np.zeros(0)
        order = np.lexsort((ids, dists, rows))
        indptr = np.zeros(len(Q) + 1, dtype=np.int64)
        np.cumsum(np.bincount(rows, minlength=len(Q)), out=indptr[1:])
        return indptr, ids[order].astype(np.int64), dists[order]


class DynamicProximityGraph:
    """The SPG of a changing point set, updated locally after inserts and deletes.

    Inserts and deletes are recorded at once (ids are assigned, bad ids refused) and applied together at the
    next query (:meth:`neighbors`, :meth:`to_csr`, :attr:`ids`, :attr:`index`) or :meth:`commit`; the graph is
    the same as if each had been applied alone.

    Each node keeps a row of its nearest neighbours (every node within a radius ``rho_i``, at least m of them
    or all within T) in flat arrays; an insert enters the rows whose radius reaches it, a delete leaves the
    rows that hold it, and only a row left with fewer than m nodes is searched again (see
    :mod:`mks.spatial._incremental`). The out-set ``O(i)`` is a prefix of the row.

    Parameters
    ----------
    dim : int
        Number of key columns.
    m : int or inf
        Neighbours per node (ties included), as in :func:`~mks.spatial.graph.proximity_graph`.
    threshold : float
        Distance threshold T on scaled distances.
    scale : float or array_like, shape (dim,), optional
        Divisor per key column.
    buffer_size : int
        Passed to :class:`DynamicIndex` (the :attr:`index` kept beside the graph).
    slack : int
        Extra neighbours kept per row beyond m, so that most deletes need no new search (rows are m + slack
        long; a larger slack means fewer searches but more rows touched per insert).
    """

    def __init__(self, dim: int, *, m=12, threshold: float = math.inf, scale=None, buffer_size: int = 256,
                 slack: int = 4):
        self.m = check_neighbors(m)
        self.threshold = check_threshold(threshold)
        self._scale = _scale_vector(scale, int(dim))
        if int(slack) < 0:
            raise InputError(f"slack must be >= 0, got {slack}")
        self._index = DynamicIndex(dim, buffer_size=buffer_size)
        self._dim = int(dim)
        self._T = float(self.threshold)
        finite_m = not math.isinf(self.m)
        self._mi = int(self.m) if finite_m else _NO_M
        # Candidates per k-NN search: the row (m + slack) plus one, to see whether the cut splits a tie.
        self._k1 = int(self.m) + int(slack) + 1 if finite_m else 0
        self._width = int(self.m) + int(slack) if finite_m else 16
        # Per node (capacity grows by doubling): coordinates, liveness, row (width + 1 slots: an insert may
        # overfill a row by one before it is cut), row length and radius (-1: no row yet).
        self._X = np.empty((0, self._dim))
        self._alive = np.zeros(0, dtype=bool)
        self._big = np.zeros(0, dtype=bool)
        self._Lid = np.empty((0, self._width + 1), dtype=np.int64)
        self._Ld = np.empty((0, self._width + 1))
        self._cnt = np.zeros(0, dtype=np.int64)
        self._rho = np.zeros(0)
        self._n_ids = 0  # ids below this are committed
        self._n_live = 0
        # Changes wait here until the next query (or commit).
        self._new: list[np.ndarray] = []
        self._singles: list[list[float]] = []
        self._n_new = 0
        self._gone: set[int] = set()
        # The grid: a main part (rebuilt now and then) and the nodes inserted since (rebuilt at each commit).
        self._main = None
        self._recent = None
        self._recent_ids = np.zeros(0, np.int64)
        self._ncells = 0
        self._grid_dead = 0
        self._origin = np.zeros(self._dim)
        self._c = 1.0
        self._h = 1.0 / _SUB
        self._bigids = np.zeros(0, np.int64)
        self._nbig_tuned = 0

    def __len__(self) -> int:
        return self._n_live + self._n_new - len(self._gone)

    @property
    def index(self) -> DynamicIndex:
        """The dynamic index of the live points (pending changes applied first)."""
        self.commit()
        return self._index

    @property
    def ids(self) -> np.ndarray:
        """Ids of the live nodes, ascending."""
        self.commit()
        return np.flatnonzero(self._alive[:self._n_ids])

    def _scaled(self, points) -> np.ndarray:
        P = as_points(points, name="points", dim=self._dim)
        return P / self._scale if self._scale is not None else P

    # --------------------------------------------------------------------------------------- updates
    def insert(self, points) -> np.ndarray:
        """Insert points (shape (dim,) or (n, dim)); returns their ids (consecutive insertion numbers)."""
        if type(points) is np.ndarray and points.shape == (self._dim,) and points.dtype == np.float64:
            # One point, the common case of a stream: checked without the general conversion and kept as a
            # list until the batch is applied (scaled then, with the same division).
            values = points.tolist()
            if not all(map(math.isfinite, values)):
                raise InputError(f"points hold NaN or inf: {values}")
            i = self._n_ids + self._n_new
            self._singles.append(values)
            self._n_new += 1
            return np.arange(i, i + 1)
        P = self._scaled(points)
        start = self._n_ids + self._n_new
        if len(P):
            self._flush_singles()
            self._new.append(P)
            self._n_new += len(P)
        return np.arange(start, start + len(P), dtype=np.int64)

    def _flush_singles(self) -> None:
        if self._singles:
            P = np.array(self._singles, dtype=np.float64).reshape(-1, self._dim)
            self._new.append(P / self._scale if self._scale is not None else P)
            self._singles = []

    def delete(self, ids) -> None:
        """Delete nodes by id (one id or an array); an unknown or already deleted id is an error."""
        base = self._n_ids
        if isinstance(ids, (int, np.integer)) and not isinstance(ids, bool):
            i = int(ids)
            if not ((0 <= i < base and self._alive[i]) or base <= i < base + self._n_new) or i in self._gone:
                raise InputError(f"id {i} is not a live point of the index")
            self._gone.add(i)
            return
        arr = np.atleast_1d(np.asarray(ids))
        if arr.dtype.kind not in "iu":
            raise InputError(f"ids must be integers, got dtype {arr.dtype}")
        arr = np.unique(arr.astype(np.int64))
        for i in arr.tolist():
            live = (0 <= i < base and self._alive[i]) or base <= i < base + self._n_new
            if not live or i in self._gone:
                raise InputError(f"id {i} is not a live point of the index")
        self._gone.update(arr.tolist())

    def commit(self) -> None:
        """Apply the pending inserts and deletes (queries do this themselves).

        The SPG is a function of the point set, so a batch is applied as its deletes of old points, then its
        inserts of the points that survive it; each step keeps every row's invariants."""
        if not self._n_new and not self._gone:
            return
        base = self._n_ids
        self._flush_singles()
        P = np.concatenate(self._new) if len(self._new) > 1 else (
            self._new[0] if self._new else np.zeros((0, self._dim)))
        gone = np.fromiter(self._gone, dtype=np.int64, count=len(self._gone))
        gone.sort()
        self._new, self._n_new, self._gone = [], 0, set()
        n_new = len(P)
        # The index beside the graph: the same ids, so it replays the batch as it came.
        if n_new:
            self._index.insert_batch(P)
        if len(gone):
            self._index.delete(gone)
        keep_new = np.ones(n_new, dtype=bool)
        keep_new[gone[gone >= base] - base] = False
        old_gone = gone[gone < base]
        self._reserve(base + n_new)
        self._X[base:base + n_new] = P
        self._rho[base:base + n_new] = -1.0
        self._cnt[base:base + n_new] = 0
        self._n_ids = base + n_new
        new_ids = base + np.flatnonzero(keep_new)
        n_after = self._n_live - len(old_gone) + len(new_ids)
        if self._main is None or 4 * (len(new_ids) + len(old_gone)) > max(n_after, 1):
            # A large batch (or the first): every row afresh, from one static tree.
            self._alive[old_gone] = False
            self._alive[new_ids] = True
            self._cnt[old_gone] = 0
            self._n_live = n_after
            self._rebuild_rows()
            return
        # Deletes: the old points leave the rows that hold them (those rows keep their radius).
        affected = np.zeros(0, np.int64)
        if len(old_gone):
            self._alive[old_gone] = False
            self._cnt[old_gone] = 0
            self._rho[old_gone] = -1.0
            self._grid_dead += len(old_gone)
            q, tgt, _ = self._stab(np.ascontiguousarray(self._X[old_gone]), old_gone)
            _inc.remove_from_rows(tgt, old_gone[q], self._Lid, self._Ld, self._cnt)
            affected = tgt  # with repeats: filtered before they are made unique
        self._n_live = n_after
        # Inserts: the new points enter the grid (without rows yet), then the rows whose radius reaches them.
        if len(new_ids):
            self._alive[new_ids] = True
            self._recent_ids = np.concatenate([self._recent_ids[self._alive[self._recent_ids]], new_ids])
            # Past SMALL recent points the recent grid would cost every query a second set of cell lookups:
            # one grid again instead (O(n), a few ms at 100k nodes).
            if len(self._recent_ids) > _inc.SMALL or 2 * self._grid_dead > n_after:
                self._build_grid(retune=False)
            else:
                self._recent = _inc.grid_build(self._X, self._recent_ids, self._origin, 1.0 / self._h)
                self._count_cells()
            q, tgt, d = self._stab(np.ascontiguousarray(self._X[new_ids]), new_ids)
            if len(tgt):
                order = np.argsort(tgt)  # row by row: each row's cache lines once (any order is exact)
                tgt, src, d = tgt[order], new_ids[q[order]], d[order]
                e = _inc.add_to_rows(0, tgt, src, d, self._Lid, self._Ld, self._cnt, self._rho, self._mi,
                                     self._width)
                while e >= 0:  # a tie group longer than the rows: widen them all and go on
                    self._widen(2 * self._width)
                    e = _inc.add_to_rows(e + 1, tgt, src, d, self._Lid, self._Ld, self._cnt, self._rho,
                                         self._mi, self._width)
        # Rows left short by the deletes (and not refilled by the inserts) are searched again, with the new ones.
        if len(affected):
            short = np.unique(affected[self._alive[affected] & (self._cnt[affected] < self._mi)
                                       & (self._rho[affected] < self._T)])
            todo = np.concatenate([new_ids, short]) if len(short) else new_ids
        else:
            todo = new_ids
        if len(todo):
            self._compute_rows(todo)
        self._update_big()

    # ----------------------------------------------------------------------------------- internals
    def _reserve(self, need: int) -> None:
        cap = len(self._alive)
        if need <= cap:
            return
        new = max(need, 2 * cap, 1024)
        w = self._Lid.shape[1]

        def grow(a, fill, shape_tail=()):
            out = np.full((new,) + shape_tail, fill, dtype=a.dtype)
            out[:cap] = a
            return out

        self._X = grow(self._X, 0.0, (self._dim,))
        self._alive = grow(self._alive, False)
        self._big = grow(self._big, False)
        self._Lid = grow(self._Lid, -1, (w,))
        self._Ld = grow(self._Ld, np.inf, (w,))
        self._cnt = grow(self._cnt, 0)
        self._rho = grow(self._rho, -1.0)

    def _widen(self, width: int) -> None:
        if width <= self._width:
            return
        n, w = self._Lid.shape
        Lid = np.full((n, width + 1), -1, dtype=np.int64)
        Ld = np.full((n, width + 1), np.inf)
        Lid[:, :w] = self._Lid
        Ld[:, :w] = self._Ld
        self._Lid, self._Ld, self._width = Lid, Ld, int(width)

    def _count_cells(self) -> None:
        k = self._dim + 1
        self._ncells = int((self._main[0][:, k] > 0).sum()) + int((self._recent[0][:, k] > 0).sum())

    def _build_grid(self, retune: bool) -> None:
        """The grid over all live nodes (nothing recent); with ``retune``, the cell side from the radii."""
        live = np.flatnonzero(self._alive[:self._n_ids])
        if retune or self._main is None:
            X = self._X[live]
            lo = X.min(axis=0) if len(live) else np.zeros(self._dim)
            ext = float((X.max(axis=0) - lo).max()) if len(live) else 0.0
            c = self._cell_side(self._rho[live])
            # Above 1e-9 of the extent: cell numbers stay far from float64 rounding.
            floor = 1e-9 * max(ext, float(np.abs(lo).max()) if len(live) else 0.0) + 1e-300
            if not c > 0:
                c = ext / max(len(live), 1) ** (1.0 / self._dim)
            self._c = max(c, floor)
            self._h = self._c / _SUB
            self._origin = np.ascontiguousarray(lo, dtype=np.float64)
        self._main = _inc.grid_build(self._X, live, self._origin, 1.0 / self._h)
        self._recent_ids = np.zeros(0, np.int64)
        self._recent = _inc.grid_build(self._X, self._recent_ids, self._origin, 1.0 / self._h)
        self._grid_dead = 0
        self._count_cells()
        self._refresh_big()
        if retune:
            self._nbig_tuned = len(self._bigids)

    def _cell_side(self, r: np.ndarray) -> float:
        """The cell side that minimises the expected work of a stab query: the nodes read in the 3^dim cells
        around it (about ``row length * (3 c)^dim / ball volume(rho_i)`` under locally even density) plus one
        distance per big node (radius above the side)."""
        fin = np.sort(r[np.isfinite(r) & (r > 0)])
        if not fin.size:
            return 0.0
        d = self._dim
        # Nodes within a radius: about a row's length (with m = inf, the rows' mean).
        live = self._alive[:self._n_ids]
        per_node = float(self._width) if self._mi != _NO_M else float(np.mean(self._cnt[:self._n_ids][live]))
        ball = math.pi ** (d / 2) / math.gamma(d / 2 + 1)
        # Mean of rho^-d over the nodes, in units of the median radius (no overflow for tiny radii).
        med = float(fin[len(fin) // 2])
        inv = float(np.mean((med / fin) ** d))
        top = min(len(fin), 4096)
        cand = fin[len(fin) - top:] / _inc.BIG_FRACTION  # sides leaving 0 .. top - 1 nodes big
        nbig = top - 1 - np.arange(top)
        cost = max(per_node, 1.0) * 3.0 ** d / ball * inv * (cand / med) ** d + 1.5 * nbig
        return float(cand[int(np.argmin(cost))])

    def _refresh_big(self) -> None:
        """Flag the nodes whose radius the cells do not bound (the stab query checks them one by one)."""
        n = self._n_ids
        big = self._alive[:n] & (self._rho[:n] > _inc.BIG_FRACTION * self._c)
        self._big[:n] = big
        self._bigids = np.flatnonzero(big)

    def _update_big(self) -> None:
        self._refresh_big()
        if len(self._bigids) > 2 * self._nbig_tuned + 64:
            # The radii grew past the cells: a new cell side, a new grid.
            self._build_grid(retune=True)

    def _grid_state(self):
        """Per grid entry (main, recent): the stab radius of a live node with a row that the grid bounds,
        -1 for other live nodes, -3 for dead ones (see :data:`mks.spatial._incremental.DEAD`)."""
        n = self._n_ids
        S = np.where(self._big[:n] | (self._rho[:n] < 0), -1.0, self._rho[:n])
        S[~self._alive[:n]] = -3.0
        return S[self._main[1]], S[self._recent[1]]

    def _stab(self, Q: np.ndarray, qids: np.ndarray):
        """Pairs (query row, live node i, distance) with ``d(i, Q[row]) <= rho_i`` (node qids[row] left out)."""
        SA, SB = self._grid_state()
        bigids = self._bigids
        bigr = np.where(self._alive[bigids], self._rho[bigids], -1.0)
        nq = len(Q)
        inv_h = 1.0 / self._h
        # One pass with room for about two rows a query; the few queries that stab more are asked again.
        room = 2 * self._width + 8
        counts = np.empty(nq, np.int64)
        caps = np.full(nq, room, np.int64)
        offsets = np.arange(nq, dtype=np.int64) * room
        tgt = np.empty(nq * room, np.int64)
        d = np.empty(nq * room)
        _inc.stab(Q, qids, self._main, self._recent, SA, SB, bigids, bigr, self._X, self._origin, inv_h, _SUB,
                  offsets, caps, tgt, d, counts)
        over = np.flatnonzero(counts > room)
        if len(over):
            extra = counts[over]
            eoff = np.zeros(len(over), np.int64)
            np.cumsum(extra[:-1], out=eoff[1:])
            etgt = np.empty(int(extra.sum()), np.int64)
            ed = np.empty(int(extra.sum()))
            _inc.stab(np.ascontiguousarray(Q[over]), qids[over], self._main, self._recent, SA, SB, bigids, bigr,
                      self._X, self._origin, inv_h, _SUB, eoff, extra, etgt, ed, np.empty(len(over), np.int64))
        short = np.minimum(counts, room)
        keep = np.arange(room)[None, :] < short[:, None]
        rows = np.repeat(np.arange(nq), short)
        tgt, d = tgt.reshape(nq, room)[keep], d.reshape(nq, room)[keep]
        if len(over):
            ok = counts[rows] <= room
            rows = np.concatenate([rows[ok], np.repeat(over, extra)])
            tgt = np.concatenate([tgt[ok], etgt])
            d = np.concatenate([d[ok], ed])
        return rows, tgt, d

    def _cap(self) -> int:
        return min(self._k1, max(self._n_live, 1))

    def _compute_rows(self, ids: np.ndarray) -> None:
        """Fresh rows for the nodes ``ids`` from k-NN searches on the grid."""
        nq = len(ids)
        Q = np.ascontiguousarray(self._X[ids])
        cap = self._cap()
        cnt = np.zeros(nq, np.int64)
        rho = np.zeros(nq)
        rad = np.full(nq, self._T)
        if self._mi != _NO_M:
            bd = np.empty((nq, cap))
            bi = np.empty((nq, cap), np.int64)
            nfound = np.empty(nq, np.int64)
            SA, SB = self._grid_state()
            _inc.knn_rows(Q, ids, self._main, self._recent, self._ncells, SA, SB, self._origin, 1.0 / self._h,
                          self._h, self._T, cap, self._mi, bd, bi, nfound, cnt, rho, rad)
        else:
            bd = np.empty((nq, 0))
            bi = np.empty((nq, 0), np.int64)
        self._store(ids, Q, bd, bi, cnt, rho, rad)

    def _store(self, ids, Q, bd, bi, cnt, rho, rad) -> None:
        """Write rows: from the candidates where ``rad < 0``, else from a radius search of radius ``rad``."""
        sel = np.flatnonzero(rad >= 0)
        if len(sel):
            SA, SB = self._grid_state()
            width = max(self._width, 1)
            while True:
                out_d = np.empty((len(sel), width))
                out_i = np.empty((len(sel), width), np.int64)
                out_n = np.empty(len(sel), np.int64)
                _inc.radius_rows(np.ascontiguousarray(Q[sel]), ids[sel], self._main, self._recent, self._ncells,
                                 SA, SB, self._origin, 1.0 / self._h, rad[sel], width, out_d, out_i, out_n)
                if out_n.max() <= width:
                    break
                width = int(out_n.max())
            cnt[sel] = out_n
            rho[sel] = rad[sel]
        top = int(cnt.max()) if len(cnt) else 0
        if top > self._width:
            self._widen(max(top, 2 * self._width))
        rest = np.flatnonzero(rad < 0)
        if len(rest):
            _inc.store_rows(ids[rest], bd[rest], bi[rest], cnt[rest], rho[rest], self._Lid, self._Ld, self._cnt,
                            self._rho)
        if len(sel):
            _inc.store_rows(ids[sel], out_d, out_i, cnt[sel], rho[sel], self._Lid, self._Ld, self._cnt, self._rho)

    def _rebuild_rows(self) -> None:
        """Every row from scratch: one static tree's k-NN, then the grid tuned to the new radii."""
        live = np.flatnonzero(self._alive[:self._n_ids])
        n = len(live)
        self._rho[:self._n_ids] = -1.0
        if n == 0:
            self._main = None
            self._update_big()
            return
        P = np.ascontiguousarray(self._X[live])
        cap = self._cap()
        cnt = np.zeros(n, np.int64)
        rho = np.full(n, self._T)
        rad = np.full(n, self._T)
        bd = np.empty((n, 0))
        bi = np.empty((n, 0), np.int64)
        if self._mi != _NO_M:
            D, I = KDIndex(P).knn(P, cap + 1, upper_bound=self._T)
            # Drop each row's own entry (found first unless duplicates with lower ids crowd it out).
            own = I == np.arange(n)[:, None]
            has = own.any(axis=1)
            keep = ~own
            keep[~has, cap] = False
            bd = D[keep].reshape(n, cap)
            bi = I[keep].reshape(n, cap)
            nfound = (bi >= 0).sum(axis=1).astype(np.int64)
            bi = np.where(bi >= 0, live[np.maximum(bi, 0)], -1)
            _inc.decide_rows(bd, nfound, cap, self._mi, self._T, cnt, rho, rad)
        self._rho[live] = np.where(rad < 0, rho, self._T if self._mi == _NO_M else -1.0)
        self._build_grid(retune=True)
        self._store(live, P, bd, bi, cnt, rho, rad)
        self._update_big()

    # --------------------------------------------------------------------------------------- queries
    def _radii(self, ids: np.ndarray) -> np.ndarray:
        out = np.empty(len(ids))
        _inc.out_radii(ids, self._Ld, self._cnt, self._mi, self._T, out)
        return out

    def neighbors(self, i: int) -> np.ndarray:
        """Neighbours of node i, ascending ids."""
        self.commit()
        i = int(self._index._check_ids(i)[0])
        r = self._radii(np.array([i]))[0]
        row = self._Lid[i, :self._cnt[i]]
        own = row[self._Ld[i, :self._cnt[i]] <= r]
        _, into, d = self._stab(np.ascontiguousarray(self._X[i:i + 1]), np.array([i]))
        into = into[d <= self._radii(into)]
        return np.union1d(own, into)

    def to_csr(self) -> tuple[sp.csr_matrix, np.ndarray]:
        """The current SPG over the live nodes in ascending id order, and those ids.

        Equal to :func:`~mks.spatial.graph.proximity_graph` of the live points in that order.
        """
        self.commit()
        ids = np.flatnonzero(self._alive[:self._n_ids])
        n = len(ids)
        if n == 0:
            return sp.csr_matrix((0, 0)), ids
        row_of = np.full(self._n_ids, -1, dtype=np.int64)
        row_of[ids] = np.arange(n)
        counts, didx = _inc.out_sets(ids, row_of, self._Lid, self._Ld, self._cnt, self._mi, self._T)
        P = np.ascontiguousarray(self._X[ids])
        return union_graph(P, np.arange(n), counts, didx), ids
