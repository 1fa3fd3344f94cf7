"""``mks train`` and ``mks detect``: point pair feature models and 6-D object detection."""
from __future__ import annotations

import time

import numpy as np

from mks.cli._common import about_file, check_output_path, parse_floats, write_json
from mks.cli._help import settings_defaults, settings_formatter

VERIFY_CHOICES = ("plain", "occlusion", "auto")  # mks.models.ppf.detector.VERIFY_MODES; a test keeps them equal


def setting_defaults() -> dict[str, object]:
    """Defaults of :class:`~mks.models.ppf.ModelSettings` and :class:`~mks.models.ppf.MatchSettings` by field
    name: the settings classes hold the only defaults, and the help texts read them from there (when shown:
    importing the detector for every ``mks`` command would cost most of a second)."""
    from mks.models.ppf import MatchSettings, ModelSettings

    return settings_defaults(ModelSettings(), MatchSettings())


_SettingsHelp = settings_formatter(setting_defaults)


def register(subparsers) -> None:
    tr = subparsers.add_parser(
        "train", help="train a point pair feature model for mks detect", formatter_class=_SettingsHelp,
        description="Train a point pair feature (PPF) model from a mesh (sampled with normals) or a point cloud "
                    "(normals estimated if missing) and save it as NPZ. Point-pair-feature matching with Hough "
                    "voting is covered by MVTec patents EP 2385483 and US 8830229.")
    tr.add_argument("model", metavar="MODEL", help="mesh (.ply/.obj/.stl/.off) or point cloud (.pcd/.ply/.npz/...)")
    tr.add_argument("--out", required=True, metavar="FILE.ppf.npz", help="model file to write (.ppf.npz)")
    tr.add_argument("--model-scale", type=float, default=1.0, metavar="S",
                    help="multiply the model's coordinates by S (0.001 for a model in millimetres)")
    tr.add_argument("--sampling-step", type=float, default=None, metavar="TAU",
                    help="sampling step relative to the model diameter (default <<sampling_step>>)")
    tr.add_argument("--angle-bins", type=int, default=None, metavar="N",
                    help="angle bins over [0, pi] (<<angle_bins>>)")
    tr.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    tr.set_defaults(func=run_train)

    de = subparsers.add_parser(
        "detect", help="find a model in a scene and print its 6-D poses", formatter_class=_SettingsHelp,
        description="Detect instances of MODEL in SCENE by point pair features (Drost et al. 2010, with the "
                    "improvements of Hinterstoisser et al. 2016 and Vidal et al. 2018), refined by point-to-plane "
                    "ICP and verified by their inlier fraction. Poses are T_scene_model (p_scene = T @ p_model), "
                    "metres, best first. Point-pair-feature matching with Hough voting is covered by MVTec "
                    "patents EP 2385483 and US 8830229.")
    de.add_argument("--model", required=True, metavar="MODEL",
                    help="saved model (.npz from mks train), mesh, or point cloud")
    de.add_argument("--scene", required=True, metavar="SCENE", help="scene point cloud (.pcd/.ply/.npz/...)")
    de.add_argument("--method", choices=("ppf", "cg"), default="ppf",
                    help="ppf: point pair features (default); cg: correspondence grouping of FPFH keypoint "
                         "descriptors with RANSAC (the PCL baseline); both refine by ICP and verify the same way")
    de.add_argument("--instances", type=int, default=None, metavar="K",
                    help="report at most K instances (<<instances>>)")
    de.add_argument("--min-score", type=float, default=None, metavar="S",
                    help="minimum score in [0, 1] (<<min_score>> for the plain score, <<min_occlusion_score>> "
                         "for the occlusion-aware one): fraction of the visible model explained by the scene")
    de.add_argument("--verify", choices=VERIFY_CHOICES, default=None,
                    help="verification score (<<verify>>): plain inlier fraction, occlusion-aware "
                         "(hidden model points leave the count, points seen through count against the pose; "
                         "needs a viewpoint), or auto (occlusion-aware when the scene has a viewpoint); the JSON "
                         "says which was used")
    de.add_argument("--min-segment-explained", type=float, default=None, metavar="F",
                    help="ppf only: the segment test (<<min_segment_explained>>, off): refuse a pose that lies "
                         "within the inlier distance of less than this fraction of the scene clusters it touches "
                         "(a pose set against a larger object explains only a patch of it)")
    de.add_argument("--model-scale", type=float, default=1.0, metavar="S",
                    help="multiply the model's coordinates by S (0.001 for a model in millimetres)")
    de.add_argument("--viewpoint", metavar="X,Y,Z", default=None,
                    help="sensor position in the scene frame (default: the organized scene's sensor origin, "
                         "else the direction the scene was seen from)")
    de.add_argument("--json", metavar="OUT", default=None,
                    help='write {"instances": [{"T_scene_model", "score", "inlier_fraction"}, ...], "seconds": '
                         '{"train", "match", "refine"}} to OUT, or print it with "-"; when nothing passes, '
                         '"best_rejected": {"score", "T_scene_model", "reason"}')
    de.add_argument("--force", action="store_true", help="overwrite the --json file if it exists")
    de.set_defaults(func=run_detect)


