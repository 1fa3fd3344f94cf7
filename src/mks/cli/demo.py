"""``mks demo``: the ORC application end to end on a simulated DRC scene."""
from __future__ import annotations

import argparse

STAGES = ["models", "acquire", "filter", "segment", "classify", "detect", "report"]


def register(sub) -> None:
    p = sub.add_parser(
        "demo", help="find the drill in a simulated disaster scene, end to end",
        description="Simulate a DRC work site seen by a robot head (spinning laser + stereo), run the bundled "
                    "kernel spec (fuse, filter, remove planes, cluster, classify), detect the drill by point pair "
                    "features, refine it by ICP, verify it, and write report.json and scene.png.")
    p.add_argument("--out", default="mks-demo", metavar="DIR", help="output folder (default ./mks-demo)")
    p.add_argument("--scene", default="drc", metavar="FILE",
                   help="scene TOML file or bundled scene name (default drc); it must hold an object 'drill'")
    p.add_argument("--spec", default=None, metavar="FILE", help="kernel spec (default: the bundled orc.toml)")
    p.add_argument("--seed", type=int, default=0, help="seed of the objects' placement (default 0)")
    p.add_argument("--views", type=int, default=24, metavar="N",
                   help="simulated training views per class for the shape classifier (default 24)")
    p.add_argument("--models", default=None, metavar="DIR",
                   help="folder caching the trained models (default OUT/models), reused while settings match")
    p.add_argument("--json", action="store_true", help="print report.json instead of the table")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from mks.apps.orc import DemoSettings, format_report, run_demo
    from mks.cli._common import print_json
    from mks.errors import ConfigError
    from mks.progress import Stages

    if args.views < 2:
        raise ConfigError(f"--views must be at least 2, got {args.views}")
    stages = Stages(STAGES, desc="mks demo")
    try:
        result = run_demo(args.out, DemoSettings(seed=args.seed, scene=args.scene, spec=args.spec,
                                                 views_per_class=args.views),
                          models_dir=args.models, stages=stages)
    finally:
        stages.close()
    if args.json:
        print_json(result.report)
    else:
        print(format_report(result.report))
        print(f"\nwrote {args.out}/report.json and {args.out}/scene.png")
    return 0
