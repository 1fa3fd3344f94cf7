"""The ORC application: find the drill in a simulated disaster scene, end to end.

Stages (each timed):

1. ``models``: train the shape classifier (CSH + SVM) on simulated views of the procedural objects, and the PPF
   model of the procedural drill (cached in ``OUT/models`` and reused while the settings are unchanged);
2. ``acquire``: the kernel runs the bundled spec (``mks/apps/data/orc.toml``): the spinning laser and the stereo
   camera of the head, fused in the robot base frame;
3. ``filter``: crop to the work space, voxel grid;
4. ``segment``: remove the ground and table planes and cluster the objects standing on them;
5. ``classify``: each cluster's class;
6. ``detect``: point pair features on the clusters classified as drills (all clusters when none is), with ICP
   refinement and verification inside the detector;
7. ``report``: errors against the simulator's ground truth, ``report.json`` and ``scene.png``.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import time
from importlib import resources
from pathlib import Path

import numpy as np

from mks.errors import ConfigError, InputError, MksError
from mks.frame import Frame
from mks.models.ppf.occlusion import occlusion_aware_score
from mks.transform import rotation_angle_deg, transform_points

#: Classes of the training set: procedural library objects and the primitives of the bundled scenes.
TRAINING_OBJECTS = {
    "drill": ("library", "drill", {}),
    "valve": ("library", "valve_wheel", {}),
    "hose_nozzle": ("library", "hose_nozzle", {"hose_length": 0.2}),
    "box": ("box", None, {"size": (0.32, 0.18, 0.16)}),
    "cylinder": ("cylinder", None, {"radius": 0.04, "height": 0.25}),
    "debris": ("library", "debris_block", {"kind": "brick"}),
}
TARGET = "drill"


@dataclasses.dataclass(frozen=True)
class DemoSettings:
    """Settings of :func:`run_demo`.

    Parameters
    ----------
    seed : int
        Seed of the scene's random placement of the objects on the table.
    scene : str
        Bundled scene name or a scene TOML file (it must hold an object named ``drill``).
    spec : str, optional
        Kernel specification; default the bundled ``orc.toml``. It must define the logical sensor ``classified``
        (objects with ``segment`` and a classified ``class``) and a physical sensor driven by the scene.
    views_per_class : int
        Simulated training views per class for the shape classifier.
    view_seed : int
        Seed of the training views.
    min_score : float
        Verification score a detection on the clusters classified as drills needs: the fraction of the model
        points the head could have seen (facing it, not hidden by other objects) that the scene explains without
        the sensor seeing through them (see :mod:`mks.models.ppf.occlusion`).
    fallback_min_score, fallback_min_detector_score : float
        When no drill-classified cluster gives a detection and every cluster is searched, a stricter test without
        the classifier's support: this verification score, and this score of the detector's own verification.
    """

    seed: int = 0
    scene: str = "drc"
    spec: str | None = None
    views_per_class: int = 24
    view_seed: int = 7
    min_score: float = 0.6
    fallback_min_score: float = 0.7
    fallback_min_detector_score: float = 0.45


def bundled_spec() -> Path:
    return Path(str(resources.files("mks.apps") / "data" / "orc.toml"))


# --------------------------------------------------------------------------------------------- models
def _training_mesh(kind: str, name: str | None, params: dict):
    from mks.sim.objects import library_mesh
    from mks.sim.primitives import primitive_mesh

    if kind == "library":
        return library_mesh(name, **params)
    return primitive_mesh(kind, **params)


def train_shape_classifier(*, views_per_class: int = 24, seed: int = 7):
    """A :class:`~mks.models.classifier.ShapeClassifier` fitted on simulated stereo views of each training class."""
    from mks.models.classifier import ShapeClassifier
    from mks.sim.stereo import StereoCamera
    from mks.sim.views import render_views

    sensor = StereoCamera(width=320, height=240, fx=300.0, fy=300.0)
    clouds, labels = [], []
    for k, (cls, (kind, name, params)) in enumerate(TRAINING_OBJECTS.items()):
        mesh = _training_mesh(kind, name, params)
        # Elevations of a robot head looking down at a table, at the demo's viewing distances.
        views = render_views(mesh, views_per_class, sensor=sensor, seed=seed + 101 * k, elevation_deg=(20.0, 50.0),
                             distance=(1.3, 2.2), cls=cls)
        for v in views:
            pts = v.xyz[v.finite_mask() & (np.asarray(v["object"]) >= 0)]
            if len(pts) >= 40:
                clouds.append(np.asarray(pts, dtype=np.float64))
                labels.append(cls)
    # The thesis's classifier: Complex Shape Histograms with a linear SVM.
    return ShapeClassifier(descriptor="csh", kernel="linear").fit(clouds, np.array(labels))


def prepare_models(folder: Path, settings: DemoSettings) -> tuple[Path, Path]:
    """Train (or reuse) the classifier and the drill's PPF model in ``folder``; returns their paths."""
    from mks.models.classifier import save_model
    from mks.models.ppf import PPFModel
    from mks.sim.objects import library_mesh

    folder.mkdir(parents=True, exist_ok=True)
    key = hashlib.sha256(json.dumps({"views": settings.views_per_class, "seed": settings.view_seed,
                                     "objects": repr(TRAINING_OBJECTS), "descriptor": "csh",
                                     "version": _version()}).encode()
                         ).hexdigest()[:16]
    shapes, drill, stamp = folder / "shapes.skops", folder / "drill.ppf.npz", folder / "models.key"
    fresh = stamp.exists() and stamp.read_text().strip() == key and shapes.exists() and drill.exists()
    if not fresh:
        save_model(train_shape_classifier(views_per_class=settings.views_per_class, seed=settings.view_seed),
                   shapes, force=True)
        # The model frame is the procedural drill's own, as the scene places it.
        PPFModel.from_mesh(library_mesh(TARGET)).save(drill)
        stamp.write_text(key + "\n")
    return shapes, drill