def _detector(path: str, scale: float, sampling_step=None, angle_bins=None, match=None):
    from mks.errors import ConfigError
    from mks.models.ppf import ModelSettings, PPFDetector
    from mks.models.ppf.model import read_model_source

    if not scale > 0:
        raise ConfigError(f"--model-scale must be positive, got {scale}")
    kw = {}
    if sampling_step is not None:
        kw["sampling_step"] = sampling_step
    if angle_bins is not None:
        kw["angle_bins"] = angle_bins
    t0 = time.perf_counter()
    source = read_model_source(path)
    det = PPFDetector(ModelSettings(**kw), match).fit(source, scale=scale)
    det.train_seconds_ = time.perf_counter() - t0
    return det


def _cg_detector(path: str, scale: float):
    from mks.errors import ConfigError
    from mks.models.local import CGDetector
    from mks.models.ppf.model import read_model_source

    if not scale > 0:
        raise ConfigError(f"--model-scale must be positive, got {scale}")
    t0 = time.perf_counter()
    det = CGDetector().fit(read_model_source(path), scale=scale)
    det.train_seconds_ = time.perf_counter() - t0
    return det


def run_train(args) -> int:
    from mks.cli._models import model_output

    out = model_output(args.out, "ppf", force=args.force)
    with about_file(args.model, "model"):
        det = _detector(args.model, args.model_scale, args.sampling_step, args.angle_bins)
    m = det.model_
    m.save(out)
    print(f"{out}: {len(m.points)} model points, {m.table.n_entries} pairs in {len(m.table.keys)} feature bins, "
          f"diameter {m.diameter:.4g} m, trained in {det.train_seconds_:.2f} s")
    return 0


def no_instance_line(result, min_score: float) -> str:
    """The one line printed when no instance passes ``min_score``."""
    from mks.models.ppf.detector import REJECTIONS

    best = result.best_rejected
    if best is None:
        return f"no instance above {min_score:.2f}; no pose hypothesis could be verified"
    reason = getattr(best, "reason", "") or "score"
    if reason == "score":
        return f"no instance above {min_score:.2f}; best {best.score:.2f} (--min-score to accept)"
    return f"no instance above {min_score:.2f}; best {best.score:.2f} rejected: {REJECTIONS[reason]}"


def _warn_scale(det, scene) -> None:
    """Warn, naming --model-scale, when the model and the scene seem to be in different units."""
    import warnings

    from mks.cli._models import extent, scale_hint

    model = getattr(det, "model_", None)
    size = getattr(model, "diameter", None)
    if size is None and model is not None and getattr(model, "points", None) is not None:
        size = extent(model.points)
    hint = None if size is None or not scene.has_xyz else scale_hint(float(size), extent(scene.xyz))
    if hint:
        warnings.warn(hint, stacklevel=2)


def run_detect(args) -> int:
    from mks.io import read

    if args.json is not None:
        check_output_path(args.json, force=args.force)
    viewpoint = "auto" if args.viewpoint is None else np.array(parse_floats(args.viewpoint, "--viewpoint", 3))
    match = None
    if args.min_segment_explained is not None:
        from mks.errors import ConfigError
        from mks.models.ppf import MatchSettings

        if args.method == "cg":
            raise ConfigError("--min-segment-explained applies to --method ppf only")
        try:
            match = MatchSettings(min_segment_explained=args.min_segment_explained)
        except ConfigError as e:
            raise ConfigError(f"--min-segment-explained: {e}") from None
    with about_file(args.model, "model"):
        det = _cg_detector(args.model, args.model_scale) if args.method == "cg" else \
            _detector(args.model, args.model_scale, match=match)
    with about_file(args.scene, "scene"):
        scene = read(args.scene)
        _warn_scale(det, scene)
        result = det.detect(scene, instances=args.instances, min_score=args.min_score, viewpoint=viewpoint,
                            verify=args.verify)
    if args.json is not None:
        write_json(result.to_json(), args.json, force=True)
        return 0
    if not result.instances:
        default = getattr(det.match_settings, "min_occlusion_score" if result.verification == "occlusion"
                          else "min_score", None) if hasattr(det, "match_settings") else det.settings.min_score
        print(no_instance_line(result, default if args.min_score is None else args.min_score))
    for k, d in enumerate(result.instances, 1):
        rows = np.array2string(np.asarray(d.T_scene_model), precision=5, suppress_small=True,
                               separator=", ").replace("\n", "\n    ")
        print(f"instance {k}: score {d.score:.3f}, inlier fraction {d.inlier_fraction:.3f}\n    {rows}")
    s = result.seconds
    print(f"seconds: train {s['train']:.2f}, match {s['match']:.2f}, refine {s['refine']:.2f}")
    return 0
