"""Object detection and 6-D pose by correspondence grouping of local features (the PCL baseline of the ORC thesis).

The pipeline of PCL's correspondence-grouping tutorial, with FPFH in place of SHOT:

1. model and scene are subsampled and given oriented normals exactly as for point pair features
   (:func:`mks.models.ppf.cloud.prepare_cloud`, the *dense* level at half the sampling step);
2. keypoints: uniform (:func:`~mks.models.local.keypoints.uniform_keypoints`) or ISS;
3. an FPFH descriptor at every keypoint (:func:`~mks.models.local.fpfh.fpfh`);
4. each scene descriptor's nearest model descriptor by a k-d tree in descriptor space;
5. geometric-consistency grouping of those correspondences, then RANSAC for each group's pose;
6. point-to-plane ICP and the same verification as :class:`mks.models.ppf.PPFDetector` (the fraction of the
   visible model explained by the scene), non-maximum suppression and ``min_score``.

The result is a :class:`mks.models.ppf.DetectionResult`, so both methods print and serialize the same way.
"""
from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
from scipy.spatial import cKDTree

from mks.errors import ConfigError, InputError
from mks.frame import Frame
from mks.models.descriptors import segment_extent
from mks.models.local.fpfh import fpfh
from mks.models.local.grouping import geometric_consistency_groups, match_descriptors, ransac_pose
from mks.models.local.keypoints import iss_keypoints, uniform_keypoints
from mks.models.ppf.cloud import prepare_cloud
from mks.models.ppf.detector import Detection, DetectionResult, scene_viewpoint
from mks.models.ppf.verify import suppress, verify_pose, view_coverage, visible_mask
from mks.spatial.kdtree import KDIndex
from mks.transform import transform_points, transform_vectors

KEYPOINTS = ("uniform", "iss")


@dataclasses.dataclass(frozen=True)
class CGSettings:
    """Settings of correspondence-grouping detection. Lengths are relative to the sampling step
    ``sampling_step * model diameter``, so that one set of settings fits objects of any size.

    Parameters
    ----------
    sampling_step : float
        Sampling step relative to the model diameter (the dense level is half of it, as for PPF).
    normal_radius : float
        PCA radius of estimated normals.
    normal_cluster_deg : float
        Within a voxel, normals farther apart than this keep separate points.
    keypoints : {"uniform", "iss"}
        Scene keypoint detector (model keypoints are every dense model point).
    keypoint_step : float
        Voxel edge of uniform scene keypoints.
    iss_radius : float
        ISS salient radius.
    iss_nms_radius : float
        ISS non-maximum-suppression radius.
    descriptor_radius : float
        FPFH radius.
    fpfh_bins : int
        FPFH bins per angle.
    ratio : float
        Lowe's ratio test on descriptor matches (1 disables it).
    max_correspondences : int
        Correspondences kept, those of smallest descriptor distance.
    consensus : float
        Geometric consistency tolerance (PCL's ``gc_size``).
    min_group : int
        Smallest group (PCL's ``gc_threshold``).
    max_seeds : int
        Correspondences that may seed a group.
    hypotheses : int
        Largest groups posed by RANSAC, refined and verified.
    ransac_iterations : int
        RANSAC samples per group.
    ransac_inlier : float
        RANSAC inlier distance.
    icp_iterations : int
        Point-to-plane ICP iterations per stage (two stages).
    inlier_distance : float
        Verification: a model point is explained by a scene point this close ...
    normal_tolerance_deg : float
        ... whose normal agrees within this angle.
    min_score : float
        Instances below this score are not reported.
    instances : int
        At most this many instances.
    max_overlap : float
        Non-maximum suppression overlap.
    seed : int
        Seed of RANSAC.
    """

    sampling_step: float = 0.05
    normal_radius: float = 1.0
    normal_cluster_deg: float = 30.0
    keypoints: str = "uniform"
    keypoint_step: float = 1.0
    iss_radius: float = 1.5
    iss_nms_radius: float = 0.5
    descriptor_radius: float = 2.5
    fpfh_bins: int = 11
    ratio: float = 1.0
    max_correspondences: int = 3000
    consensus: float = 0.5
    min_group: int = 5
    max_seeds: int = 300
    hypotheses: int = 12
    ransac_iterations: int = 200
    ransac_inlier: float = 1.0
    icp_iterations: int = 15
    inlier_distance: float = 0.5
    normal_tolerance_deg: float = 30.0
    min_score: float = 0.5
    instances: int = 10
    max_overlap: float = 0.5
    seed: int = 0

    def __post_init__(self):
        def need(cond, key, what):
            if not cond:
                raise ConfigError(f"{key} must be {what}, got {getattr(self, key)!r}")

        def integer(key, minimum):
            v = getattr(self, key)
            need(isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v >= minimum, key,
                 f"an integer >= {minimum}")

        need(0 < self.sampling_step <= 0.5, "sampling_step", "in (0, 0.5]")
        for key in ("normal_radius", "keypoint_step", "iss_radius", "iss_nms_radius", "descriptor_radius",
                    "consensus", "ransac_inlier", "inlier_distance"):
            need(np.isfinite(getattr(self, key)) and getattr(self, key) > 0, key, "positive")
        need(0 < self.normal_cluster_deg <= 180, "normal_cluster_deg", "in (0, 180]")
        need(self.keypoints in KEYPOINTS, "keypoints", f"one of {KEYPOINTS}")
        integer("fpfh_bins", 2)
        need(0 < self.ratio <= 1, "ratio", "in (0, 1]")
        for key, m in (("max_correspondences", 3), ("min_group", 3), ("max_seeds", 1), ("hypotheses", 1),
                       ("ransac_iterations", 1), ("icp_iterations", 1), ("instances", 1), ("seed", 0)):
            integer(key, m)
        need(0 < self.normal_tolerance_deg <= 180, "normal_tolerance_deg", "in (0, 180]")
        need(0 <= self.min_score <= 1, "min_score", "in [0, 1]")
        need(0 <= self.max_overlap <= 1, "max_overlap", "in [0, 1]")


