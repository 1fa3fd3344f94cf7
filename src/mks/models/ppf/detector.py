"""Object detection and 6-D pose by point pair features: train, vote, cluster, refine, verify.

>>> det = PPFDetector().fit(mks.io.read_mesh("bunny.ply"))           # doctest: +SKIP
>>> result = det.detect(mks.io.read("scan.pcd"))                      # doctest: +SKIP
>>> result.instances[0].T_scene_model, result.instances[0].score      # doctest: +SKIP

Verification is ``"plain"`` (the fraction of the visible model that the scene explains) or ``"occlusion"``
(:mod:`mks.models.ppf.occlusion`: model points hidden behind other scene points leave the denominator, model
points the sensor saw through count against the pose); ``"auto"`` takes the occlusion-aware score whenever the
scene has a viewpoint. One detect call builds one k-d tree per cloud it looks at (see ``docs/detection.md``).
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
from mks.models.ppf.kernels import greedy_clusters, grid_index, vote
from mks.models.ppf.model import ModelSettings, PPFModel
from mks.models.ppf.occlusion import OcclusionScorer
from mks.models.ppf.verify import suppress, verify_pose, visible_mask
from mks.transform import transform_points, transform_vectors
from mks.validation import as_normals, as_points, check_choice, finite_rows

#: Verification modes of :meth:`PPFDetector.detect`.
VERIFY_MODES = ("plain", "occlusion", "auto")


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
    verify : {"plain", "occlusion", "auto"}
        Which score decides: ``plain`` (the inlier fraction of the visible model), ``occlusion`` (occlusion-aware,
        against the whole scene; needs a viewpoint) or ``auto`` (occlusion-aware when the scene has a viewpoint:
        an organized frame's or a frame's ``T_frame_sensor`` origin, or an explicit ``viewpoint=``).
    min_plain_score : float
        With occlusion-aware verification: the plain score a hypothesis needs before it is scored against the
        whole scene (``min_score`` then applies to the occlusion-aware score).
    occlusion_depth_margin : float
        Occlusion-aware verification: metres by which a scene point on a model point's ray must be nearer
        (occluder) or farther (the sensor saw through the model).
    occlusion_angular_radius_deg : float
        Occlusion-aware verification: a scene point within this angle of a model point's ray stands for the ray.
    min_visible_fraction : float
        Occlusion-aware verification: the score divides by at least this fraction of the model points that face
        the sensor, so that a pose hiding most of the model behind other surfaces (sunk into a table) cannot
        score high on the few points left.
    violation_penalty : float
        Occlusion-aware verification: each model point the sensor saw through (a scene point clearly farther on
        its ray) takes this many explained points off the score as well as counting as unexplained. A wrong pose
        set against other surfaces explains most of what it shows but claims surfaces where the sensor saw
        through; a right one, partly hidden, claims almost none (with ``explain_silhouette``).
    explain_silhouette : bool
        Occlusion-aware verification: a model point with a scene point within the inlier distance is explained
        even when its own ray met a farther scene point (a right pose's silhouette, where the ray passes beside
        the object to the background). Off (the default), such points are violations: they are what tells a
        near end-symmetric object turned end to end (the hose nozzle) from the right way round.
    max_violation_fraction : float
        Occlusion-aware verification: an instance whose counted model points the sensor saw through exceed this
        fraction is refused (reason ``seen_through``), whatever its score: a pose slid off a partly hidden object
        explains what it still covers but claims surface where the sensor saw the background. 1 (the default)
        disables the test.
    flip_check : bool
        Compare every surviving hypothesis with its 180-degree flips about the model's three principal axes
        (each refined by ICP) and keep the best-scoring one: symmetric-looking objects are often found turned
        over.
    min_occlusion_score : float
        The default ``min_score`` when occlusion-aware verification decides (its scores run higher than the
        plain ones: the points it cannot judge leave the denominator); a ``min_score`` given to
        :meth:`PPFDetector.detect` applies to whichever score decides.
    min_margin : float
        Ambiguity test: an instance is reported only when its score (with occlusion-aware verification, the mean
        of the occlusion-aware and the plain score) exceeds, by at least this much, that of every
        *rival*: a verified hypothesis (suppressed ones included) that competes for the same place (model
        centroids within one diameter) with its centroid moved by more than ``rival_distance`` or a different
        surface (farther than ``rival_distance`` on average from the instance's, nearest points: poses that a
        symmetry of the model maps onto each other are not rivals). A flat or featureless model that slides along a surface, or an object that fits its place
        turned about as well, is then not found rather than found at a guess. Copies of the object farther
        apart are instances, not rivals. 0 disables the test.
    rival_distance : float
        Relative to the model diameter; see ``min_margin``.
    min_slide_drop : float
        Pinning test: an instance is reported only when moving it by ``slide_distance`` along either direction
        of each of the model's principal axes lowers its score (the mean of the occlusion-aware and the plain
        score, as in the ambiguity test) by at least this much. A pose that keeps its score when slid is
        explained by a longer surface than the object (a slender object along a pipe), not by the object. 0
        disables the test.
    slide_distance : float
        Relative to the model diameter; see ``min_slide_drop``.
    min_flip_margin : float
        With ``flip_check``: the flip that fits closest (inliers weighted by their residual, ``soft`` of
        :class:`~mks.models.ppf.verify.Verification`) must beat every flip that is no symmetry of the model by
        this much, otherwise the hypothesis is rejected: which way round the object lies is then a guess (a
        nozzle whose hose end looks like its tip end at the sampling step). 0 disables the test.
    min_occlusion_flip_margin : float
        With ``flip_check`` and occlusion-aware verification: an instance's occlusion-aware score must also beat
        that of each of its flips that is no symmetry by this much, otherwise it is rejected (reason ``flip``).
        The fit to the segment alone can prefer a wrong way round when most of the object is hidden (a drill
        seen from its back, turned end to end); the whole scene, where a wrong pose puts model points where the
        sensor saw through, tells them apart or shows that it cannot. 0 (the default) disables the test: objects
        close to a symmetry they do not have (a milk carton) fail it though found right.
    min_segment_explained : float
        Segment test: the scene is cut into Euclidean clusters (gap ``segment_gap``); the clusters holding at
        least ``segment_share`` of the scene points within the inlier distance of the posed model are the pose's
        segments, and an instance must lie within the inlier distance of at least this fraction of their points
        (``Detection.segment_explained``), otherwise it is refused (reason ``segment``) and is no rival in the
        ambiguity test. A wrong pose set against a larger object (a drill on a box, a nozzle along a pipe)
        explains a patch of it and leaves the rest; a right one, however hidden, explains its own cluster. An
        object touching another one in the scene merges with it (a carton standing on its table) and is then not
        found; so is any object in a scene sampled more sparsely than the gap. 0 (the default) disables the test.
    segment_gap : float
        Segment test: points closer than this, relative to the sampling step, join one cluster.
    segment_share : float
        Segment test: see ``min_segment_explained``.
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
    verify: str = "auto"
    min_plain_score: float = 0.0
    occlusion_depth_margin: float = 0.02
    occlusion_angular_radius_deg: float = 0.25
    min_visible_fraction: float = 0.5
    violation_penalty: float = 0.0
    explain_silhouette: bool = False
    max_violation_fraction: float = 1.0
    flip_check: bool = True
    min_occlusion_score: float = 0.9
    min_margin: float = 0.1
    rival_distance: float = 0.1
    min_slide_drop: float = 0.08
    slide_distance: float = 0.2
    min_flip_margin: float = 0.015
    min_occlusion_flip_margin: float = 0.0
    min_segment_explained: float = 0.0
    segment_gap: float = 0.5
    segment_share: float = 0.1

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
        need(self.verify in VERIFY_MODES, "verify", f"one of {', '.join(VERIFY_MODES)}")
        need(0 <= self.min_plain_score <= 1, "min_plain_score", "in [0, 1]")
        need(self.occlusion_depth_margin >= 0, "occlusion_depth_margin", ">= 0")
        need(0 < self.occlusion_angular_radius_deg < 90, "occlusion_angular_radius_deg", "in (0, 90)")
        need(0 <= self.min_visible_fraction <= 1, "min_visible_fraction", "in [0, 1]")
        need(isinstance(self.violation_penalty, (int, float)) and 0 <= self.violation_penalty <= 100,
             "violation_penalty", "a number in [0, 100]")
        need(isinstance(self.explain_silhouette, (bool, np.bool_)), "explain_silhouette", "true or false")
        need(0 <= self.max_violation_fraction <= 1, "max_violation_fraction", "in [0, 1]")
        need(isinstance(self.flip_check, (bool, np.bool_)), "flip_check", "true or false")
        need(0 <= self.min_margin <= 1, "min_margin", "in [0, 1]")
        need(0 <= self.min_occlusion_score <= 1, "min_occlusion_score", "in [0, 1]")
        need(self.rival_distance > 0, "rival_distance", "positive")
        need(0 <= self.min_slide_drop <= 1, "min_slide_drop", "in [0, 1]")
        need(self.slide_distance > 0, "slide_distance", "positive")
        need(0 <= self.min_flip_margin <= 1, "min_flip_margin", "in [0, 1]")
        need(0 <= self.min_occlusion_flip_margin <= 1, "min_occlusion_flip_margin", "in [0, 1]")
        need(0 <= self.min_segment_explained <= 1, "min_segment_explained", "in [0, 1]")
        need(self.segment_gap > 0, "segment_gap", "positive")
        need(0 < self.segment_share <= 1, "segment_share", "in (0, 1]")


#: Why a verified hypothesis is no instance: its score is below ``min_score``; a flip that is no symmetry fits
#: within ``min_flip_margin``, or scores within ``min_occlusion_flip_margin`` against the whole scene (which way
#: round the object lies is a guess); it keeps its score when slid along
#: its axes (the pinning test, ``min_slide_drop``); a rival pose elsewhere scores within ``min_margin``; the sensor
#: saw through more than ``max_violation_fraction`` of its counted points; it leaves most of the scene segments it
#: lies on unexplained (the segment test, ``min_segment_explained``).
REJECTIONS = {"score": "score below the minimum",
              "flip": "a flipped pose fits as closely, so which way round it lies is a guess",
              "unpinned": "it keeps its score when slid along the scene (the pinning test)",
              "ambiguous": "another pose scores within the ambiguity margin",
              "seen_through": "the sensor saw through too much of the surface it claims",
              "segment": "it leaves most of the scene segments it lies on unexplained (the segment test)"}


@dataclasses.dataclass(frozen=True)
class Detection:
    """One detected instance.

    Attributes
    ----------
    T_scene_model : ndarray, shape (4, 4)
        Pose of the model in the scene: ``p_scene = T_scene_model @ p_model``.
    score : float
        The score that decided, in [0, 1]. Plain verification: the fraction of the counted model points (the
        visible ones, when the viewpoint is known) that have a scene point within the inlier distance with an
        agreeing normal. Occlusion-aware verification: ``occlusion["score"]``.
    inlier_fraction : float
        The plain fraction over all model points, visible or not.
    votes : int
        Votes of the pose cluster the instance came from.
    plain_score : float, optional
        With occlusion-aware verification, the plain score (None otherwise: it is ``score``).
    occlusion : dict, optional
        With occlusion-aware verification, the counts of :meth:`~mks.models.ppf.occlusion.OcclusionScorer.score`
        (``score``, ``counted``, ``explained``, ``facing``, ``occluded``, ``violations``) and, for an instance
        with flips that are no symmetry, ``flip_score``: the best of their occlusion-aware scores (see
        :class:`MatchSettings` ``min_occlusion_flip_margin``).
    slide_drop : float, optional
        The pinning test's result (see :class:`MatchSettings` ``min_slide_drop``): the least drop of the score
        when the pose is slid along the model's axes; None when the test did not run.
    segment_explained : float, optional
        The segment test's result (see :class:`MatchSettings` ``min_segment_explained``): the fraction of the
        points of the scene segments the pose lies on that lie within the inlier distance of the posed model;
        None when the test did not run.
    reason : str
        Why a rejected hypothesis was rejected (empty for an instance): one of :data:`REJECTIONS`.
    flipped : tuple of ndarray
        The refined poses of its 180-degree flips that are no symmetry of the model (with ``flip_check``), for
        the occlusion-aware flip test; not in :meth:`to_json`.
    """

    T_scene_model: np.ndarray
    score: float
    inlier_fraction: float
    votes: int
    plain_score: float | None = None
    occlusion: dict | None = None
    slide_drop: float | None = None
    segment_explained: float | None = None
    reason: str = ""
    flipped: tuple = ()

    def to_json(self) -> dict:
        """``T_scene_model``, ``score``, ``inlier_fraction``; with occlusion-aware verification also
        ``plain_score`` and ``occlusion``; with the segment test ``segment_explained``."""
        out = {"T_scene_model": np.asarray(self.T_scene_model).tolist(), "score": self.score,
               "inlier_fraction": self.inlier_fraction}
        if self.reason:
            out["reason"] = self.reason
        if self.segment_explained is not None:
            out["segment_explained"] = self.segment_explained
        if self.occlusion is not None:
            out["plain_score"] = self.plain_score
            out["occlusion"] = dict(self.occlusion)
        return out


@dataclasses.dataclass(frozen=True)
class DetectionResult:
    """What one :meth:`PPFDetector.detect` call found.

    Attributes
    ----------
    instances : list of Detection
        Best first, each with ``score >= min_score``.
    seconds : dict
        Seconds spent in ``train`` (0 unless this call trained), ``match`` (scene preparation, voting,
        clustering) and ``refine`` (ICP, verification, suppression).
    verification : {"plain", "occlusion"}
        The scoring that decided.
    best_rejected : Detection, optional
        When no instance passed ``min_score``: the best-scoring hypothesis that was verified and rejected (None
        when instances were found, or when no hypothesis got that far).
    tree_builds : int
        k-d trees this call built (see :func:`mks.spatial.kdtree.build_tree`).
    """

    instances: list[Detection]
    seconds: dict[str, float]
    verification: str = "plain"
    best_rejected: Detection | None = None
    tree_builds: int = 0

    def to_json(self) -> dict:
        """``instances``, ``seconds``, ``verification``, and ``best_rejected`` (``score``, ``T_scene_model``,
        ``reason``; ``segment_explained`` after the segment test) when nothing passed."""
        out = {"instances": [d.to_json() for d in self.instances], "seconds": dict(self.seconds),
               "verification": self.verification}
        if self.best_rejected is not None and not self.instances:
            out["best_rejected"] = {"score": self.best_rejected.score,
                                    "T_scene_model": np.asarray(self.best_rejected.T_scene_model).tolist(),
                                    "reason": self.best_rejected.reason or "score"}
            if self.best_rejected.segment_explained is not None:
                out["best_rejected"]["segment_explained"] = self.best_rejected.segment_explained
        return out


def _frame_arrays(scene) -> tuple[np.ndarray, np.ndarray | None, bool, Frame | None]:
    """Points and normals of a scene (NaN policy: kept here; :func:`prepare_cloud` drops them)."""
    if isinstance(scene, Frame):
        return (as_points(scene, nan="keep", name="scene"),
                as_normals(scene, nan="keep", name="scene normals") if scene.has_normals else None,
                scene.is_organized, scene)
    p = np.asarray(scene)
    if p.ndim != 2 or p.shape[1] not in (3, 6):
        raise InputError(f"a scene array must have shape (N, 3) or (N, 6) with normals, got {p.shape}")
    pts = as_points(p[:, :3], nan="keep", name="scene")
    return pts, (as_normals(p[:, 3:], nan="keep", name="scene normals") if p.shape[1] == 6 else None), False, None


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
               viewpoint="auto", orient_normals: bool = True, verify: str | None = None,
               min_plain_score: float | None = None, occluders=None, tree: cKDTree | None = None
               ) -> DetectionResult:
        """Find instances of the model in a scene.

        Parameters
        ----------
        scene : Frame or ndarray, shape (N, 3) or (N, 6)
            Scene points in metres, optionally with normals. NaN policy: rows holding NaN or inf (or a NaN or
            zero normal) are dropped; fewer than 3 finite rows is an :class:`~mks.errors.InputError`.
        instances, min_score : optional
            Override :class:`MatchSettings` ``instances`` and ``min_score`` (``min_score`` applies to the score
            of the chosen verification).
        viewpoint : "auto", None or array_like (3,)
            Sensor position in the scene frame (see :func:`scene_viewpoint`); it orients estimated normals and
            restricts the score to visible model points.
        orient_normals : bool
            Re-choose the signs of normals the scene comes with (default; file normals often point to an
            arbitrary origin). False keeps them; estimated normals are always oriented.
        verify : {"plain", "occlusion", "auto"}, optional
            Override :class:`MatchSettings` ``verify``. ``occlusion`` needs a viewpoint; ``auto`` uses the
            occlusion-aware score exactly when the scene has one (not a guessed one). Occlusion-aware: the best
            ``instances`` hypotheses that pass ``min_plain_score`` on the plain score are scored against
            ``occluders`` and kept when that score reaches ``min_score``.
        min_plain_score : float, optional
            Override :class:`MatchSettings` ``min_plain_score``.
        occluders : Frame or array_like (M, 3), optional
            Occlusion-aware verification: the whole scene seen from the viewpoint, in the scene frame (for a
            cluster cut from a larger cloud, that cloud); default the scene itself. NaN rows are dropped.
        tree : scipy.spatial.cKDTree, optional
            Prebuilt index over the scene's finite rows, in order (``build_tree(frame.finite().xyz)``). It
            serves the orientation of given normals and, when ``occluders`` is None, occlusion-aware
            verification; the subsampled levels get their own tree, built once per call.

        Returns
        -------
        DetectionResult
            Instances best first with ``score >= min_score``, the verification used, the best rejected
            hypothesis when none passed, and timings.
        """
        from mks.spatial.kdtree import count_tree_builds

        if self.model_ is None:
            raise InputError("PPFDetector.detect called before fit")
        ms = self.match_settings
        k_max = ms.instances if instances is None else int(instances)
        mode = check_choice(ms.verify if verify is None else verify, VERIFY_MODES, "verify")
        s_min = ms.min_score if min_score is None else float(min_score)
        plain_min = ms.min_plain_score if min_plain_score is None else float(min_plain_score)
        if k_max < 1:
            raise ConfigError(f"instances must be >= 1, got {k_max}")
        if not 0 <= s_min <= 1:
            raise ConfigError(f"min_score must be in [0, 1], got {s_min}")
        if not 0 <= plain_min <= 1:
            raise ConfigError(f"min_plain_score must be in [0, 1], got {plain_min}")
        model = self.model_
        points, normals, _, frame = _frame_arrays(scene)
        vp = scene_viewpoint(frame if frame is not None else None, viewpoint)
        if mode == "auto":
            mode = "occlusion" if vp is not None else "plain"
        elif mode == "occlusion" and vp is None:
            raise ConfigError("verify='occlusion' needs a viewpoint: pass viewpoint= or a frame with its sensor "
                              "pose (T_frame_sensor)")
        if mode == "occlusion" and min_score is None:
            s_min = ms.min_occlusion_score

        with count_tree_builds() as built:
            t0 = time.perf_counter()
            cloud = prepare_cloud(points, normals, step=model.step, dense_fraction=model.settings.dense_fraction,
                                  normal_radius=model.settings.normal_radius * model.step,
                                  normal_cluster_deg=model.settings.normal_cluster_deg, viewpoint=vp,
                                  orient=orient_normals, tree=tree if normals is None or
                                  finite_rows(normals).all() else None)
            sensor = vp
            if vp is None and cloud.viewpoint is not None:
                vp = cloud.viewpoint
            elif vp is None and cloud.view_direction is not None:
                # A single view without a known sensor: a far virtual sensor along the direction it was seen from.
                c = cloud.dense_points.mean(axis=0)
                extent = float(np.linalg.norm(cloud.dense_points - c, axis=1).max())
                vp = c + cloud.view_direction * (10.0 * (extent + model.diameter))
            poses, votes = self._vote_and_cluster(cloud.points, cloud.normals)
            t1 = time.perf_counter()
            s_plain = plain_min if mode == "occlusion" else s_min
            # A few hypotheses beyond the instances asked for are verified too: the rivals of the ambiguity test.
            extra = 2 if ms.min_margin > 0 else 0
            # The segment test may refuse the best ones: every survivor of suppression is verified then.
            k_verify = max(k_max + extra, ms.refine) if ms.min_segment_explained > 0 else k_max + extra
            found, rejected, tried = self._refine_and_verify(poses, votes, cloud, vp, k_verify, s_plain)
            if mode == "occlusion":
                scorer = None
                if found or rejected is not None:
                    scorer = OcclusionScorer(points if occluders is None else occluders, sensor,
                                             depth_margin=ms.occlusion_depth_margin,
                                             angular_radius=math.radians(ms.occlusion_angular_radius_deg),
                                             tree=tree if occluders is None else None)
                found, rejected = self._occlusion_verify(found, rejected, s_min, scorer)
                if ms.min_margin > 0 and found:
                    tried = [self._occlusion_rescore(scorer, d) for d in tried]
            if ms.min_segment_explained > 0:
                found, rejected, tried = self._segment_test(found, rejected, tried, points, tree)
            slid = self._slider(cloud, vp, scorer if mode == "occlusion" else None) if ms.min_slide_drop > 0 \
                else None
            found, rejected = self._unambiguous(found, rejected, k_max, tried, slid)
            t2 = time.perf_counter()
        return DetectionResult(found, {"train": self.train_seconds_, "match": t1 - t0, "refine": t2 - t1},
                               verification=mode, best_rejected=None if found else rejected,
                               tree_builds=built())

    def _unambiguous(self, found: list[Detection], rejected: Detection | None, k_max: int,
                     tried: list[Detection], slid=None) -> tuple[list[Detection], Detection | None]:
        """The best ``k_max`` instances that beat every rival by ``min_margin`` (see :class:`MatchSettings`).

        Rivals are drawn from the other verified hypotheses: those beyond ``k_max``, the best rejected one, and
        every hypothesis of the first refinement stage (``tried``), suppressed ones included: a model that
        slides along a plane gives many overlapping, equally good poses, which suppression alone would hide."""
        ms, model = self.match_settings, self.model_
        found = sorted(found, key=lambda d: -(d.score + (d.score if d.plain_score is None else d.plain_score)))
        unpinned: list[Detection] = []
        if slid is not None and found:
            # The pinning test first: a pose that slides freely is no instance, but stays a hypothesis below.
            found = [slid(d) for d in found]
            unpinned = [d for d in found if d.slide_drop < ms.min_slide_drop]
            if len(unpinned) == len(found):
                return [], dataclasses.replace(found[0], reason="unpinned")
            found = [d for d in found if d.slide_drop >= ms.min_slide_drop]
        reported = found[:k_max]
        others = found[k_max:] + unpinned + ([rejected] if rejected is not None else []) + list(tried)
        # A hypothesis that failed the segment test is no place where the object fits.
        others = [d for d in others if d.segment_explained is None or d.segment_explained >= ms.min_segment_explained]
        if ms.min_margin <= 0 or not reported:
            return reported, rejected
        pts = model.dense_points
        limit = ms.rival_distance * model.diameter

        c = model.centroid

        def apart(a: Detection, b: Detection) -> bool:
            # A rival competes for the same place (centroids within a diameter: another copy of the object
            # farther off is an instance, not a rival) with a different surface.
            ca, cb = transform_points(a.T_scene_model, c[None])[0], transform_points(b.T_scene_model, c[None])[0]
            shift = float(np.linalg.norm(ca - cb))
            if shift > model.diameter:
                return False
            if shift > limit:  # slid along itself (a rod along its axis): the surfaces overlap, the place differs
                return True
            pa, pb = transform_points(a.T_scene_model, pts), transform_points(b.T_scene_model, pts)
            return float(cKDTree(pa).query(pb)[0].mean()) > limit

        def key(d: Detection) -> float:
            # The mean of both scores: occlusion-aware scores saturate near 1 for a pose and its slight shifts,
            # the plain score still tells them apart.
            return 0.5 * (d.score + (d.score if d.plain_score is None else d.plain_score))

        rivals = [d for d in others if all(apart(d, r) for r in reported)]
        if slid is not None and rivals:
            # A rival that keeps its score when slid along its axes is explained by a longer surface than the
            # object (a pipe for a slender nozzle): no other place where the object itself fits.
            need = min(key(d) for d in reported) - ms.min_margin
            rivals = [d for d in rivals if key(d) <= need or slid(d).slide_drop >= ms.min_slide_drop]
        best_rival = max((key(d) for d in rivals), default=0.0)
        kept = [d for d in reported if key(d) >= best_rival + ms.min_margin]
        if kept:
            return kept, rejected
        # Nothing unambiguous: the best instance becomes the best rejected one.
        return [], dataclasses.replace(reported[0], reason="ambiguous")

    def _segment_test(self, found: list[Detection], rejected: Detection | None, tried: list[Detection],
                      points: np.ndarray, tree: cKDTree | None
                      ) -> tuple[list[Detection], Detection | None, list[Detection]]:
        """Instances that pass the segment test (see :class:`MatchSettings` ``min_segment_explained``), the best
        rejected hypothesis (the best refused instance, reason ``segment``, when none passes or it outscores the
        one rejected before) and the rivals that pass."""
        from mks.geometry.clustering import euclidean_clusters
        from mks.spatial.kdtree import build_tree

        model, ms = self.model_, self.match_settings
        keep = finite_rows(points)
        pts = points if keep.all() else points[keep]
        if tree is None or tree.n != len(pts):
            tree = build_tree(pts)
        labels = euclidean_clusters(pts, tolerance=ms.segment_gap * model.step, tree=tree)
        sizes = np.bincount(labels[labels >= 0], minlength=1)
        radius = ms.inlier_distance * model.step

        def explained(d: Detection) -> Detection:
            moved = transform_points(d.T_scene_model, model.dense_points)
            near = tree.query_ball_point(moved, radius, return_sorted=False)
            idx = np.unique(np.fromiter((i for row in near for i in row), dtype=np.int64))
            hit = labels[idx]
            hit = hit[hit >= 0]
            frac = 0.0
            if hit.size:
                counts = np.bincount(hit, minlength=len(sizes))
                own = counts >= ms.segment_share * hit.size
                # No cluster holds the share (a scene sparser than the gap): nothing vouches for the pose.
                frac = float(counts[own].sum() / sizes[own].sum()) if own.any() else 0.0
            return dataclasses.replace(d, segment_explained=frac)

        def passes(d: Detection) -> bool:
            return d.segment_explained >= ms.min_segment_explained

        checked = [explained(d) for d in found]
        refused = [d for d in checked if not passes(d)]
        found = [d for d in checked if passes(d)]
        # With nothing left, the best hypothesis that passed every other test is the one to report as rejected.
        if refused and (rejected is None or not found or refused[0].score > rejected.score):
            rejected = dataclasses.replace(refused[0], reason="segment")
        if found and ms.min_margin > 0:
            tried = [d for d in map(explained, tried) if passes(d)]
            if rejected is not None and rejected.segment_explained is None:
                rejected = explained(rejected)
        return found, rejected, tried

    def _slider(self, cloud, vp, scorer: OcclusionScorer | None):
        """A function ``Detection -> Detection`` that fills ``slide_drop``: the score (mean of the plain and the
        occlusion-aware one) minus the best score of the pose slid by ``slide_distance`` along either direction
        of each principal axis of the model."""
        from mks.spatial.kdtree import build_tree

        model, ms = self.model_, self.match_settings
        tree = cloud.dense_tree if cloud.dense_tree is not None else build_tree(cloud.dense_points)
        ncos = math.cos(math.radians(ms.normal_tolerance_deg))
        axes = principal_axes(model.dense_points)
        shift = ms.slide_distance * model.diameter

        def key(T: np.ndarray, d: Detection | None = None) -> float:
            if d is None:
                ver = verify_pose(T, model.dense_points, model.dense_normals, tree, cloud.dense_normals,
                                  inlier_distance=ms.inlier_distance * model.step, normal_cos=ncos, viewpoint=vp,
                                  step=model.step, coverage=model.coverage)
                d = Detection(T, ver.score, ver.inlier_fraction, 0)
                if scorer is not None:
                    d = self._occlusion_rescore(scorer, d)
            return 0.5 * (d.score + (d.score if d.plain_score is None else d.plain_score))

        def slid(d: Detection) -> Detection:
            if d.slide_drop is not None:
                return d
            T = np.asarray(d.T_scene_model)
            moved = []
            for a in (T[:3, :3] @ axes).T:
                for sign in (1.0, -1.0):
                    Ts = T.copy()
                    Ts[:3, 3] += sign * shift * a
                    moved.append(key(Ts))
            return dataclasses.replace(d, slide_drop=float(key(T, d) - max(moved)))

        return slid

    def _occlusion_rescore(self, scorer: OcclusionScorer, d: Detection) -> Detection:
        """``d`` with its occlusion-aware score (the plain one kept as ``plain_score``)."""
        model, ms = self.model_, self.match_settings
        v = scorer.score(d.T_scene_model, model.dense_points, model.dense_normals,
                         inlier_distance=ms.inlier_distance * model.step, violation_penalty=ms.violation_penalty,
                         explain_silhouette=ms.explain_silhouette)
        # Most of the facing model hidden behind other surfaces: too little is left to vouch for the pose.
        floor = ms.min_visible_fraction * v["facing"]
        if v["counted"] < floor:
            credit = max(v["explained"] - ms.violation_penalty * v["violations"], 0.0)
            v = {**v, "score": credit / max(floor, 1.0)}
        return dataclasses.replace(d, score=float(v["score"]), plain_score=d.score, occlusion=v)

    def _occlusion_verify(self, found: list[Detection], rejected: Detection | None, s_min: float,
                          scorer: OcclusionScorer | None) -> tuple[list[Detection], Detection | None]:
        """Score plain-verified hypotheses against the whole scene; keep those reaching ``s_min``."""
        candidates = list(found) if found else ([rejected] if rejected is not None else [])
        if not candidates or scorer is None:
            return [], None
        scored = [self._occlusion_rescore(scorer, d) for d in candidates]
        # Ranked by the mean of the two scores: several occlusion-aware scores saturate near 1, where the plain
        # score still tells the better fit.
        scored.sort(key=lambda d: -(d.score + d.plain_score))
        if not found:  # only the plain-rejected hypothesis was scored, to report it
            return [], scored[0]
        cap = self.match_settings.max_violation_fraction

        def seen_through(d: Detection) -> bool:
            return d.occlusion["violations"] > cap * max(d.occlusion["counted"], 1)

        kept = [d for d in scored if d.score >= s_min and not seen_through(d)]
        best_rejected = next((dataclasses.replace(d, reason="score" if d.score < s_min else "seen_through")
                              for d in scored if d.score < s_min or seen_through(d)), None)
        # The occlusion-aware flip test: each instance against its best flip that is no symmetry.
        kept = [d if not d.flipped else dataclasses.replace(d, occlusion={**d.occlusion, "flip_score": max(
            self._occlusion_rescore(scorer, Detection(Tf, 0.0, 0.0, 0)).score for Tf in d.flipped)})
            for d in kept]
        margin = self.match_settings.min_occlusion_flip_margin

        def guess(d: Detection) -> bool:
            return margin > 0 and d.score - d.occlusion.get("flip_score", 0.0) < margin

        turned = [d for d in kept if guess(d)]
        kept = [d for d in kept if not guess(d)]
        if turned:
            if best_rejected is None or turned[0].score > best_rejected.score:
                best_rejected = dataclasses.replace(turned[0], reason="flip")
        return kept, best_rejected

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

    def _refine_and_verify(self, poses, votes, cloud, vp, k_max, s_min
                           ) -> tuple[list[Detection], Detection | None, list[Detection]]:
        """Refined, verified instances (plain score >= ``s_min``), the best verified hypothesis rejected, and
        every hypothesis of the first refinement stage (the ambiguity test's rivals)."""
        from mks.geometry.icp import icp, icp_target
        from mks.spatial.kdtree import build_tree

        model, ms = self.model_, self.match_settings
        if len(poses) == 0:
            return [], None, []
        step = model.step
        eps = ms.inlier_distance * step
        ncos = math.cos(math.radians(ms.normal_tolerance_deg))
        tree = cloud.dense_tree if cloud.dense_tree is not None else build_tree(cloud.dense_points)
        # One checked ICP target (the dense level, its tree) serves every refinement.
        target = icp_target(cloud.dense_points, target_normals=cloud.dense_normals, tree=tree)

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
            if tree.query_ball_point(centre, extent + 3 * step, return_length=True) < 6:
                return T
            src = model.points[visible] if visible.sum() >= 6 else model.points
            # The whole dense level is the target, through its one tree: correspondences lie within
            # ``distance`` of the model anyway.
            res = icp(src, target, T_init=T, method="point_to_plane", max_iterations=ms.icp_iterations,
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
            return [], None, []
        kept = suppress(np.array([r[1].score for r in results]), [r[1].scene_inliers for r in results],
                        len(cloud.dense_points), max_overlap=ms.max_overlap)
        # Stage 2: the survivors that may pass, ICP at the inlier distance, scored again.
        found = []
        # The best hypothesis that was verified and rejected: stage-1 scores stand for those not refined again.
        rejected = max(results, key=lambda r: r[1].score)
        rejected = Detection(rejected[0], rejected[1].score, rejected[1].inlier_fraction, rejected[2],
                             reason="score")
        def visible(T):
            if vp is None:
                return np.ones(len(model.points), bool)
            return visible_mask(transform_points(T, model.points), transform_vectors(T, model.normals), vp, step)

        flips = model_flips(model.dense_points) if ms.flip_check else []
        # A flip that maps the model onto itself (within half the inlier distance, mean nearest-point distance)
        # is a symmetry: its pose is as right as the unflipped one.
        dense_tree = cKDTree(model.dense_points) if flips else None
        symmetric = [float(dense_tree.query(transform_points(F, model.dense_points))[0].mean()) <= 0.5 * eps
                     for F in flips]
        for i in kept:
            T, ver, v = results[i]
            if ver.score < 0.8 * s_min or len(found) >= k_max:
                continue
            T = refine(T, visible(T), eps)
            ver = check(T, "dense")
            turned = [(-1, T, ver)]
            for k, F in enumerate(flips):
                # The flipped pose, refined from far (it may sit a little off), then at the inlier distance.
                Tf = T @ F
                Tf = refine(Tf, visible(Tf), 2.0 * step)
                Tf = refine(Tf, visible(Tf), eps)
                turned.append((k, Tf, check(Tf, "dense")))
            def relation(a: int, k: int) -> int:
                # The flip relating two of these poses: the product of two distinct flips about perpendicular
                # axes is the flip about the third.
                return a if k == -1 else k if a == -1 else 3 - a - k

            b, T, ver = turned[0]
            for k, Tf, vf in turned[1:]:
                # Between poses that a symmetry relates, the higher score wins; otherwise the closer fit
                # (inliers weighted by residual): an object nearly symmetric end to end (a nozzle on its hose)
                # explains as many points either way round, but fits closer one way.
                if (vf.score > ver.score) if symmetric[relation(b, k)] else (vf.soft > ver.soft):
                    b, T, ver = k, Tf, vf
            # Which way round the object lies is a guess when a flip that is no symmetry fits nearly as closely.
            guess = ms.min_flip_margin > 0 and any(
                k != b and not symmetric[relation(b, k)] and vf.soft > ver.soft - ms.min_flip_margin
                for k, _, vf in turned)
            if ver.score >= s_min and not guess:
                others = tuple(Tf for k, Tf, _ in turned if k != b and not symmetric[relation(b, k)])
                found.append(Detection(T, ver.score, ver.inlier_fraction, v, flipped=others))
            elif ver.score > rejected.score:
                rejected = Detection(T, ver.score, ver.inlier_fraction, v,
                                     reason="flip" if ver.score >= s_min else "score")
        found.sort(key=lambda d: -d.score)
        tried = [Detection(T, ver.score, ver.inlier_fraction, v) for T, ver, v in results]
        return found[:k_max], rejected, tried


def principal_axes(points: np.ndarray) -> np.ndarray:
    """The principal axes of ``points`` (M, 3) as the columns of a (3, 3) array, smallest variance first."""
    c = points.mean(axis=0)
    return np.linalg.eigh(np.cov((points - c).T))[1]


def model_flips(points: np.ndarray) -> list[np.ndarray]:
    """The three 180-degree rotations about the principal axes of ``points`` (M, 3) through their centroid, as
    4x4 transforms of the model frame: a pose ``T`` flipped is ``T @ F``."""
    c = points.mean(axis=0)
    _, vecs = np.linalg.eigh(np.cov((points - c).T))
    out = []
    for k in range(3):
        a = vecs[:, k]
        F = np.eye(4)
        F[:3, :3] = 2.0 * np.outer(a, a) - np.eye(3)  # rotation by pi about a
        F[:3, 3] = c - F[:3, :3] @ c
        out.append(F)
    return out


__all__ = ["VERIFY_MODES", "Detection", "DetectionResult", "MatchSettings", "PPFDetector", "model_flips",
           "principal_axes", "scene_viewpoint"]
