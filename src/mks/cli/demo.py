"""``mks demo``: the ORC application end to end on a simulated DRC scene."""
from __future__ import annotations

import argparse

from mks.cli._help import settings_defaults, settings_formatter

STAGES = ["models", "acquire", "filter", "segment", "classify", "detect", "report"]


def _defaults() -> dict[str, object]:
    from mks.apps.orc import DemoSettings

    return settings_defaults(DemoSettings())


def register(sub) -> None:
    p = sub.add_parser(
        "demo", help="find the drill in a simulated disaster scene, end to end",
        formatter_class=settings_formatter(_defaults),
        description="Simulate a DRC work site seen by a robot head (spinning laser + stereo), run the bundled "
                    "kernel spec (fuse, filter, remove planes, cluster, classify), detect the drill by point pair "
                    "features, refine it by ICP, verify it, and write report.json and scene.png.")
    p.add_argument("--out", default="mks-demo", metavar="DIR", help="output folder (default ./mks-demo)")
    p.add_argument("--scene", default=None, metavar="FILE",
                   help="scene TOML file or bundled scene name (default <<scene>>); it must hold an object "
                        "'<<target>>'")
    p.add_argument("--spec", default=None, metavar="FILE", help="kernel spec (default: the bundled orc.toml)")
    p.add_argument("--seed", type=int, default=None, help="seed of the objects' placement (default <<seed>>)")
    p.add_argument("--views", type=int, default=None, metavar="N",
                   help="simulated training views per class for the shape classifier (default <<views_per_class>>)")
    p.add_argument("--models", default=None, metavar="DIR",
                   help="folder caching the trained models (default OUT/models), reused while settings match")
    p.add_argument("--json", action="store_true", help="print report.json instead of the table")
    p.add_argument("--record", metavar="OUT.mcap",
                   help="also write the cloud, objects, detections and TF as a ROS 2 mcap bag (docs/ros.md)")
    p.add_argument("--rrd", metavar="OUT.rrd",
                   help="also write every stage (cloud, segments, objects, detections) as a rerun recording")
    p.add_argument("--force", action="store_true",
                   help="overwrite report.json, scene.png and the --record and --rrd outputs")
    from mks.cli._common import add_allow_path

    add_allow_path(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from mks.apps.orc import DemoSettings, format_report, run_demo
    from mks.cli._common import print_json
    from mks.errors import ConfigError
    from mks.progress import Stages

    if args.views is not None and args.views < 2:
        raise ConfigError(f"--views must be at least 2, got {args.views}")
    from pathlib import Path

    from mks.io.atomic import check_output_paths

    # A scene or spec given as a path is the user's file, relative to the working folder (a bare name is a
    # bundled scene).
    scene = args.scene
    if scene is not None and (Path(scene).suffix or Path(scene).exists()):
        scene = str(Path(scene).resolve())
    spec = None if args.spec is None else str(Path(args.spec).resolve())
    out = Path(args.out)
    written = [out / "report.json", out / "scene.png"] if out.is_dir() else []  # a new folder holds nothing yet
    check_output_paths(*written, args.record, args.rrd, force=args.force)
    given = {"seed": args.seed, "scene": scene, "spec": spec, "views_per_class": args.views}
    settings = DemoSettings(**{k: v for k, v in given.items() if v is not None})
    if args.record:
        from mks.io.atomic import check_output_path

        check_output_path(args.record, force=args.force)  # fail before the run, not after
    stages = Stages(STAGES, desc="mks demo")
    try:
        result = run_demo(args.out, settings, models_dir=args.models, stages=stages)
    finally:
        stages.close()
    if args.record:
        from mks.cli.bag import record_demo

        record_demo(args.record, result, force=args.force)
    if args.rrd:
        from mks.cli._rrd import record_demo_rrd

        record_demo_rrd(args.rrd, result, force=args.force)
    if args.json:
        print_json(result.report)
    else:
        print(format_report(result.report))
        print(f"\nwrote {args.out}/report.json and {args.out}/scene.png")
    return 0
