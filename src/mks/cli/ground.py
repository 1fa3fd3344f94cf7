"""``mks ground IN OUT``: classify ground and non-ground points with the simple morphological filter (SMRF)."""
from __future__ import annotations

import argparse

from mks.cli._batch import add_io_arguments, run_batch

EPILOG = """\
The output has every input point, in input order, with an added uint8 field 'ground' (1 = ground).
Coordinates are shifted by their mean in float64 first, so UTM coordinates stored as float32 are fine.

With --truth GROUND_FILE (the cloud of the true ground points, as the ISPRS reference samples), the summary also
gives the Type I (ground rejected), Type II (objects accepted) and total errors (Sithole & Vosselman 2004).

Examples:
  mks ground samp11-utm.pcd samp11-ground.pcd
  mks ground samp11-utm.pcd out.pcd --truth samp11-utm-ground.pcd --json errors.json
  mks ground scan.ply out.ply --cell 0.5 --window 10 --slope 0.3
"""


def register(sub) -> None:
    p = sub.add_parser(
        "ground", help="classify ground points of airborne or terrestrial laser data",
        description="Read a point cloud, classify its points as ground or not with the simple morphological "
                    "filter (progressive opening with a slope-adaptive threshold), and write it with an added "
                    "uint8 field 'ground'. See docs/segmentation.md.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_io_arguments(p)
    p.add_argument("--cell", type=float, metavar="M", help="grid cell, metres (default 1.0)")
    p.add_argument("--slope", type=float, metavar="S", help="largest terrain slope, rise over run (default 0.15)")
    p.add_argument("--window", type=float, metavar="M", help="largest opening radius, metres (default 18)")
    p.add_argument("--threshold", type=float, metavar="M", help="elevation threshold, metres (default 0.5)")
    p.add_argument("--scalar", type=float, metavar="M", help="extra threshold per unit slope (default 1.25)")
    p.add_argument("--low-outlier", type=float, metavar="M",
                   help="cells this far below their neighbourhood median are outliers (default 5)")
    p.add_argument("--truth", metavar="GROUND_FILE", help="the true ground points, to report the errors")
    p.add_argument("--json", metavar="FILE", help="write the summary as JSON to FILE ('-' prints it)")
    p.add_argument("--encoding", help="output encoding (e.g. ascii, binary, binary_compressed for PCD)")
    p.add_argument("--force", action="store_true", help="overwrite existing output files")
    p.set_defaults(func=lambda args: run_batch(args, run, single_file_options=("json",)))


def run(args) -> int | None:
    import numpy as np

    import mks.io
    from mks.cli.segment import open_cloud, report
    from mks.geometry.ground import GroundFilter, classify_ground, filter_errors, membership_mask

    out, frame = open_cloud(args)
    kw = {k: v for k, v in (("cell", args.cell), ("slope", args.slope), ("max_window", args.window),
                            ("threshold", args.threshold), ("scalar", args.scalar),
                            ("low_outlier", args.low_outlier)) if v is not None}
    ground = classify_ground(frame, settings=GroundFilter(**kw))
    mks.io.write(frame.with_fields({"ground": ground.astype(np.uint8)}), out, encoding=args.encoding,
                 force=args.force)
    summary = {"input": args.input, "output": str(out), "points": frame.n, "ground": int(ground.sum()),
               "non_ground": int(frame.n - ground.sum())}
    if args.truth is not None:
        truth = membership_mask(frame, mks.io.read(args.truth))
        summary["errors"] = filter_errors(ground, truth)
    report(summary, args.json)
    return None