def _version() -> str:
    from mks import __version__

    return __version__


# ----------------------------------------------------------------------------------------------- run
@dataclasses.dataclass
class DemoResult:
    """What the demo found; ``report`` is what ``report.json`` holds."""

    report: dict
    frame: Frame
    labels: np.ndarray
    drill_points_world: np.ndarray | None


def run_demo(out_dir: str | os.PathLike = "mks-demo", settings: DemoSettings | None = None, *,
             models_dir: str | os.PathLike | None = None, stages=None) -> DemoResult:
    """Run the ORC pipeline on a simulated scene and write ``report.json`` and ``scene.png`` to ``out_dir``.

    Parameters
    ----------
    out_dir : path
        Output folder (created if missing; its parent must exist).
    models_dir : path, optional
        Where the trained models are cached (default ``out_dir/models``); reused while the settings match.
    settings : DemoSettings, optional
    stages : mks.progress.Stages, optional
        A progress display advanced at each stage.

    Returns
    -------
    DemoResult
    """
    from mks.models.classifier import load_model
    from mks.models.ppf import PPFDetector, PPFModel
    from mks.sensors import Kernel
    from mks.sim.scene import load_scene

    s = settings or DemoSettings()
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    if not out.parent.is_dir():
        raise InputError(f"{out}: parent folder {out.parent} does not exist")
    out.mkdir(exist_ok=True)
    seconds: dict[str, float] = {}

    def stage(name):
        return stages.step(name) if stages is not None else _Nothing()

    with stage("models"):
        t = time.perf_counter()
        shapes_path, drill_path = prepare_models(Path(models_dir) if models_dir else out / "models", s)
        classifier = load_model(shapes_path)
        detector = PPFDetector().fit(PPFModel.load(drill_path))
        seconds["models"] = time.perf_counter() - t

    spec_path = Path(s.spec) if s.spec else bundled_spec()
    kernel = Kernel.load(spec_path)
    if "classified" not in kernel.sensors:
        raise ConfigError(f"{spec_path}: the demo needs a logical sensor named 'classified'")
    scene_source = s.scene
    for name, sensor in kernel.sensors.items():
        if getattr(sensor, "driver_name", "") == "sim":  # physical sensors of the simulated world
            kernel.set_params(name, {"scene": scene_source, "scene_seed": s.seed})
    kernel.set_params("classified", {"model": str(shapes_path.resolve())})

    with stage("acquire"):
        t = time.perf_counter()
        kernel.acquire("head_cloud")
        seconds["acquire"] = time.perf_counter() - t
    with stage("filter"):
        t = time.perf_counter()
        filtered = kernel.acquire("filtered")
        seconds["filter"] = time.perf_counter() - t
    with stage("segment"):
        t = time.perf_counter()
        objects = kernel.acquire("objects")
        seconds["segment"] = time.perf_counter() - t
    with stage("classify"):
        t = time.perf_counter()
        classified = kernel.acquire("classified")
        seconds["classify"] = time.perf_counter() - t

    T_world_base = np.asarray(kernel.T_world_base, dtype=np.float64)
    T_world_frame = T_world_base @ np.asarray(kernel.pose(classified.frame_id), dtype=np.float64)
    classes = [str(c) for c in classifier.classes_]
    seg = np.asarray(classified["segment"])
    cls_idx = np.asarray(classified["class"])
    conf = np.asarray(classified["confidence"]) if "confidence" in classified else np.zeros(classified.n)
    xyz_world = transform_points(T_world_frame, np.asarray(classified.xyz, dtype=np.float64))

    truth = load_scene(scene_source, seed=s.seed)
    true_names = [o.name for o in truth.objects]
    objects_found = []
    for sid in np.unique(seg[seg >= 0]):
        rows = seg == sid
        c = int(np.bincount(cls_idx[rows][cls_idx[rows] >= 0]).argmax()) if (cls_idx[rows] >= 0).any() else -1
        gt = np.asarray(classified["object"])[rows] if "object" in classified else np.array([-1])
        gt = gt[gt >= 0]
        gt_name = true_names[int(np.bincount(gt).argmax())] if gt.size else None
        p = xyz_world[rows]
        objects_found.append({
            "segment": int(sid), "class": classes[c] if c >= 0 else None,
            "confidence": float(conf[rows].max()) if rows.any() else 0.0, "points": int(rows.sum()),
            "centroid_world": p.mean(axis=0).tolist(), "true_object": gt_name,
        })

    with stage("detect"):
        t = time.perf_counter()
        drill_segments = [o["segment"] for o in objects_found if o["class"] == TARGET]
        all_segments = [o["segment"] for o in objects_found]
        detections, timing, searched = [], {"match": 0.0, "refine": 0.0}, "none"
        vp = _viewpoint(kernel, classified.frame_id)
        whole = np.asarray(filtered.transformed(np.linalg.inv(kernel.pose(classified.frame_id))
                                                @ kernel.pose(filtered.frame_id)).xyz, dtype=np.float64)
        model = detector.model_
        # Search the clusters classified as drills first; when that finds nothing (a misclassified drill),
        # every cluster on the support planes, under a stricter score.
        for label, candidates, need, need_det in (
                ("drill clusters", drill_segments, s.min_score, 0.0),
                ("all clusters", all_segments, s.fallback_min_score, s.fallback_min_detector_score)):
            rows = np.isin(seg, candidates)
            if not candidates or not rows.any():
                continue
            # Among drill clusters, the best of a few hypotheses; over all clusters only the detector's best.
            res = detector.detect(classified.select(rows).xyz, viewpoint=vp, instances=3 if need_det == 0 else 1,
                                  min_score=need_det)
            for k in timing:
                timing[k] += res.seconds[k]
            # Verify each hypothesis against the whole scene: points hidden by other objects do not count.
            scored = []
            for d in res.instances:
                v = occlusion_aware_score(d.T_scene_model, model.dense_points, model.dense_normals, whole, vp,
                                          inlier_distance=detector.match_settings.inlier_distance * model.step)
                scored.append((v["score"], d, v))
            scored = [x for x in sorted(scored, key=lambda x: -x[0]) if x[0] >= need and x[1].score >= need_det]
            if scored:
                detections, searched = [(sc, d, v) for sc, d, v in scored[:1]], label
                break
        seconds["detect"] = time.perf_counter() - t

    drill_truth = truth.object(TARGET) if TARGET in true_names else None
    report_dets, drill_pts = [], None
    model_pts = np.asarray(detector.model_.points, dtype=np.float64)
    for score, d, verification in detections:
        T_world_object = T_world_frame @ np.asarray(d.T_scene_model)
        entry = {"name": TARGET, "class": TARGET, "T_world_object": T_world_object.tolist(), "score": score,
                 "detector_score": d.score, "inlier_fraction": d.inlier_fraction, "verification": verification}
        if drill_truth is not None:
            entry["error"] = pose_error(T_world_object, np.asarray(drill_truth.T_world_object), model_pts)
        report_dets.append(entry)
    if detections:
        drill_pts = transform_points(np.asarray(report_dets[0]["T_world_object"]), model_pts)

    report = {
        "scene": scene_source, "seed": s.seed, "spec": str(spec_path),
        "points": {"acquired": int(sum(kernel.acquired.values())),
                   "filtered": int(filtered.n), "objects": int(objects.n)},
        "objects": objects_found,
        "detections": report_dets,
        "found": bool(report_dets),
        "searched": searched,
        "events": [str(e) for e in kernel.events],
        "seconds": {**seconds, "detect_match": timing["match"], "detect_refine": timing["refine"]},
    }
    if drill_truth is not None:
        report["truth"] = {"name": TARGET, "T_world_object": np.asarray(drill_truth.T_world_object).tolist()}

    with stage("report"):
        t = time.perf_counter()
        from mks.apps.render import Overlay, render_scene

        labels = seg.astype(np.int64)
        overlays = [Overlay(drill_pts, "drill (detected pose)")] if drill_pts is not None else []
        notes = [(np.asarray(o["centroid_world"]) + [0, 0, 0.12], o["class"] or "?") for o in objects_found]
        full = filtered.transformed(T_world_base @ np.asarray(kernel.pose(filtered.frame_id)))
        scene_labels = _labels_on(full, classified, T_world_frame, seg)
        title = (f"mks demo — seed {s.seed}: " + (f"drill found, score {report_dets[0]['score']:.2f}"
                                                  if report_dets else "drill not found"))
        seg_pts = xyz_world[seg >= 0]
        focus = None
        if len(seg_pts):
            # Frame the objects with some of their surroundings, so that the objects are what the picture shows.
            focus = (seg_pts.min(axis=0) - [0.35, 0.35, 0.8], seg_pts.max(axis=0) + [0.35, 0.35, 0.25])
        render_scene(full.xyz, scene_labels, out / "scene.png", overlays=overlays, title=title,
                     annotations=notes, focus=focus)
        seconds["report"] = time.perf_counter() - t
    report["seconds"]["report"] = seconds["report"]
    report["seconds"]["total"] = float(sum(v for k, v in seconds.items()))
    with open(out / "report.json", "w") as fh:
        json.dump(_jsonable(report), fh, indent=2)
        fh.write("\n")
    return DemoResult(report, classified, labels, drill_pts)


