"""``mks normals IN OUT``: add PCA normals and surface-variation curvature (and optionally the flat class)."""
from __future__ import annotations

import argparse

from mks.cli._batch import add_io_arguments, run_batch
from mks.cli._common import check_output_path, parse_floats, print_json
from mks.errors import InputError


def register(sub) -> None:
    p = sub.add_parser(
        "normals", help="estimate normals and curvature of a point cloud",
        description="Read a point cloud, add the fields normal_x normal_y normal_z curvature (PCA of each point's "
                    "neighbourhood, oriented toward the sensor viewpoint) and write it in the same row order. "
                    "Unorganized clouds use the --k nearest neighbours (default 16) or all neighbours within "
                    "--radius; organized clouds without --k or --radius use image windows (integral images) "
                    "that grow with depth and stop at depth discontinuities. See docs/geometry.md.",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    add_io_arguments(p)
    hood = p.add_mutually_exclusive_group()
    hood.add_argument("--k", type=int, metavar="K", help="k nearest neighbours (unorganized default 16)")
    hood.add_argument("--radius", type=float, metavar="R", help="neighbourhood radius in metres")
    p.add_argument("--max-nn", type=int, metavar="N", help="with --radius: at most the N nearest neighbours")
    p.add_argument("--window", type=int, metavar="PX",
                   help="organized: window half-size in pixels at 1 m depth (default 4)")
    p.add_argument("--viewpoint", metavar="X,Y,Z",
                   help="orient normals toward this point (default: the cloud's sensor origin)")
    p.add_argument("--flat", type=float, metavar="TOL",
                   help="also add the uint8 field 'flat': 1 where the neighbourhood's RMS distance to its "
                        "plane is at most TOL metres (the CSH flat class)")
    p.add_argument("--encoding", help="output encoding (e.g. ascii, binary, binary_compressed for PCD)")
    p.add_argument("--json", action="store_true", help="print a JSON summary")
    p.add_argument("--force", action="store_true", help="overwrite OUT if it exists")
    p.set_defaults(func=lambda args: run_batch(args, run))


def run(args) -> int | None:
    import numpy as np

    import mks.io
    from mks.geometry.normals import estimate_normals, flat_mask

    out = check_output_path(args.output, force=args.force)
    frame = mks.io.read(args.input)
    if args.max_nn is not None and args.radius is None:
        raise InputError("--max-nn needs --radius")
    organized = frame.is_organized and args.k is None and args.radius is None
    if args.window is not None and not organized:
        raise InputError("--window applies only to organized clouds without --k or --radius")
    kw = {"window": args.window} if args.window is not None else {}
    vp = None if args.viewpoint is None else parse_floats(args.viewpoint, "--viewpoint", 3)
    k = args.k if (args.k is not None or organized or args.radius is not None) else 16
    result = estimate_normals(frame, k=k, radius=args.radius, max_nn=args.max_nn, viewpoint=vp, **kw)
    if args.flat is not None:
        flat = flat_mask(frame, k=k, radius=args.radius, max_nn=args.max_nn, tolerance=args.flat, **kw)
        result = result.with_fields({"flat": flat.astype(np.uint8)})
    mks.io.write(result, out, encoding=args.encoding, force=args.force)
    nrm = result.normals
    summary = {"input": args.input, "output": str(out), "points": frame.n,
               "with_normal": int(np.isfinite(nrm).all(axis=1).sum()),
               "method": "organized" if organized else ("radius" if args.radius is not None else "knn")}
    if args.flat is not None:
        summary["flat"] = int(result["flat"].sum())
    if args.json:
        print_json(summary)
    else:
        extra = f", {summary['flat']} flat" if "flat" in summary else ""
        print(f"{out}: {frame.n} points, {summary['with_normal']} with a normal ({summary['method']}){extra}")
    return None