@dataclasses.dataclass(frozen=True)
class CGModel:
    """A model for correspondence grouping: its dense oriented points, descriptors at every one, and what
    verification needs.

    Attributes
    ----------
    points, normals : ndarray, shape (M, 3)
        Dense model points (metres, model frame) and unit normals; every one is a keypoint.
    descriptors : ndarray, shape (M, 3 * fpfh_bins)
        FPFH of each point.
    diameter : float
        Largest distance between two model points, metres.
    coverage : float
        Largest fraction of the model visible from one viewpoint (:func:`mks.models.ppf.verify.view_coverage`).
    settings : CGSettings
    """

    points: np.ndarray
    normals: np.ndarray
    descriptors: np.ndarray
    diameter: float
    coverage: float
    settings: CGSettings

    @property
    def step(self) -> float:
        return self.settings.sampling_step * self.diameter

    @property
    def centroid(self) -> np.ndarray:
        return self.points.mean(axis=0)


def _cloud_arrays(obj) -> tuple[np.ndarray, np.ndarray | None, Frame | None]:
    if isinstance(obj, Frame):
        if not obj.has_xyz:
            raise InputError(f"the cloud has no x y z fields; fields are {obj.names}")
        return (np.asarray(obj.xyz, dtype=np.float64),
                np.asarray(obj.normals, dtype=np.float64) if obj.has_normals else None, obj)
    p = np.asarray(obj, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] not in (3, 6):
        raise InputError(f"a cloud array must have shape (N, 3) or (N, 6) with normals, got {p.shape}")
    return p[:, :3], (p[:, 3:] if p.shape[1] == 6 else None), None


