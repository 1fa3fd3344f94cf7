"""Planar faces from the SPG of 3-D surface points: region growing over graph edges (MKS section II-A, [6]).

A face grows from the flattest unused point: a neighbour (an SPG edge away from the face) joins it when its
normal is within ``angle_deg`` of the face normal and it lies within ``distance`` of the face plane. The plane is
refitted (PCA of the face points) each time the face has doubled, so that it follows the data, not the seed.
Normals, when the points carry none, come from PCA of each point's closed SPG neighbourhood.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import scipy.sparse as sp
from scipy.spatial import ConvexHull, QhullError

from mks.errors import InputError
from mks.spatial.graph import proximity_graph
from mks.spatial.kdtree import as_points

__all__ = ["Face", "neighborhood_normals", "planar_faces"]


@dataclasses.dataclass(frozen=True, eq=False)
class Face:
    """A planar face: the plane ``normal . p + offset = 0`` and the points on it.

    Attributes
    ----------
    normal : ndarray, shape (3,)
        Unit normal (sign arbitrary but deterministic: its largest component is positive).
    offset : float
        Plane offset in metres.
    centroid : ndarray, shape (3,)
        Mean of the face points, metres.
    indices : ndarray of int64
        Rows of the face points, ascending.
    area : float
        Area of the convex hull of the points projected on the plane, m^2 (an upper bound for a non-convex face).
    rms : float
        Root-mean-square point-to-plane distance, metres.
    """

    normal: np.ndarray
    offset: float
    centroid: np.ndarray
    indices: np.ndarray
    area: float
    rms: float

    @property
    def n_points(self) -> int:
        return len(self.indices)


def _closed_pattern(G: sp.spmatrix) -> sp.csr_matrix:
    G = sp.csr_matrix(G)
    A = sp.csr_matrix((np.ones(len(G.indices)), G.indices, G.indptr), shape=G.shape)
    return (A + sp.identity(G.shape[0], format="csr")).tocsr()


def neighborhood_normals(points, graph: sp.spmatrix) -> tuple[np.ndarray, np.ndarray]:
    """Normals and surface variation from PCA of each point's closed neighbourhood in a graph.

    Parameters
    ----------
    points : array_like, shape (N, 3)
    graph : sparse matrix, shape (N, N)
        Any neighbourhood graph (e.g. the SPG); its structure is used.

    Returns
    -------
    normals : ndarray, shape (N, 3)
        Unit eigenvector of the smallest covariance eigenvalue (NaN for a point with fewer than 2 neighbours).
    variation : ndarray, shape (N,)
        ``lambda_min / (lambda_0 + lambda_1 + lambda_2)``, 0 on a perfect plane.
    """
    P = as_points(points, name="points", dim=3)
    A = _closed_pattern(graph)
    counts = np.asarray(A.sum(axis=1)).ravel()
    c = P.mean(axis=0)
    Q = P - c  # centre for numerical stability
    s1 = A @ Q
    outer = np.stack([Q[:, 0] * Q[:, 0], Q[:, 0] * Q[:, 1], Q[:, 0] * Q[:, 2],
                      Q[:, 1] * Q[:, 1], Q[:, 1] * Q[:, 2], Q[:, 2] * Q[:, 2]], axis=1)
    s2 = A @ outer
    mean = s1 / counts[:, None]
    cov = np.empty((len(P), 3, 3))
    iu = [(0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2)]
    for col, (a, b) in enumerate(iu):
        v = s2[:, col] / counts - mean[:, a] * mean[:, b]
        cov[:, a, b] = v
        cov[:, b, a] = v
    w, V = np.linalg.eigh(cov)
    normals = V[:, :, 0]
    total = w.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        variation = np.where(total > 0, w[:, 0] / total, 0.0)
    few = counts < 3
    normals[few] = np.nan
    variation[few] = np.inf
    return normals, np.clip(variation, 0.0, None)


def _fit_plane(P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    c = P.mean(axis=0)
    _, _, vt = np.linalg.svd(P - c, full_matrices=False)
    return vt[-1], c


def _hull_area(P: np.ndarray, normal: np.ndarray) -> float:
    if len(P) < 3:
        return 0.0
    u = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    uv = np.column_stack([(P - P[0]) @ u, (P - P[0]) @ v])
    try:
        return float(ConvexHull(uv).volume)  # the "volume" of a 2-D hull is its area
    except QhullError:
        return 0.0


def planar_faces(points, graph: sp.spmatrix | None = None, *, normals=None, m: int = 12,
                 normal_neighbors: int = 30, angle_deg: float = 10.0, distance: float | None = None, min_points: int = 30
                 ) -> tuple[list[Face], np.ndarray]:
    """Planar faces by region growing over SPG edges.

    Parameters
    ----------
    points : array_like, shape (N, 3)
        Surface points, metres.
    graph : sparse matrix, shape (N, N), optional
        The SPG of the points; default ``proximity_graph(points, m=m)``.
    normals : array_like, shape (N, 3), optional
        Point normals; default PCA over each point's closed neighbourhood in the SPG with ``normal_neighbors``.
    m : int
        Neighbours for the default graph.
    normal_neighbors : int
        Neighbours for the default normals; wider than ``m`` to average sensor noise (Kinect-class depth).
    angle_deg : float
        Largest angle between a point normal and the face normal, degrees.
    distance : float, optional
        Largest point-to-plane distance, metres; default twice the median SPG edge length.
    min_points : int
        Smallest face kept; smaller regions give their points back.

    Returns
    -------
    faces : list of Face
        Largest first.
    labels : ndarray of int64, shape (N,)
        Face number of each point, -1 for none.
    """
    P = as_points(points, name="points", dim=3)
    n = len(P)
    if not (0 < angle_deg < 90):
        raise InputError(f"angle_deg must be in (0, 90), got {angle_deg}")
    if n == 0:
        return [], np.zeros(0, dtype=np.int64)
    G = sp.csr_matrix(proximity_graph(P, m=m) if graph is None else graph)
    if G.shape != (n, n):
        raise InputError(f"graph has shape {G.shape}, expected ({n}, {n})")
    if normals is None:
        N, variation = neighborhood_normals(P, proximity_graph(P, m=normal_neighbors))
    else:
        N = as_points(normals, name="normals", dim=3, allow_nonfinite=True)
        _, variation = neighborhood_normals(P, G)
        N = N / np.linalg.norm(N, axis=1, keepdims=True)
    if distance is None:
        distance = 2.0 * float(np.median(G.data)) if G.nnz else 0.0
    if not (distance >= 0 and math.isfinite(distance)):
        raise InputError(f"distance must be finite and >= 0, got {distance}")
    cos_tol = math.cos(math.radians(angle_deg))
    indptr, indices = G.indptr, G.indices
    labels = np.full(n, -1, dtype=np.int64)
    tried = ~np.isfinite(N).all(axis=1)
    faces_pts: list[np.ndarray] = []
    for seed in np.argsort(variation, kind="stable"):
        if labels[seed] >= 0 or tried[seed]:
            continue
        tried[seed] = True
        fid = len(faces_pts)
        normal, centre = N[seed], P[seed]
        region = [np.array([seed])]
        labels[seed] = fid
        size, fitted_at = 1, 1
        frontier = np.array([seed])
        while frontier.size:
            starts, ends = indptr[frontier], indptr[frontier + 1]
            nb = np.concatenate([indices[a:b] for a, b in zip(starts, ends)])
            nb = np.unique(nb)
            nb = nb[labels[nb] < 0]
            if nb.size == 0:
                break
            ok = (np.abs(N[nb] @ normal) >= cos_tol) & (np.abs((P[nb] - centre) @ normal) <= distance)
            frontier = nb[ok]
            labels[frontier] = fid
            region.append(frontier)
            size += frontier.size
            if size >= 2 * fitted_at and size >= 3:
                normal, centre = _fit_plane(P[np.concatenate(region)])
                fitted_at = size
        members = np.concatenate(region)
        if members.size < min_points:
            labels[members] = -1
            tried[members] = True  # they may still join a later face, but not seed one
            continue
        faces_pts.append(members)
    # Renumber kept faces, largest first.
    faces: list[Face] = []
    sizes = [len(f) for f in faces_pts]
    out = np.full(n, -1, dtype=np.int64)
    for new, old in enumerate(np.argsort(sizes, kind="stable")[::-1]):
        idx = np.sort(faces_pts[old])
        normal, centre = _fit_plane(P[idx])
        if normal[np.argmax(np.abs(normal))] < 0:
            normal = -normal
        res = (P[idx] - centre) @ normal
        faces.append(Face(normal=normal, offset=float(-normal @ centre), centroid=centre, indices=idx,
                          area=_hull_area(P[idx], normal), rms=float(np.sqrt(np.mean(res * res)))))
        out[idx] = new
    return faces, out
