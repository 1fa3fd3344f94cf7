"""A thin static k-d index over :class:`scipy.spatial.cKDTree` with exact, deterministic answers.

cKDTree finds candidates; every distance that decides a result is then recomputed here with one formula,
:func:`exact_distances`, so that results do not depend on the tree's rounding, and ties are broken the same way
everywhere: by distance, then by row index. A k-NN answer is *certified*: the candidate list is widened until
the first point left out is provably farther than the k-th kept one, so ties at the boundary are never cut at
random. Rows with exact ties therefore cost a second query, random data almost never does.
"""
from __future__ import annotations

import contextlib
import math

import numpy as np
from scipy.spatial import cKDTree

from mks.errors import InputError
from mks.frame import Frame
from mks.validation import as_points as _as_points
from mks.spatial import _assemble

#: Relative slack added to radii handed to the tree, far above float64 rounding of a distance (~1e-16).
SLACK = 1e-9
#: Absolute slack, so that a radius of 0 still finds exact duplicates (its square must not underflow).
TINY = 1e-100
#: Query rows are processed in chunks of this many, to bound temporary memory.
CHUNK = 1 << 15
#: Query batches at least this large are issued in locality order.
REORDER_MIN = 4096


@contextlib.contextmanager
def _threads(workers):
    """Limit OpenMP threads (pykdtree) to ``workers`` for the duration; -1 or None: leave as is."""
    if workers is None or workers < 1:
        yield
        return
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        yield
        return
    with threadpool_limits(limits=int(workers), user_api="openmp"):
        yield


def widen(r):
    """A radius a little larger than ``r``: a superset radius for tree queries (inf stays inf)."""
    return np.asarray(r, dtype=np.float64) * (1.0 + SLACK) + TINY


