"""``mks filter IN OUT``: pass-through, crop box, outlier removal and voxel-grid downsampling."""
from __future__ import annotations

import argparse

from mks.cli._batch import add_io_arguments, run_batch
from mks.cli._common import atomic_writer, check_output_paths, parse_floats, parse_key_values, write_json
from mks.errors import ConfigError

EPILOG = """\
Filters run in this fixed order, each on the output of the previous one:
  1. rows with a NaN location are dropped (always);
  2. --pass FIELD:MIN,MAX (repeatable; MIN or MAX may be empty for an open side);
  3. --crop XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX (with --crop-outside: keep the points outside);
  4. --outliers statistical[:k=K,std=S] (defaults k=20, std=2) or radius[:r=R,min=M] (defaults r=0.05, min=5);
  5. --voxel SIZE (with --voxel-mode centroid|nearest).
--index FILE writes, one per line, the input row of each output row.

Examples:
  mks filter scene.pcd down.pcd --voxel 0.01
  mks filter scene.pcd clean.pcd --pass z:0.3,1.5 --outliers statistical:k=30,std=1.5
  mks filter scene.pcd roi.ply --crop -0.5,-0.5,0,0.5,0.5,1.2 --index roi_rows.txt
  mks filter *.pcd --out-dir down/ --voxel 0.01
"""

_OUTLIER_KEYS = {"statistical": {"k", "std"}, "radius": {"r", "min"}}