class _Nothing:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def _viewpoint(kernel, frame_id: str) -> np.ndarray | None:
    """The stereo camera's position in the frame the classified cloud is in (most points come from it)."""
    for name in ("stereo", "laser"):
        if name in kernel.sensors and hasattr(kernel.sensors[name], "T_base_sensor"):
            T_frame_base = np.linalg.inv(np.asarray(kernel.pose(frame_id), dtype=np.float64))
            return (T_frame_base @ np.asarray(kernel.sensors[name].T_base_sensor))[:3, 3]
    return None


def _labels_on(full: Frame, classified: Frame, T_world_frame: np.ndarray, seg: np.ndarray) -> np.ndarray:
    """Segment ids of the classified points carried onto the filtered cloud (nearest point within 1 mm)."""
    from scipy.spatial import cKDTree

    labels = np.full(full.n, -1, dtype=np.int64)
    ok = seg >= 0
    if not ok.any() or full.n == 0:
        return labels
    pts = transform_points(T_world_frame, np.asarray(classified.xyz, dtype=np.float64)[ok])
    d, j = cKDTree(pts).query(np.asarray(full.xyz, dtype=np.float64), distance_upper_bound=1e-3)
    hit = np.isfinite(d)
    labels[hit] = seg[ok][j[hit]]
    return labels


