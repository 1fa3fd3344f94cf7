"""Many noisy views of one object from sampled viewpoints: training data for shape classifiers."""
from __future__ import annotations

import math

import numpy as np
import trimesh

from mks.errors import ConfigError
from mks.frame import Frame
from mks.sim.objects import library_class, library_mesh, library_names
from mks.sim.poses import look_at
from mks.sim.rgbd import RGBDCamera
from mks.sim.scene import Scene, SceneObject
from mks.sim.sensor_base import as_rng


def render_views(obj, n_views: int, *, sensor=None, seed=0, elevation_deg=(10.0, 70.0), distance=None,
                 name: str | None = None, cls: str | None = None, fill: float = 0.5, occluders: int = 0,
                 occluder_size=((0.04, 0.3), (0.04, 0.35))) -> list[Frame]:
    """Render ``n_views`` views of one object, alone, from viewpoints sampled around it.

    Parameters
    ----------
    obj : trimesh.Trimesh, SceneObject or str
        The object: a mesh in its model frame, a scene object (its model mesh is used) or a library name.
    n_views : int
    sensor : simulated sensor, optional
        Anything with ``capture(scene, T_world_sensor, seed=)`` that takes an optical-frame pose (an RGB-D,
        stereo or image camera). Default: :class:`~mks.sim.rgbd.RGBDCamera` at 320x240 (fx = fy = 262.5).
    seed : int
        Seeds the viewpoints and the noise of every view (view ``k`` uses its own derived seed).
    elevation_deg : (float, float)
        Range of the viewing elevation above the object's horizontal plane; azimuth is uniform.
    distance : float or (float, float), optional
        Camera distance from the object's centre, metres; default so that the object spans about ``fill`` of the
        image's smaller side, and no nearer than the sensor's ``min_range`` allows.
    name, cls : str, optional
        The object's name and class in the frames' ground truth (default the library name and class, or
        ``"object"``).
    fill : float
        Fraction of the image the object spans when ``distance`` is not given.
    occluders : int
        Up to this many boxes (a uniform number from 0 per view) stand between the object and the viewpoint on
        the object's base plane (its lowest ``z``), hiding parts of it as neighbours on a table do; they are
        objects ``1 ..`` of class ``"occluder"`` in the frame.
    occluder_size : ((float, float), (float, float))
        Ranges of the occluders' horizontal sides and of their heights, metres.

    Returns
    -------
    list of Frame
        One organized frame per view, in the object's model frame (``frame_id = "world"`` of a one-object
        scene, object id 0), with ``T_frame_sensor`` the viewpoint and ``meta["view"]`` its azimuth, elevation
        and distance.
    """
    if not isinstance(n_views, (int, np.integer)) or n_views < 1:
        raise ConfigError(f"render_views: n_views must be a positive integer, got {n_views!r}")
    if isinstance(obj, str):
        if obj not in library_names():
            raise ConfigError(f"render_views: unknown library object {obj!r}; known: {', '.join(library_names())}")
        mesh, name, cls = library_mesh(obj), name or obj, cls or library_class(obj)
    elif isinstance(obj, SceneObject):
        mesh, name, cls = obj.mesh, name or obj.name, cls or obj.cls
    elif isinstance(obj, trimesh.Trimesh):
        mesh = obj
    else:
        raise ConfigError(f"render_views: obj must be a mesh, a SceneObject or a library name, got {type(obj)}")
    name, cls = name or "object", cls or "object"
    sensor = sensor if sensor is not None else RGBDCamera(width=320, height=240, fx=262.5, fy=262.5)
    lo_el, hi_el = (float(v) for v in elevation_deg)
    if not -90 <= lo_el <= hi_el <= 90:
        raise ConfigError(f"render_views: elevation_deg must be an increasing pair within [-90, 90], got "
                          f"{elevation_deg!r}")
    scene = Scene([SceneObject(name, cls, mesh)], name=f"views:{name}")
    centre = mesh.bounds.mean(axis=0)
    radius = float(np.linalg.norm(mesh.bounds[1] - mesh.bounds[0])) / 2
    rng = as_rng(seed)
    if distance is None:
        intr = sensor.intrinsics
        f = min(intr.fx * 2 / intr.width, intr.fy * 2 / intr.height)  # 1 / tan(half field of view)
        d_fit = radius * f / fill
        d_min = getattr(sensor, "min_range", 0.0) + radius
        distance = (max(d_fit, d_min),) * 2
    elif isinstance(distance, (int, float)):
        distance = (float(distance),) * 2
    d_lo, d_hi = (float(v) for v in distance)
    if not 0 < d_lo <= d_hi:
        raise ConfigError(f"render_views: distance must be positive (lo <= hi), got {distance!r}")
    frames = []
    seeds = rng.integers(0, 2**31, size=n_views)
    for k in range(n_views):
        az = rng.uniform(0.0, 2 * math.pi)
        el = math.radians(rng.uniform(lo_el, hi_el))
        dist = rng.uniform(d_lo, d_hi)
        eye = centre + dist * np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), math.sin(el)])
        T = look_at(eye, centre)
        view_scene = scene
        if occluders:
            view_scene = Scene([scene.objects[0]] + _occluders(mesh, eye, rng, int(rng.integers(0, occluders + 1)),
                                                               occluder_size), name=scene.name)
        frame = sensor.capture(view_scene, T, seed=int(seeds[k]))
        meta = dict(frame.meta)
        meta["view"] = {"azimuth_deg": math.degrees(az), "elevation_deg": math.degrees(el), "distance": dist}
        frames.append(frame.with_meta(meta=meta))
    return frames


def _occluders(mesh, eye, rng, n: int, size) -> list:
    """``n`` boxes on the mesh's base plane between it and ``eye``, clear of the mesh's bounding circle."""
    from mks.sim.primitives import primitive_mesh

    (lo_s, hi_s), (lo_h, hi_h) = size
    lo, hi = mesh.bounds
    c = (lo + hi) / 2
    r = float(np.linalg.norm(hi[:2] - lo[:2])) / 2
    toward = np.asarray(eye[:2], dtype=np.float64) - c[:2]
    toward /= max(float(np.linalg.norm(toward)), 1e-12)
    side = np.array([-toward[1], toward[0]])
    out = []
    for i in range(n):
        sx, sy, sz = rng.uniform(lo_s, hi_s), rng.uniform(lo_s, hi_s), rng.uniform(lo_h, hi_h)
        half = math.hypot(sx, sy) / 2
        xy = c[:2] + toward * rng.uniform(r + half + 0.02, r + half + 0.4) + side * rng.uniform(-r - half, r + half)
        T = np.eye(4)
        T[:3, :3] = trimesh.transformations.rotation_matrix(rng.uniform(0, math.pi), [0, 0, 1])[:3, :3]
        T[:3, 3] = (xy[0], xy[1], lo[2] + sz / 2)
        out.append(SceneObject(f"occluder_{i}", "occluder", primitive_mesh("box", size=(sx, sy, sz)), T))
    return out