def register(sub) -> None:
    p = sub.add_parser(
        "filter", help="downsample, crop and clean a point cloud",
        description="Read a point cloud, apply the given filters and write the points that remain (an "
                    "unorganized cloud, unless --keep-organized). See docs/geometry.md.",
        epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_io_arguments(p)
    p.add_argument("--pass", dest="passes", action="append", default=[], metavar="FIELD:MIN,MAX",
                   help="keep rows with MIN <= FIELD <= MAX (repeatable)")
    p.add_argument("--crop", metavar="XMIN,YMIN,ZMIN,XMAX,YMAX,ZMAX", help="keep points inside this box (m)")
    p.add_argument("--crop-outside", action="store_true", help="with --crop: keep the points outside instead")
    p.add_argument("--outliers", metavar="METHOD[:KEY=VALUE,...]",
                   help="statistical[:k=20,std=2] or radius[:r=0.05,min=5]")
    p.add_argument("--voxel", type=float, metavar="SIZE", help="voxel-grid downsampling, voxel edge in metres")
    p.add_argument("--voxel-mode", choices=("centroid", "nearest"), default="centroid",
                   help="centroid: average of each voxel (labels picked); nearest: the input point nearest the "
                        "centroid (default %(default)s)")
    p.add_argument("--keep-organized", action="store_true",
                   help="keep an organized layout: removed points become NaN (not with --voxel)")
    p.add_argument("--index", metavar="FILE", help="write the input row of each output row, one per line")
    p.add_argument("--json", metavar="FILE", help="write a JSON summary of each stage ('-' prints it)")
    p.add_argument("--encoding", help="output encoding (e.g. ascii, binary, binary_compressed for PCD)")
    p.add_argument("--force", action="store_true", help="overwrite existing output files")
    p.set_defaults(func=lambda args: run_batch(args, run, single_file_options=("index", "json")))


def _parse_pass(text: str):
    field, sep, limits = text.partition(":")
    lo_s, sep2, hi_s = limits.partition(",")
    if not field or not sep or not sep2:
        raise ConfigError(f"--pass: expected FIELD:MIN,MAX, got {text!r}")
    try:
        lo = float(lo_s) if lo_s.strip() else float("-inf")
        hi = float(hi_s) if hi_s.strip() else float("inf")
    except ValueError:
        raise ConfigError(f"--pass: limits of {field!r} are not numbers: {limits!r}") from None
    return field, lo, hi


def _parse_outliers(text: str):
    method, _, params = text.partition(":")
    if method not in _OUTLIER_KEYS:
        raise ConfigError(f"--outliers: method must be statistical or radius, got {method!r}")
    values = parse_key_values(params, "--outliers")
    unknown = sorted(set(values) - _OUTLIER_KEYS[method])
    if unknown:
        raise ConfigError(f"--outliers {method}: unknown key(s) {unknown}; known: {sorted(_OUTLIER_KEYS[method])}")
    return method, values


def run(args) -> int | None:
    import numpy as np

    import mks.io
    from mks.frame import Frame
    from mks.geometry import filters

    if not (args.passes or args.crop or args.outliers or args.voxel is not None):
        raise ConfigError("mks filter: give at least one of --pass, --crop, --outliers, --voxel")
    if args.keep_organized and args.voxel is not None:
        raise ConfigError("--keep-organized cannot be combined with --voxel (voxels have no image layout)")
    if args.crop_outside and not args.crop:
        raise ConfigError("--crop-outside needs --crop")
    passes = [_parse_pass(t) for t in args.passes]
    crop = None if args.crop is None else parse_floats(args.crop, "--crop", 6)
    outliers = None if args.outliers is None else _parse_outliers(args.outliers)
    # Every output is checked before anything is written (a bad --json must not leave OUTPUT behind).
    json_out = None if args.json in (None, "-") else args.json
    out, *rest = check_output_paths(args.output, args.index, json_out, force=args.force)
    index_out = None if args.index is None else rest[0]

    frame = mks.io.read(args.input)
    n_in = frame.n
    keep = frame.finite_mask()
    stages = [{"stage": "finite", "points": int(keep.sum())}]
    for field, lo, hi in passes:
        keep &= filters.pass_through_mask(frame, field, lo, hi)
        stages.append({"stage": f"pass {field} [{lo:g}, {hi:g}]", "points": int(keep.sum())})
    if crop is not None:
        keep &= filters.crop_box_mask(frame.xyz, crop[:3], crop[3:], negative=args.crop_outside)
        stages.append({"stage": "crop" + (" outside" if args.crop_outside else ""), "points": int(keep.sum())})
    if outliers is not None:
        method, values = outliers
        rows = np.flatnonzero(keep)
        pts = frame.xyz[rows]
        if method == "statistical":
            sub = filters.statistical_outlier_mask(pts, k=int(values.get("k", 20)), std_ratio=values.get("std", 2.0))
        else:
            sub = filters.radius_outlier_mask(pts, radius=values.get("r", 0.05),
                                              min_neighbors=int(values.get("min", 5)))
        keep[rows[~sub]] = False
        stages.append({"stage": f"outliers {method}", "points": int(keep.sum())})
    if args.keep_organized:
        result, index = frame.masked(keep), np.arange(frame.n)
    else:
        result, index = frame.select(np.flatnonzero(keep)), np.flatnonzero(keep)
    if args.voxel is not None:
        result, vidx = filters.voxel_down_sample(result, args.voxel, mode=args.voxel_mode)
        index = index[vidx]
        stages.append({"stage": f"voxel {args.voxel:g} {args.voxel_mode}", "points": result.n})
    if mks.io.format_of(out) != "npz":
        # Other formats cannot store the row map (--index writes it); do not warn that it is lost.
        result = Frame(result.fields, schema=result.schema, shape=result.shape, frame_id=result.frame_id,
                       stamp=result.stamp, T_frame_sensor=result.T_frame_sensor, dont_care=result.dont_care,
                       meta=result.meta)
    mks.io.write(result, out, encoding=args.encoding, force=args.force)
    if index_out is not None:
        with atomic_writer(index_out, force=args.force) as fh:
            np.savetxt(fh, index, fmt="%d")
    if args.json is not None:
        write_json({"input": args.input, "output": str(out), "input_points": n_in, "output_points": result.n,
                    "stages": stages}, args.json, force=True if args.json == "-" else args.force)
    if args.json != "-":
        print(f"{out}: {result.n} of {n_in} points kept ({', '.join(s['stage'] for s in stages[1:])})")
    return None
