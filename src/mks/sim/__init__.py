"""The simulated world: scenes, primitives and procedural objects, ray casting, simulated sensors.

Typical use::

    from mks.sim import load_scene, RGBDCamera, look_at

    scene = load_scene("drc", seed=3)                 # a bundled example, or a path to a TOML file
    T = look_at(scene.view["eye"], scene.view["target"])
    frame = RGBDCamera().capture(scene, T, seed=0)   # organized 640x480, x y z rgb object class

See ``docs/simulation.md``.
"""
from mks.sim.camera import Camera
from mks.sim.laser import SpinningLaser
from mks.sim.objects import library_class, library_mesh, library_names
from mks.sim.pinhole import PinholeIntrinsics
from mks.sim.poses import T_BODY_OPTICAL, look_at, optical_from_body, pose_from_xyz_rpy
from mks.sim.raycast import RayCaster, RayHits
from mks.sim.rgbd import RGBDCamera
from mks.sim.scene import (STANDARD_CLASSES, Scene, SceneHits, SceneObject, example_path, list_examples,
                           load_scene, parse_scene)
from mks.sim.stereo import StereoCamera
from mks.sim.tactile import TactilePad, touch_pose
from mks.sim.views import render_views

SENSORS = {"rgbd": RGBDCamera, "stereo": StereoCamera, "laser": SpinningLaser, "camera": Camera,
           "tactile": TactilePad}

__all__ = [
    "Camera", "PinholeIntrinsics", "RGBDCamera", "RayCaster", "RayHits", "SENSORS", "STANDARD_CLASSES", "Scene",
    "SceneHits", "SceneObject", "SpinningLaser", "StereoCamera", "T_BODY_OPTICAL", "TactilePad", "example_path",
    "library_class", "library_mesh", "library_names", "list_examples", "load_scene", "look_at",
    "optical_from_body", "parse_scene", "pose_from_xyz_rpy", "render_views", "touch_pose",
]
