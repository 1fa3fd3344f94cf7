"""The ORC demo's trained models: the shape classifier on simulated views, the drill's PPF model, and their cache
on disk (reused while the settings that made them are unchanged)."""
from __future__ import annotations

import dataclasses
import hashlib
import json
from pathlib import Path

import numpy as np

#: Classes of the training set: procedural library objects and the primitives of the bundled scenes.
TRAINING_OBJECTS = {
    "drill": ("library", "drill", {}),
    "valve": ("library", "valve_wheel", {}),
    "hose_nozzle": ("library", "hose_nozzle", {"hose_length": 0.2}),
    "box": ("box", None, {"size": (0.32, 0.18, 0.16)}),
    "cylinder": ("cylinder", None, {"radius": 0.04, "height": 0.25}),
    "debris": ("library", "debris_block", {"kind": "brick"}),
}

#: The DRC objects the demo poses besides the target: scene object name -> (class, library name, parameters),
#: each PPF model trained on the procedural mesh in the frame the scene places it in. The door has no PPF model
#: (``mks.models.door`` finds it and its handle); its entry names it as a posed object.
POSED_OBJECTS = {
    "drill": ("drill", "drill", {}),
    "valve": ("valve", "valve_wheel", {}),
    "nozzle": ("hose_nozzle", "hose_nozzle", {"hose_length": 0.2}),
    "door": ("door", "door", {"width": 0.9, "height": 2.0}),
}

#: PPF settings of a posed object where the defaults are not the safest measured: ``{"model": ModelSettings
#: fields, "match": MatchSettings fields}`` (the measurements are in ``docs/detection.md``). The drill and the
#: nozzle take the segment test (``min_segment_explained``): a wrong pose set against a larger object (a drill on
#: the toolbox, a nozzle along the valve's pipe) explains a patch of its cluster, a right one its own cluster.
#: Refused so, the wrong poses no longer crowd out the right ones: more candidates are refined and a lower
#: ``min_occlusion_score`` suffices (in a single RGB-D view, seeds 0-99: no wrong pose; drill 45 and nozzle 31 of
#: seeds 0-49 within target, against 35 and 20). Both keep the occlusion-aware flip test
#: (``min_occlusion_flip_margin``): mostly hidden, they were found the wrong way round on seeds their fit to the
#: cluster alone could not tell (the nozzle's at 0.01: its flips score close), and the nozzle's plain flip margin
#: gives way to it. The drill's ICP runs 25 iterations (10 left seeds 21 and 30 of the demo 5.6-5.9 deg off); the
#: nozzle's stays at 10 (25 let it slide 2.3 cm along its axis on seed 35). The drill refuses a pose the sensor saw
#: through for more than a quarter of its counted points (``max_violation_fraction``).
DETECTOR_SETTINGS = {
    "drill": {"match": {"min_occlusion_flip_margin": 0.03, "max_violation_fraction": 0.25,
                        "min_segment_explained": 0.85, "min_occlusion_score": 0.7, "candidates": 128, "refine": 32,
                        "icp_iterations": 25}},
    "nozzle": {"match": {"min_flip_margin": 0.0, "min_occlusion_flip_margin": 0.01, "min_segment_explained": 0.85,
                         "min_occlusion_score": 0.8, "candidates": 128, "refine": 32}},
}

__all__ = ["DETECTOR_SETTINGS", "POSED_OBJECTS", "TRAINING_OBJECTS", "object_detector", "object_model_settings", "TrainingViews", "prepare_models", "prepare_object_models",
           "train_shape_classifier", "training_segments"]


def _training_mesh(kind: str, name: str | None, params: dict):
    from mks.sim.objects import library_mesh
    from mks.sim.primitives import primitive_mesh

    if kind == "library":
        return library_mesh(name, **params)
    return primitive_mesh(kind, **params)


