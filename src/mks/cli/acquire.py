"""``mks acquire``: pull one frame of a sensor through the kernel and write it to a file."""
from __future__ import annotations

from mks.cli._common import check_output_path


def register(sub) -> None:
    p = sub.add_parser(
        "acquire", help="acquire one frame of a sensor of a kernel spec and write it",
        description="Load a kernel spec, pull one frame of SENSOR through the sensor graph (running only what it "
                    "needs, falling back to alternates) and write it with mks.io (format by extension: .pcd, "
                    ".ply, .npz, .csv, .tsv).")
    p.add_argument("spec", nargs="?", help="the spec file (TOML)")
    p.add_argument("sensor", help="the sensor to acquire")
    p.add_argument("--example", metavar="NAME", help="use a bundled example spec instead of a file")
    p.add_argument("--out", required=True, metavar="FILE", help="output file")
    p.add_argument("--time", type=float, default=0.0, metavar="SECONDS", help="kernel time of the frame")
    p.add_argument("--disable", action="append", default=[], metavar="SENSOR",
                   help="mark a sensor non-operational first (repeatable)")
    p.add_argument("--force", action="store_true", help="overwrite an existing output file")
    from mks.cli._common import add_allow_path

    add_allow_path(p)
    p.set_defaults(func=run)


def run(args) -> int | None:
    import sys

    import mks.io
    from mks.cli.sensors import load_kernel

    out = check_output_path(args.out, force=args.force)
    with load_kernel(args) as kernel:  # closing releases the drivers (files, bags, sessions)
        for name in args.disable:
            kernel.sensor(name)
            kernel.set_operational(name, False, reason="--disable")
        frame = kernel.acquire(args.sensor, stamp=args.time)
        events = list(kernel.events)
    mks.io.write(frame, out, force=args.force)
    for e in events:
        print(f"mks: {e}", file=sys.stderr)
    print(f"{args.sensor}: {frame.n} rows, fields {frame.names}, frame {frame.frame_id!r} -> {out}")
    return None
