"""Fast Point Feature Histograms (FPFH, Rusu, Blodow and Beetz 2009): a local descriptor of the surface around a
point, from the angles between its normal and its neighbours' normals.

For a pair of oriented points the *source* ``s`` is the one whose normal makes the smaller angle with the line
joining them, the other is the *target* ``t``. With ``d = (p_t - p_s) / |p_t - p_s|`` the Darboux frame at the
source is ``u = n_s``, ``v = u x d``, ``w = u x v`` (``v`` normalized), and the pair's three angles are

* ``alpha = v . n_t`` in [-1, 1],
* ``phi = u . d`` in [-1, 1],
* ``theta = atan2(w . n_t, u . n_t)`` in [-pi, pi].

The choice of source makes the three values the same whichever point is listed first.

The *simplified* histogram SPFH(p) bins each angle of every pair (p, q) with q within ``radius`` of p into
``bins`` bins and divides each of the three sub-histograms by the number of pairs. The descriptor is

    FPFH(p) = SPFH(p) + 1/k * sum_i SPFH(q_i) / w_i,   w_i = |p - q_i|,

over the k neighbours ``q_i`` within ``radius``; each of its three sub-histograms is then scaled to sum to 100
(the convention of PCL's implementation), so the descriptor has ``3 * bins`` entries.
"""
from __future__ import annotations

import numpy as np
from scipy import sparse

from mks.errors import ConfigError, InputError
from mks.spatial.kdtree import KDIndex


def pair_angles(p_a: np.ndarray, n_a: np.ndarray, p_b: np.ndarray, n_b: np.ndarray) -> tuple[np.ndarray, ...]:
    """The three FPFH angles of each point pair (see the module docstring).

    Parameters
    ----------
    p_a, n_a, p_b, n_b : ndarray, shape (P, 3)
        Points (metres) and unit normals of the two ends of each pair, in either order.

    Returns
    -------
    alpha, phi, theta : ndarray, shape (P,)
        ``alpha`` and ``phi`` in [-1, 1], ``theta`` in radians in [-pi, pi]. Pairs of coincident points, or whose
        source normal is parallel to the joining line, give NaN.
    """
    d = p_b - p_a
    dist = np.sqrt(np.einsum("ij,ij->i", d, d))
    with np.errstate(invalid="ignore", divide="ignore"):
        d = d / dist[:, None]
    cos_a = np.einsum("ij,ij->i", n_a, d)
    cos_b = np.einsum("ij,ij->i", n_b, d)
    # Source: the smaller angle between its normal and the line; the line then points from source to target.
    swap = np.abs(cos_a) < np.abs(cos_b)
    u = np.where(swap[:, None], n_b, n_a)
    nt = np.where(swap[:, None], n_a, n_b)
    d = np.where(swap[:, None], -d, d)
    phi = np.where(swap, -cos_b, cos_a)
    v = np.cross(u, d)
    v_len = np.sqrt(np.einsum("ij,ij->i", v, v))
    with np.errstate(invalid="ignore", divide="ignore"):
        v = v / v_len[:, None]
    w = np.cross(u, v)
    alpha = np.einsum("ij,ij->i", v, nt)
    theta = np.arctan2(np.einsum("ij,ij->i", w, nt), np.einsum("ij,ij->i", u, nt))
    bad = ~(dist > 0) | ~(v_len > 1e-12)
    for a in (alpha, phi, theta):
        a[bad] = np.nan
    return alpha, phi, theta


def angle_bins(alpha: np.ndarray, phi: np.ndarray, theta: np.ndarray, bins: int) -> np.ndarray:
    """Bin of each angle, shape (P, 3) int64, offsets 0, ``bins`` and ``2 * bins`` already added (the column of
    the descriptor entry each angle counts in). Values on the upper edge fall in the last bin."""
    b = np.empty((len(alpha), 3), dtype=np.int64)
    b[:, 0] = np.floor((alpha + 1.0) * 0.5 * bins)
    b[:, 1] = np.floor((phi + 1.0) * 0.5 * bins)
    b[:, 2] = np.floor((theta + np.pi) / (2.0 * np.pi) * bins)
    np.clip(b, 0, bins - 1, out=b)
    b[:, 1] += bins
    b[:, 2] += 2 * bins
    return b


