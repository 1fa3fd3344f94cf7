"""Joining the pieces of one object that Euclidean clustering cut apart, and dropping leftovers of the support.

Seen from one head, an object is often visible only in pieces: a nearer object's shadow cuts a strip out of it, or
the object hides its own middle (a valve's hand wheel seen from behind its pipe: the spokes vanish behind the pipe
and the rim floats). Euclidean clustering, which knows only distances, makes each piece a segment. Two physical
facts join them again:

* **Support.** Nothing floats: a cluster whose lowest point lies more than ``support_gap`` above the support plane
  stands on nothing, so it belongs to the nearest cluster (within ``support_distance``) -- unless what lies below
  it is hidden from the sensor by another surface (the top of an object standing behind a nearer one floats in
  view too, and its support is in the nearer one's shadow).
* **Shadows.** When the straight gap between two clusters is hidden from the sensor by a *third* surface (every
  ray from the viewpoint to the gap meets a nearer point of neither cluster), the gap is no evidence of two
  objects, and the clusters within ``join_distance`` are joined. A gap in the shadow of one of the two clusters
  themselves (an object standing behind another) is not: such pairs stay apart.

Clusters that are a thin sheet parallel to the support plane (their own least-squares thickness below
``flat_thickness``, or below ``flat_ratio`` of their breadth: the noise of a far surface is thicker) are leftovers
of the support surface that its plane model missed (a slight curvature or tilt), not objects, and are dropped; so are the sparse points of a cluster within ``skirt_height`` of the support plane
(fewer than ``skirt_neighbours`` others within ``skirt_radius``): the tail of the support surface's noise, which a
generous cluster tolerance hangs around an object's base as a skirt wider than the object.
"""
from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import cKDTree

from mks.errors import InputError

__all__ = ["JoinSettings", "closest_points", "flat_segments", "hidden_fraction", "join_segments", "skirt_points",
           "unsupported_segments"]


