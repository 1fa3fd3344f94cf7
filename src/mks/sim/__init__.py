"""The simulated world: scenes, primitives and procedural objects, ray casting, simulated sensors.

Typical use::

    from mks.sim import load_scene, RGBDCamera, look_at

    scene = load_scene("drc", seed=3)                 # a bundled example, or a path to a TOML file
    T = look_at(scene.view["eye"], scene.view["target"])
    frame = RGBDCamera().capture(scene, T, seed=0)   # organized 640x480, x y z rgb object class

The names load on first use (PEP 562), so that importing a light module of the package (``mks.sim.scene2d``,
``mks.sim.poses``) does not import trimesh and the ray casters. See ``docs/simulation.md``.
"""
from __future__ import annotations

import importlib

# name -> module that defines it
_NAMES = {
    "Camera": "camera", "SpinningLaser": "laser", "library_class": "objects", "library_mesh": "objects",
    "library_names": "objects", "PinholeIntrinsics": "pinhole", "T_BODY_OPTICAL": "poses", "look_at": "poses",
    "optical_from_body": "poses", "pose_from_xyz_rpy": "poses", "RayCaster": "raycast", "RayHits": "raycast",
    "RGBDCamera": "rgbd", "STANDARD_CLASSES": "scene", "Scene": "scene", "SceneHits": "scene",
    "SceneObject": "scene", "example_path": "scene", "list_examples": "scene", "load_scene": "scene",
    "parse_scene": "scene", "StereoCamera": "stereo", "TactilePad": "tactile", "touch_pose": "tactile",
    "render_views": "views",
}

__all__ = sorted([*_NAMES, "SENSORS"])


def __getattr__(name: str):
    if name == "SENSORS":
        value = {"rgbd": __getattr__("RGBDCamera"), "stereo": __getattr__("StereoCamera"),
                 "laser": __getattr__("SpinningLaser"), "camera": __getattr__("Camera"),
                 "tactile": __getattr__("TactilePad")}
    elif name in _NAMES:
        value = getattr(importlib.import_module(f"mks.sim.{_NAMES[name]}"), name)
    else:
        raise AttributeError(f"module 'mks.sim' has no attribute {name!r}")
    globals()[name] = value  # later look-ups skip this function
    return value


def __dir__() -> list[str]:
    return __all__
