"""``mks bag info BAG`` and ``mks bag export BAG --topic T --out DIR``: ROS 1 and ROS 2 bags without ROS."""
from __future__ import annotations

import argparse

from mks.cli._common import print_json


def register(sub) -> None:
    p = sub.add_parser(
        "bag", help="describe ROS bags and export their clouds and scans",
        description="Read ROS 1 (.bag, format 2.0) and ROS 2 bags (a directory with metadata.yaml and sqlite3 or "
                    "mcap storage, or a single .mcap/.db3 file) with no ROS installed.",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    cmds = p.add_subparsers(dest="bag_command", metavar="SUBCOMMAND")
    cmds.required = True

    info = cmds.add_parser(
        "info", help="format, duration, topics and the TF tree of a bag",
        description="Show a bag's format (rosbag1, rosbag2-sqlite3 or rosbag2-mcap), duration, start and end, each "
                    "topic with its type and message count, and the TF tree (each frame and its parent, from "
                    "/tf and /tf_static). With --json, print {\"format\", \"duration_s\", \"start_ns\", \"end_ns\", "
                    "\"messages\", \"topics\": [{\"name\", \"type\", \"count\"}], \"tf_frames\": {child: parent}, "
                    "\"tf_static\": [child, ...], \"skipped\": {topic: type}}.",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    info.add_argument("bag", metavar="BAG", help="a ROS 1 .bag file, a ROS 2 bag directory, or a .mcap/.db3 file")
    info.add_argument("--json", action="store_true", help="print JSON instead of text")
    info.set_defaults(func=run_info)

    ex = cmds.add_parser(
        "export", help="write each cloud, scan or depth image of a topic as a point-cloud file",
        description="Write one file per PointCloud2, LaserScan or depth Image message of TOPIC into DIR, named "
                    "INDEX_STAMP.FORMAT (the message's index on the topic and its header stamp in nanoseconds), "
                    "and DIR/index.json: {\"topic\", \"type\", \"frame\", \"messages\": [{\"file\", \"stamp_ns\", "
                    "\"points\", \"T_target_sensor\"}]}. With --frame, points are transformed into that TF frame at "
                    "each message's stamp, and T_target_sensor is the sensor's pose in it (else the identity, in "
                    "the sensor's own frame). LaserScan beams without a return are dropped (or kept as NaN with "
                    "--keep-invalid). With --assemble-spindle JOINT, the scans of a laser on a spinning joint "
                    "become one 3-D cloud per half turn, each beam posed by TF at its own time; the joint angle "
                    "comes from a JointState topic naming JOINT, or from the moving TF frame JOINT.",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    ex.add_argument("bag", metavar="BAG")
    ex.add_argument("--topic", required=True, metavar="T", help="topic to export")
    ex.add_argument("--out", required=True, metavar="DIR", help="output folder (created if missing)")
    ex.add_argument("--frame", metavar="TARGET", help="TF frame to express the points in")
    ex.add_argument("--every", type=int, default=1, metavar="N", help="every N-th message only (default 1)")
    ex.add_argument("--start", type=float, metavar="S", help="skip messages before S seconds from the bag start")
    ex.add_argument("--end", type=float, metavar="S", help="stop after S seconds from the bag start")
    ex.add_argument("--format", choices=("pcd", "ply", "npz"), default="pcd", help="file format (default pcd)")
    ex.add_argument("--force", action="store_true", help="write into a DIR that already holds files")
    ex.add_argument("--keep-invalid", action="store_true",
                    help="LaserScan: keep beams without a return as NaN (organized 1 x N)")
    ex.add_argument("--assemble-spindle", metavar="JOINT", help="assemble scans into one cloud per half turn of JOINT")
    ex.add_argument("--per", choices=("half", "full"), default="half",
                    help="with --assemble-spindle: one cloud per half (default) or full turn")
    ex.set_defaults(func=run_export)


# ------------------------------------------------------------------------------------------------ info
def bag_summary(path) -> dict:
    """What ``mks bag info --json`` prints."""
    from mks.ros.bag import open_bag

    with open_bag(path) as bag:
        tf = bag.tf()
        frames = tf.frames
        return {
            "path": str(path), "format": bag.format, "duration_s": round(bag.duration_s, 9),
            "start_ns": bag.start_ns, "end_ns": bag.end_ns,
            "messages": sum(t["count"] for t in bag.topics), "topics": bag.topics,
            "tf_frames": frames, "tf_static": sorted(c for c in frames if tf.is_static(c)),
            "skipped": bag.skipped,
        }


def _iso(ns: int) -> str:
    import datetime

    t = datetime.datetime.fromtimestamp(ns / 1e9, tz=datetime.timezone.utc)
    return t.isoformat(timespec="milliseconds").replace("+00:00", "Z")


def _tree_lines(frames: dict[str, str], static: set[str]) -> list[str]:
    children: dict[str, list[str]] = {}
    for child, parent in frames.items():
        children.setdefault(parent, []).append(child)
    roots = sorted(p for p in children if p not in frames)
    lines: list[str] = []

    def walk(name: str, depth: int) -> None:
        mark = " (static)" if name in static else ""
        lines.append("  " + "  " * depth + name + mark)
        for c in sorted(children.get(name, [])):
            walk(c, depth + 1)

    for r in roots:
        walk(r, 0)
    return lines


def run_info(args) -> int | None:
    d = bag_summary(args.bag)
    if args.json:
        print_json(d)
        return None
    span = f", {_iso(d['start_ns'])} to {_iso(d['end_ns'])}" if d["messages"] else ""
    print(f"{d['path']}: {d['format']}, {d['duration_s']:.3f} s{span}, {d['messages']} messages")
    width = max([len(t["name"]) for t in d["topics"]] + [5])
    twidth = max([len(t["type"]) for t in d["topics"]] + [4])
    print("topics:")
    for t in d["topics"]:
        skipped = "  (no type definition: skipped)" if t["name"] in d["skipped"] else ""
        print(f"  {t['name']:<{width}}  {t['type']:<{twidth}}  {t['count']:>7}{skipped}")
    if d["tf_frames"]:
        print(f"TF tree ({len(d['tf_frames'])} frames with a parent, {len(d['tf_static'])} static):")
        for line in _tree_lines(d["tf_frames"], set(d["tf_static"])):
            print(line)
    else:
        print("TF tree: none (no /tf or /tf_static)")
    return None


# ---------------------------------------------------------------------------------------------- export
def _prepare_out(out, force: bool):
    from pathlib import Path

    from mks.errors import InputError

    d = Path(out)
    if d.exists() and not d.is_dir():
        raise InputError(f"{d}: exists and is not a folder")
    if d.is_dir() and any(d.iterdir()) and not force:
        raise InputError(f"{d}: folder is not empty; pass --force to write into it")
    d.mkdir(parents=True, exist_ok=True)
    return d


def _plain(frame):
    """The frame as a point-cloud file holds it: no beam index, no message buffer in meta."""
    from mks.frame import Frame

    meta = {k: v for k, v in frame.meta.items() if k not in ("pointcloud2_data",)}
    return Frame(frame.fields, schema=frame.schema, shape=frame.shape, frame_id=frame.frame_id, stamp=frame.stamp,
                 T_frame_sensor=frame.T_frame_sensor, meta=meta)


def _spindle_clouds(bag, args, window):
    """Assembled clouds of a LaserScan topic on a spinning joint."""
    from mks.errors import InputError
    from mks.ros.spindle import AngleSeries, SpindleAssembler, SpindleSettings, tf_pose
    from mks.ros.tf import normalize_frame

    msgtype = bag.topic_type(args.topic)
    if msgtype != "sensor_msgs/msg/LaserScan":
        raise InputError(f"--assemble-spindle needs a LaserScan topic; {args.topic} is {msgtype}")
    tf = bag.tf()
    joint = args.assemble_spindle
    js_topics = [t["name"] for t in bag.topics if t["type"] == "sensor_msgs/msg/JointState"]
    angle = None
    if js_topics:
        msgs = [m.msg for m in bag.messages(js_topics)]
        if any(joint in list(m.name) for m in msgs):
            angle = AngleSeries.from_joint_states(msgs, joint)
    if angle is None:
        if normalize_frame(joint) not in tf.frames:
            raise InputError(f"--assemble-spindle {joint}: no JointState names this joint and TF has no frame "
                             f"{joint!r}")
        angle = AngleSeries.from_tf(tf, joint)
    target = args.frame or tf.frames.get(normalize_frame(joint))
    if target is None:
        raise InputError(f"--assemble-spindle {joint}: pass --frame TARGET (TF has no parent for {joint!r})")
    asm = None
    for m in bag.messages(args.topic, **window):
        if asm is None:
            asm = SpindleAssembler(angle=angle, pose=tf_pose(tf, target, m.msg.header.frame_id), target_frame=target,
                                   settings=SpindleSettings(per=args.per))
        yield from asm.add(m.msg)
    if asm is not None:
        last = asm.flush()
        if last is not None:
            yield last


def run_export(args) -> int | None:
    import json

    import mks.io
    from mks.cli._common import to_jsonable, write_text
    from mks.errors import InputError
    from mks.ros.bag import open_bag

    if args.every < 1:
        raise InputError(f"--every must be >= 1, got {args.every}")
    for opt in ("start", "end"):
        v = getattr(args, opt)
        if v is not None and not v >= 0:
            raise InputError(f"--{opt} must be a number of seconds >= 0, got {v}")
    with open_bag(args.bag) as bag:
        msgtype = bag.topic_type(args.topic)
        out = _prepare_out(args.out, args.force)
        t0 = bag.start_ns
        window = {"start_ns": None if args.start is None else t0 + int(round(args.start * 1e9)),
                  "end_ns": None if args.end is None else t0 + int(round(args.end * 1e9))}
        entries = []
        frame_name = args.frame
        if args.assemble_spindle:
            items = ((i, c) for i, c in enumerate(_spindle_clouds(bag, args, window)) if i % args.every == 0)
        else:
            items = ((m.index, f) for m, f in bag.frames(args.topic, target=args.frame, every=args.every,
                                                          keep_invalid=args.keep_invalid, **window))
        for index, frame in items:
            stamp_ns = int(frame.meta.get("stamp_ns", round(frame.stamp * 1e9)))
            if frame_name is None:
                frame_name = frame.frame_id
            name = f"{index:06d}_{stamp_ns}.{args.format}"
            mks.io.write(_plain(frame), out / name, force=args.force)
            entries.append({"file": name, "stamp_ns": stamp_ns, "points": frame.n,
                            "T_target_sensor": frame.T_frame_sensor.tolist()})
    index = {"topic": args.topic, "type": msgtype, "frame": frame_name, "messages": entries}
    if args.assemble_spindle:
        index["assembled"] = {"joint": args.assemble_spindle, "per": args.per}
    write_text(out / "index.json", json.dumps(to_jsonable(index), indent=2) + "\n", force=True)
    print(f"{out}: {len(entries)} {args.format.upper()} files of {args.topic} ({msgtype}) in frame "
          f"{frame_name or '-'}, and index.json")
    return None


# ------------------------------------------------------------------------------------ mks run on a bag
def bag_sensors(kernel) -> list[str]:
    """The physical sensors of a kernel fed by the ``bag`` driver."""
    from mks.sensors.physical import PhysicalSensor

    return [n for n, s in kernel.sensors.items()
            if isinstance(s, PhysicalSensor) and type(s.driver).__name__ == "BagDriver"]


def _stamp_ns(kernel, names) -> int:
    stamps = [kernel.sensors[n].driver.last_stamp_ns for n in names]
    stamps = [s for s in stamps if s is not None]
    return int(max(stamps)) if stamps else int(round(kernel.now * 1e9))


def run_frames(kernel, args, disabled) -> int | None:
    """``mks run`` on a bag-driven spec: the task on every message in order, one report per frame.

    JSON: ``{"task", "sensors", "plan", "frames": [{"stamp_ns", "matches", "events"}]}``; ``--record`` writes each
    frame's clouds, detections and the TF tree to an mcap bag.
    """
    import contextlib

    from mks.sensors.driver import EndOfStream

    names = bag_sensors(kernel)
    task_name = args.task
    frames, result = [], None
    recorder = contextlib.nullcontext()
    if getattr(args, "record", None):
        from mks.sensors.recording import KernelRecorder

        recorder = KernelRecorder(args.record, kernel, force=getattr(args, "force", False))
    events = [e.to_dict() for e in disabled]
    with recorder as rec:
        while True:
            try:
                result = kernel.run_task(task_name, iterations=1)
            except EndOfStream:
                break
            task_name = result.task
            stamp_ns = _stamp_ns(kernel, names)
            task = kernel.tasks[result.task]
            out = result.to_dict(action=task.action)
            frames.append({"stamp_ns": stamp_ns, "matches": out["matches"],
                           "events": events + out["events"]})
            events = []
            if rec is not None:
                rec.frame(result, stamp_ns)
            if not args.json:
                counts = ", ".join(f"{m} {len(v) if isinstance(v, list) else v}" for m, v in out["matches"].items())
                print(f"frame {len(frames) - 1} at {stamp_ns} ns: {counts}")
                for e in result.events:
                    print(f"  event {e}")
            kernel.tick()
    if result is None:
        from mks.errors import InputError

        raise InputError(f"the bag sensor(s) {', '.join(names)} delivered no message (check topic and window)")
    summary = {"task": result.task, "sensors": result.sensors, "plan": result.plan, "frames": frames}
    if getattr(args, "record", None):
        summary["record"] = str(args.record)
    if args.json:
        print_json(summary)
    else:
        print(f"task {result.task!r}: {len(frames)} frame(s) from {', '.join(names)}"
              + (f"; recorded to {args.record}" if getattr(args, "record", None) else ""))
    return None


def record_single(kernel, result, args) -> None:
    """``mks run --record`` on a spec without a bag: the one result at the kernel's time."""
    from mks.sensors.recording import KernelRecorder

    with KernelRecorder(args.record, kernel, force=getattr(args, "force", False)) as rec:
        rec.frame(result, int(round(kernel.now * 1e9)))


def record_demo(path, result, *, force: bool = False) -> None:
    """``mks demo --record``: the classified cloud, the segments as labelled boxes, the detections and the TF
    (world -> the cloud's frame) as a ROS 2 mcap bag."""
    import numpy as np

    from mks.ros.record import BoxDetection, McapRecorder

    frame = result.frame
    T = np.eye(4) if result.T_world_frame is None else np.asarray(result.T_world_frame, dtype=np.float64)
    frame_id = frame.frame_id or "base"
    stamp_ns = int(round(frame.stamp * 1e9))
    seg = np.asarray(frame["segment"]) if "segment" in frame else np.full(frame.n, -1)
    xyz = np.asarray(frame.xyz, dtype=np.float64) @ T[:3, :3].T + T[:3, 3] if frame.n else np.zeros((0, 3))
    objects, boxes = [], {}
    for o in result.report.get("objects", []):
        pts = xyz[seg == o["segment"]]
        pts = pts[np.isfinite(pts).all(axis=1)]
        if not len(pts):
            continue
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        pose = np.eye(4)
        pose[:3, 3] = (lo + hi) / 2
        boxes[o["segment"]] = (pose[:3, 3], tuple(hi - lo))
        objects.append(BoxDetection(o.get("class") or "object", pose, tuple(hi - lo), id=int(o["segment"])))
    detections = []
    for k, d in enumerate(result.report.get("detections", [])):
        Td = np.asarray(d["T_world_object"], dtype=np.float64)
        # Size: the box of the segment nearest to the detected pose.
        near = min(boxes.values(), key=lambda b: np.linalg.norm(b[0] - Td[:3, 3]), default=None)
        size = near[1] if near is not None else (0.2, 0.2, 0.2)
        detections.append(BoxDetection(d.get("class") or d.get("name", "object"), Td, size, d.get("score", np.nan), k))
    with McapRecorder(path, force=force) as rec:
        rec.transforms([("world", frame_id, T)], stamp_ns=stamp_ns)
        rec.cloud("/mks/classified", frame, stamp_ns=stamp_ns, frame_id=frame_id)
        rec.detections("/mks/objects", objects, frame_id="world", stamp_ns=stamp_ns)
        rec.detections("/mks/detections", detections, frame_id="world", stamp_ns=stamp_ns)
