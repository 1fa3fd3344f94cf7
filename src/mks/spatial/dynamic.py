"""A dynamic point index and an incrementally maintained SPG (MKS section V, after Overmars and van Leeuwen).

:class:`DynamicIndex` is the logarithmic method (Bentley-Saxe): static k-d trees
(:class:`~mks.spatial.kdtree.KDIndex`) of sizes about ``buffer_size * 2**level``, at most one per level, plus a
buffer of the newest points (queried through a small tree rebuilt only when it changed). An insert goes to the buffer; a full buffer becomes a level-0 tree and
equal levels merge like a binary counter, so each point is rebuilt O(log n) times. A delete only marks the point
dead; a tree whose dead points outnumber its live ones is rebuilt. Queries visit the largest tree first and the
smaller ones with the distance bound found so far, so the extra trees cost little.

Ids are stable: the i-th inserted point has id i forever (deleted ids are never reused). Answers are exact and
deterministic (ties by id) and equal those of a fresh static index over the surviving points.

:class:`DynamicProximityGraph` keeps, for each live node i, its radius ``r_i = min(r_m(i), T)`` and its set
``O(i)`` of other nodes within ``r_i``; the SPG edge {i, j} exists iff ``j in O(i)`` or ``i in O(j)``. Inserting or
deleting p changes ``O(i)`` only for nodes with ``d(i, p) <= r_i`` (proved in ``docs/spatial.md``), so only those
nodes (and p) are recomputed.
"""
from __future__ import annotations

import math

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from mks.errors import InputError
from mks.spatial.graph import _scale_vector, check_neighbors, check_threshold, out_sets, union_graph
from mks.spatial.kdtree import CHUNK, REORDER_MIN, KDIndex, as_points, locality_order, sort_rows, \
    widen

__all__ = ["DynamicIndex", "DynamicProximityGraph"]