class CGDetector:
    """Correspondence-grouping detector with FPFH descriptors, RANSAC, ICP and inlier verification.

    Parameters
    ----------
    settings : CGSettings

    Attributes
    ----------
    model_ : CGModel
        After :meth:`fit`.
    train_seconds_ : float
    stats_ : dict
        Of the last :meth:`detect`: scene keypoints, correspondences, groups, hypotheses verified.
    """

    def __init__(self, settings: CGSettings | None = None):
        self.settings = settings or CGSettings()
        self.model_: CGModel | None = None
        self.train_seconds_ = 0.0
        self.stats_: dict[str, int] = {}

    # ------------------------------------------------------------------------------------------ training
    def fit(self, model, *, scale: float = 1.0, viewpoint="auto", orient_normals: bool = True) -> "CGDetector":
        """Train on a mesh (``trimesh.Trimesh``), a :class:`Frame`, an (N, 3|6) array or a saved
        :class:`mks.models.ppf.PPFModel` (its dense level is used). ``scale`` multiplies the coordinates."""
        from mks.models.ppf.model import PPFModel, _sample_mesh

        if not scale > 0:
            raise ConfigError(f"model scale must be positive, got {scale}")
        t0 = time.perf_counter()
        st = self.settings
        if isinstance(model, PPFModel):
            points, normals = model.dense_points * scale, model.dense_normals
            diameter = model.diameter * scale
        else:
            if hasattr(model, "faces") and hasattr(model, "vertices"):
                vertices = np.asarray(model.vertices, dtype=np.float64) * scale
                if len(vertices) < 3 or len(model.faces) == 0:
                    raise InputError("the model mesh has no triangles")
                diameter = segment_extent(vertices)
                dense = st.sampling_step * diameter * 0.5
                n = int(np.clip(4.0 * float(model.area) * scale ** 2 / dense ** 2, 2000, 500_000))
                p, nrm = _sample_mesh(model, n, 0)
                vp, orient = None, False
                p = p * scale
            else:
                p, nrm, frame = _cloud_arrays(model)
                p = p * scale
                finite = p[np.isfinite(p).all(axis=1)]
                if len(finite) < 10:
                    raise InputError(f"a model needs at least 10 finite points, got {len(finite)}")
                diameter = segment_extent(finite)
                vp = scene_viewpoint(frame, viewpoint)
                vp = None if vp is None else vp * scale
                orient = orient_normals
            if not diameter > 0:
                raise InputError("the model points all coincide: its diameter is 0")
            step = st.sampling_step * diameter
            cloud = prepare_cloud(p, nrm, step=step, dense_fraction=0.5, normal_radius=st.normal_radius * step,
                                  normal_cluster_deg=st.normal_cluster_deg, viewpoint=vp, orient=orient)
            points, normals = cloud.dense_points, cloud.dense_normals
        step = st.sampling_step * diameter
        desc = fpfh(points, normals, radius=st.descriptor_radius * step, bins=st.fpfh_bins)
        coverage = view_coverage(points, normals, step)
        self.model_ = CGModel(points, normals, desc, float(diameter), coverage, st)
        self.train_seconds_ = time.perf_counter() - t0
        return self

    # ------------------------------------------------------------------------------------------ matching
    def detect(self, scene, *, instances: int | None = None, min_score: float | None = None,
               viewpoint="auto", orient_normals: bool = True, verify: str | None = None) -> DetectionResult:
        """Find instances of the model in a scene (arguments as :meth:`mks.models.ppf.PPFDetector.detect`;
        ``verify`` may be None, ``"plain"`` or ``"auto"``, which both mean the plain score here).

        Returns
        -------
        DetectionResult
            Instances best first with ``score >= min_score``; ``votes`` is the RANSAC consensus of the group.
            The score is the plain one (``verification`` is ``"plain"``); when nothing passes, ``best_rejected``
            is the best verified hypothesis.
        """
        if self.model_ is None:
            raise InputError("CGDetector.detect called before fit")
        if verify not in (None, "plain", "auto"):
            raise ConfigError(f"correspondence grouping verifies by the plain score only (verify 'plain' or "
                              f"'auto'), got {verify!r}")
        st, model = self.settings, self.model_
        k_max = st.instances if instances is None else int(instances)
        s_min = st.min_score if min_score is None else float(min_score)
        if k_max < 1:
            raise ConfigError(f"instances must be >= 1, got {k_max}")
        if not 0 <= s_min <= 1:
            raise ConfigError(f"min_score must be in [0, 1], got {s_min}")
        points, normals, frame = _cloud_arrays(scene)
        vp = scene_viewpoint(frame, viewpoint)
        step = model.step

        t0 = time.perf_counter()
        cloud = prepare_cloud(points, normals, step=step, dense_fraction=0.5,
                              normal_radius=st.normal_radius * step, normal_cluster_deg=st.normal_cluster_deg,
                              viewpoint=vp, orient=orient_normals)
        if vp is None and cloud.viewpoint is not None:
            vp = cloud.viewpoint
        elif vp is None and cloud.view_direction is not None:
            c = cloud.dense_points.mean(axis=0)
            extent = float(np.linalg.norm(cloud.dense_points - c, axis=1).max())
            vp = c + cloud.view_direction * (10.0 * (extent + model.diameter))
        sp, sn = cloud.dense_points, cloud.dense_normals
        index = KDIndex(sp)
        if st.keypoints == "iss":
            kp = iss_keypoints(sp, salient_radius=st.iss_radius * step, nms_radius=st.iss_nms_radius * step,
                               index=index)
        else:
            kp = uniform_keypoints(sp, st.keypoint_step * step)
        desc = fpfh(sp, sn, radius=st.descriptor_radius * step, bins=st.fpfh_bins, queries=kp, index=index)
        # Keypoints without neighbours carry no shape.
        described = desc.any(axis=1)
        kp, desc = kp[described], desc[described]
        corr = match_descriptors(model.descriptors, desc, ratio=st.ratio, limit=st.max_correspondences)
        groups = geometric_consistency_groups(model.points, sp[kp], corr, consensus=st.consensus * step,
                                              min_size=st.min_group, max_seeds=st.max_seeds)
        poses, support = [], []
        for g in groups[: st.hypotheses]:
            T, ok = ransac_pose(model.points[corr.model[g]], sp[kp[corr.scene[g]]],
                                inlier_distance=st.ransac_inlier * step, iterations=st.ransac_iterations,
                                seed=st.seed)
            if ok.sum() >= 3:
                poses.append(T)
                support.append(int(ok.sum()))
        self.stats_ = {"keypoints": int(len(kp)), "correspondences": int(len(corr)), "groups": len(groups),
                       "hypotheses": len(poses)}
        t1 = time.perf_counter()
        found, rejected = self._refine_and_verify(poses, support, sp, sn, vp, k_max, s_min)
        t2 = time.perf_counter()
        return DetectionResult(found, {"train": self.train_seconds_, "match": t1 - t0, "refine": t2 - t1},
                               verification="plain", best_rejected=None if found else rejected)

    predict = detect

    def _refine_and_verify(self, poses, support, sp, sn, vp, k_max, s_min) -> list[Detection]:
        from mks.geometry.icp import icp

        model, st = self.model_, self.settings
        if not poses:
            return [], None
        step = model.step
        eps = st.inlier_distance * step
        ncos = math.cos(math.radians(st.normal_tolerance_deg))
        tree = cKDTree(sp)
        extent = float(np.linalg.norm(model.points - model.centroid, axis=1).max())

        def refine(T, distance):
            if vp is not None:
                vis = visible_mask(transform_points(T, model.points), transform_vectors(T, model.normals), vp,
                                   step)
            else:
                vis = np.ones(len(model.points), dtype=bool)
            centre = T[:3, :3] @ model.centroid + T[:3, 3]
            near = tree.query_ball_point(centre, extent + 3 * step)
            if len(near) < 6:
                return T
            src = model.points[vis] if vis.sum() >= 6 else model.points
            res = icp(src, sp[near], target_normals=sn[near], T_init=T, method="point_to_plane",
                      max_iterations=st.icp_iterations, max_correspondence_distance=distance, trim_fraction=1.0,
                      tolerance=1e-3 * step, workers=1)
            return res.T_target_source if res.inlier_count >= 6 else T

        results = []
        for T, v in zip(poses, support):
            T = refine(refine(T, 2.0 * step), eps)
            ver = verify_pose(T, model.points, model.normals, tree, sn, inlier_distance=eps, normal_cos=ncos,
                              viewpoint=vp, step=step, coverage=model.coverage)
            results.append((T, ver, v))
        kept = suppress(np.array([r[1].score for r in results]), [r[1].scene_inliers for r in results], len(sp),
                        max_overlap=st.max_overlap)
        verified = [Detection(results[i][0], results[i][1].score, results[i][1].inlier_fraction, results[i][2])
                    for i in kept]
        verified.sort(key=lambda d: -d.score)
        found = [d for d in verified if d.score >= s_min]
        return found[:k_max], (verified[0] if verified and not found else None)


__all__ = ["CGDetector", "CGModel", "CGSettings", "KEYPOINTS"]
