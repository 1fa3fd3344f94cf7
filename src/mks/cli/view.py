"""``mks view FILE... [--color-by FIELD] [--rrd OUT.rrd | --png OUT.png]``: look at clouds and detections."""
from __future__ import annotations

import argparse

EPILOG = """\
Give --rrd (open the file with 'rerun OUT.rrd') or --png. Detection boxes come from 'mks detect --json'
reports; --model sizes them. The PNG turns the scene so that its up axis is vertical: the sensor's -y for a camera
frame (an organized cloud such as a Kinect PCD), z otherwise, or --up.

Examples:
  mks view scene.pcd --png scene.png
  mks view labelled.pcd --color-by segment --rrd labelled.rrd
  mks view scene.pcd --detections found.json --model milk.pcd --rrd found.rrd
  mks view kinect.pcd --png k.png --up -y
"""


def register(sub) -> None:
    p = sub.add_parser("view", help="draw clouds and detections: a rerun recording or a PNG picture",
                       description="Draw point-cloud files (segments coloured, detections as labelled boxes "
                                   "with their axes, the sensor pose) into a rerun recording (needs "
                                   "pip install 'mks[viz]') or a headless PNG picture.",
                       epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("files", nargs="+", metavar="FILE", help="point clouds in any format mks reads")
    p.add_argument("--color-by", metavar="FIELD",
                   help="colour by this field (default: rgb, else segment, else height)")
    out = p.add_mutually_exclusive_group()
    out.add_argument("--rrd", metavar="OUT.rrd", help="write a rerun recording")
    out.add_argument("--png", metavar="OUT.png", help="write a PNG picture")
    p.add_argument("--detections", action="append", default=[], metavar="JSON",
                   help="a 'mks detect --json' report whose instances are drawn as boxes (repeatable)")
    p.add_argument("--model", metavar="CLOUD", help="the detected model's cloud, to size the boxes")
    p.add_argument("--up", metavar="AXIS",
                   help="PNG: the up axis (x, y, z, -x, -y, -z); default from the sensor pose (camera frames: "
                        "the sensor's -y; others: z)")
    p.add_argument("--force", action="store_true", help="overwrite the output file")
    p.set_defaults(func=run)


def run(args) -> int | None:
    import json
    from pathlib import Path

    import mks.io
    from mks.errors import ConfigError, FormatError, InputError
    from mks.viz.scene import boxes_from_detections

    if args.rrd is None and args.png is None:
        raise ConfigError("give --rrd OUT.rrd (open it with 'rerun OUT.rrd') or --png OUT.png")
    if args.up is not None and args.png is None:
        raise ConfigError("--up applies to --png (a rerun recording keeps the frames' own axes)")
    frames = [(Path(f).stem, mks.io.read(f)) for f in args.files]
    model = None if args.model is None else mks.io.read(args.model).xyz
    boxes = []
    for report in args.detections:
        try:
            data = json.loads(Path(report).read_text())
        except json.JSONDecodeError as exc:
            raise FormatError(report, f"not JSON: {exc.msg}", line=exc.lineno) from None
        boxes += boxes_from_detections(data, model, name=Path(args.model).stem if args.model else "model")
    n = sum(f.n for _, f in frames)
    try:
        return _draw(args, frames, boxes, n)
    except InputError as exc:  # the library names its keywords; here they are options
        text = str(exc)
        for keyword, flag in (("color_by=", "--color-by "), ("up=", "--up ")):
            if text.startswith(keyword):
                text = flag + text[len(keyword):]
        raise InputError(text) from None


def _draw(args, frames, boxes, n) -> None:
    if args.rrd is not None:
        from mks.viz.rrd import record_frames

        out = record_frames(args.rrd, frames, color_by=args.color_by, boxes=boxes, force=args.force)
        print(f"{out}: rerun recording of {len(frames)} cloud(s), {n} points, {len(boxes)} detection(s); "
              f"open it with: rerun {out}")
    else:
        from mks.viz.png import render_png

        out = render_png(args.png, frames, color_by=args.color_by, up=args.up, boxes=boxes, force=args.force)
        print(f"{out}: picture of {len(frames)} cloud(s), {n} points, {len(boxes)} detection(s)")
    return None
