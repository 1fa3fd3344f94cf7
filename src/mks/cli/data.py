"""``mks data fetch [NAME...]`` and ``mks data list``: the real data files for tests, examples and benchmarks."""
from __future__ import annotations

import argparse

EPILOG = """\
Files come from the pinned public URL of each file, or from a local mirror when the environment variable
MKS_DATA_MIRROR names one (a folder or file:// URL laid out like the list, e.g. a copy of the shared data
folder). Each file is kept only when its sha256 matches the registry. Files land in MKS_DATA_DIR, or in the user
cache folder when that is unset; the test suite finds them there.

Examples:
  mks data list
  mks data fetch pcl/milk.pcd terrain
  MKS_DATA_MIRROR=../shared/data mks data fetch
"""


def register(sub) -> None:
    p = sub.add_parser("data", help="fetch the real data files used by the tests and examples",
                       description=__doc__, epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    actions = p.add_subparsers(dest="data_command", metavar="ACTION")
    p.set_defaults(func=lambda args: (p.print_help(), 2)[1])
    f = actions.add_parser("fetch", help="fetch files into the cache (all of them without NAME)",
                           description="Fetch registry files into the cache, checking each file's sha256.",
                           epilog=EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    f.add_argument("names", nargs="*", metavar="NAME",
                   help="a file (pcl/milk.pcd), a folder (terrain) or a unique file name (milk.pcd)")
    f.add_argument("--force", action="store_true", help="fetch again even when a checked copy is cached")
    f.set_defaults(func=run_fetch)
    ls = actions.add_parser("list", help="list the registry: path, size, whether cached, source URL")
    ls.add_argument("--json", action="store_true", help="print JSON")
    ls.set_defaults(func=run_list)


def run_fetch(args) -> int:
    from mks.data.fetch import cache_dir, fetch, resolve_names
    from mks.progress import progress

    names = resolve_names(args.names)
    counts = {"cached": 0, "fetched": 0}
    for name in progress(names, desc="fetch", total=len(names)):
        fetch([name], force=args.force, progress=lambda _path, status: counts.__setitem__(status, counts[status] + 1))
    print(f"{cache_dir()}: {len(names)} file(s), {counts['fetched']} fetched, {counts['cached']} already cached")
    return 0


def run_list(args) -> int:
    from mks.cli._common import print_json
    from mks.data.fetch import cache_dir, cached_path
    from mks.data.registry import REGISTRY

    rows = [{"name": name, "bytes": size, "cached": cached_path(name) is not None, "url": url, "sha256": sha}
            for name, (sha, size, url) in sorted(REGISTRY.items())]
    if args.json:
        print_json({"cache": str(cache_dir()), "files": rows})
        return 0
    width = max(len(r["name"]) for r in rows)
    for r in rows:
        where = r["url"] or "(mirror only: set MKS_DATA_MIRROR)"
        print(f"{r['name']:<{width}}  {r['bytes'] / 1e6:7.2f} MB  {'cached' if r['cached'] else '      '}  {where}")
    print(f"cache: {cache_dir()}")
    return 0
