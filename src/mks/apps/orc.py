"""The ORC application: find the drill in a simulated disaster scene, end to end.

Stages (each timed by :class:`mks.progress.StageTimer`), each in its own module:

1. ``models`` (:mod:`mks.apps.orc_models`): train the shape classifier (CSH + SVM) on simulated views of the
   procedural objects, and the PPF model of the procedural drill (cached in ``OUT/models`` and reused while the
   settings are unchanged);
2. ``acquire``, ``filter``, ``segment``, ``classify`` (:mod:`mks.apps.orc_acquire`): the kernel runs the bundled
   spec (``mks/apps/data/orc.toml``): the spinning laser and the stereo camera of the head, fused in the robot
   base frame, cropped and voxelized, the ground and table planes removed, the objects clustered and classified;
3. ``detect`` (:mod:`mks.apps.orc_detect`): point pair features on the clusters classified as drills (all
   clusters when none is), with ICP refinement and occlusion-aware verification inside the detector;
4. evaluation (:mod:`mks.apps.orc_evaluate`): segment classes and pose errors against the simulator's ground
   truth, the scene the kernel itself simulated;
5. ``report`` (:mod:`mks.apps.orc_report`): ``report.json`` and ``scene.png``.

The demo uses only the public library: the kernel's API, the detector's options and results.
"""
from __future__ import annotations

import dataclasses
import os
from importlib import resources
from pathlib import Path

import numpy as np

from mks.apps.orc_acquire import Acquired, acquire, configure_kernel
from mks.apps.orc_detect import DetectOutcome, detect_object, detect_target
from mks.apps.orc_door import door_entries
from mks.apps.orc_evaluate import (classification_accuracy, describe_segments, evaluate_detections,
                                   evaluate_object, pose_error)
from mks.apps.orc_models import POSED_OBJECTS, TRAINING_OBJECTS, object_detector, prepare_models, \
    prepare_object_models, train_shape_classifier
from mks.apps.orc_report import build_report, format_report, render, write_report
from mks.errors import ConfigError, InputError
from mks.frame import Frame
from mks.progress import StageTimer
from mks.transform import transform_points

#: The object the demo looks for: its procedural mesh, its name in the scene and its class.
TARGET = "drill"

__all__ = ["Acquired", "DemoResult", "DemoSensors", "DemoSettings", "DetectOutcome", "POSED_OBJECTS", "TARGET",
           "TRAINING_OBJECTS", "bundled_spec", "demo_detector", "format_report", "pose_error", "prepare_models",
           "run_demo", "train_shape_classifier"]


@dataclasses.dataclass(frozen=True)
class DemoSensors:
    """The sensors of the kernel spec the demo reads.

    Parameters
    ----------
    fused : str
        Logical sensor of the fused head cloud (acquired first).
    filtered : str
        Logical sensor of the cropped, voxelized cloud (the whole scene for verification and the picture).
    objects : str
        Logical sensor of the clustered objects on the support planes.
    classified : str
        Logical sensor of the objects with ``segment`` and a classified ``class`` (and ``confidence``); its
        ``model`` parameter is set to the trained classifier.
    viewpoint : tuple of str
        Sensors whose position is the viewpoint of occlusion-aware verification, the first one present wins
        (the stereo camera gives most points).
    """

    fused: str = "head_cloud"
    filtered: str = "filtered"
    objects: str = "objects"
    classified: str = "classified"
    viewpoint: tuple[str, ...] = ("stereo", "laser")