#: About how many nodes a rho-ball around one changed point holds (rho = 2x the 99th percentile radius, so some
#: (2.6)^3 m); above n / this many changed points, the stabbing query goes the other way round.
_STAB_CANDIDATES = 256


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
        Passed to :class:`DynamicIndex`.
    """

    def __init__(self, dim: int, *, m=12, threshold: float = math.inf, scale=None, buffer_size: int = 256):
        self.m = check_neighbors(m)
        self.threshold = check_threshold(threshold)
        self._scale = _scale_vector(scale, int(dim))
        self._index = DynamicIndex(dim, buffer_size=buffer_size)
        # Changes wait here until the next query (or commit): one batched update then costs a few vectorised
        # tree queries instead of a dozen small ones per operation.
        self._new: list[np.ndarray] = []
        self._n_new = 0
        self._gone: set[int] = set()
        self._out: dict[int, np.ndarray] = {}
        self._r = np.zeros(0)
        # Stabbing queries ("which nodes have p within r_i?") search radius rho, plus the few nodes whose r_i
        # exceeds rho, checked by brute force.
        self._rho = 0.0
        self._big: set[int] = set()

    def __len__(self) -> int:
        return len(self._index) + self._n_new - len(self._gone)

    @property
    def index(self) -> DynamicIndex:
        """The dynamic index of the live points (pending changes applied first)."""
        self.commit()
        return self._index

    @property
    def ids(self) -> np.ndarray:
        self.commit()
        return self._index.ids

    def _scaled(self, points) -> np.ndarray:
        P = as_points(points, name="points", dim=self._index.dim)
        return P / self._scale if self._scale is not None else P

    # --------------------------------------------------------------------------------------- updates
    def insert(self, points) -> np.ndarray:
        """Insert points (shape (dim,) or (n, dim)); returns their ids (consecutive insertion numbers)."""
        P = self._scaled(points)
        start = self._index._next + self._n_new
        if len(P):
            self._new.append(P)
            self._n_new += len(P)
        return np.arange(start, start + len(P), dtype=np.int64)

    def delete(self, ids) -> None:
        """Delete nodes by id."""
        arr = np.atleast_1d(np.asarray(ids))
        if arr.dtype.kind not in "iu":
            raise InputError(f"ids must be integers, got dtype {arr.dtype}")
        base = self._index._next
        for i in np.unique(arr.astype(np.int64)).tolist():
            live = (0 <= i < base and self._index._alive[i]) or base <= i < base + self._n_new
            if not live or i in self._gone:
                raise InputError(f"id {i} is not a live point of the index")
        self._gone.update(int(i) for i in arr.tolist())

    def commit(self) -> None:
        """Apply the pending inserts and deletes (queries do this themselves).

        The SPG is a function of the point set, so a batch may be applied as its deletes of old points, then
        its inserts of points that survive it: by the locality argument applied op by op, the out-sets that
        change belong to nodes with ``d(i, p) <= r_i`` (old radii) for a changed point p, plus the new nodes.
        """
        if not self._n_new and not self._gone:
            return
        base = self._index._next
        P = np.concatenate(self._new) if self._new else np.zeros((0, self._index.dim))
        gone = np.fromiter(self._gone, dtype=np.int64, count=len(self._gone))
        gone.sort()
        self._new, self._n_new, self._gone = [], 0, set()
        old_gone = gone[gone < base]
        keep_new = np.ones(len(P), dtype=bool)
        keep_new[gone[gone >= base] - base] = False
        touched = self._stab(np.concatenate([self._index._X[old_gone], P[keep_new]]))
        ids = self._index.insert_batch(P) if len(P) else np.zeros(0, np.int64)
        if len(gone):
            self._index.delete(gone)
        for i in old_gone.tolist():
            self._out.pop(i, None)
            self._big.discard(i)
        self._recompute(np.union1d(np.setdiff1d(touched, old_gone), ids[keep_new]))

    def _stab(self, P: np.ndarray) -> np.ndarray:
        """Live nodes i with ``d(i, p) <= r_i`` for some row p of P (exactly: :meth:`neighbors` relies on it)."""
        if len(self._index) == 0 or len(P) == 0:
            return np.zeros(0, np.int64)
        if len(P) * _STAB_CANDIDATES > len(self._index):
            # Many changed points: one query per live node into a small tree of the changed points is cheaper
            # than a rho-ball around each changed point.
            return self._within(self._index.ids, P)
        indptr, ids, d = self._index.radius(P, self._rho)
        found = [ids[d <= self._r[ids]]]
        if self._big:
            # Nodes with radii above rho, the other way round.
            found.append(self._within(np.fromiter(self._big, dtype=np.int64, count=len(self._big)), P))
        return np.unique(np.concatenate(found))

    def _within(self, nodes: np.ndarray, P: np.ndarray) -> np.ndarray:
        """The nodes with some row of P within their radius ``r_i``: a tree over P proposes (slightly widened
        radii), the exact distance formula decides."""
        r = self._r[nodes]
        hit = ~np.isfinite(r)
        fin = np.flatnonzero(~hit)
        if fin.size:
            tree = cKDTree(P)
            X = self._index._X[nodes[fin]]
            wide = widen(r[fin])
            cand = np.flatnonzero(np.asarray(tree.query_ball_point(X, wide, return_length=True)) > 0)
            if cand.size:
                lists = tree.query_ball_point(X[cand], wide[cand])
                counts = np.fromiter((len(x) for x in lists), dtype=np.int64, count=len(lists))
                j = np.fromiter((v for x in lists for v in x), dtype=np.int64, count=int(counts.sum()))
                q = np.repeat(cand, counts)
                diff = X[q] - P[j]
                ok = np.sqrt((diff * diff).sum(axis=-1)) <= r[fin][q]
                hit[fin[q[ok]]] = True
        return nodes[hit]

    def _recompute(self, nodes: np.ndarray) -> None:
        if nodes.size == 0:
            return
        if len(self._r) < self._index._next:
            self._r = np.concatenate([self._r, np.zeros(len(self._index._alive) - len(self._r))])
        if nodes.size > len(self._index) // 2:
            # Most nodes change (a large batch): one static tree over the live points answers faster than the
            # dynamic index's several trees; answers are the same (both exact).
            live = self._index.ids
            static = KDIndex(self._index._X[live])
            pos = np.searchsorted(live, nodes)
            counts, flat, r = out_sets(static, static.points[pos], pos, self.m, self.threshold)
            flat = live[flat]
        else:
            counts, flat, r = out_sets(self._index, self._index._X[nodes], nodes, self.m, self.threshold)
        ends = np.cumsum(counts)
        out = self._out
        # Copies, not views: a view would keep the whole batch's array alive as long as any one node kept it.
        for i, a, b in zip(nodes.tolist(), (ends - counts).tolist(), ends.tolist()):
            out[i] = flat[a:b].copy()
        self._r[nodes] = r
        big = r > self._rho
        self._big.difference_update(nodes[~big].tolist())
        self._big.update(nodes[big].tolist())
        if len(self._big) > max(32, len(self._index) // 32):
            self._retune()

    def _retune(self) -> None:
        live = self._index.ids
        r = self._r[live]
        finite = r[np.isfinite(r)]
        q = float(np.quantile(finite, 0.99)) if finite.size else 0.0
        self._rho = min(2.0 * q, self.threshold)
        self._big = set(live[r > self._rho].tolist())

    # --------------------------------------------------------------------------------------- queries
    def neighbors(self, i: int) -> np.ndarray:
        """Neighbours of node i, ascending ids."""
        self.commit()
        i = int(self._index._check_ids(i)[0])
        into = self._stab(self._index._X[i:i + 1])
        return np.union1d(self._out[i], into[into != i])

    def to_csr(self) -> tuple[sp.csr_matrix, np.ndarray]:
        """The current SPG over the live nodes in ascending id order, and those ids.

        Equal to :func:`~mks.spatial.graph.proximity_graph` of the live points in that order.
        """
        self.commit()
        ids = self._index.ids
        n = len(ids)
        if n == 0:
            return sp.csr_matrix((0, 0)), ids
        row_of = np.full(self._index._next, -1, dtype=np.int64)
        row_of[ids] = np.arange(n)
        sets = [self._out[i] for i in ids.tolist()]
        counts = np.fromiter((len(s) for s in sets), dtype=np.int64, count=n)
        didx = row_of[np.concatenate(sets)] if counts.sum() else np.zeros(0, np.int64)
        P = np.ascontiguousarray(self._index._X[ids])
        return union_graph(P, np.arange(n), counts, didx), ids
