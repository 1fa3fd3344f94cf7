"""Brute-force oracles for the spatial tests (O(N^2): test use only)."""
from __future__ import annotations

import math

import numpy as np


def brute_distances(Xs: np.ndarray) -> np.ndarray:
    """All pairwise distances with the same formula (x_j - x_i, squares summed left to right) as mks."""
    diff = Xs[None, :, :] - Xs[:, None, :]
    return np.sqrt((diff * diff).sum(axis=-1))


def brute_spg(X, m=12, T=math.inf, scale=None) -> tuple[np.ndarray, np.ndarray]:
    """The SPG straight from its definition: (adjacency bool (N, N), distances (N, N)).

    Rows with a non-finite key value are isolated.
    """
    X = np.asarray(X, dtype=np.float64)
    Xs = X / np.asarray(scale, dtype=np.float64) if scale is not None else X
    n = len(Xs)
    ok = np.isfinite(Xs).all(axis=1)
    D = np.full((n, n), np.inf)
    if ok.any():
        sub = np.flatnonzero(ok)
        D[np.ix_(sub, sub)] = brute_distances(Xs[sub])
    in_m = np.zeros((n, n), dtype=bool)
    for i in np.flatnonzero(ok):
        others = [j for j in np.flatnonzero(ok) if j != i]
        if not others:
            continue
        d = np.sort(D[i, others])
        r = d[m - 1] if (not math.isinf(m) and len(d) >= m) else math.inf
        for j in others:
            in_m[i, j] = D[i, j] <= r
    A = (in_m | in_m.T) & (D <= T)
    np.fill_diagonal(A, False)
    return A, D