@dataclasses.dataclass(frozen=True)
class JoinSettings:
    """Settings of :func:`join_segments`.

    Parameters
    ----------
    support_gap : float
        Metres: a cluster whose lowest point is higher than this above its support plane is unsupported.
    support_distance : float
        Metres: an unsupported cluster joins the nearest cluster when their closest points are this near.
    join_distance : float
        Metres: two clusters whose closest points are this near are joined when the gap is hidden.
    hidden_fraction : float
        Fraction of the gap's samples that must be hidden by a third surface.
    samples : int
        Points sampled along the gap between the two closest points (ends excluded).
    occlusion_margin : float
        Metres a point must lie in front of a gap sample, along its ray, to hide it.
    angular_radius : float
        Radians around a gap sample's ray within which a nearer point hides it (about the points' angular
        spacing, a few times the voxel size over the range).
    flat_thickness : float, optional
        Metres: a cluster thinner than this about its own plane, that plane within ``flat_angle`` of a support
        plane, is dropped (None keeps every cluster).
    flat_ratio : float
        A cluster whose thickness (smallest principal spread) is below this fraction of its breadth (middle
        principal spread) is a sheet too.
    flat_angle : float
        Radians.
    skirt_height : float
        Metres above the support plane where sparse cluster points are the support's noise (0 keeps them).
    skirt_radius : float
        Metres.
    skirt_neighbours : int
        A point near the support with fewer other points than this within ``skirt_radius`` is dropped.
    """

    support_gap: float = 0.03
    support_distance: float = 0.15
    join_distance: float = 0.08
    hidden_fraction: float = 0.8
    samples: int = 8
    occlusion_margin: float = 0.02
    angular_radius: float = 0.005
    flat_thickness: float | None = 0.006
    flat_ratio: float = 0.05
    flat_angle: float = np.deg2rad(15.0)
    skirt_height: float = 0.025
    skirt_radius: float = 0.01
    skirt_neighbours: int = 3

    def __post_init__(self):
        for name in ("support_gap", "support_distance", "join_distance", "occlusion_margin", "angular_radius",
                     "flat_ratio", "flat_angle", "skirt_height", "skirt_radius"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise InputError(f"JoinSettings.{name} must be a non-negative number, got {v!r}")
        if not 0 < self.hidden_fraction <= 1:
            raise InputError(f"JoinSettings.hidden_fraction must be in (0, 1], got {self.hidden_fraction!r}")
        for name in ("samples", "skirt_neighbours"):
            v = getattr(self, name)
            if int(v) != v or v < (1 if name == "samples" else 0):
                raise InputError(f"JoinSettings.{name} must be a {'positive' if name == 'samples' else 'non-negative'}"
                                 f" integer, got {v!r}")
        if self.flat_thickness is not None and not (np.isfinite(self.flat_thickness) and self.flat_thickness > 0):
            raise InputError(f"JoinSettings.flat_thickness must be positive or None, got {self.flat_thickness!r}")


def unsupported_segments(labels: np.ndarray, heights: np.ndarray, gap: float) -> np.ndarray:
    """Ids of the clusters (labels >= 0) whose lowest point is more than ``gap`` above the support.

    Parameters
    ----------
    labels : ndarray, shape (N,), int
    heights : ndarray, shape (N,)
        Height of each point above its support plane, metres (NaN where unknown: ignored).
    gap : float
    """
    ids = np.unique(labels[labels >= 0])
    ok = (labels >= 0) & np.isfinite(heights)
    low = np.full(ids.size, np.inf)
    np.minimum.at(low, np.searchsorted(ids, labels[ok]), heights[ok])
    return ids[np.isfinite(low) & (low > gap)]


def skirt_points(points: np.ndarray, labels: np.ndarray, heights: np.ndarray, height: float, radius: float,
                 neighbours: int) -> np.ndarray:
    """Mask (N,) of the clustered points below ``height`` above the support with fewer than ``neighbours`` other
    clustered points within ``radius`` metres (NaN heights are never skirt)."""
    lab = np.asarray(labels)
    h = np.asarray(heights, dtype=np.float64)
    clustered = np.flatnonzero(lab >= 0)
    out = np.zeros(len(lab), dtype=bool)
    with np.errstate(invalid="ignore"):
        low = clustered[h[clustered] < height]
    if low.size == 0:
        return out
    counts = cKDTree(points[clustered]).query_ball_point(points[low], radius, return_length=True)
    out[low[np.asarray(counts) - 1 < neighbours]] = True
    return out


def closest_points(a: np.ndarray, b: np.ndarray, tree_a: cKDTree | None = None, *,
                   upper: float = np.inf) -> tuple[float, int, int]:
    """The closest pair between two point sets: ``(distance, i, j)`` with ``a[i]``, ``b[j]`` (inf, -1, -1 when
    none is within ``upper``)."""
    tree_a = tree_a if tree_a is not None else cKDTree(a)
    d, i = tree_a.query(b, distance_upper_bound=upper)
    if not np.isfinite(d).any():
        return np.inf, -1, -1
    j = int(np.argmin(d))
    return float(d[j]), int(i[j]), j


def hidden_fraction(p: np.ndarray, q: np.ndarray, viewpoint: np.ndarray, points: np.ndarray, owners: np.ndarray,
                    exclude, *, samples: int, margin: float, radius: float, tree: cKDTree | None = None) -> float:
    """Fraction of the samples on the open segment ``p -> q`` that a point of another owner hides.

    A sample ``s`` is hidden when some point whose owner is not in ``exclude`` lies within ``radius`` radians of
    the ray from ``viewpoint`` through ``s`` and more than ``margin`` nearer to the viewpoint.

    Parameters
    ----------
    p, q : ndarray, shape (3,)
    viewpoint : ndarray, shape (3,)
    points : ndarray, shape (N, 3)
        All observed points (finite).
    owners : ndarray, shape (N,), int
        Each point's cluster (-1 for none).
    exclude : collection of int
        Owners that do not count as hiding.
    tree : cKDTree, optional
        Over the unit directions from ``viewpoint`` to ``points`` (built when not given).
    """
    vp = np.asarray(viewpoint, dtype=np.float64)
    rel = points - vp
    rng = np.linalg.norm(rel, axis=1)
    if tree is None:
        tree = cKDTree(rel / np.maximum(rng, 1e-12)[:, None])
    t = (np.arange(samples) + 1.0) / (samples + 1.0)
    s = p[None] + t[:, None] * (q - p)[None]
    srel = s - vp
    srng = np.linalg.norm(srel, axis=1)
    chord = 2.0 * np.sin(radius / 2.0)
    excl = np.asarray(sorted(exclude))
    hidden = 0
    for k, nb in enumerate(tree.query_ball_point(srel / srng[:, None], chord)):
        nb = np.asarray(nb, dtype=np.intp)
        if nb.size and ((rng[nb] < srng[k] - margin) & ~np.isin(owners[nb], excl)).any():
            hidden += 1
    return hidden / samples


def flat_segments(points: np.ndarray, labels: np.ndarray, normals, thickness: float, angle: float, *,
                  ratio: float = 0.0) -> np.ndarray:
    """Ids of the clusters thinner than ``thickness`` about their own least-squares plane (twice the smallest
    principal standard deviation), or whose smallest principal deviation is below ``ratio`` times the middle one,
    that plane within ``angle`` of one of ``normals`` (unit support-plane normals, shape (P, 3))."""
    normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    out = []
    for sid in np.unique(labels[labels >= 0]):
        p = points[labels == sid]
        if len(p) < 3:
            continue
        w, v = np.linalg.eigh(np.cov((p - p.mean(axis=0)).T))
        n = v[:, 0]
        sd = np.sqrt(np.maximum(w, 0.0))
        thin = 2.0 * sd[0] < thickness or sd[0] < ratio * sd[1]
        if thin and (np.abs(normals @ n) >= np.cos(angle)).any():
            out.append(sid)
    return np.asarray(out, dtype=labels.dtype)


def _no_shadow(p, q, own) -> float:
    """Without a viewpoint nothing is known hidden."""
    return 0.0


class _Union:
    def __init__(self, ids):
        self.parent = {int(i): int(i) for i in ids}

    def find(self, i):
        while self.parent[i] != i:
            self.parent[i] = self.parent[self.parent[i]]
            i = self.parent[i]
        return i

    def union(self, i, j):
        a, b = self.find(i), self.find(j)
        if a != b:
            self.parent[max(a, b)] = min(a, b)


def join_segments(points: np.ndarray, labels: np.ndarray, *, heights: np.ndarray | None = None,
                  support_normals=None, viewpoint: np.ndarray | None = None, scene_points: np.ndarray | None = None,
                  scene_owners: np.ndarray | None = None, min_size: int = 1,
                  settings: JoinSettings | None = None) -> np.ndarray:
    """Join the clusters that are pieces of one object, drop the flat leftovers of the support surface.

    Parameters
    ----------
    points : ndarray, shape (N, 3)
        Locations (rows of unlabelled or non-finite points are ignored).
    labels : ndarray, shape (N,), int
        Cluster of each point, -1 for none.
    heights : ndarray, shape (N,), optional
        Height above the support plane (the support rule is skipped without it).
    support_normals : array_like, shape (P, 3), optional
        Support-plane normals (the flat rule is skipped without them).
    viewpoint : ndarray, shape (3,), optional
        The sensor's position in the points' frame (the shadow rule is skipped without it).
    scene_points, scene_owners : ndarray, optional
        Every observed point that may hide a gap and its cluster (-1 for none); default ``points`` and
        ``labels`` (finite rows).
    min_size : int
        Clusters left with fewer points once the skirts are dropped are dropped too (the clustering's minimum).
    settings : JoinSettings, optional

    Returns
    -------
    ndarray, shape (N,), int32
        Clusters renumbered ``0 ..`` by decreasing size; -1 elsewhere.
    """
    s = settings or JoinSettings()
    pts = np.asarray(points, dtype=np.float64)
    lab = np.asarray(labels)
    if pts.ndim != 2 or pts.shape[1] != 3 or lab.shape != (len(pts),):
        raise InputError(f"join_segments: points must be (N, 3) and labels (N,), got {pts.shape}, {lab.shape}")
    lab = np.where(np.isfinite(pts).all(axis=1), lab, -1).astype(np.int64)
    if heights is not None and s.skirt_height > 0:
        lab[skirt_points(pts, lab, heights, s.skirt_height, s.skirt_radius, s.skirt_neighbours)] = -1
    if s.flat_thickness is not None and support_normals is not None and len(np.atleast_1d(support_normals)):
        lab[np.isin(lab, flat_segments(pts, lab, support_normals, s.flat_thickness, s.flat_angle,
                                                ratio=s.flat_ratio))] = -1
    ids, counts = np.unique(lab[lab >= 0], return_counts=True)
    lab[np.isin(lab, ids[counts < min_size])] = -1
    ids = ids[counts >= min_size]
    if ids.size == 0:
        return lab.astype(np.int32)
    members = {int(i): np.flatnonzero(lab == i) for i in ids}
    trees = {i: cKDTree(pts[m]) for i, m in members.items()}
    lo = {i: pts[m].min(axis=0) for i, m in members.items()}
    hi = {i: pts[m].max(axis=0) for i, m in members.items()}
    uf = _Union(ids)
    reach = max(s.support_distance, s.join_distance)

    def gap(i, j, upper):
        # Boxes farther apart than ``upper`` cannot hold a closer pair.
        if (np.maximum(lo[i] - hi[j], 0) ** 2 + np.maximum(lo[j] - hi[i], 0) ** 2).sum() > upper ** 2:
            return np.inf, -1, -1
        return closest_points(pts[members[i]], pts[members[j]], trees[i], upper=upper)

    pairs = {}
    for a in ids:
        for b in ids[ids > a]:
            d, i, j = gap(int(a), int(b), reach)
            if np.isfinite(d):
                pairs[(int(a), int(b))] = (d, members[int(a)][i], members[int(b)][j])
    shadow = _no_shadow
    if viewpoint is not None:
        vp = np.asarray(viewpoint, dtype=np.float64).reshape(3)
        if scene_points is None:
            keep = lab >= 0
            scene_points, scene_owners = pts[keep], lab[keep]
        sp = np.asarray(scene_points, dtype=np.float64)
        so = np.asarray(scene_owners)
        fin = np.isfinite(sp).all(axis=1)
        sp, so = sp[fin], so[fin]
        rel = sp - vp
        tree = cKDTree(rel / np.maximum(np.linalg.norm(rel, axis=1), 1e-12)[:, None])

        def _shadow(p, q, own):
            return hidden_fraction(p, q, vp, sp, so, own, samples=s.samples, margin=s.occlusion_margin,
                                   radius=s.angular_radius, tree=tree)

        shadow = _shadow

    if heights is not None:
        h = np.asarray(heights, dtype=np.float64)
        floating = {int(u) for u in unsupported_segments(lab, h, s.support_gap)}
        if viewpoint is not None and support_normals is not None and len(np.atleast_1d(support_normals)):
            # A piece whose column down to the support is hidden by something else may stand behind it.
            n = np.asarray(support_normals, dtype=np.float64).reshape(-1, 3)[0]
            for u in sorted(floating):
                m = members[u]
                low = m[np.nanargmin(h[m])]
                if shadow(pts[low], pts[low] - h[low] * n, {u}) >= s.hidden_fraction:
                    floating.discard(u)
        while True:
            # A group stands when one of its pieces does; a floating group joins its nearest outside piece.
            groups = {}
            for i in ids:
                groups.setdefault(uf.find(int(i)), set()).add(int(i))
            best = None
            for g in groups.values():
                if not g <= floating:
                    continue
                near = [(v[0], k) for k, v in pairs.items() if v[0] <= s.support_distance
                        and ((k[0] in g) != (k[1] in g))]
                if near and (best is None or min(near) < best):
                    best = min(near)
            if best is None:
                break
            uf.union(*best[1])
    if viewpoint is not None:
        for (a, b), (d, i, j) in sorted(pairs.items(), key=lambda kv: kv[1][0]):
            if d > s.join_distance or uf.find(a) == uf.find(b):
                continue
            # A gap in the shadow of either piece (or of what they were already joined with) is no evidence.
            own = {int(k) for k in ids if uf.find(int(k)) in (uf.find(a), uf.find(b))}
            if shadow(pts[i], pts[j], own) >= s.hidden_fraction:
                uf.union(a, b)
    root = np.array([uf.find(int(i)) for i in ids])
    merged = np.full(len(lab), -1, dtype=np.int64)
    sel = lab >= 0
    merged[sel] = root[np.searchsorted(ids, lab[sel])]
    roots, counts = np.unique(merged[sel], return_counts=True)
    order = roots[np.argsort(-counts, kind="stable")]
    rank = np.empty(order.max() + 1, dtype=np.int64)
    rank[order] = np.arange(order.size)
    out = np.full(len(lab), -1, dtype=np.int32)
    out[sel] = rank[merged[sel]]
    return out