def exact_distances(points: np.ndarray, queries: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Euclidean distances from each query row to the indexed points ``points[idx[q]]``.

    Parameters
    ----------
    points : ndarray, shape (N, k)
    queries : ndarray, shape (Q, k)
    idx : ndarray of int, shape (Q, c); negative entries mean "no point" and give ``inf``.

    Returns
    -------
    ndarray, shape (Q, c), float64
    """
    safe = np.where(idx < 0, 0, idx)
    diff = points[safe] - queries[:, None, :]
    d = np.sqrt((diff * diff).sum(axis=-1))
    d[idx < 0] = np.inf
    return d


def pair_distances(points: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Distances between rows ``points[i]`` and ``points[j]``, bit-identical to :func:`exact_distances`."""
    out = np.empty(len(i), dtype=np.float64)
    for s in range(0, len(i), CHUNK * 8):
        diff = points[j[s:s + CHUNK * 8]] - points[i[s:s + CHUNK * 8]]
        out[s:s + CHUNK * 8] = np.sqrt((diff * diff).sum(axis=-1))
    return out


def as_points(X, *, name: str = "points", dim: int | None = None, allow_nonfinite: bool = False) -> np.ndarray:
    """Check and convert an ``(N, k)`` array of coordinates to C-contiguous float64.

    A thin front of :func:`mks.validation.as_points`: a 1-D array of ``dim`` numbers is one row, and non-finite
    rows raise :class:`~mks.errors.InputError` unless ``allow_nonfinite`` (NaN policy "raise" or "keep").
    """
    arr = X if isinstance(X, Frame) else np.asarray(X)
    if not isinstance(arr, Frame) and arr.ndim == 1 and dim is not None and arr.shape[0] == dim:
        arr = arr[None, :]
    return _as_points(arr, nan="keep" if allow_nonfinite else "raise", dim=dim, name=name)


#: Number of k-d trees built through :func:`build_tree` (and recorded by :func:`record_build`) in this process.
#: Read it with :func:`tree_builds`; :func:`count_tree_builds` counts within a block.
_BUILDS = [0]


def record_build(n: int = 1) -> None:
    """Count ``n`` k-d tree constructions made without :func:`build_tree` (another backend)."""
    _BUILDS[0] += n


def tree_builds() -> int:
    """k-d trees built so far in this process (through :func:`build_tree` or :func:`record_build`)."""
    return _BUILDS[0]


@contextlib.contextmanager
def count_tree_builds():
    """Count the k-d trees built inside a ``with`` block.

    >>> with count_tree_builds() as built:
    ...     _ = build_tree(np.zeros((4, 3)))
    >>> built()
    1
    """
    start = _BUILDS[0]
    yield lambda: _BUILDS[0] - start


def build_tree(points, **kwargs) -> cKDTree:
    """A :class:`scipy.spatial.cKDTree` over ``points`` (N, k), counted by :func:`tree_builds`.

    This is the index the algorithms of mks accept as ``tree=`` (normals, clustering, ICP, PPF detection and
    verification): built over exactly the points they are given, rows in the same order. ``kwargs`` go to
    cKDTree (``leafsize``, ``balanced_tree``, ``compact_nodes``). NaN policy: a non-finite row raises
    :class:`~mks.errors.InputError`.
    """
    tree = cKDTree(_as_points(points, nan="raise", dim=None, name="tree points"), **kwargs)
    _BUILDS[0] += 1
    return tree


def check_tree(tree, n: int, *, name: str = "tree"):
    """The cKDTree of ``tree`` (a cKDTree, or a :class:`KDIndex`'s), checked to index ``n`` points.

    Raises
    ------
    InputError
        Not a k-d tree, or one over a different number of points.
    """
    if isinstance(tree, KDIndex):
        tree = tree.tree
    if not isinstance(tree, cKDTree):
        raise InputError(f"{name} must be a scipy.spatial.cKDTree (see mks.spatial.kdtree.build_tree), got "
                         f"{type(tree).__name__}")
    if tree.n != n:
        raise InputError(f"{name} indexes {tree.n} points, but {n} are given: build it over the same points")
    return tree


def sort_rows(D: np.ndarray, I: np.ndarray, need: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Sort each row by (distance, index); missing entries (inf, -1) go last.

    Only rows not already strictly increasing are sorted; ``need`` (row numbers) may name them.
    """
    if D.shape[1] < 2:
        return D, I
    if need is None:
        with np.errstate(invalid="ignore"):
            step = np.diff(D, axis=1)
            ordered = ((step > 0) | np.isinf(D[:, 1:])).all(axis=1)
        need = np.flatnonzero(~ordered)
    if need.size:
        key = np.where(I[need] < 0, np.iinfo(np.int64).max, I[need])
        order = np.lexsort((key, D[need]), axis=-1)
        D[need] = np.take_along_axis(D[need], order, axis=1)
        I[need] = np.take_along_axis(I[need], order, axis=1)
    return D, I


def _pykdtree():
    try:
        from pykdtree.kdtree import KDTree
    except ImportError:  # optional: cKDTree gives the same answers, somewhat slower
        return None
    return KDTree


def locality_order(points: np.ndarray) -> np.ndarray:
    """A permutation that visits the points cell by cell on a grid of about 8 points per cell.

    Tree queries issued in this order reuse the same tree nodes from one query to the next: on a randomly
    ordered cloud this is 3-5x faster than querying in input order.
    """
    n, k = points.shape
    if n < 2:
        return np.arange(n, dtype=np.int64)
    dims = min(k, 3)
    lo = points[:, :dims].min(axis=0)
    span = points[:, :dims].max(axis=0) - lo
    g = max(1, int(round((n / 8.0) ** (1.0 / dims))))
    with np.errstate(invalid="ignore", divide="ignore"):
        cells = np.where(span > 0, (points[:, :dims] - lo) / np.where(span > 0, span, 1.0) * g, 0.0)
    cells = np.clip(cells.astype(np.int64), 0, g - 1)
    key = np.ravel_multi_index(tuple(cells.T), (g,) * dims)
    return np.argsort(key, kind="stable")


class KDIndex:
    """A static k-d index over an ``(N, k)`` array with exact k-NN and radius queries.

    Parameters
    ----------
    points : array_like, shape (N, k)
        Finite coordinates (already scaled by the caller). N may be 0.
    leafsize : int
        cKDTree bucket size.
    balanced : bool
        Median splits (slower build, faster queries) or sliding-midpoint splits (about 2x faster build).
    backend : {"auto", "scipy", "pykdtree"}
        Tree that finds k-NN candidates. ``auto`` takes pykdtree for 16384 points or more where it is installed
        (measured about 2x faster to build and to query than cKDTree, see ``docs/spatial.md``; below that size
        its OpenMP start-up costs more than it saves). Radius queries always use cKDTree, built on first use.
        Answers do not depend on the backend.
    """

    def __init__(self, points, *, leafsize: int = 16, balanced: bool = True, backend: str = "auto"):
        self.points = as_points(points)
        self.n, self.dim = self.points.shape
        if self.dim == 0:
            raise InputError("cannot index points with no coordinates (no key fields)")
        if backend not in ("auto", "scipy", "pykdtree"):
            raise InputError(f"backend must be 'auto', 'scipy' or 'pykdtree', got {backend!r}")
        self._leafsize, self._balanced = leafsize, balanced
        self._ckd = None
        self._pyk = None
        if self.n and (backend == "pykdtree" or (backend == "auto" and self.n >= 1 << 14)):
            KDTree = _pykdtree()
            if KDTree is None and backend == "pykdtree":
                raise InputError("backend 'pykdtree' asked for, but pykdtree is not installed")
            if KDTree is not None:
                self._pyk = KDTree(self.points, leafsize=leafsize)
                record_build()
        if self.n and self._pyk is None:
            self._build_ckd()

    def _build_ckd(self):
        self._ckd = build_tree(self.points, leafsize=self._leafsize, balanced_tree=self._balanced,
                            compact_nodes=self._balanced)
        return self._ckd

    @property
    def tree(self) -> cKDTree | None:
        """The cKDTree over the points (built on first use when pykdtree serves the k-NN queries)."""
        if self._ckd is None and self.n:
            self._build_ckd()
        return self._ckd

    @property
    def backend(self) -> str:
        return "pykdtree" if self._pyk is not None else "scipy"

    @property
    def tree_order(self) -> np.ndarray:
        """A cache-friendly query order of the rows (see :func:`locality_order`)."""
        return locality_order(self.points)

    def _query(self, Q, kq, ub, workers, mask=None):
        if self._pyk is not None:
            _, idx = self._pyk.query(Q, k=kq, distance_upper_bound=None if math.isinf(ub) else ub, mask=mask)
        else:
            _, idx = self._ckd.query(Q, kq, distance_upper_bound=ub, workers=workers)
        return idx

    # ------------------------------------------------------------------------------------------ k-NN
    def knn(self, queries, k: int, *, upper_bound: float = math.inf, workers: int = 1, mask=None,
            reorder: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """The k nearest indexed points of each query row, exactly.

        Parameters
        ----------
        queries : array_like, shape (Q, k_dim)
        k : int
            Number of neighbours (the query point itself is found if it is indexed).
        upper_bound : float
            Only points at distance <= upper_bound are returned.
        workers : int
            Threads for the tree query (-1: all cores).
        mask : ndarray of bool, shape (N,), optional
            Points to ignore (pykdtree backend only).
        reorder : bool
            Issue a large batch of queries in :func:`locality_order` (same answers, several times faster on
            shuffled queries).

        Returns
        -------
        D : ndarray, shape (Q, k), float64
            Distances sorted ascending; ties are ordered by index. ``inf`` where fewer than k points qualify.
        I : ndarray, shape (Q, k), int64
            Indices into ``points``; -1 where missing.
        """
        Q = as_points(queries, name="queries", dim=self.dim)
        k = int(k)
        D = np.full((len(Q), k), np.inf)
        I = np.full((len(Q), k), -1, dtype=np.int64)
        if mask is not None and self._pyk is None:
            raise InputError("knn(mask=...) needs the pykdtree backend")
        if self.n == 0 or k <= 0 or len(Q) == 0:
            return D, I
        if reorder and len(Q) >= REORDER_MIN:
            order = locality_order(Q)
            D[order], I[order] = self.knn(Q[order], k, upper_bound=upper_bound, workers=workers, mask=mask,
                                          reorder=False)
            return D, I
        with _threads(workers if self._pyk is not None else None):
            for s in range(0, len(Q), CHUNK):
                D[s:s + CHUNK], I[s:s + CHUNK] = self._knn_chunk(Q[s:s + CHUNK], k, float(upper_bound), workers,
                                                                 mask)
        return D, I

    def _knn_chunk(self, Q, k, upper_bound, workers, mask=None):
        # With a mask, the candidate pool is the unmasked points: "all returned" means all of those.
        n = self.n if mask is None else int(self.n - np.count_nonzero(mask))
        if n == 0:
            return np.full((len(Q), k), np.inf), np.full((len(Q), k), -1, dtype=np.int64)
        outD = np.empty((len(Q), k))
        outI = np.empty((len(Q), k), dtype=np.int64)
        pending = np.arange(len(Q))
        kq = min(k + 1, n)
        ub = float(widen(upper_bound))
        while pending.size:
            idx = self._query(Q[pending], kq, ub, workers, mask)
            idx = np.asarray(idx, dtype=np.int64).reshape(len(pending), kq)
            idx[idx >= self.n] = -1
            if self.dim < 8:
                D = np.empty(idx.shape)
                need = np.flatnonzero(_assemble.knn_distances(self.points, Q[pending], idx, D))
            else:
                D, need = exact_distances(self.points, Q[pending], idx), None
            D, idx = sort_rows(D, idx, need)
            # Certified when every point not returned is provably farther than the k-th kept one (or than
            # the bound): the tree returned everything (kq == n), or stopped short of kq inside the bound,
            # or its farthest candidate is clearly beyond the limit.
            if kq < n:  # then kq > k
                lim = np.minimum(D[:, k - 1], upper_bound)
                ok = (idx[:, -1] < 0) | (D[:, -1] > widen(lim))
            else:
                ok = np.ones(len(pending), dtype=bool)
            done = pending[ok]
            width = min(k, kq)
            outD[done, :width] = D[ok, :width]
            outI[done, :width] = idx[ok, :width]
            if width < k:
                outD[done, width:] = np.inf
                outI[done, width:] = -1
            pending = pending[~ok]
            kq = min(2 * kq, n)
        over = outD > upper_bound
        outD[over] = np.inf
        outI[over] = -1
        return outD, outI

    # ---------------------------------------------------------------------------------------- radius
    def radius(self, queries, r, *, workers: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All indexed points within distance ``r`` (inclusive) of each query row, exactly.

        Parameters
        ----------
        queries : array_like, shape (Q, k_dim)
        r : float or array_like, shape (Q,)
            Radius per query row; may be ``inf``.

        Returns
        -------
        indptr : ndarray, shape (Q + 1,)
            Row q's answers are ``I[indptr[q]:indptr[q + 1]]``.
        I : ndarray of int64
            Indices, per row sorted by (distance, index).
        D : ndarray of float64
            The matching distances.
        """
        Q = as_points(queries, name="queries", dim=self.dim)
        r = np.broadcast_to(np.asarray(r, dtype=np.float64), (len(Q),))
        if np.any(r < 0) or np.isnan(r).any():
            raise InputError("radius must be >= 0")
        if self.n == 0 or len(Q) == 0:
            return np.zeros(len(Q) + 1, dtype=np.int64), np.empty(0, np.int64), np.empty(0)
        finite = np.isfinite(r)
        wide = np.where(finite, widen(r), np.inf)
        lists = self.tree.query_ball_point(Q, wide, workers=workers, return_sorted=False)
        counts = np.fromiter((len(x) for x in lists), dtype=np.int64, count=len(lists))
        cand = np.fromiter((j for x in lists for j in x), dtype=np.int64, count=int(counts.sum()))
        cand_q = np.repeat(np.arange(len(Q)), counts)
        cand_i = cand
        diff = self.points[cand_i] - Q[cand_q]
        d = np.sqrt((diff * diff).sum(axis=-1))
        keep = d <= r[cand_q]
        cand_q, cand_i, d = cand_q[keep], cand_i[keep], d[keep]
        order = np.lexsort((cand_i, d, cand_q))
        cand_q, cand_i, d = cand_q[order], cand_i[order], d[order]
        indptr = np.zeros(len(Q) + 1, dtype=np.int64)
        np.cumsum(np.bincount(cand_q, minlength=len(Q)), out=indptr[1:])
        return indptr, cand_i, d

    def pairs_within(self, r: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """All index pairs ``i < j`` with distance <= r, exactly; returns ``(i, j, d)``."""
        if self.n < 2:
            return np.empty(0, np.int64), np.empty(0, np.int64), np.empty(0)
        if not math.isfinite(r):
            i, j = np.triu_indices(self.n, 1)
        else:
            pairs = self.tree.query_pairs(float(widen(r)), output_type="ndarray")
            i, j = pairs[:, 0].astype(np.int64), pairs[:, 1].astype(np.int64)
        d = pair_distances(self.points, i, j)
        keep = d <= r
        return i[keep], j[keep], d[keep]
