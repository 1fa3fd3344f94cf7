"""Object detection and 6-D pose by point pair features: train, vote, cluster, refine, verify.

>>> det = PPFDetector().fit(mks.io.read_mesh("bunny.ply"))           # doctest: +SKIP
>>> result = det.detect(mks.io.read("scan.pcd"))                      # doctest: +SKIP
>>> result.instances[0].T_scene_model, result.instances[0].score      # doctest: +SKIP
"""
from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
from scipy.spatial import cKDTree

from mks.errors import ConfigError, InputError
from mks.frame import Frame
from mks.models.ppf.cloud import prepare_cloud
from mks.models.ppf.feature import local_frames, pose_from_alignment
from mks.models.ppf.model import ModelSettings, PPFModel
from mks.models.ppf.verify import suppress, verify_pose, visible_mask
from mks.transform import transform_points, transform_vectors
from mks.models.ppf.kernels import greedy_clusters, grid_index, vote


@dataclasses.dataclass(frozen=True)
class MatchSettings:
    """How a scene is matched against a model. Distances are relative to the model diameter or sampling step.

    Parameters
    ----------
    reference_step : int
        Every n-th subsampled scene point is a reference point.
    alpha_bins : int
        Bins of the rotation angle alpha over 2 pi (at most 64: one flag bit each).
    spread : float
        A feature value within this fraction of a bin edge also looks up the neighbouring bin (0 disables).
    peaks_per_reference : int
        Accumulator cells kept per reference point.
    peak_ratio : float
        Kept cells need at least this fraction of the reference's best cell's votes.
    cluster_rotation_deg : float
        Poses within this rotation of a cluster's seed may join it.
    cluster_translation : float
        ... and within this distance of its model centroid, relative to the diameter.
    candidates : int
        Best clusters scored without refinement.
    refine : int
        Of those, how many (best coarse scores) are refined by ICP and scored again.
    icp_iterations : int
        Point-to-plane ICP iterations per refined hypothesis (two stages, this many each).
    inlier_distance : float
        A model point is explained by a scene point within this distance, relative to the sampling step.
    normal_tolerance_deg : float
        ... whose normal agrees within this angle.
    min_score : float
        Instances below this score are not reported.
    instances : int
        At most this many instances.
    max_overlap : float
        Non-maximum suppression: a hypothesis whose scene inliers are more than this fraction explained by a better
        one is dropped.
    """

    reference_step: int = 5
    alpha_bins: int = 30
    spread: float = 0.25
    peaks_per_reference: int = 3
    peak_ratio: float = 0.8
    cluster_rotation_deg: float = 20.0
    cluster_translation: float = 0.1
    candidates: int = 32
    refine: int = 8
    icp_iterations: int = 10
    inlier_distance: float = 0.5
    normal_tolerance_deg: float = 30.0
    min_score: float = 0.5
    instances: int = 10
    max_overlap: float = 0.5

    def __post_init__(self):
        def need(cond, key, what):
            if not cond:
                raise ConfigError(f"{key} must be {what}, got {getattr(self, key)!r}")

        need(isinstance(self.reference_step, int) and self.reference_step >= 1, "reference_step", "an integer >= 1")
        need(isinstance(self.alpha_bins, int) and 4 <= self.alpha_bins <= 64, "alpha_bins", "an integer in [4, 64]")
        need(0 <= self.spread < 0.5, "spread", "in [0, 0.5)")
        need(isinstance(self.peaks_per_reference, int) and self.peaks_per_reference >= 1, "peaks_per_reference",
             "an integer >= 1")
        need(0 <= self.peak_ratio <= 1, "peak_ratio", "in [0, 1]")
        need(0 < self.cluster_rotation_deg <= 180, "cluster_rotation_deg", "in (0, 180]")
        need(self.cluster_translation > 0, "cluster_translation", "positive")
        need(isinstance(self.candidates, int) and self.candidates >= 1, "candidates", "an integer >= 1")
        need(isinstance(self.refine, int) and self.refine >= 0, "refine", "an integer >= 0")
        need(isinstance(self.icp_iterations, int) and self.icp_iterations >= 1, "icp_iterations", "an integer >= 1")
        need(self.inlier_distance > 0, "inlier_distance", "positive")
        need(0 < self.normal_tolerance_deg <= 180, "normal_tolerance_deg", "in (0, 180]")
        need(0 <= self.min_score <= 1, "min_score", "in [0, 1]")
        need(isinstance(self.instances, int) and self.instances >= 1, "instances", "an integer >= 1")
        need(0 <= self.max_overlap <= 1, "max_overlap", "in [0, 1]")


