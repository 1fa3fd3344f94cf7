"""``mks segment IN OUT``: label every point with a segment (tabletop, planes, Euclidean or organized)."""
from __future__ import annotations

import argparse
import math

from mks.cli._batch import add_io_arguments, run_batch
from mks.cli._help import settings_formatter
from mks.cli._common import check_output_paths, print_json, write_json
from mks.errors import ConfigError, InputError

METHODS = ("tabletop", "planes", "euclidean", "organized", "horizontal")
COMPARATORS = ("euclidean", "plane", "rgb", "label", "edge")

EPILOG = """\
Methods:
  tabletop   support planes (>= --support-fraction of the points) and the object clusters above them
             (default; organized or unorganized)
  planes     every plane with >= --min-inliers points (organized: region growing; unorganized: RANSAC)
  euclidean  Euclidean clusters through a k-d tree (--dbscan N for DBSCAN semantics)
  organized  connected components of an organized cloud under --comparator (repeatable, combined with AND)
  horizontal near-horizontal surfaces (normal within --max-tilt of +z): height, normal, area, extent of each,
             and the stairway among them (tread heights, rise, depth) in the JSON's "stairs"

The output has every input point, in input order, with an added int32 field 'segment' (-1 = unassigned or
invalid). The summary lists each segment: id, kind (plane or cluster), size, plane coefficients a,b,c,d or
centroid, and the bounding box (extent).

Examples:
  mks segment scene.pcd labelled.pcd
  mks segment scene.pcd planes.pcd --method planes --min-inliers 5000 --json planes.json
  mks segment cloud.ply clusters.ply --method euclidean --tolerance 0.02 --min-size 100
  mks segment scene.pcd cc.pcd --method organized --comparator euclidean --comparator rgb
  mks segment rubble.pcd treads.pcd --method horizontal --json treads.json
"""


def register(sub) -> None:
    p = sub.add_parser(
        "segment", help="segment a point cloud into planes and clusters",
        description="Read a point cloud and write it with an added int32 field 'segment'. See "
                    "docs/segmentation.md.",
        epilog=EPILOG, formatter_class=_Help)
    add_io_arguments(p)
    p.add_argument("--method", choices=METHODS, default="tabletop", help="segmentation method (default tabletop)")
    g = p.add_argument_group("planes (planes, tabletop)")
    g.add_argument("--min-inliers", type=int, metavar="N", help="smallest plane in points (default <<min_inliers>>)")
    g.add_argument("--angle", type=float, metavar="DEG",
                   help="largest normal angle between neighbours of a plane, degrees (default <<angle>>)")
    g.add_argument("--distance", type=float, metavar="M",
                   help="plane distance threshold at 1 m range (organized, default <<distance>>) or RANSAC "
                        "inlier distance (unorganized, default <<ransac_threshold>>), metres")
    g = p.add_argument_group("tabletop")
    g.add_argument("--support-fraction", type=float, metavar="F",
                   help="a support plane holds at least this fraction of the valid points (default "
                        "<<support_fraction>>)")
    g.add_argument("--min-height", type=float, metavar="M", help="lowest object point above a support plane "
                   "(default <<min_height>>)")
    g.add_argument("--max-height", type=float, metavar="M", help="highest object point (default <<max_height>>)")
    g = p.add_argument_group("clusters (tabletop, euclidean, organized)")
    g.add_argument("--tolerance", type=float, metavar="M",
                   help="largest gap inside a cluster, metres (tabletop/organized: at 1 m range, scaled by the "
                        "range; defaults <<cluster_tolerance>> and euclidean <<tolerance>>)")
    g.add_argument("--min-size", type=int, metavar="N", help="smallest cluster (default <<min_cluster_size>> tabletop, "
                   "<<min_size>> else)")
    g.add_argument("--max-size", type=int, metavar="N", help="largest cluster (default unlimited)")
    g.add_argument("--dbscan", type=int, metavar="MIN_SAMPLES",
                   help="euclidean: DBSCAN with this many points within --tolerance for a core point")
    g = p.add_argument_group("horizontal (also --distance: layer height tolerance, default 0.02; --tolerance: "
                             "gap inside a surface, default 0.05; --min-size: smallest surface, default 200)")
    g.add_argument("--max-tilt", type=float, metavar="DEG",
                   help="largest angle between a surface normal and +z, degrees (default 10)")
    g = p.add_argument_group("organized")
    g.add_argument("--comparator", action="append", choices=COMPARATORS, metavar="NAME",
                   help=f"one of {', '.join(COMPARATORS)} (repeatable; default euclidean)")
    g.add_argument("--color", type=float, metavar="D", help="rgb: largest colour distance (0..255, default "
                   "<<color_threshold>>)")
    g.add_argument("--label-field", default="label", metavar="FIELD", help="label: the field (default label)")
    p.add_argument("--json", metavar="FILE", help="write the summary as JSON to FILE ('-' prints it) instead of "
                                                 "printing it")
    p.add_argument("--encoding", help="output encoding (e.g. ascii, binary, binary_compressed for PCD)")
    p.add_argument("--force", action="store_true", help="overwrite existing output files")
    p.set_defaults(func=lambda args: run_batch(args, run, single_file_options=("json",)))


