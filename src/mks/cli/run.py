"""``mks run``: run a task of a kernel spec (or of a bundled example) and report its matches."""
from __future__ import annotations

from mks.cli._common import print_json


def register(sub) -> None:
    p = sub.add_parser(
        "run", help="run a task of a kernel spec and print its matches",
        description="Load a kernel spec (or a bundled example), optionally mark sensors non-operational, run a "
                    "task and print its matches, the kernel events (switches to alternates, failures) and the "
                    "points acquired per pass.",
        epilog="examples: mks run --example paper-circles --json;  mks run --example drc-head --disable laser")
    p.add_argument("spec", nargs="?", help="the spec file (TOML)")
    p.add_argument("--example", metavar="NAME", help="run a bundled example spec (see mks sensors --list-examples)")
    p.add_argument("--task", metavar="NAME", help="the task to run (default: the spec's only task)")
    p.add_argument("--disable", action="append", default=[], metavar="SENSOR",
                   help="mark a sensor non-operational before the run (repeatable)")
    p.add_argument("--iterations", type=int, metavar="N", help="override the number of passes")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.add_argument("--record", metavar="OUT.mcap",
                   help="also write clouds, detections and TF as a ROS 2 mcap bag (see docs/ros.md)")
    p.add_argument("--rrd", metavar="OUT.rrd", help="also write every stage (each sensor's frame, each pass, the "
                                                   "matches) as a rerun recording")
    p.add_argument("--force", action="store_true", help="overwrite the --record and --rrd outputs")
    from mks.cli._common import add_allow_path

    add_allow_path(p)
    p.set_defaults(func=run)


def run(args) -> int | None:
    from mks.cli.sensors import load_kernel

    if args.rrd:
        from mks.io import check_output_path

        check_output_path(args.rrd, force=args.force)  # fail before the run, not after

    with load_kernel(args) as kernel:  # closing releases the drivers (files, bags, sessions)
        return _run(args, kernel)


def _run(args, kernel) -> int | None:
    for name in args.disable:
        kernel.sensor(name)
        kernel.set_operational(name, False, reason="--disable")
    first = len(kernel.events)
    disabled = kernel.events[:first]
    from mks.cli.bag import bag_sensors, record_single, run_frames

    if bag_sensors(kernel):  # a recording: the task on every message, one report per frame
        return run_frames(kernel, args, disabled)
    result = kernel.run_task(args.task, iterations=args.iterations)
    if args.record:
        record_single(kernel, result, args)
    if args.rrd:
        from mks.cli._rrd import record_run_rrd

        record_run_rrd(args.rrd, kernel, result, force=args.force)
    task = kernel.tasks[result.task]
    out = result.to_dict(action=task.action)
    out["events"] = [e.to_dict() for e in disabled] + out["events"]
    if args.json:
        print_json(out)
        return None
    print(f"task {result.task!r} ({task.action}), {len(result.passes)} pass(es); sensors: {result.sensors}")
    for e in disabled + result.events:
        print(f"  event {e}")
    for k, p in enumerate(result.passes):
        roi = "" if p.request.roi is None else (f", roi {np_list(p.request.roi[0])}..{np_list(p.request.roi[1])}")
        print(f"  pass {k}: {p.acquired_points} points acquired{roi}")
    for model, items in result.matches.items():
        ans = result.passes[-1].answer.get(model, {})
        print(f"  model {model}: {len(items)} match(es)" + _summary(items, ans))
    if len(result.passes) > 1:
        print(f"  answer {'stable' if result.stable else 'changed'} across passes")
    return None


def np_list(v) -> str:
    return "[" + ", ".join(f"{x:.3f}" for x in v) + "]"


def _summary(items, ans) -> str:
    if "objects" in ans:
        return f": objects {ans['objects']}"
    if "centroid" in ans:
        return f", centroid {np_list(ans['centroid'])} (base frame)"
    if "position" in ans:
        return f", best at {np_list(ans['position'])}, score {items[0]['score']:.2f}"
    return ""