@dataclasses.dataclass(frozen=True)
class Detection:
    """One detected instance.

    Attributes
    ----------
    T_scene_model : ndarray, shape (4, 4)
        Pose of the model in the scene: ``p_scene = T_scene_model @ p_model``.
    score : float
        Fraction of the counted model points (the visible ones, when the viewpoint is known) that have a scene
        point within the inlier distance with an agreeing normal.
    inlier_fraction : float
        The same fraction over all model points, visible or not.
    votes : int
        Votes of the pose cluster the instance came from.
    """

    T_scene_model: np.ndarray
    score: float
    inlier_fraction: float
    votes: int

    def to_json(self) -> dict:
        return {"T_scene_model": np.asarray(self.T_scene_model).tolist(), "score": self.score,
                "inlier_fraction": self.inlier_fraction}


@dataclasses.dataclass(frozen=True)
class DetectionResult:
    """Instances best first, and the seconds spent in ``train`` (0 unless this call trained), ``match`` (scene
    preparation, voting, clustering) and ``refine`` (ICP, verification, suppression)."""

    instances: list[Detection]
    seconds: dict[str, float]

    def to_json(self) -> dict:
        return {"instances": [d.to_json() for d in self.instances], "seconds": dict(self.seconds)}


def _frame_arrays(scene) -> tuple[np.ndarray, np.ndarray | None, bool, Frame | None]:
    if isinstance(scene, Frame):
        if not scene.has_xyz:
            raise InputError(f"the scene has no x y z fields; fields are {scene.names}")
        return (np.asarray(scene.xyz, dtype=np.float64), np.asarray(scene.normals, dtype=np.float64)
                if scene.has_normals else None, scene.is_organized, scene)
    p = np.asarray(scene, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] not in (3, 6):
        raise InputError(f"a scene array must have shape (N, 3) or (N, 6) with normals, got {p.shape}")
    return p[:, :3], (p[:, 3:] if p.shape[1] == 6 else None), False, None


def scene_viewpoint(scene, viewpoint="auto") -> np.ndarray | None:
    """The sensor position used for normal signs and visibility.

    ``"auto"``: the frame's sensor origin when the frame is organized (a range image is taken from its sensor) or
    carries a non-identity ``T_frame_sensor``; otherwise unknown (None). An array (3,) is used as given; None
    means unknown.
    """
    if viewpoint is None:
        return None
    if isinstance(viewpoint, str):
        if viewpoint != "auto":
            raise ConfigError(f"viewpoint must be 'auto', None or 3 numbers, got {viewpoint!r}")
        if isinstance(scene, Frame) and (scene.is_organized or not np.allclose(scene.T_frame_sensor, np.eye(4))):
            return np.asarray(scene.sensor_origin, dtype=np.float64)
        return None
    vp = np.asarray(viewpoint, dtype=np.float64)
    if vp.shape != (3,) or not np.isfinite(vp).all():
        raise ConfigError(f"viewpoint must be 3 finite numbers, got {viewpoint!r}")
    return vp