@dataclasses.dataclass(frozen=True)
class DemoSettings:
    """Settings of :func:`run_demo`.

    Parameters
    ----------
    seed : int
        Seed of the scene's random placement of the objects on the table.
    scene : str
        Bundled scene name or a scene TOML file (it must hold an object named ``target``).
    spec : str, optional
        Kernel specification; default the bundled ``orc.toml``. It must define the sensors of ``sensors`` and
        physical sensors driven by the simulator (``driver = "sim"``).
    views_per_class : int
        Simulated training views per class for the shape classifier.
    view_seed : int
        Seed of the training views.
    min_score : float
        Occlusion-aware verification score a detection on the clusters classified as the target needs: the
        fraction of the model points the head could have seen (facing it, not hidden by other objects) that the
        scene explains without the sensor seeing through them (see :mod:`mks.models.ppf.occlusion`).
    fallback_min_score, fallback_min_detector_score : float
        When no target-classified cluster gives a detection and every cluster is searched, a stricter test
        without the classifier's support: this occlusion-aware score, and this plain score.
    fallback_max_other_confidence : float
        ... and a pose found in that search is refused when the cluster it lies on is classified as another
        object with at least this confidence (a nozzle's likeness standing on a bottle).
    target : str
        The object looked for: a procedural library object, named so in the scene and as a class.
    min_cluster_coverage : float
        A further object's pose must explain this fraction of the cluster it lies on (within 1 cm), so that a
        small model found along a larger object is not reported.
    min_class_confidence : float
        Only clusters classified as the object with at least this confidence are searched with the lenient
        thresholds of its class (``min_score``); the others only in the search of every cluster. Over the demo's
        seeds 0-49 it refuses the one wrong pose (a brick taken for a nozzle with confidence 0.70), at the cost of
        two drills and two nozzles found within target.
    min_segment_explained : float
        The detectors' segment test (:class:`~mks.models.ppf.MatchSettings` ``min_segment_explained``) in the
        demo, for every posed object, in place of the stricter one of
        :data:`~mks.apps.orc_models.DETECTOR_SETTINGS`: the fused laser and stereo cloud keeps a halo of stereo
        noise about each surface, which a right pose leaves unexplained (over seeds 0-49 the right drill poses
        explained 0.64-0.98 of their segments, against 0.91-1.0 in a single RGB-D view).
    objects : tuple of str
        Further objects posed and reported (names of :data:`~mks.apps.orc_models.POSED_OBJECTS`): each on the
        clusters classified as its class, then on every cluster; the door, which is no cluster, and its handle
        by :func:`mks.models.door.detect_door` in the fused head cloud (reported as ``door`` and
        ``door_handle``).
    sensors : DemoSensors
        The names of the spec's sensors the demo reads.
    """

    seed: int = 0
    scene: str = "drc"
    spec: str | None = None
    views_per_class: int = 24
    view_seed: int = 7
    min_score: float = 0.6
    fallback_min_score: float = 0.7
    fallback_min_detector_score: float = 0.45
    fallback_max_other_confidence: float = 0.8
    target: str = TARGET
    min_cluster_coverage: float = 0.6
    min_class_confidence: float = 0.75
    min_segment_explained: float = 0.6
    objects: tuple = ("valve", "nozzle", "door")
    sensors: DemoSensors = DemoSensors()

    def __post_init__(self):
        for key, what in (("fallback_max_other_confidence", "a confidence"), ("min_class_confidence", "a confidence"),
                          ("min_segment_explained", "a fraction")):
            if not 0.0 <= getattr(self, key) <= 1.0:
                raise ConfigError(f"{key}: expected {what} in [0, 1], got {getattr(self, key)!r}")
        unknown = [o for o in self.objects if o not in POSED_OBJECTS or o == self.target]
        if unknown:
            raise ConfigError(f"objects: {unknown} are not posed objects other than the target; choose from "
                              f"{sorted(set(POSED_OBJECTS) - {self.target})}")


def demo_detector(name: str, model, settings: DemoSettings):
    """The detector of posed object ``name`` in the demo: its :data:`~mks.apps.orc_models.DETECTOR_SETTINGS`,
    with the demo's segment test (``settings.min_segment_explained``)."""
    return object_detector(name, model, min_segment_explained=settings.min_segment_explained)


def bundled_spec() -> Path:
    """The kernel spec of the demo, ``mks/apps/data/orc.toml``."""
    return Path(str(resources.files("mks.apps") / "data" / "orc.toml"))


@dataclasses.dataclass
class DemoResult:
    """What the demo found; ``report`` is what ``report.json`` holds."""

    report: dict
    frame: Frame
    labels: np.ndarray
    drill_points_world: np.ndarray | None
    T_world_frame: np.ndarray | None = None  # pose of ``frame`` in the world (for recording)


def _output_folder(out_dir) -> Path:
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    if not out.parent.is_dir():
        raise InputError(f"{out}: parent folder {out.parent} does not exist")
    out.mkdir(exist_ok=True)
    return out


