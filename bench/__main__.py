"""``python -m bench NAME [--quick] [--no-record] [--profile]``: run a benchmark and its peers, print and record
medians; ``--profile`` instead profiles one case (the module's ``profile_case()``, else a quick run) with
cProfile and writes the summary to ``bench/profiles/NAME.txt``. ``python -m bench all`` runs every benchmark in
turn, one after the other in fresh processes, so that every section of ``bench/RESULTS.md`` comes from one run."""
from __future__ import annotations

import argparse
import cProfile
import importlib
import io
import pkgutil
import pstats
import sys
from pathlib import Path

from bench.harness import command_line, format_table, record


def available() -> list[str]:
    return sorted(m.name[len("bench_"):] for m in pkgutil.iter_modules([str(Path(__file__).parent)])
                  if m.name.startswith("bench_"))


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m bench", description=__doc__)
    parser.add_argument("name", nargs="?", help="benchmark to run, or all; omit to list them")
    parser.add_argument("--quick", action="store_true", help="small inputs, for a smoke test")
    parser.add_argument("--no-record", action="store_true", help="do not append to bench/RESULTS.md")
    parser.add_argument("--profile", action="store_true",
                        help="profile one case with cProfile; summary in bench/profiles/NAME.txt (nothing recorded)")
    args = parser.parse_args(argv)
    names = available()
    if not args.name:
        print("\n".join(names))
        return 0
    if args.name == "all":
        return run_all(names, args)
    if args.name not in names:
        print(f"bench: unknown benchmark {args.name!r}; available: {', '.join(names)}", file=sys.stderr)
        return 2
    module = importlib.import_module(f"bench.bench_{args.name}")
    if args.profile:
        print(profile(args.name, module, quick=args.quick))
        return 0
    result = module.run(quick=args.quick)
    rows, notes = (result if isinstance(result, tuple) else (result, []))
    if args.no_record or args.quick:
        print(format_table(rows))
    else:
        print(record(args.name, rows, command=command_line(), notes=notes))
    for n in notes:
        print(f"note: {n}")
    return 0


def run_all(names: list[str], args) -> int:
    """Each benchmark in its own process (no benchmark inherits another's threads, caches or memory), in order;
    returns 1 if any failed, after running the rest."""
    import datetime
    import os
    import subprocess
    import time

    env = {**os.environ, "MKS_BENCH_ALL": datetime.datetime.now().strftime("%Y-%m-%d %H:%M")}
    flags = [f for f, on in (("--quick", args.quick), ("--no-record", args.no_record), ("--profile", args.profile))
             if on]
    failed, took = [], []
    for name in names:
        t0 = time.perf_counter()
        code = subprocess.call([sys.executable, "-m", "bench", name, *flags], cwd=Path(__file__).parent.parent,
                               env=env)
        took.append(f"{name} {time.perf_counter() - t0:.0f} s")
        if code:
            failed.append(name)
    print("bench all: " + ", ".join(took))
    if failed:
        print(f"bench all: failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


def profile(name: str, module, *, quick: bool = False, top: int = 30) -> str:
    """Profile one case of a benchmark and write the summary (by own time, then cumulative) to a file.

    A module may define ``profile_case(quick) -> (label, fn)``: ``fn()`` is called once untimed (compilation,
    caches), then once under the profiler. Otherwise the whole quick run is profiled.
    """
    if hasattr(module, "profile_case"):
        label, fn = module.profile_case(quick)
        fn()
    else:
        label, fn = "quick run", lambda: module.run(quick=True)
    prof = cProfile.Profile()
    prof.enable()
    fn()
    prof.disable()
    out = io.StringIO()
    out.write(f"# profile of bench {name}: {label}\n\n")
    stats = pstats.Stats(prof, stream=out)
    stats.sort_stats("tottime").print_stats(top)
    stats.sort_stats("cumulative").print_stats(top)
    path = Path(__file__).parent / "profiles" / f"{name}.txt"
    path.parent.mkdir(exist_ok=True)
    path.write_text(out.getvalue())
    return f"{path}: {label}\n" + "\n".join(out.getvalue().splitlines()[:top + 12])


if __name__ == "__main__":
    sys.exit(main())
