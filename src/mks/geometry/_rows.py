"""Row-wise helpers for (N, 3) arrays that avoid numpy's slow reductions over a short last axis.

``np.isfinite(a).all(axis=1)``, ``a.min(axis=0)`` and ``(a * a).sum(axis=1)`` on an (N, 3) array run 10 to 30
times slower than the same work done column by column (numpy 2.x), which dominates simple filters.
"""
from __future__ import annotations

import numpy as np

from mks.validation import finite_rows  # noqa: F401  (re-exported: the one definition)


def column_min(a: np.ndarray) -> np.ndarray:
    """Minimum of each column of an (N, k) array with N > 0, shape (k,)."""
    return np.array([a[:, j].min() for j in range(a.shape[1])])


def column_mean(a: np.ndarray) -> np.ndarray:
    """Mean of each column of an (N, k) array with N > 0, shape (k,)."""
    return np.array([a[:, j].mean() for j in range(a.shape[1])])


def row_dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot products of two (N, k) arrays, shape (N,)."""
    return np.einsum("ij,ij->i", a, b)
