"""Batch processing for the file commands: ``IN OUT``, several ``IN`` files or ``--input-dir`` with ``--out-dir``.

A command that turns one cloud into another adds :func:`add_io_arguments` to its parser and runs through
:func:`run_batch`, which calls the command's single-file function once per (input, output) pair with a progress
bar over the files (on a terminal). A failing file is reported on one line and the others still run; the exit
status is 2 when any failed.
"""
from __future__ import annotations

import copy
import sys
from pathlib import Path

from mks.errors import ConfigError, MksError

INPUT_HELP = ("IN OUT for one file; with --out-dir, any number of IN files (each written to DIR under its own "
              "name)")


def add_io_arguments(parser, *, to_option: bool = False) -> None:
    """Add the positional ``IN [IN...] [OUT]`` and the ``--input-dir``/``--out-dir`` options."""
    parser.add_argument("paths", nargs="*", metavar="IN OUT", help=INPUT_HELP)
    g = parser.add_argument_group("several files")
    g.add_argument("--input-dir", metavar="DIR",
                   help="also process every point-cloud file in DIR (by extension, not recursive)")
    g.add_argument("--out-dir", metavar="DIR", help="write each output into DIR (made if missing) under its "
                                                   "input's file name")
    if to_option:
        g.add_argument("--to", metavar="EXT", help="with --out-dir: the output format, by extension (e.g. .ply)")


def input_files(folder: str) -> list[Path]:
    """The point-cloud files of a folder, sorted by name (any extension ``mks.io`` reads)."""
    import mks.io

    d = Path(folder)
    if not d.is_dir():
        raise ConfigError(f"--input-dir {folder}: not a folder")
    files = sorted(p for p in d.iterdir() if p.is_file() and p.suffix.lower() in mks.io.FORMATS)
    if not files:
        raise ConfigError(f"--input-dir {folder}: no point-cloud files ({', '.join(mks.io.FORMATS)}) in it")
    return files


def pairs(args) -> tuple[list[tuple[str, str]], bool]:
    """The (input, output) pairs of a command line, and whether it is a batch (``--out-dir``)."""
    if args.out_dir is None:
        if args.input_dir is not None:
            raise ConfigError("--input-dir needs --out-dir DIR for the outputs")
        if len(args.paths) != 2:
            raise ConfigError(f"give IN OUT (got {len(args.paths)} path(s)), or IN... --out-dir DIR, or "
                              "--input-dir DIR --out-dir DIR")
        if getattr(args, "to", None) is not None:
            raise ConfigError("--to applies with --out-dir; for one file the format is OUT's extension")
        return [(args.paths[0], args.paths[1])], False
    inputs = [Path(p) for p in args.paths] + (input_files(args.input_dir) if args.input_dir else [])
    if not inputs:
        raise ConfigError("--out-dir: give the input files, or --input-dir DIR")
    out_dir = Path(args.out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError(f"--out-dir {args.out_dir}: not a folder")
    to = getattr(args, "to", None)
    if to is not None and not to.startswith("."):
        to = "." + to
    out, seen = [], {}
    for inp in inputs:
        target = out_dir / (inp.name if to is None else inp.with_suffix(to).name)
        if target.resolve() == inp.resolve():
            raise ConfigError(f"{inp}: the output would replace the input; choose another --out-dir")
        key = str(target.resolve())
        if key in seen:
            raise ConfigError(f"{seen[key]} and {inp} would both be written to {target}")
        seen[key] = inp
        out.append((str(inp), str(target)))
    return out, True


def run_batch(args, run_one, *, single_file_options: tuple[str, ...] = ()) -> int | None:
    """Run ``run_one(args)`` for each (input, output) pair, with ``args.input``/``args.output`` set.

    ``single_file_options`` are attributes (such as ``index``) that name one output file: refused in a batch,
    since every input would write to the same file.
    """
    todo, batch = pairs(args)
    if not batch:
        args.input, args.output = todo[0]
        return run_one(args)
    for name in single_file_options:
        value = getattr(args, name, None)
        if value not in (None, "-", False):
            raise ConfigError(f"--{name.replace('_', '-')} {value}: names one file, so it cannot be used with "
                              "several inputs")
    Path(args.out_dir).mkdir(parents=True, exist_ok=True)
    from mks.progress import progress

    failed = 0
    for inp, out in progress(todo, desc=getattr(args, "command", "files"), total=len(todo)):
        one = copy.copy(args)
        one.input, one.output = inp, out
        try:
            run_one(one)
        except (MksError, OSError) as exc:
            from mks.cli import _describe

            failed += 1
            print(f"mks: error: {_describe(exc)}", file=sys.stderr)
    print(f"{args.out_dir}: {len(todo) - failed} of {len(todo)} file(s) written"
          + (f", {failed} failed" if failed else ""))
    return 2 if failed else None