class PPFDetector:
    """Point pair feature detector (Drost et al. 2010, with the improvements of Hinterstoisser et al. 2016 and
    Vidal et al. 2018), with point-to-plane ICP refinement and inlier verification.

    Parameters
    ----------
    model_settings : ModelSettings
        Sampling and hashing, used by :meth:`fit` (a loaded model keeps its own).
    match_settings : MatchSettings
        Voting, clustering, refinement and verification.

    Attributes
    ----------
    model_ : PPFModel
        The trained model (after :meth:`fit`).
    train_seconds_ : float
        Time :meth:`fit` took.
    vote_counts_ : dict
        Of the last :meth:`detect`: scene pairs that voted, non-empty table lookups and model pairs retrieved.
    """

    def __init__(self, model_settings: ModelSettings | None = None, match_settings: MatchSettings | None = None):
        self.model_settings = model_settings or ModelSettings()
        self.match_settings = match_settings or MatchSettings()
        self.model_: PPFModel | None = None
        self.train_seconds_ = 0.0
        self.vote_counts_: dict[str, int] = {}

    # ------------------------------------------------------------------------------------------ training
    def fit(self, model, *, scale: float = 1.0, viewpoint="auto", orient_normals: bool = True) -> "PPFDetector":
        """Train on a model: a :class:`PPFModel`, a ``trimesh.Trimesh``, a :class:`Frame` or an (N, 3|6) array.

        ``scale`` multiplies the model's coordinates (0.001 for a model in millimetres). For a cloud, ``viewpoint``
        is as in :meth:`detect`, and ``orient_normals=False`` keeps the signs of given normals (by default they
        are re-chosen, see :mod:`mks.models.ppf.cloud`). Mesh normals always keep their winding's sign.
        """
        t0 = time.perf_counter()
        if isinstance(model, PPFModel):
            trained = model
        elif hasattr(model, "faces") and hasattr(model, "vertices"):
            mesh = model
            if scale != 1.0:
                mesh = mesh.copy()
                mesh.apply_scale(scale)
            trained = PPFModel.from_mesh(mesh, settings=self.model_settings)
            scale = 1.0
        else:
            points, normals, _, frame = _frame_arrays(model)
            vp = scene_viewpoint(frame if frame is not None else None, viewpoint)
            trained = PPFModel.from_points(points * scale, normals, settings=self.model_settings,
                                           viewpoint=None if vp is None else vp * scale, orient=orient_normals)
            scale = 1.0
        if scale != 1.0:
            trained = trained.scaled(scale)
        self.model_ = trained
        self.train_seconds_ = time.perf_counter() - t0
        return self

    # ------------------------------------------------------------------------------------------ matching
    def detect(self, scene, *, instances: int | None = None, min_score: float | None = None,
               viewpoint="auto", orient_normals: bool = True) -> DetectionResult:
        """Find instances of the model in a scene.

        Parameters
        ----------
        scene : Frame or ndarray, shape (N, 3) or (N, 6)
            Scene points in metres (NaN rows ignored), optionally with normals.
        instances, min_score : optional
            Override :class:`MatchSettings` ``instances`` and ``min_score``.
        viewpoint : "auto", None or array_like (3,)
            Sensor position in the scene frame (see :func:`scene_viewpoint`); it orients estimated normals and
            restricts the score to visible model points.
        orient_normals : bool
            Re-choose the signs of normals the scene comes with (default; file normals often point to an
            arbitrary origin). False keeps them; estimated normals are always oriented.

        Returns
        -------
        DetectionResult
            Instances best first with ``score >= min_score``, and timings.
        """
        if self.model_ is None:
            raise InputError("PPFDetector.detect called before fit")
        ms = self.match_settings
        k_max = ms.instances if instances is None else int(instances)
        s_min = ms.min_score if min_score is None else float(min_score)
        if k_max < 1:
            raise ConfigError(f"instances must be >= 1, got {k_max}")
        if not 0 <= s_min <= 1:
            raise ConfigError(f"min_score must be in [0, 1], got {s_min}")
        model = self.model_
        points, normals, _, frame = _frame_arrays(scene)
        vp = scene_viewpoint(frame if frame is not None else None, viewpoint)

        t0 = time.perf_counter()
        cloud = prepare_cloud(points, normals, step=model.step, dense_fraction=model.settings.dense_fraction,
                              normal_radius=model.settings.normal_radius * model.step,
                              normal_cluster_deg=model.settings.normal_cluster_deg, viewpoint=vp,
                              orient=orient_normals)
        if vp is None and cloud.viewpoint is not None:
            vp = cloud.viewpoint
        elif vp is None and cloud.view_direction is not None:
            # A single view without a known sensor: a far virtual sensor along the direction it was seen from.
            c = cloud.dense_points.mean(axis=0)
            extent = float(np.linalg.norm(cloud.dense_points - c, axis=1).max())
            vp = c + cloud.view_direction * (10.0 * (extent + model.diameter))
        poses, votes = self._vote_and_cluster(cloud.points, cloud.normals)
        t1 = time.perf_counter()
        found = self._refine_and_verify(poses, votes, cloud, vp, k_max, s_min)
        t2 = time.perf_counter()
        return DetectionResult(found, {"train": self.train_seconds_, "match": t1 - t0, "refine": t2 - t1})

    predict = detect

    def _vote_and_cluster(self, sp: np.ndarray, sn: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Cluster poses (C, 4, 4) and their summed votes (C,), best first."""
        model, ms = self.model_, self.match_settings
        if len(sp) < 2:
            return np.zeros((0, 4, 4)), np.zeros(0, dtype=np.int64)
        refs = np.arange(0, len(sp), ms.reference_step, dtype=np.int64)
        frames = local_frames(sn[refs])
        radius = model.diameter
        t = model.table
        m_idx, a_idx, v, counts = vote(sp, sn, refs, frames, grid_index(sp, radius), t.slots, t.offsets,
                                       t.reference, t.phi, len(model.points), t.distance_step, t.distance_bins,
                                       t.angle_bins, ms.alpha_bins, math.radians(model.settings.min_normal_angle_deg),
                                       ms.spread, radius, ms.peaks_per_reference, ms.peak_ratio)
        self.vote_counts_ = {"pairs": int(counts[0]), "lookups": int(counts[1]), "retrieved": int(counts[2])}
        r_i, k_i = np.nonzero(m_idx >= 0)
        if len(r_i) == 0:
            return np.zeros((0, 4, 4)), np.zeros(0, dtype=np.int64)
        mi = m_idx[r_i, k_i]
        alpha = (a_idx[r_i, k_i] + 0.5) * (2 * np.pi / ms.alpha_bins)
        hv = v[r_i, k_i]
        model_frames = local_frames(model.normals)
        T = pose_from_alignment(sp[refs[r_i]], frames[r_i], model.points[mi], model_frames[mi], alpha)
        order_h = np.argsort(-hv, kind="stable")
        T, hv = T[order_h], hv[order_h]
        centres = T[:, :3, :3] @ model.centroid + T[:, :3, 3]
        labels = greedy_clusters(np.ascontiguousarray(T[:, :3, :3]), np.ascontiguousarray(centres),
                                 1.0 + 2.0 * math.cos(math.radians(ms.cluster_rotation_deg)),
                                 ms.cluster_translation * model.diameter)
        n_c = int(labels.max()) + 1
        w = hv.astype(np.float64)
        total = np.bincount(labels, weights=w, minlength=n_c)
        best = np.argsort(-total, kind="stable")[: ms.candidates]
        out = np.zeros((len(best), 4, 4))
        for k, c in enumerate(best):
            sel = labels == c
            ws = w[sel]
            # Vote-weighted mean: translation of the centroid, rotation as the chordal mean (SVD projection).
            M = np.einsum("h,hij->ij", ws, T[sel, :3, :3])
            U, _, Vt = np.linalg.svd(M)
            R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
            c_mean = ws @ centres[sel] / ws.sum()
            out[k, :3, :3] = R
            out[k, :3, 3] = c_mean - R @ model.centroid
            out[k, 3, 3] = 1.0
        return out, total[best].astype(np.int64)

    def _refine_and_verify(self, poses, votes, cloud, vp, k_max, s_min) -> list[Detection]:
        from mks.geometry.icp import icp

        model, ms = self.model_, self.match_settings
        if len(poses) == 0:
            return []
        step = model.step
        eps = ms.inlier_distance * step
        ncos = math.cos(math.radians(ms.normal_tolerance_deg))
        tree = cKDTree(cloud.dense_points)

        def check(T, level):
            if level == "coarse":
                # Unrefined poses are a few degrees off: a looser test ranks them for refinement.
                return verify_pose(T, model.points, model.normals, tree, cloud.dense_normals,
                                   inlier_distance=2.0 * eps, normal_cos=math.cos(math.radians(45.0)),
                                   viewpoint=vp, step=step, coverage=model.coverage)
            return verify_pose(T, model.dense_points, model.dense_normals, tree, cloud.dense_normals,
                               inlier_distance=eps, normal_cos=ncos, viewpoint=vp, step=step,
                               coverage=model.coverage)

        # Coarse scores on the PPF level pick the hypotheses worth ICP; ICP moves the PPF-level points (enough
        # to constrain 6 DOF) onto the dense scene, and the final score uses the dense model.
        coarse = [check(T, "coarse") for T in poses]
        order = [i for i in np.argsort([-c.score for c in coarse], kind="stable")[: ms.refine]
                 if coarse[i].score >= 0.5 * s_min]
        extent = float(np.linalg.norm(model.points - model.centroid, axis=1).max())

        def refine(T, visible, distance):
            centre = T[:3, :3] @ model.centroid + T[:3, 3]
            near = tree.query_ball_point(centre, extent + 3 * step)
            if len(near) < 6:
                return T
            src = model.points[visible] if visible.sum() >= 6 else model.points
            res = icp(src, cloud.dense_points[near], target_normals=cloud.dense_normals[near], T_init=T,
                      method="point_to_plane", max_iterations=ms.icp_iterations,
                      max_correspondence_distance=distance, trim_fraction=1.0, tolerance=1e-3 * step, workers=1)
            return res.T_target_source if res.inlier_count >= 6 else T

        # Stage 1: every candidate, ICP with a wide correspondence distance, then suppression.
        results: list[tuple[np.ndarray, object, int]] = []
        rot_cos = 1.0 + 2.0 * math.cos(math.radians(min(2.0 * ms.cluster_rotation_deg, 180.0)))
        for i in order:
            T = poses[i]
            centre = T[:3, :3] @ model.centroid + T[:3, 3]
            # A candidate next to one already refined would converge to the same pose: skip its ICP.
            if any(np.linalg.norm(centre - (R[:3, :3] @ model.centroid + R[:3, 3])) < 2 * ms.cluster_translation
                   * model.diameter and np.trace(R[:3, :3].T @ T[:3, :3]) >= rot_cos for R, _, _ in results):
                continue
            T = refine(T, coarse[i].visible, 2.0 * step)
            results.append((T, check(T, "dense"), int(votes[i])))
        if not results:
            return []
        kept = suppress(np.array([r[1].score for r in results]), [r[1].scene_inliers for r in results],
                        len(cloud.dense_points), max_overlap=ms.max_overlap)
        # Stage 2: the survivors that may pass, ICP at the inlier distance, scored again.
        found = []
        for i in kept:
            T, ver, v = results[i]
            if ver.score < 0.8 * s_min or len(found) >= k_max:
                continue
            T = refine(T, visible_mask(transform_points(T, model.points), transform_vectors(T, model.normals),
                                       vp, step) if vp is not None else np.ones(len(model.points), bool), eps)
            ver = check(T, "dense")
            if ver.score >= s_min:
                found.append(Detection(T, ver.score, ver.inlier_fraction, v))
        found.sort(key=lambda d: -d.score)
        return found[:k_max]


__all__ = ["Detection", "DetectionResult", "MatchSettings", "PPFDetector", "scene_viewpoint"]