def pose_error(T_est: np.ndarray, T_true: np.ndarray, model_points: np.ndarray) -> dict:
    """Rotation error (degrees) and the distance between the model centroid under both poses (metres)."""
    c = model_points.mean(axis=0)
    t_err = float(np.linalg.norm(transform_points(T_est, c[None])[0] - transform_points(T_true, c[None])[0]))
    return {"rotation_deg": rotation_angle_deg(T_est, T_true), "translation_m": t_err}


def _jsonable(obj):
    from mks.cli._common import to_jsonable

    return to_jsonable(obj)


def format_report(report: dict) -> str:
    """The short table ``mks demo`` prints."""
    lines = [f"scene {report['scene']} (seed {report['seed']}): {report['points']['filtered']} points after "
             f"filtering, {len(report['objects'])} objects on the support planes", "",
             f"{'segment':>7}  {'class':<12} {'conf':>5} {'points':>6}  {'true object':<12}"]
    for o in report["objects"]:
        lines.append(f"{o['segment']:>7}  {str(o['class']):<12} {o['confidence']:>5.2f} {o['points']:>6}  "
                     f"{str(o['true_object']):<12}")
    lines.append("")
    if report["detections"]:
        d = report["detections"][0]
        T = np.asarray(d["T_world_object"])
        lines.append(f"drill found: score {d['score']:.2f}, position [{T[0, 3]:.3f}, {T[1, 3]:.3f}, {T[2, 3]:.3f}] m")
        if "error" in d:
            lines.append(f"  error against ground truth: rotation {d['error']['rotation_deg']:.2f} deg, "
                         f"translation {d['error']['translation_m'] * 100:.2f} cm")
    else:
        lines.append("drill not found")
    lines.append("")
    lines.append("time per stage: " + ", ".join(f"{k} {v:.2f} s" for k, v in report["seconds"].items()))
    return "\n".join(lines)
