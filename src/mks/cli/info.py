"""``mks info FILE...``: format, encoding, point counts, organized shape, fields and bounding box of files."""
from __future__ import annotations

import argparse

from mks.cli._common import print_json


def register(sub) -> None:
    p = sub.add_parser(
        "info", help="describe point-cloud and feature-table files",
        description="Read each FILE (.pcd, .ply, .npz, .csv, .tsv, .las, .laz, .xyz, .pts, .e57) and show its format, encoding, number of "
                    "points, number of finite points (NaN or inf coordinates are no return), organized shape, "
                    "fields (dtype, count, unit) and the bounding box of the finite points. With --json, print "
                    "one object per file (a list for several files) with at least the keys points, finite, "
                    "organized ([height, width] or null), fields and encoding.",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("files", nargs="*", metavar="FILE", help="files to describe")
    p.add_argument("--input-dir", metavar="DIR", help="also describe every point-cloud file in DIR")
    p.add_argument("--json", action="store_true", help="print JSON instead of text")
    p.set_defaults(func=run)


def describe(frame, path: str) -> dict:
    """The summary of one read frame, as printed by ``mks info --json``."""
    finite = frame.finite_mask()
    bbox = None
    if frame.has_xyz and finite.any():
        pts = frame.xyz[finite]
        bbox = {"min": pts.min(axis=0).astype(float).tolist(), "max": pts.max(axis=0).astype(float).tolist()}
    fields = [{"name": n, "dtype": fs.dtype, "count": fs.count, "unit": fs.unit}
              for n, fs in frame.schema.items()]
    out = {
        "file": str(path),
        "format": frame.meta.get("format"),
        "encoding": frame.meta.get("encoding"),
        "points": frame.n,
        "finite": int(finite.sum()),
        "organized": None if frame.shape is None else list(frame.shape),
        "fields": fields,
        "bbox": bbox,
        "frame_id": frame.frame_id,
        "stamp": frame.stamp,
        "sensor_origin": frame.sensor_origin.tolist(),
    }
    if frame.dont_care:
        out["dont_care"] = {n: int(m.sum()) for n, m in frame.dont_care.items()}
    if "faces" in frame.meta:
        out["faces"] = int(len(frame.meta["faces"]))
    if frame.meta.get("dropped"):
        out["not_read"] = list(frame.meta["dropped"])
    return out


def _text(d: dict) -> str:
    enc = f" ({d['encoding']})" if d["encoding"] else ""
    org = f", organized {d['organized'][0]} x {d['organized'][1]} (height x width)" if d["organized"] else ""
    lines = [f"{d['file']}: {str(d['format']).upper()}{enc}, {d['points']} points, {d['finite']} finite{org}"]
    if d.get("faces") is not None:
        lines.append(f"  faces: {d['faces']}")
    if d["frame_id"] or d["stamp"]:
        lines.append(f"  frame_id: {d['frame_id']!r}, stamp: {d['stamp']:.6f} s")
    if any(d["sensor_origin"]):
        lines.append("  sensor origin: " + " ".join(f"{v:.6g}" for v in d["sensor_origin"]))
    lines.append("  fields:")
    width = max([len(f["name"]) for f in d["fields"]] + [4])
    for f in d["fields"]:
        unit = f"  [{f['unit']}]" if f["unit"] else ""
        dc = f"  ({d['dont_care'][f['name']]} don't care)" if f["name"] in d.get("dont_care", {}) else ""
        lines.append(f"    {f['name']:<{width}}  {f['dtype']:<8} x{f['count']}{unit}{dc}")
    if d["bbox"] is not None:
        lo = " ".join(f"{v:.6g}" for v in d["bbox"]["min"])
        hi = " ".join(f"{v:.6g}" for v in d["bbox"]["max"])
        lines.append(f"  bounding box (finite points): min [{lo}]  max [{hi}]")
    if d.get("not_read"):
        lines.append("  not read (a frame cannot hold them): " + ", ".join(d["not_read"]))
    return "\n".join(lines)


def run(args) -> int | None:
    import sys

    import mks.io
    from mks.cli._batch import input_files
    from mks.errors import MksError
    from mks.progress import progress

    files = list(args.files) + ([str(p) for p in input_files(args.input_dir)] if args.input_dir else [])
    if not files:
        from mks.errors import ConfigError

        raise ConfigError("give FILE... or --input-dir DIR")
    results, failed = [], 0
    for path in progress(files, desc="info", total=len(files)):
        # Each good file is reported even when another one fails; the status says whether all were read.
        try:
            d = describe(mks.io.read(path), path)
        except (MksError, OSError) as exc:
            from mks.cli import _describe

            failed += 1
            print(f"mks: error: {_describe(exc)}", file=sys.stderr, flush=True)
            continue
        results.append(d)
        if not args.json:
            print(_text(d), flush=True)
    if args.json and results:
        print_json(results[0] if len(files) == 1 else results)
    return 2 if failed else None