def run_demo(out_dir: str | os.PathLike = "mks-demo", settings: DemoSettings | None = None, *,
             models_dir: str | os.PathLike | None = None, stages=None) -> DemoResult:
    """Run the ORC pipeline on a simulated scene and write ``report.json`` and ``scene.png`` to ``out_dir``.

    Parameters
    ----------
    out_dir : path
        Output folder (created if missing; its parent must exist).
    settings : DemoSettings, optional
    models_dir : path, optional
        Where the trained models are cached (default ``out_dir/models``); reused while the settings match.
    stages : mks.progress.Stages, optional
        A progress display advanced at each stage.

    Returns
    -------
    DemoResult

    Raises
    ------
    InputError
        A bad output folder.
    ConfigError
        A spec without the sensors the settings name.
    """
    from mks.models.classifier import load_model
    from mks.models.ppf import PPFModel
    from mks.sensors import Kernel

    s = settings or DemoSettings()
    out = _output_folder(out_dir)
    timer = StageTimer(stages)

    with timer.stage("models"):
        shapes_path, target_path = prepare_models(Path(models_dir) if models_dir else out / "models", s)
        classes = [str(c) for c in load_model(shapes_path).classes_]
        model = PPFModel.load(target_path)
        detector = demo_detector(s.target, model, s)
        # The door has no PPF model: it is found by its depth step in the wall and its lever handle.
        others = {n: PPFModel.load(p) for n, p in
                  prepare_object_models(Path(models_dir) if models_dir else out / "models",
                                        [o for o in s.objects if o != "door"]).items()}

    spec_path = Path(s.spec) if s.spec else bundled_spec()
    with Kernel.load(spec_path) as kernel:
        if s.sensors.classified not in kernel.sensors:
            raise ConfigError(f"{spec_path}: the demo needs a logical sensor named {s.sensors.classified!r}")
        configure_kernel(kernel, s, shapes_path, spec_path)
        from mks.paths import allowed_paths

        # The classifier the demo trained lies in its output folder, outside the spec's: allow that folder.
        with allowed_paths([Path(shapes_path).resolve().parent]):
            acquired = acquire(kernel, s, timer)
        if "door" in s.objects:  # the wall lies beyond the cropped work space: the fused cloud (cached)
            fused = kernel.acquire(s.sensors.fused)
            T_world_fused = acquired.T_world_base @ np.asarray(kernel.pose(fused.frame_id), dtype=np.float64)
            fused_world = transform_points(T_world_fused, np.asarray(fused.xyz, dtype=np.float64))
    segments = describe_segments(acquired, classes)

    with timer.stage("detect"):
        outcome = detect_target(detector, acquired, segments, s)
        posed = []
        for name in s.objects:
            if name == "door":
                continue
            cls = POSED_OBJECTS[name][0]
            got = detect_object(demo_detector(name, others[name], s), acquired, segments, s, cls=cls,
                                min_coverage=s.min_cluster_coverage)
            posed.append((name, cls, got))
            for k in outcome.seconds:
                outcome.seconds[k] += got.seconds[k]
        door_rows = []
        if "door" in s.objects:
            vp = (acquired.T_world_base[:3, 3] if acquired.viewpoint is None
                  else transform_points(acquired.T_world_frame, np.asarray(acquired.viewpoint)[None])[0])
            door_rows = door_entries(fused_world, vp, acquired.truth)

    model_points = np.asarray(model.points, dtype=np.float64)
    entries = evaluate_detections(outcome.detections, acquired, s.target, model_points)
    if not entries:
        entries = [evaluate_object(outcome, acquired, s.target, s.target, model_points)]
    for name, cls, got in posed:
        pts = np.asarray(others[name].points, dtype=np.float64)
        # The nozzle is a body of revolution about its x axis (its thin handle aside); the valve's pipe and base
        # plate fix its roll, so it gets the full rotation error.
        entries.append(evaluate_object(got, acquired, name, cls, pts,
                                       axis=np.array([1.0, 0.0, 0.0]) if name == "nozzle" else None))
    entries += door_rows
    report = build_report(s, spec_path, acquired, segments, entries, outcome.searched, dict(timer.seconds),
                          outcome.seconds)
    report["classification"] = classification_accuracy(segments, acquired)
    with timer.stage("report"):
        labels, target_points = render(out / "scene.png", s, acquired, segments, entries, model_points)
    write_report(report, out / "report.json", timer.seconds)
    return DemoResult(report, acquired.classified, labels, target_points, acquired.T_world_frame)
