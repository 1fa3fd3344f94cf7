"""``python -m bench NAME [--quick] [--no-record]``: run a benchmark and its peers, print and record medians."""
from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from pathlib import Path

from bench.harness import command_line, format_table, record


def available() -> list[str]:
    return sorted(m.name[len("bench_"):] for m in pkgutil.iter_modules([str(Path(__file__).parent)])
                  if m.name.startswith("bench_"))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench", description=__doc__)
    parser.add_argument("name", nargs="?", help="benchmark to run; omit to list them")
    parser.add_argument("--quick", action="store_true", help="small inputs, for a smoke test")
    parser.add_argument("--no-record", action="store_true", help="do not append to bench/RESULTS.md")
    args = parser.parse_args(argv)
    names = available()
    if not args.name:
        print("\n".join(names))
        return 0
    if args.name not in names:
        print(f"bench: unknown benchmark {args.name!r}; available: {', '.join(names)}", file=sys.stderr)
        return 2
    module = importlib.import_module(f"bench.bench_{args.name}")
    result = module.run(quick=args.quick)
    rows, notes = (result if isinstance(result, tuple) else (result, []))
    if args.no_record or args.quick:
        print(format_table(rows))
    else:
        print(record(args.name, rows, command=command_line(), notes=notes))
    for n in notes:
        print(f"note: {n}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
