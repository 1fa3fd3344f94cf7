"""Occlusion-aware verification of a pose hypothesis against a whole scene seen from one viewpoint.

A model point in a hypothesized pose is *occluded* when the scene holds a point on (nearly) the same ray from the
sensor that is clearly nearer: nothing can be said about it, so it leaves the score's denominator. It is a
*free-space violation* when the scene holds a point on that ray clearly farther: the sensor saw through where the
model claims a surface. Violations stay in the denominator as unexplained points, so a pose that floats in front
of what was seen scores low, while a correct pose partly hidden behind other objects keeps a high score.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from mks.errors import InputError
from mks.models.ppf.kernels import nearest_within, radius_grid
from mks.spatial.kdtree import build_tree, check_tree
from mks.transform import transform_points, transform_vectors
from mks.validation import as_points, check_positive

#: Defaults of :class:`OcclusionScorer` (metres, radians); :class:`~mks.models.ppf.MatchSettings` holds the
#: detector's own.
DEPTH_MARGIN = 0.02
ANGULAR_RADIUS = float(np.radians(0.25))


class OcclusionScorer:
    """Occlusion-aware scores of pose hypotheses against one scene seen from one viewpoint.

    The two indexes the test needs (scene points, and their directions from the sensor as points on the unit
    sphere) are built once and serve every hypothesis: uniform hash grids whose cell is the query radius
    (:func:`~mks.models.ppf.kernels.nearest_within`, exact nearest-within-radius answers, built in a few
    milliseconds where a k-d tree over a 300k-point frame takes a tenth of a second).

    Parameters
    ----------
    scene_points : Frame or array_like, shape (N, 3)
        The whole scene (not only the candidate cluster), in the scene frame, metres. NaN policy: rows holding
        NaN or inf are dropped; none left is an :class:`~mks.errors.InputError`.
    viewpoint : array_like, shape (3,)
        Sensor position in the scene frame.
    depth_margin : float
        Metres by which a scene point on the same ray must be nearer (occluder) or farther (violation).
    angular_radius : float
        Radians: the scene point nearest in direction to a model point's ray stands for that ray when it lies
        within this angle (a few times the sensors' angular sampling); farther, the ray is unobserved.
    tree : scipy.spatial.cKDTree, optional
        Prebuilt index over the finite rows of ``scene_points``, in order; it then answers the inlier queries
        (otherwise a grid does, built at the first :meth:`score` for its ``inlier_distance``).
    """

    def __init__(self, scene_points, viewpoint, *, depth_margin: float = DEPTH_MARGIN,
                 angular_radius: float = ANGULAR_RADIUS, tree: cKDTree | None = None):
        vp = np.asarray(viewpoint, dtype=np.float64).reshape(-1)
        if vp.shape != (3,) or not np.isfinite(vp).all():
            raise InputError(f"viewpoint must be 3 finite numbers, got {viewpoint!r}")
        sp = as_points(scene_points, nan="drop", dim=None, name="scene_points")
        if sp.shape[1] != 3 or len(sp) == 0:
            raise InputError(f"occlusion_aware_score needs a non-empty (N, 3) scene, got {sp.shape}")
        self.viewpoint = vp
        self.depth_margin = check_positive(depth_margin, "depth_margin", allow_zero=True)
        self.angular_radius = check_positive(angular_radius, "angular_radius")
        self.points = sp
        self.tree = None if tree is None else check_tree(tree, len(sp))
        rel = sp - vp
        self._range = np.sqrt(rel[:, 0] ** 2 + rel[:, 1] ** 2 + rel[:, 2] ** 2)
        # Directions as points on the unit sphere: chord length ~ angle. A point at the viewpoint has none.
        with np.errstate(invalid="ignore", divide="ignore"):
            self._dirs = np.ascontiguousarray(rel / self._range[:, None])
        self._dirs[self._range == 0] = 2.0  # off the unit sphere: never within the angular radius
        self._ray_grid = radius_grid(self._dirs, self.angular_radius)
        self._ray_tree = build_tree(self._dirs) if self._ray_grid is None else None
        self._grids: dict[float, tuple | None] = {}

    def _scene_nearest(self, q: np.ndarray, inlier_distance: float) -> np.ndarray:
        """Distance from each row of ``q`` to the nearest scene point closer than ``inlier_distance`` (inf if
        none)."""
        if self.tree is not None:
            return self.tree.query(q, distance_upper_bound=inlier_distance)[0]
        key = float(inlier_distance)
        if key not in self._grids:
            self._grids[key] = radius_grid(self.points, key)
            if self._grids[key] is None:  # too wide for a grid: a tree instead
                self.tree = build_tree(self.points)
                return self.tree.query(q, distance_upper_bound=inlier_distance)[0]
        return nearest_within(self._grids[key], q, key)[0]

    def score(self, T_scene_model: np.ndarray, model_points: np.ndarray, model_normals: np.ndarray, *,
              inlier_distance: float, violation_penalty: float = 0.0, explain_silhouette: bool = False) -> dict:
        """Score a pose by the model points the scene explains, among those the sensor could have seen.

        Parameters
        ----------
        T_scene_model : ndarray, shape (4, 4)
            Hypothesized pose, ``p_scene = T_scene_model @ p_model``.
        model_points, model_normals : ndarray, shape (M, 3)
            Dense model samples and their outward normals, model frame, metres.
        inlier_distance : float
            A model point is explained by a scene point within this distance, metres.
        violation_penalty : float
            Each free-space violation also takes this many explained points off the score's numerator (never
            below 0): a point the sensor saw through is evidence against the pose, where an unexplained point
            that it did not see is only its absence.
        explain_silhouette : bool
            A point with a scene point within ``inlier_distance`` is explained, and no violation, even when its own
            ray met a farther scene point: at a right pose's silhouette the ray passes just beside the object to
            the background. Off, such a point is a violation, which is what tells a near end-symmetric object
            turned end to end (its ends protrude by less than the inlier distance) from the right way round.

        Returns
        -------
        dict
            ``score`` ((explained - violation_penalty * violations) / counted), ``counted``, ``explained``,
            ``facing``, ``occluded``, ``violations``.
        """
        if not (np.isfinite(violation_penalty) and violation_penalty >= 0):
            raise InputError(f"violation_penalty must be >= 0, got {violation_penalty!r}")
        vp, sp = self.viewpoint, self.points
        mp = transform_points(T_scene_model, np.asarray(model_points, dtype=np.float64))
        mn = transform_vectors(T_scene_model, np.asarray(model_normals, dtype=np.float64))
        to_vp = vp - mp
        rng_m = np.linalg.norm(to_vp, axis=1)
        facing = np.einsum("ij,ij->i", mn, to_vp) > 0  # back faces cannot be seen
        # The scene point nearest in direction to each model point's ray.
        rays = -to_vp / rng_m[:, None]
        if self._ray_grid is not None:
            dist, j = nearest_within(self._ray_grid, rays, self.angular_radius)
        else:
            dist, j = self._ray_tree.query(rays, distance_upper_bound=self.angular_radius)
        observed = facing & np.isfinite(dist)
        r_scene = np.where(observed, self._range[np.minimum(j, len(sp) - 1)], np.nan)
        with np.errstate(invalid="ignore"):
            occluded = observed & (r_scene < rng_m - self.depth_margin)
            violation = observed & (r_scene > rng_m + self.depth_margin)
        counted = facing & ~occluded
        near = np.isfinite(self._scene_nearest(mp[counted], inlier_distance))
        seen_through = violation[counted] & ~near if explain_silhouette else violation[counted]
        # A point is explained by a scene point near it, unless the sensor saw through it along its own ray.
        explained = int((near & ~seen_through).sum())
        n = int(counted.sum())
        violations = int(seen_through.sum())
        credit = max(explained - violation_penalty * violations, 0.0)
        return {"score": credit / n if n else 0.0, "counted": n, "explained": explained,
                "facing": int(facing.sum()), "occluded": int(occluded.sum()), "violations": violations}


def occlusion_aware_score(T_scene_model: np.ndarray, model_points: np.ndarray, model_normals: np.ndarray,
                          scene_points: np.ndarray, viewpoint: np.ndarray, *, inlier_distance: float,
                          depth_margin: float = DEPTH_MARGIN, angular_radius: float = ANGULAR_RADIUS,
                          tree: cKDTree | None = None, violation_penalty: float = 0.0,
                          explain_silhouette: bool = False) -> dict:
    """Score one pose by the model points the scene explains, among those it could have seen.

    A one-shot :class:`OcclusionScorer`; to score several poses against one scene, make the scorer once.

    Parameters
    ----------
    T_scene_model : ndarray, shape (4, 4)
        Hypothesized pose, ``p_scene = T_scene_model @ p_model``.
    model_points, model_normals : ndarray, shape (M, 3)
        Dense model samples and their outward normals, model frame, metres.
    scene_points : ndarray, shape (N, 3)
        The whole scene (not only the candidate cluster), in the scene frame; NaN rows are dropped.
    viewpoint : ndarray, shape (3,)
        Sensor position in the scene frame.
    inlier_distance : float
        A model point is explained by a scene point within this distance, metres.
    depth_margin, angular_radius, tree
        As in :class:`OcclusionScorer`.
    violation_penalty, explain_silhouette
        As in :meth:`OcclusionScorer.score`.

    Returns
    -------
    dict
        ``score``, ``counted``, ``explained``, ``facing``, ``occluded``, ``violations``, as
        :meth:`OcclusionScorer.score` gives them.
    """
    scorer = OcclusionScorer(scene_points, viewpoint, depth_margin=depth_margin, angular_radius=angular_radius,
                             tree=tree)
    return scorer.score(T_scene_model, model_points, model_normals, inlier_distance=inlier_distance,
                        violation_penalty=violation_penalty, explain_silhouette=explain_silhouette)