def _defaults() -> dict:
    """The defaults the help names, read from the settings classes when --help is shown."""
    import numpy as np

    from mks.cli._help import settings_defaults
    from mks.geometry.clustering import EuclideanClustering
    from mks.geometry.organized import RGBComparator
    from mks.geometry.planes import PlaneSettings
    from mks.geometry.tabletop import TabletopSettings

    planes = PlaneSettings()
    out = settings_defaults(planes, TabletopSettings(), RGBComparator(), EuclideanClustering())
    out.update(angle=round(float(np.rad2deg(planes.angular_threshold)), 6), distance=planes.distance_threshold)
    return out


class _Help(argparse.RawDescriptionHelpFormatter, settings_formatter(_defaults)):
    """Keeps the epilog's layout and fills in the settings classes' defaults."""


def _check(name: str, value, *, positive: bool = True):
    if value is None:
        return
    if not math.isfinite(value) or (value <= 0 if positive else value < 0):
        raise ConfigError(f"{name} must be a {'positive' if positive else 'non-negative'} number, got {value}")


def _plane_settings(args):
    import numpy as np

    from mks.geometry.planes import PlaneSettings

    kw = {}
    if args.min_inliers is not None:
        kw["min_inliers"] = args.min_inliers
    if args.angle is not None:
        kw["angular_threshold"] = float(np.deg2rad(args.angle))
    if args.distance is not None:
        kw["distance_threshold"] = args.distance
        kw["ransac_threshold"] = args.distance
    return PlaneSettings(**kw)


def _segmentation(frame, args):
    """Run the chosen method; returns a :class:`~mks.geometry.segments.Segmentation`."""
    import numpy as np

    from mks.geometry.segments import Segmentation, describe

    for name in ("angle", "distance", "support_fraction", "max_height", "tolerance", "color"):
        _check("--" + name.replace("_", "-"), getattr(args, name))
    _check("--min-height", args.min_height, positive=False)
    for name in ("min_inliers", "min_size", "max_size", "dbscan"):
        v = getattr(args, name)
        if v is not None and v < 1:
            raise ConfigError(f"--{name.replace('_', '-')} must be >= 1, got {v}")
    if args.method != "organized" and (args.comparator or args.color is not None):
        raise ConfigError("--comparator and --color apply only to --method organized")
    if args.method != "euclidean" and args.dbscan is not None:
        raise ConfigError("--dbscan applies only to --method euclidean")
    if args.method != "horizontal" and args.max_tilt is not None:
        raise ConfigError("--max-tilt applies only to --method horizontal")
    pts = np.asarray(frame.xyz, dtype=np.float64)
    if args.method == "horizontal":
        return _horizontal(frame, args)
    if args.method == "tabletop":
        from mks.geometry.tabletop import TabletopSettings, segment_tabletop

        kw = {"planes": _plane_settings(args)}
        for opt, key in (("support_fraction", "support_fraction"), ("min_height", "min_height"),
                         ("max_height", "max_height"), ("tolerance", "cluster_tolerance"),
                         ("min_size", "min_cluster_size"), ("max_size", "max_cluster_size")):
            if getattr(args, opt) is not None:
                kw[key] = getattr(args, opt)
        return segment_tabletop(frame, TabletopSettings(**kw))
    if args.method == "planes":
        from mks.geometry.planes import segment_planes

        labels, planes = segment_planes(frame, _plane_settings(args))
        return Segmentation(labels, describe(pts, labels, ["plane"] * len(planes), [p.model for p in planes]),
                            method="planes")
    if args.method == "euclidean":
        from mks.geometry.clustering import EuclideanClustering

        finite = frame.finite_mask()
        if not finite.any():
            raise InputError(f"euclidean clustering: all {frame.n} points of the cloud are NaN")
        given = {"tolerance": args.tolerance, "min_size": args.min_size, "max_size": args.max_size,
                 "min_samples": args.dbscan}  # unset options keep the defaults of EuclideanClustering
        clus = EuclideanClustering(dbscan=args.dbscan is not None,
                                   **{k: v for k, v in given.items() if v is not None})
        labels = np.full(frame.n, -1, dtype=np.int32)
        labels[finite] = clus.fit_predict(pts[finite])
        return Segmentation(labels, describe(pts, labels, ["cluster"] * (int(labels.max()) + 1)),
                            method="dbscan" if args.dbscan is not None else "euclidean")
    return _organized(frame, args, pts)


