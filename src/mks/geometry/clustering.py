"""Euclidean clustering of unorganized clouds through a k-d tree, with DBSCAN semantics as an option.

*Euclidean* clustering (Rusu 2009, PCL's ``EuclideanClusterExtraction``) is single linkage at a distance
tolerance: two points share a cluster when a chain of points joins them with every step at most ``tolerance``
long. *DBSCAN* (Ester et al. 1996) only grows clusters through *core* points, those with at least ``min_samples``
points (themselves included) within ``tolerance``; a non-core point within reach of a core point is a *border*
point of the nearest core point's cluster, the rest is noise.

The neighbour pairs come from one ``scipy.spatial.cKDTree.query_pairs`` call; the components from a union-find
over those pairs (numba), which is several times faster than building a sparse graph for
``scipy.sparse.csgraph.connected_components`` when there are millions of pairs.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numba
import numpy as np
from scipy.spatial import cKDTree

from mks.geometry.organized import relabel_by_size
from mks.spatial.kdtree import build_tree, check_tree
from mks.validation import SettingError, as_points, check_int, check_positive


@numba.njit(cache=True)
def _union_pairs(n, pairs):
    """Components of the graph on n nodes given by an (M, 2) edge list; labels in order of first node."""
    parent = np.arange(n, dtype=np.int64)
    for e in range(pairs.shape[0]):
        a = pairs[e, 0]
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        b = pairs[e, 1]
        while parent[b] != b:
            parent[b] = parent[parent[b]]
            b = parent[b]
        if a != b:
            if a < b:
                parent[b] = a
            else:
                parent[a] = b
    labels = np.empty(n, dtype=np.int32)
    root_label = np.full(n, -1, dtype=np.int32)
    nxt = 0
    for i in range(n):
        r = i
        while parent[r] != r:
            r = parent[r]
        if root_label[r] < 0:
            root_label[r] = nxt
            nxt += 1
        labels[i] = root_label[r]
    return labels


def pair_components(n: int, pairs: np.ndarray) -> np.ndarray:
    """Connected components of an undirected graph given as an edge list.

    Parameters
    ----------
    n : int
        Number of nodes.
    pairs : ndarray, shape (M, 2), int
        Edges ``(i, j)``.

    Returns
    -------
    ndarray, shape (n,), int32
        Component ids 0, 1, ... in order of each component's smallest node.
    """
    pairs = np.ascontiguousarray(np.asarray(pairs, dtype=np.int64).reshape(-1, 2))
    return _union_pairs(int(n), pairs)


@dataclasses.dataclass
class EuclideanClustering:
    """Euclidean (single-linkage) or DBSCAN clustering of a point set.

    Parameters
    ----------
    tolerance : float
        Metres: the largest step between neighbours of one cluster (DBSCAN's ``eps``).
    min_size, max_size : int
        Clusters with fewer or more points are dropped (label -1), as in PCL.
    dbscan : bool
        Use DBSCAN semantics: clusters grow only through core points; non-core points far from every core point
        are noise (-1).
    min_samples : int
        DBSCAN: points within ``tolerance`` (the point itself included) that make a point core, as in
        scikit-learn and Open3D's ``min_points``.
    condition : callable, optional
        ``condition(i, j) -> bool array``: an extra test on candidate neighbour pairs (index arrays into the
        points), as PCL's conditional Euclidean clustering; pairs that fail do not link. Euclidean mode only.

    Attributes
    ----------
    labels_ : ndarray, shape (N,), int32
        Cluster of each point after :meth:`fit`, numbered by decreasing size; -1 for noise and dropped clusters.
    core_ : ndarray, shape (N,), bool
        DBSCAN core points (all True in Euclidean mode).
    """

    tolerance: float = 0.02
    min_size: int = 1
    max_size: int | None = None
    dbscan: bool = False
    min_samples: int = 5
    condition: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None

    def __post_init__(self):
        check_positive(self.tolerance, "tolerance")
        if self.min_size < 1 or (self.max_size is not None and self.max_size < self.min_size):
            raise SettingError(f"cluster sizes must satisfy 1 <= min_size <= max_size, got {self.min_size}, "
                               f"{self.max_size}")
        check_int(self.min_samples, "min_samples", minimum=1)

    def fit(self, points: np.ndarray, *, tree: cKDTree | None = None) -> "EuclideanClustering":
        """Cluster ``points`` and set ``labels_`` and ``core_``.

        Parameters
        ----------
        points : Frame or array_like, shape (N, 3)
            Locations in metres. NaN policy: a row holding NaN or inf raises
            :class:`~mks.errors.InputError` (``as_points(nan="raise")``); drop them first (``Frame.finite()``).
        tree : scipy.spatial.cKDTree, optional
            Prebuilt index over exactly these points (``mks.spatial.kdtree.build_tree(points)``); built here
            when None.

        Returns
        -------
        EuclideanClustering
            ``self``.
        """
        pts = as_points(points, nan="raise", name="points")
        n = len(pts)
        if tree is not None:
            tree = check_tree(tree, n)
        if n == 0:
            self.labels_ = np.zeros(0, dtype=np.int32)
            self.core_ = np.zeros(0, dtype=bool)
            return self
        if tree is None:
            tree = build_tree(pts)
        groups = coincident_groups(pts) if self.condition is None else None
        if groups is not None:
            # Coincident points always link: cluster each location once, weighted by its multiplicity (exact;
            # 20,000 identical points would otherwise give 2·10⁸ pairs).
            loc, first, inverse = groups
            mult = np.bincount(inverse, minlength=len(loc))
            sub = build_tree(loc)
            if self.dbscan:
                lab_u, core_u = self._dbscan(loc, sub, weights=mult, rank=first)
            else:
                lab_u = pair_components(len(loc), sub.query_pairs(self.tolerance, output_type="ndarray"))
                core_u = np.ones(len(loc), dtype=bool)
            labels, core = _first_node_order(lab_u[inverse]), core_u[inverse]
        elif self.dbscan:
            labels, core = self._dbscan(pts, tree)
        else:
            pairs = tree.query_pairs(self.tolerance, output_type="ndarray")
            if self.condition is not None and len(pairs):
                pairs = pairs[np.asarray(self.condition(pairs[:, 0], pairs[:, 1]), dtype=bool)]
            labels, core = pair_components(n, pairs), np.ones(n, dtype=bool)
        self.labels_ = relabel_by_size(labels, min_size=self.min_size, max_size=self.max_size)
        self.core_ = core
        return self

    def fit_predict(self, points: np.ndarray, *, tree: cKDTree | None = None) -> np.ndarray:
        """:meth:`fit` and return ``labels_``."""
        return self.fit(points, tree=tree).labels_

    def _dbscan(self, pts: np.ndarray, tree: cKDTree, *, weights: np.ndarray | None = None,
                rank: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        # One pair query serves the neighbour counts, the core-core links and the border assignment.
        # ``weights``: points at each location (coincident points collapsed); ``rank``: each location's first
        # original index, for the same tie-break as on the full cloud.
        n = len(pts)
        pairs = tree.query_pairs(self.tolerance, output_type="ndarray")
        if weights is None:
            counts = np.bincount(pairs.reshape(-1), minlength=n) + 1
        else:
            counts = (np.bincount(pairs[:, 0], weights=weights[pairs[:, 1]], minlength=n)
                      + np.bincount(pairs[:, 1], weights=weights[pairs[:, 0]], minlength=n) + weights)
        core = counts >= self.min_samples
        labels = np.full(n, -1, dtype=np.int32)
        if not core.any():
            return labels, core
        ci, cj = core[pairs[:, 0]], core[pairs[:, 1]]
        comp = pair_components(n, pairs[ci & cj])
        labels[core] = comp[core]
        # A border point joins the cluster of its nearest core point (deterministic, unlike the expansion order
        # of the original algorithm).
        mixed = pairs[ci ^ cj]
        if len(mixed):
            border = np.where(ci[ci ^ cj], mixed[:, 1], mixed[:, 0])
            anchor = np.where(ci[ci ^ cj], mixed[:, 0], mixed[:, 1])
            d2 = ((pts[border] - pts[anchor]) ** 2).sum(axis=1)
            order = np.lexsort((anchor if rank is None else rank[anchor], d2, border))
            border, anchor = border[order], anchor[order]
            first = np.r_[True, border[1:] != border[:-1]]
            labels[border[first]] = labels[anchor[first]]
        return labels, core


def coincident_groups(pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Distinct locations of ``pts`` (N, 3) if some rows coincide exactly, else None.

    Returns ``(locations (U, 3), first (U,), inverse (N,))``: each location's first row, and each row's
    location. A sort on x first, so clouds without repeated x pay O(N log N) for one column only.
    """
    if len(pts) < 2:
        return None
    x = np.sort(pts[:, 0])
    if not (x[1:] == x[:-1]).any():
        return None
    rows = np.ascontiguousarray(pts, dtype=np.float64)
    rows = rows + 0.0  # -0.0 and 0.0 are the same location
    _, first, inverse = np.unique(rows.view(np.dtype((np.void, 24))).reshape(-1), return_index=True,
                                  return_inverse=True)
    if len(first) == len(pts):
        return None
    order = np.argsort(first, kind="stable")  # locations in order of their first row
    remap = np.empty_like(order)
    remap[order] = np.arange(len(order))
    return rows[first[order]], first[order], remap[inverse.reshape(-1)]


def _first_node_order(labels: np.ndarray) -> np.ndarray:
    """Renumber component ids ``>= 0`` in order of each component's first row (as :func:`pair_components`)."""
    out = np.full(labels.shape, -1, dtype=np.int32)
    sel = labels >= 0
    if not sel.any():
        return out
    ids, first = np.unique(labels[sel], return_index=True)
    rank = np.empty(int(ids.max()) + 1, dtype=np.int32)
    rank[ids[np.argsort(first, kind="stable")]] = np.arange(len(ids), dtype=np.int32)
    out[sel] = rank[labels[sel]]
    return out


def euclidean_clusters(points: np.ndarray, *, tolerance: float = 0.02, min_size: int = 1,
                       max_size: int | None = None, dbscan: bool = False, min_samples: int = 5,
                       tree: cKDTree | None = None) -> np.ndarray:
    """Cluster labels of ``points`` (N, 3); see :class:`EuclideanClustering` for the parameters, the NaN
    policy (raise) and ``tree``.

    Returns
    -------
    ndarray, shape (N,), int32
        Cluster ids numbered by decreasing size; -1 for noise and for clusters outside the size range.
    """
    return EuclideanClustering(tolerance=tolerance, min_size=min_size, max_size=max_size, dbscan=dbscan,
                               min_samples=min_samples).fit_predict(points, tree=tree)
