"""``mks simulate``: take one frame of a simulated sensor in a scene, with ground truth.

    mks simulate --list
    mks simulate (SCENE.toml | --example NAME) --sensor rgbd|stereo|laser|camera|tactile
                 [--pose X,Y,Z,ROLL,PITCH,YAW | --look-at EX,EY,EZ,TX,TY,TZ] [--seed N] [--set KEY=VALUE,...]
                 --out FRAME.pcd [--force]

Writes the frame (with int32 fields ``object`` and ``class``) and a JSON sidecar ``FRAME.json``:
``{"objects": [{"name", "class", "object_id", "class_id", "T_world_object"}, ...], "T_world_sensor": ...}``.
"""
from __future__ import annotations

import argparse
import dataclasses
import typing
from pathlib import Path

import numpy as np

from mks.cli._common import check_output_paths, parse_floats, parse_key_values, write_json
from mks.errors import ConfigError, InputError

SENSOR_KINDS = ("rgbd", "stereo", "laser", "camera", "tactile")


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate", help="take a frame of a simulated sensor in a scene, with ground truth",
        description="Take one frame of a simulated sensor (RGB-D, stereo, spinning laser, camera or tactile pad) "
                    "in a TOML scene or a bundled example, and write it with per-point ground truth (int32 "
                    "fields 'object' and 'class') plus a JSON sidecar with every object's pose.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="Poses: --pose gives the sensor body (x forward = where it looks, y left, z up) in the world; "
               "the sidecar's T_world_sensor is the frame the data is taken in (the optical frame, z forward, "
               "for cameras and the tactile pad; the spindle frame for the laser). Without --pose, the scene's "
               "[view] eye and target place the sensor, and the tactile pad presses on [view] touch. Write "
               "--pose=-1,0,... (with '=') when the first number is negative.\n\n"
               "examples:\n"
               "  mks simulate --list\n"
               "  mks simulate --example drc --sensor laser --seed 3 --out drc_laser.pcd\n"
               "  mks simulate my_scene.toml --sensor rgbd --look-at=-1,0,1.5,0,0,0.8 --set width=320,height=240,"
               "fx=262.5,fy=262.5 --out view.pcd")
    p.add_argument("scene", nargs="?", metavar="SCENE.toml", help="scene description file")
    p.add_argument("--example", metavar="NAME", help="a bundled example scene instead of a file (see --list)")
    p.add_argument("--list", action="store_true", help="print the bundled example scenes, one per line, and exit")
    p.add_argument("--sensor", choices=SENSOR_KINDS, help="which simulated sensor to use")
    pose = p.add_mutually_exclusive_group()
    pose.add_argument("--pose", metavar="X,Y,Z,ROLL,PITCH,YAW",
                      help="sensor body pose: position in metres, fixed-axis roll, pitch, yaw in degrees")
    pose.add_argument("--look-at", metavar="EX,EY,EZ,TX,TY,TZ",
                      help="place the sensor at eye E looking at target T (metres)")
    p.add_argument("--seed", type=int, metavar="N",
                   help="seed of the random placement and of the sensor noise (default: the scene's seed; noise 0)")
    p.add_argument("--set", metavar="KEY=VALUE,...", default="",
                   help="sensor settings, e.g. width=320,height=240 or range_noise=0.02")
    p.add_argument("--stamp", type=float, default=0.0, help="time stamp of the frame, seconds (default 0)")
    p.add_argument("--out", metavar="FRAME.pcd", help="output frame (.pcd, .ply, .npz, .csv); sidecar FRAME.json")
    p.add_argument("--encoding", help="file encoding (PCD: binary_compressed, binary, ascii)")
    p.add_argument("--force", action="store_true", help="overwrite existing outputs")
    from mks.cli._common import add_allow_path

    add_allow_path(p)
    p.set_defaults(func=run)