def _horizontal(frame, args):
    from mks.geometry.horizontal import HorizontalSettings, segment_horizontal

    kw = {}
    for opt, key in (("max_tilt", "max_tilt_deg"), ("distance", "layer_distance"),
                     ("tolerance", "cluster_tolerance"), ("min_size", "min_points")):
        if getattr(args, opt) is not None:
            kw[key] = getattr(args, opt)
    if not frame.finite_mask().any():
        raise InputError(f"horizontal surfaces: all {frame.n} points of the cloud are NaN")
    return segment_horizontal(frame, HorizontalSettings(**kw))


def _organized(frame, args, pts):
    import numpy as np

    from mks.geometry import organized as org
    from mks.geometry.segments import Segmentation, describe

    org.require_organized(frame, "--method organized")
    if not frame.finite_mask().any():
        raise InputError(f"organized segmentation: all {frame.n} points of the cloud are NaN")
    names = args.comparator or ["euclidean"]
    normals = None
    if any(n in ("plane", "edge") for n in names):
        from mks.geometry.planes import with_normals

        frame, normals = with_normals(frame)
    comps = []
    for name in names:
        if name == "euclidean":
            comps.append(org.EuclideanComparator(**({} if args.tolerance is None
                                                   else {"distance_threshold": args.tolerance})))
        elif name == "plane":
            kw = {}
            if args.angle is not None:
                kw["angular_threshold"] = float(np.deg2rad(args.angle))
            if args.distance is not None:
                kw["distance_threshold"] = args.distance
            comps.append(org.PlaneComparator(**kw))
        elif name == "rgb":
            comps.append(org.RGBComparator(**({} if args.color is None else {"color_threshold": args.color})))
        elif name == "label":
            comps.append(org.LabelComparator(labels=args.label_field))
        else:
            comps.append(org.EdgeAwareComparator())
    labels = org.segment_organized(frame, comps, min_size=args.min_size or 1, max_size=args.max_size,
                                   normals=normals)
    return Segmentation(labels, describe(pts, labels, ["cluster"] * (int(labels.max()) + 1)),
                        method="organized:" + "+".join(names))


def open_cloud(args):
    """Check the output paths (``args.output``, ``args.json``) before any work, then read ``args.input``.

    Returns ``(output path, frame)``; shared by ``mks segment`` and ``mks ground``.
    """
    import mks.io

    out = check_output_paths(args.output, None if args.json in (None, "-") else args.json, force=args.force)[0]
    frame = mks.io.read(args.input)
    if frame.n == 0:
        raise InputError(f"{args.input}: the cloud has no points")
    return out, frame


def report(summary: dict, json_path: str | None) -> None:
    """Print the summary as JSON, or write it to ``json_path`` ('-' prints)."""
    if json_path is None:
        print_json(summary)
    else:
        write_json(summary, json_path, force=True)


def run(args) -> int | None:
    import numpy as np

    import mks.io

    out, frame = open_cloud(args)
    seg = _segmentation(frame, args)
    result = frame.with_fields({"segment": np.asarray(seg.labels, dtype=np.int32)})
    mks.io.write(result, out, encoding=args.encoding, force=args.force)
    report({"input": args.input, "output": str(out), **seg.summary()}, args.json)
    return None
