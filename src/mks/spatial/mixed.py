"""Mixed-resolution SPGs: several sensors' points in one graph, thresholded by the coarsest sampling.

MKS section II-A: the SPG "works equally well ... if different sensors provide information with different
spatial resolutions, so long as the largest sampling distance is used to set the nearest neighbors distance
threshold". A sensor's sampling distance is estimated as the median distance from a point to its nearest other
point; the threshold is ``factor`` times the largest of them.
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import scipy.sparse as sp

from mks.errors import InputError
from mks.spatial.graph import proximity_graph
from mks.spatial.kdtree import KDIndex, as_points

__all__ = ["sampling_distance", "mixed_threshold", "mixed_proximity_graph"]


def sampling_distance(points, *, quantile: float = 0.5) -> float:
    """A cloud's sampling distance: the ``quantile`` of nearest-other-point distances (metres).

    Duplicate points are ignored (they measure nothing about spacing). Returns ``nan`` for fewer than 2
    distinct points.
    """
    P = as_points(points, name="points")
    if not (0 <= quantile <= 1):
        raise InputError(f"quantile must be in [0, 1], got {quantile}")
    P = np.unique(P, axis=0)
    if len(P) < 2:
        return math.nan
    D, _ = KDIndex(P).knn(P, 2)
    return float(np.quantile(D[:, 1], quantile))


def mixed_threshold(clouds: Sequence, *, factor: float = 2.0, quantile: float = 0.5) -> float:
    """The SPG threshold for clouds of different resolutions: ``factor`` x the largest sampling distance."""
    if not clouds:
        raise InputError("mixed_threshold needs at least one cloud")
    if not (factor > 0 and math.isfinite(factor)):
        raise InputError(f"factor must be finite and > 0, got {factor}")
    spacing = [sampling_distance(c, quantile=quantile) for c in clouds]
    finite = [s for s in spacing if math.isfinite(s)]
    if not finite:
        raise InputError("no cloud has two distinct points; the sampling distance is undefined")
    return factor * max(finite)


def mixed_proximity_graph(clouds: Sequence, *, m: int = 12, factor: float = 2.0, threshold: float | None = None,
                          workers: int = 1) -> tuple[sp.csr_matrix, np.ndarray, float]:
    """One SPG over the stacked points of several sensors.

    Parameters
    ----------
    clouds : sequence of array_like, each shape (N_i, 3)
        Points of each sensor in one common frame (metres).
    m : int
        Neighbours per node.
    factor : float
        Threshold = factor x the coarsest sampling distance (used when ``threshold`` is None).
    threshold : float, optional
        An explicit threshold instead.

    Returns
    -------
    graph : csr_matrix, shape (sum N_i, sum N_i)
    source : ndarray of int64, shape (sum N_i,)
        For each row, the index of the cloud it came from.
    threshold : float
        The threshold used.
    """
    arrays = [as_points(c, name=f"clouds[{i}]", dim=3) for i, c in enumerate(clouds)]
    T = mixed_threshold(arrays, factor=factor) if threshold is None else float(threshold)
    X = np.concatenate(arrays) if arrays else np.zeros((0, 3))
    source = np.repeat(np.arange(len(arrays)), [len(a) for a in arrays])
    return proximity_graph(X, m=m, threshold=T, workers=workers), source, T