def _check(points, normals) -> tuple[np.ndarray, np.ndarray]:
    p = np.asarray(points, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or n.shape != p.shape:
        raise InputError(f"FPFH needs points and normals of the same shape (N, 3), got {p.shape} and {n.shape}")
    if not (np.isfinite(p).all() and np.isfinite(n).all()):
        raise InputError("FPFH: points and normals must be finite (drop NaN rows first)")
    return p, n


def spfh(points: np.ndarray, normals: np.ndarray, *, radius: float, bins: int = 11,
         index: KDIndex | None = None) -> np.ndarray:
    """Simplified point feature histogram of every point, shape (N, 3 * bins).

    Each sub-histogram holds fractions (it sums to 1, or 0 for a point without a usable neighbour).

    Parameters
    ----------
    points, normals : ndarray, shape (N, 3)
        Finite points (metres) and unit normals.
    radius : float
        Neighbourhood radius, metres.
    bins : int
        Bins per angle.
    index : KDIndex, optional
        A k-d index over ``points``, if the caller has one.
    """
    p, n = _check(points, normals)
    if not (np.isfinite(radius) and radius > 0):
        raise ConfigError(f"FPFH radius must be a positive distance in metres, got {radius!r}")
    if int(bins) != bins or bins < 2:
        raise ConfigError(f"FPFH bins must be an integer >= 2, got {bins!r}")
    bins = int(bins)
    index = index or KDIndex(p)
    i, j, _ = index.pairs_within(float(radius))
    hist = np.zeros(len(p) * 3 * bins)
    if len(i):
        alpha, phi, theta = pair_angles(p[i], n[i], p[j], n[j])
        ok = np.isfinite(alpha)
        i, j = i[ok], j[ok]
        b = angle_bins(alpha[ok], phi[ok], theta[ok], bins)
        width = 3 * bins
        # Every unordered pair counts once in the histogram of each of its two points.
        for rows in (i, j):
            hist += np.bincount((rows[:, None] * width + b).ravel(), minlength=len(hist))
    hist = hist.reshape(len(p), 3 * bins)
    count = hist[:, :bins].sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        hist = np.where(count[:, None] > 0, hist / count[:, None], 0.0)
    return hist


def fpfh(points: np.ndarray, normals: np.ndarray, *, radius: float, bins: int = 11,
         queries: np.ndarray | None = None, index: KDIndex | None = None) -> np.ndarray:
    """FPFH descriptors of ``points[queries]`` (all points by default), shape (Q, 3 * bins).

    Parameters
    ----------
    points, normals : ndarray, shape (N, 3)
        Finite points (metres) and unit normals (signs matter: orient them towards the sensor).
    radius : float
        Neighbourhood radius of both the SPFH and the weighting step, metres.
    bins : int
        Bins per angle (11 in Rusu et al.; the descriptor has ``3 * bins`` entries).
    queries : ndarray of int, shape (Q,), optional
        Rows to describe (keypoints). Only the SPFH of their neighbours is needed, but it is computed for all
        points, which costs the same when keypoints cover the cloud.
    index : KDIndex, optional
        A k-d index over ``points``.

    Returns
    -------
    ndarray, shape (Q, 3 * bins)
        Each of the three sub-histograms sums to 100 (all zeros for an isolated point).
    """
    p, n = _check(points, normals)
    index = index or KDIndex(p)
    s = spfh(p, n, radius=radius, bins=bins, index=index)
    q = np.arange(len(p)) if queries is None else np.asarray(queries, dtype=np.int64)
    if q.ndim != 1 or (len(q) and (q.min() < 0 or q.max() >= len(p))):
        raise InputError(f"FPFH queries must be row numbers in [0, {len(p)}), got shape {q.shape}")
    indptr, nb, dist = index.radius(p[q], float(radius))
    row = np.repeat(np.arange(len(q)), np.diff(indptr))
    keep = nb != q[row]
    row, nb, dist = row[keep], nb[keep], dist[keep]
    k = np.bincount(row, minlength=len(q)).astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        weight = 1.0 / (np.maximum(dist, 1e-12) * k[row])
    out = s[q] + sparse.csr_matrix((weight, (row, nb)), shape=(len(q), len(p))) @ s
    bins = int(bins)
    for c in range(3):
        part = out[:, c * bins:(c + 1) * bins]
        total = part.sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            part[:] = np.where(total[:, None] > 0, 100.0 * part / total[:, None], 0.0)
    return out


__all__ = ["angle_bins", "fpfh", "pair_angles", "spfh"]