@dataclasses.dataclass(frozen=True)
class TrainingViews:
    """How the classifier's training views are simulated: as the demo's head sees the objects on its table.

    Parameters
    ----------
    width, height : int
        Image of the simulated stereo camera, pixels: a window of the demo's camera (same focal length, so the
        same point spacing) large enough for the tallest object at the nearest distance.
    focal : float
        Focal length, pixels (the demo's stereo camera's ``fx``).
    elevation_deg : (float, float)
        Elevations of the head above the objects' base plane (a standing robot looking down at a table).
    distance : (float, float)
        Distances from the head to the objects, metres (the table seen from the head's standing place).
    occluders : int
        Up to this many boxes stand between an object and the head in each view (neighbours on the table).
    voxel_size : float
        Voxel grid applied to each view, metres (the demo's filter).
    base_cut : float
        Metres above the object's base removed (the demo's plane removal takes the points near the table).
    min_points : int
        Views with fewer object points are skipped (the demo classifies segments of at least as many).
    descriptor : str
        Global shape descriptor of :class:`~mks.models.classifier.ShapeClassifier`.
    pair_distance : {"absolute", "normalized"}
        The descriptor's pair-distance axis (:class:`~mks.models.descriptors.PPFSettings` ``distance``): metres,
        so that the histogram keeps each object's size (a brick's face and a nozzle's barrel differ mostly in it),
        or relative to the segment's extent.
    pair_max_distance : float
        Range of the absolute pair-distance axis, metres (longer pairs fall in its last bin).
    pair_distance_bins : int
        Bins of the pair-distance axis.
    """

    width: int = 288
    height: int = 288
    focal: float = 610.0
    elevation_deg: tuple = (20.0, 45.0)
    distance: tuple = (1.3, 2.2)
    occluders: int = 2
    voxel_size: float = 0.004
    base_cut: float = 0.012
    min_points: int = 40
    descriptor: str = "ppf"
    pair_distance: str = "absolute"
    pair_max_distance: float = 0.3
    pair_distance_bins: int = 8

    def __post_init__(self):
        from mks.models.descriptors import DESCRIPTORS, DISTANCE_MODES
        from mks.validation import SettingError, check_choice, check_fraction, check_int, check_positive

        def name(key):
            return f"TrainingViews.{key}"

        for key, least in (("width", 8), ("height", 8), ("occluders", 0), ("min_points", 1),
                           ("pair_distance_bins", 1)):
            check_int(getattr(self, key), name(key), minimum=least)
        for key in ("focal", "voxel_size", "pair_max_distance"):
            check_positive(getattr(self, key), name(key))
        for key, low, high in (("elevation_deg", 0.0, 90.0), ("distance", 1e-3, 1e3)):
            pair = getattr(self, key)
            if not (isinstance(pair, (tuple, list)) and len(pair) == 2):
                raise SettingError(f"{name(key)} must be a pair (low, high), got {pair!r}")
            lo, hi = (check_fraction(v, name(key), low=low, high=high) for v in pair)
            if lo > hi:
                raise SettingError(f"{name(key)} must be a pair with low <= high, got {pair!r}")
        check_fraction(self.base_cut, name("base_cut"), high=1.0, high_open=True)
        check_choice(self.descriptor, DESCRIPTORS, name("descriptor"))
        check_choice(self.pair_distance, DISTANCE_MODES, name("pair_distance"))


def training_segments(*, views_per_class: int = 24, seed: int = 7, views: TrainingViews = TrainingViews(),
                      threads: int = 2):
    """Simulated segments of each class of :data:`TRAINING_OBJECTS`, as the demo's pipeline would cut them.

    ``threads`` classes are simulated at a time (at most the CPU count); the result does not depend on it.

    Returns
    -------
    clouds : list of ndarray, each shape (n, 3)
    labels : ndarray of str
    """
    from mks.concurrency import thread_map
    from mks.geometry.filters import voxel_down_sample
    from mks.sim.stereo import StereoCamera
    from mks.sim.views import render_views

    sensor = StereoCamera(width=views.width, height=views.height, fx=views.focal, fy=views.focal)

    def one_class(item):
        k, (cls, (kind, name, params)) = item
        mesh = _training_mesh(kind, name, params)
        base = float(mesh.bounds[0, 2]) + views.base_cut
        frames = render_views(mesh, views_per_class, sensor=sensor, seed=seed + 101 * k,
                              elevation_deg=views.elevation_deg, distance=views.distance, cls=cls,
                              occluders=views.occluders)
        out = []
        for v in frames:
            with np.errstate(invalid="ignore"):
                keep = v.finite_mask() & (np.asarray(v["object"]) == 0) & (np.asarray(v.xyz)[:, 2] > base)
            if keep.sum() < views.min_points:
                continue
            pts = np.asarray(voxel_down_sample(v.select(keep), views.voxel_size)[0].xyz, dtype=np.float64)
            if len(pts) >= views.min_points:
                out.append(pts)
        return cls, out

    # Each class has its own seed, so the classes can be simulated side by side (ray casting and the numpy
    # work release the interpreter); the result is in class order whatever the thread count.
    done = thread_map(one_class, enumerate(TRAINING_OBJECTS.items()), threads=threads)
    clouds, labels = [], []
    for cls, out in done:
        clouds += out
        labels += [cls] * len(out)
    return clouds, np.array(labels)


