"""``mks sensors``: validate a kernel spec, list its sensors, models and tasks, draw the sensor graph."""
from __future__ import annotations

import argparse

from mks.cli._common import check_output_path, print_json, write_text


def register(sub) -> None:
    p = sub.add_parser(
        "sensors", help="validate a kernel spec, list its sensors and draw the sensor graph",
        description="Validate a kernel specification (TOML) and list its physical and logical sensors, their "
                    "alternates and output vectors, the models and the tasks. Optionally write the sensor graph "
                    "as Graphviz DOT or as a PNG image.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="examples:\n  mks sensors robot.toml\n  mks sensors --example drc-head --dot graph.dot\n"
               "  mks sensors robot.toml --png graph.png\n  mks sensors --programs")
    p.add_argument("spec", nargs="?", help="the spec file (TOML)")
    p.add_argument("--example", metavar="NAME", help="use a bundled example spec instead of a file")
    p.add_argument("--list-examples", action="store_true", help="print the bundled example names and exit")
    p.add_argument("--programs", action="store_true", help="list the registered programs and drivers")
    p.add_argument("--dot", metavar="FILE", help="write the sensor graph as DOT ('-' prints it)")
    p.add_argument("--png", metavar="FILE", help="draw the sensor graph into a PNG file")
    p.add_argument("--json", action="store_true", help="print the listing as JSON")
    p.add_argument("--force", action="store_true", help="overwrite existing output files")
    from mks.cli._common import add_allow_path

    add_allow_path(p)
    p.set_defaults(func=run)


def load_kernel(args):
    """The kernel of ``args.spec`` or ``args.example`` (shared by the kernel commands)."""
    from mks.errors import ConfigError
    from mks.sensors.kernel import Kernel
    from mks.sensors.spec import example_path

    if bool(args.spec) == bool(getattr(args, "example", None)):
        raise ConfigError("give a spec file or --example NAME (one of them)")
    return Kernel.load(example_path(args.example) if args.example else args.spec)


def run(args) -> int | None:
    if args.list_examples:
        from mks.sensors.spec import examples

        print("\n".join(examples()))
        return None
    if args.programs and not (args.spec or args.example):
        _print_programs(args.json)
        return None
    with load_kernel(args) as kernel:  # closing releases the drivers (files, bags, sessions)
        return _run(args, kernel)


def _run(args, kernel) -> int | None:
    if args.dot:
        dot = kernel.to_dot()
        if args.dot == "-":
            print(dot, end="")
        else:
            write_text(check_output_path(args.dot, force=args.force), dot, force=args.force)
    if args.png:
        from mks.sensors.drawing import draw_graph

        draw_graph(kernel, check_output_path(args.png, force=args.force))
    if args.dot == "-":
        return None
    listing = listing_of(kernel)
    if args.json:
        print_json(listing)
    else:
        print(f"spec {kernel.name!r}: valid; base frame {kernel.base_frame!r}")
        print("sensors:")
        for line in kernel.describe():
            print(f"  {line}")
        if kernel.models:
            print("models:")
            for m in listing["models"]:
                print(f"  {m['name']}: {m['kind']} model on {m['sensor'] or '(resolved by fields)'}"
                      + (f", reference {m['reference']}" if "reference" in m else f", file {m.get('file')}"))
        if kernel.tasks:
            print("tasks:")
            for t in listing["tasks"]:
                print(f"  {t['name']}: models {t['models']}, features {t['features']}, action {t['action']}, "
                      f"{t['iterations']} iteration(s)" + (", active" if t["active"] else ""))
    if args.programs:
        _print_programs(args.json)
    return None


def listing_of(kernel) -> dict:
    from mks.sensors.physical import PhysicalSensor

    sensors = []
    for n in kernel.topological_order():
        s = kernel.sensors[n]
        vec = kernel.output_vector(n)
        item = {"name": n, "kind": s.kind, "operational": s.operational,
                "output": None if vec is None else list(vec)}
        if isinstance(s, PhysicalSensor):
            item.update(driver=s.driver_name, params=s.params, rate=s.rate, frame_id=s.frame_id,
                        T_base_sensor=s.T_base_sensor)
        else:
            item["alternates"] = [{"program": a.program.name, "inputs": dict(a.inputs)} for a in s.alternates]
        sensors.append(item)
    models = []
    for n, m in kernel.models.items():
        d = {"name": n, "kind": m.kind, "sensor": m.sensor}
        if m.kind == "feature":
            d["reference"] = {k: ("*" if v is None else v) for k, v in m.reference.items()}
            d["tolerance"] = m.tolerance
        elif m.kind == "hough":
            d["shape"] = m.shape
            d["params"] = dict(m.params)
        else:
            d["file"] = str(m.file)
        models.append(d)
    tasks = [{"name": n, "models": list(t.models), "features": list(t.features), "action": t.action,
              "iterations": t.iterations, "active": t.active is not None} for n, t in kernel.tasks.items()]
    rep = kernel.representation
    return {"name": kernel.name, "base_frame": kernel.base_frame, "sensors": sensors, "models": models,
            "tasks": tasks, "representation": {"key": list(rep.key), "scales": dict(rep.scales), "m": rep.m,
                                               "threshold": rep.threshold}}


def _print_programs(as_json: bool) -> None:
    from mks.sensors.registry import available, drivers

    progs = available()
    if as_json:
        print_json({"programs": [{"name": n, "available": p.available, "roles": p.roles,
                                  "description": p.description} for n, p in progs.items()],
                    "drivers": [{"name": n, "description": d.description} for n, d in drivers().items()]})
        return
    print("programs:")
    for n, p in progs.items():
        roles = "any inputs" if p.roles is None else ", ".join(p.roles)
        flag = "" if p.available else f"  [unavailable: needs {p.missing()}]"
        print(f"  {n} ({roles}): {p.description}{flag}")
    print("drivers:")
    for n, d in drivers().items():
        print(f"  {n}: {d.description}")
