"""``mks train`` and ``mks detect``: point pair feature models and 6-D object detection."""
from __future__ import annotations

import time

import numpy as np

from mks.cli._common import check_output_path, parse_floats, write_json


def register(subparsers) -> None:
    tr = subparsers.add_parser(
        "train", help="train a point pair feature model for mks detect",
        description="Train a point pair feature (PPF) model from a mesh (sampled with normals) or a point cloud "
                    "(normals estimated if missing) and save it as NPZ. Point-pair-feature matching with Hough "
                    "voting is covered by MVTec patents EP 2385483 and US 8830229.")
    tr.add_argument("model", metavar="MODEL", help="mesh (.ply/.obj/.stl/.off) or point cloud (.pcd/.ply/.npz/...)")
    tr.add_argument("--out", required=True, metavar="FILE", help="model file to write (.npz)")
    tr.add_argument("--model-scale", type=float, default=1.0, metavar="S",
                    help="multiply the model's coordinates by S (0.001 for a model in millimetres)")
    tr.add_argument("--sampling-step", type=float, default=None, metavar="TAU",
                    help="sampling step relative to the model diameter (default 0.05)")
    tr.add_argument("--angle-bins", type=int, default=None, metavar="N", help="angle bins over [0, pi] (30)")
    tr.add_argument("--force", action="store_true", help="overwrite --out if it exists")
    tr.set_defaults(func=run_train)

    de = subparsers.add_parser(
        "detect", help="find a model in a scene and print its 6-D poses",
        description="Detect instances of MODEL in SCENE by point pair features (Drost et al. 2010, with the "
                    "improvements of Hinterstoisser et al. 2016 and Vidal et al. 2018), refined by point-to-plane "
                    "ICP and verified by their inlier fraction. Poses are T_scene_model (p_scene = T @ p_model), "
                    "metres, best first. Point-pair-feature matching with Hough voting is covered by MVTec "
                    "patents EP 2385483 and US 8830229.")
    de.add_argument("--model", required=True, metavar="MODEL",
                    help="saved model (.npz from mks train), mesh, or point cloud")
    de.add_argument("--scene", required=True, metavar="SCENE", help="scene point cloud (.pcd/.ply/.npz/...)")
    de.add_argument("--instances", type=int, default=None, metavar="K", help="report at most K instances (10)")
    de.add_argument("--min-score", type=float, default=None, metavar="S",
                    help="minimum score in [0, 1] (0.5): fraction of the visible model explained by the scene")
    de.add_argument("--model-scale", type=float, default=1.0, metavar="S",
                    help="multiply the model's coordinates by S (0.001 for a model in millimetres)")
    de.add_argument("--viewpoint", metavar="X,Y,Z", default=None,
                    help="sensor position in the scene frame (default: the organized scene's sensor origin, "
                         "else the direction the scene was seen from)")
    de.add_argument("--json", metavar="OUT", default=None,
                    help='write {"instances": [{"T_scene_model", "score", "inlier_fraction"}, ...], "seconds": '
                         '{"train", "match", "refine"}} to OUT, or print it with "-"')
    de.add_argument("--force", action="store_true", help="overwrite the --json file if it exists")
    de.set_defaults(func=run_detect)


def _detector(path: str, scale: float, sampling_step=None, angle_bins=None):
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
    det = PPFDetector(ModelSettings(**kw)).fit(source, scale=scale)
    det.train_seconds_ = time.perf_counter() - t0
    return det


def run_train(args) -> int:
    out = check_output_path(args.out, force=args.force)
    det = _detector(args.model, args.model_scale, args.sampling_step, args.angle_bins)
    m = det.model_
    m.save(out)
    print(f"{out}: {len(m.points)} model points, {m.table.n_entries} pairs in {len(m.table.keys)} feature bins, "
          f"diameter {m.diameter:.4g} m, trained in {det.train_seconds_:.2f} s")
    return 0


def run_detect(args) -> int:
    from mks.io import read

    if args.json is not None:
        check_output_path(args.json, force=args.force)
    det = _detector(args.model, args.model_scale)
    scene = read(args.scene)
    viewpoint = "auto" if args.viewpoint is None else np.array(parse_floats(args.viewpoint, "--viewpoint", 3))
    result = det.detect(scene, instances=args.instances, min_score=args.min_score, viewpoint=viewpoint)
    if args.json is not None:
        write_json(result.to_json(), args.json, force=True)
        return 0
    if not result.instances:
        print("no instance found above the minimum score")
    for k, d in enumerate(result.instances, 1):
        rows = np.array2string(np.asarray(d.T_scene_model), precision=5, suppress_small=True,
                               separator=", ").replace("\n", "\n    ")
        print(f"instance {k}: score {d.score:.3f}, inlier fraction {d.inlier_fraction:.3f}\n    {rows}")
    s = result.seconds
    print(f"seconds: train {s['train']:.2f}, match {s['match']:.2f}, refine {s['refine']:.2f}")
    return 0
