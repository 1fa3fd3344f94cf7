"""``mks convert IN OUT``: convert a point cloud or feature table between PCD, PLY, NPZ, CSV/TSV, LAS/LAZ and XYZ/PTS
(and from E57). Several inputs: ``mks convert A B ... --out-dir DIR --to .ply``."""
from __future__ import annotations

import argparse
import warnings

from mks.cli._batch import add_io_arguments, run_batch


def register(sub) -> None:
    p = sub.add_parser(
        "convert", help="convert between PCD, PLY, NPZ, CSV/TSV, LAS/LAZ, XYZ/PTS (and from E57)",
        description="Read IN and write OUT, choosing both formats by extension (.pcd, .ply, .npz, .csv, .tsv, "
                    ".las, .laz, .xyz, .pts; .e57 is read only). "
                    "Every point is kept, NaN points included, in the same order, and an organized cloud stays "
                    "organized. The conversion is lossless where both formats can hold the data (float32 values "
                    "round-trip bit-exactly); what OUT's format cannot hold (faces in PCD or CSV, don't-care "
                    "marks or row names in PCD or PLY) and what IN held that a frame cannot (such as a PLY "
                    "range grid) is named in a warning. OUT is never overwritten without --force.",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    add_io_arguments(p, to_option=True)
    p.add_argument("--encoding", metavar="ENC",
                   help="PCD: binary_compressed (default), binary or ascii; PLY: binary (default, little-endian), "
                        "ascii or binary_big_endian; NPZ: compressed (default) or uncompressed; CSV/TSV: ascii")
    p.add_argument("--force", action="store_true", help="overwrite OUT if it exists")
    p.set_defaults(func=lambda args: run_batch(args, run))


def run(args) -> int | None:
    import mks.io
    from mks.progress import Stages

    fmt = mks.io.format_of(args.output)
    allowed = mks.io.ENCODINGS[fmt]
    if args.encoding is not None and args.encoding not in allowed:
        from mks.errors import InputError

        raise InputError(f"--encoding {args.encoding}: {fmt.upper()} takes one of {', '.join(allowed)}")
    mks.io.check_output_path(args.output, force=args.force)
    stages = Stages(["read", "write"], desc="convert")
    try:
        with stages.step("read"):
            frame = mks.io.read(args.input)
        if frame.meta.get("dropped"):
            warnings.warn(f"{args.input}: not converted (a frame cannot hold them): "
                          f"{', '.join(frame.meta['dropped'])}", stacklevel=1)
        with stages.step("write"):
            mks.io.write(frame, args.output, encoding=args.encoding, force=args.force)
    finally:
        stages.close()
    shape = f", organized {frame.shape[0]} x {frame.shape[1]}" if frame.shape else ""
    print(f"{args.output}: {fmt.upper()} ({args.encoding or allowed[0]}), {frame.n} points{shape}")
    return None