def train_shape_classifier(*, views_per_class: int = 24, seed: int = 7, views: TrainingViews = TrainingViews()):
    """A :class:`~mks.models.classifier.ShapeClassifier` fitted on simulated views of each training class, as the
    demo's sensors see them (:func:`training_segments`).

    Parameters
    ----------
    views_per_class : int
        Simulated views per class of :data:`TRAINING_OBJECTS`.
    seed : int
        Seed of the views.
    views : TrainingViews
        The simulated camera, viewpoints, occluders and filtering.

    Returns
    -------
    ShapeClassifier
        The descriptor of ``views`` (its pair-distance axis as ``views`` says) with a linear SVM, the thesis's
        classifier.
    """
    from mks.models.classifier import ShapeClassifier

    clouds, labels = training_segments(views_per_class=views_per_class, seed=seed, views=views)
    params = {"distance": views.pair_distance, "max_distance": views.pair_max_distance,
              "n_distance_bins": views.pair_distance_bins}
    return ShapeClassifier(descriptor=views.descriptor, kernel="linear", descriptor_params=params).fit(clouds, labels)


def prepare_models(folder: Path, settings) -> tuple[Path, Path]:
    """Train (or reuse) the classifier and the target's PPF model in ``folder``.

    Parameters
    ----------
    folder : Path
        Cache folder (created if missing). ``models.key`` holds the hash of the settings the files were made
        with; a different hash trains anew.
    settings : DemoSettings
        ``views_per_class``, ``view_seed`` and ``target``.

    Returns
    -------
    shapes, target : Path
        The classifier (``shapes.skops``) and the PPF model (``<target>.ppf.npz``).
    """
    from mks import __version__
    from mks.models.classifier import save_model
    from mks.models.ppf import PPFModel
    from mks.sim.objects import library_mesh

    folder.mkdir(parents=True, exist_ok=True)
    key = hashlib.sha256(json.dumps({"views": settings.views_per_class, "seed": settings.view_seed,
                                     "objects": repr(TRAINING_OBJECTS), "training": repr(TrainingViews()),
                                     "version": __version__}).encode()).hexdigest()[:16]
    shapes, target, stamp = folder / "shapes.skops", folder / f"{settings.target}.ppf.npz", folder / "models.key"
    fresh = stamp.exists() and stamp.read_text().strip() == key and shapes.exists() and target.exists()
    if not fresh:
        save_model(train_shape_classifier(views_per_class=settings.views_per_class, seed=settings.view_seed),
                   shapes, force=True)
        # The model frame is the procedural object's own, as the scene places it.
        PPFModel.from_mesh(library_mesh(settings.target)).save(target)
        stamp.write_text(key + "\n")
    return shapes, target


def object_model_settings(name: str):
    """The :class:`~mks.models.ppf.ModelSettings` a posed object's PPF model is trained with."""
    from mks.models.ppf import ModelSettings

    return ModelSettings(**DETECTOR_SETTINGS.get(name, {}).get("model", {}))


def object_detector(name: str, model, **match):
    """A :class:`~mks.models.ppf.PPFDetector` fitted on ``model`` with the settings of posed object ``name``
    (:data:`DETECTOR_SETTINGS`; the defaults for any other name); ``match`` overrides
    :class:`~mks.models.ppf.MatchSettings` fields."""
    from mks.models.ppf import MatchSettings, PPFDetector

    fields = {**DETECTOR_SETTINGS.get(name, {}).get("match", {}), **match}
    return PPFDetector(model_settings=object_model_settings(name),
                       match_settings=MatchSettings(**fields)).fit(model)


def prepare_object_models(folder: Path, names) -> dict:
    """Train (or reuse) the PPF models of the :data:`POSED_OBJECTS` named in ``names``, in ``folder``.

    Returns
    -------
    dict
        Scene object name -> path of its ``<name>.ppf.npz``. ``objects.key`` holds the hash of what made them.
    """
    from mks import __version__
    from mks.models.ppf import PPFModel
    from mks.sim.objects import library_mesh

    folder.mkdir(parents=True, exist_ok=True)
    wanted = {n: POSED_OBJECTS[n] for n in names}
    key = hashlib.sha256(json.dumps({"objects": repr(sorted(wanted.items())), "version": __version__,
                                     "settings": [repr(object_model_settings(n)) for n in sorted(wanted)]}
                                    ).encode()).hexdigest()[:16]
    stamp = folder / "objects.key"
    paths = {n: folder / f"{n}.ppf.npz" for n in wanted}
    if not (stamp.exists() and stamp.read_text().strip() == key and all(p.exists() for p in paths.values())):
        for n, (_, lib, params) in wanted.items():
            PPFModel.from_mesh(library_mesh(lib, **params), settings=object_model_settings(n)).save(paths[n])
        stamp.write_text(key + "\n")
    return paths