def run(args) -> int | None:
    from mks.sim.scene import list_examples

    if args.list:
        for name in list_examples():
            print(name)
        return None
    if (args.scene is None) == (args.example is None):
        raise InputError("give a scene file or --example NAME (one of them; see --list)")
    if args.sensor is None:
        raise InputError(f"--sensor is required: one of {', '.join(SENSOR_KINDS)}")
    if args.out is None:
        raise InputError("--out FRAME.pcd is required")
    if args.seed is not None and args.seed < 0:
        raise InputError(f"--seed must be >= 0, got {args.seed}")
    out = Path(args.out)
    sidecar = out.with_suffix(".json")
    if sidecar == out:
        raise InputError(f"{out}: the frame cannot be a .json file (that name is the sidecar's)")
    from mks.io import format_of

    format_of(out)
    check_output_paths(out, sidecar, force=args.force)

    frame = simulate(args.example if args.example else args.scene, args.sensor, pose=args.pose,
                     look_at_text=args.look_at, seed=args.seed, settings_text=args.set, stamp=args.stamp,
                     from_example=args.example is not None)
    from mks.io import write

    write(frame, out, encoding=args.encoding, force=args.force)
    write_json(sidecar_dict(frame), sidecar, force=args.force)
    n_ok = int(frame.finite_mask().sum()) if frame.has_xyz else frame.n
    print(f"{out}: {args.sensor} frame of scene {frame.meta['scene']!r}, {frame.n} rows"
          + (f" ({frame.shape[0]}x{frame.shape[1]})" if frame.shape else "")
          + (f", {n_ok} returns" if frame.has_xyz else "") + f"; ground truth in {sidecar}")
    return None


def sensor_from_settings(kind: str, settings: dict):
    """A simulated sensor of ``kind`` with settings (numbers) by name; unknown or wrong names are errors."""
    from mks.sim import SENSORS

    cls = SENSORS[kind]
    fields = {f.name: f for f in dataclasses.fields(cls)}
    hints = typing.get_type_hints(cls)
    kw = {}
    for key, value in settings.items():
        if key not in fields:
            raise ConfigError(f"--set: {kind} sensor has no setting {key!r}; settings are "
                              f"{', '.join(fields)}")
        if hints.get(key) is int:
            if value != int(value):
                raise ConfigError(f"--set: {key} must be an integer, got {value}")
            value = int(value)
        elif hints.get(key) is tuple or hints.get(key) == tuple | None:
            raise ConfigError(f"--set: {key} takes several numbers; set it from Python")
        kw[key] = value
    return cls(**kw)


def simulate(scene_source: str, kind: str, *, pose: str | None = None, look_at_text: str | None = None,
             seed: int | None = None, settings_text: str = "", stamp: float = 0.0, from_example: bool = False):
    """Load the scene, place the sensor and take one frame (the work of ``mks simulate``)."""
    from mks.sim.poses import T_BODY_OPTICAL, look_at, pose_from_xyz_rpy
    from mks.sim.scene import example_path, load_scene
    from mks.sim.tactile import touch_pose

    scene = load_scene(example_path(scene_source) if from_example else Path(scene_source), seed=seed)
    sensor = sensor_from_settings(kind, parse_key_values(settings_text, "--set"))
    optical = kind in ("rgbd", "stereo", "camera", "tactile")
    if pose is not None:
        v = parse_floats(pose, "--pose", 6)
        T_body = pose_from_xyz_rpy(v[:3], v[3:])
        T = T_body @ T_BODY_OPTICAL if optical else T_body
    elif look_at_text is not None:
        v = parse_floats(look_at_text, "--look-at", 6)
        T = look_at(v[:3], v[3:], optical=optical)
    elif kind == "tactile":
        target = scene.view.get("touch", scene.objects[-1].name)
        T = touch_pose(scene, target)
    elif "eye" in scene.view:
        T = look_at(scene.view["eye"], scene.view["target"], optical=optical)
    else:
        lo, hi = scene.bounds
        target = (lo + hi) / 2
        eye = target + np.array([-1.0, 0.0, 0.6]) * max(1.0, float(np.linalg.norm(hi - lo)))
        T = look_at(eye, target, optical=optical)
    return sensor.capture(scene, T, seed=0 if seed is None else seed, stamp=stamp)


def sidecar_dict(frame) -> dict:
    """The JSON sidecar of a simulated frame: ground-truth poses, sensor pose and settings."""
    meta = frame.meta
    out = {
        "scene": meta.get("scene"),
        "sensor": meta.get("sensor"),
        "seed": meta.get("seed"),
        "stamp": frame.stamp,
        "frame_id": frame.frame_id,
        "T_world_sensor": frame.T_frame_sensor.tolist(),
        "objects": [{"name": o["name"], "class": o["class"], "object_id": o["object_id"],
                     "class_id": o["class_id"], "T_world_object": o["T_world_object"]} for o in meta["objects"]],
        "classes": meta.get("classes", {}),
        "shape": list(frame.shape) if frame.shape else None,
        "fields": frame.schema.to_list(),
        "settings": meta.get("settings", {}),
    }
    for key in ("intrinsics", "baseline", "line_spindle_angle", "scan_angles", "pitch"):
        if key in meta:
            out[key] = meta[key]
    return out
