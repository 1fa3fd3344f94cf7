"""Ray casting for the simulated sensors: mks's Embree caster against trimesh's Embree wrapper and Open3D.

Case 1 is the issue's target: one 640x480 depth image (307,200 first-hit rays from one pinhole) of a scene of about
100k triangles: the bundled ``drc`` scene (ground, wall, door, table, drill, valve, hose nozzle, debris) plus an
icosphere on the table that brings it to 100k. Every engine casts the same rays and returns distances and triangle
ids: mks ``RayCaster.cast`` (embreex, one call), trimesh ``RayMeshIntersector.intersects_location`` with
``multiple_hits=False`` (the same Embree through trimesh's wrapper) and Open3D ``RaycastingScene.cast_rays``.

Cases 2-4 time whole simulated captures (ray casting plus the noise and dropout models): the Kinect-like RGB-D
frame, the MultiSense-like stereo frame (1024x544, with the right camera's occlusion rays) and a half-turn laser
sweep (240 lines of 1081 beams). They have no peer.
"""
from __future__ import annotations

import importlib.metadata as md
import os
import statistics
import time
from pathlib import Path

import numpy as np
import trimesh

from bench.harness import Measurement, measure, optional_import
from mks.sim import RGBDCamera, Scene, SceneObject, SpinningLaser, StereoCamera, load_scene, look_at
from mks.sim.raycast import RayCaster


def _scene(target_faces: int = 100_000) -> Scene:
    base = load_scene("drc", seed=0)
    n = len(base.mesh().faces)
    extra = []
    if n < target_faces:
        sub = 7
        while sub > 0 and 20 * 4 ** sub > target_faces - n:
            sub -= 1
        ball = trimesh.creation.icosphere(subdivisions=sub, radius=0.12)
        # trim whole faces so that the total is exactly the target
        keep = min(len(ball.faces), target_faces - n)
        ball = trimesh.Trimesh(ball.vertices, ball.faces[:keep], process=False)
        T = np.eye(4)
        T[:3, 3] = [0.0, 0.3, 0.9]
        extra = [SceneObject("ball", "sphere", ball, T)]
    return Scene(list(base.objects) + extra, name="drc+ball", view=base.view)


def _wheel_size(dist: str) -> str:
    try:
        files = md.distribution(dist).files or []
        root = Path(md.distribution(dist).locate_file(""))
        total = sum((root / f).stat().st_size for f in files if (root / f).is_file())
        return f"{total / 2**20:.0f} MiB installed"
    except Exception:
        return "size unknown"


def _wall_and_cpu(fn, n: int = 9) -> tuple[float, float]:
    """(fastest wall time, median process CPU time): the machine is shared, so the median wall time is loaded."""
    walls, cpus = [], []
    for _ in range(n):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        cpus.append(time.process_time() - c0)
        walls.append(time.perf_counter() - t0)
    return min(walls), statistics.median(cpus)


def run(quick: bool = False):
    scene = _scene()
    mesh = scene.mesh()
    n_faces = len(mesh.faces)
    w, h = (160, 120) if quick else (640, 480)
    cam = RGBDCamera(width=w, height=h, fx=525.0 * w / 640, fy=525.0 * w / 640)
    T = look_at(scene.view["eye"], scene.view["target"])
    rays = cam.intrinsics.rays() @ T[:3, :3].T
    origin = T[:3, 3]
    origins = np.tile(origin, (len(rays), 1))
    case = f"depth {w}x{h}, {n_faces // 1000}k triangles"
    rows: list[Measurement] = []
    extra = " + an icosphere" if "ball" in scene.names else ""
    notes = [f"scene: bundled drc (seed 0){extra} = {n_faces} triangles; {len(rays)} rays from one pinhole"]

    caster = RayCaster(mesh, engine="embree")
    ref = caster.cast(origin, rays)
    rows.append(measure(case, "mks RayCaster (embreex)", lambda: caster.cast(origin, rays), repeat=7, is_mks=True))
    wall, cpu = _wall_and_cpu(lambda: caster.cast(origin, rays))
    notes.append(f"embreex: {_wheel_size('embreex')}; hit rate {ref.hit.mean():.2f}; mks caster fastest of 9 runs "
                 f"{wall * 1e3:.1f} ms wall, median {cpu * 1e3:.1f} ms process CPU (single-threaded, so CPU time is "
                 f"the figure on an idle core); load average at start {os.getloadavg()[0]:.1f}")

    try:
        from trimesh.ray.ray_pyembree import RayMeshIntersector
        tri = RayMeshIntersector(mesh)
        tri.intersects_location(origins, rays, multiple_hits=False)
        rows.append(measure(case, "trimesh RayMeshIntersector (embreex)",
                            lambda: tri.intersects_location(origins, rays, multiple_hits=False), repeat=5))
        loc, idx_ray, _ = tri.intersects_location(origins, rays, multiple_hits=False)
        t_tri = np.full(len(rays), np.inf)
        t_tri[idx_ray] = np.linalg.norm(loc - origin, axis=1)
        both = np.isfinite(t_tri) & ref.hit
        notes.append(f"trimesh agrees with mks: same hit set for {np.mean(np.isfinite(t_tri) == ref.hit):.4f} of "
                     f"rays, max distance difference {np.abs(t_tri[both] - ref.t[both]).max():.1e} m")
    except Exception as exc:  # trimesh's wrapper missing or failing is a note, not a stop
        rows.append(measure(case, "trimesh RayMeshIntersector (embreex)", None, note=f"skipped: {exc}"))

    o3d = optional_import("open3d")
    if o3d is None:
        rows.append(measure(case, "Open3D RaycastingScene", None, note="open3d not installed"))
    else:
        o3_caster = RayCaster(mesh, engine="open3d")
        o3_caster.cast(origin, rays)
        rows.append(measure(case, "Open3D RaycastingScene", lambda: o3_caster.cast(origin, rays), repeat=7))
        o3 = o3_caster.cast(origin, rays)
        both = o3.hit & ref.hit
        notes.append(f"open3d {o3d.__version__}: {_wheel_size('open3d')}; same hit set for "
                     f"{np.mean(o3.hit == ref.hit):.4f} of rays, max distance difference "
                     f"{np.abs(o3.t[both] - ref.t[both]).max():.1e} m")

    rows.append(measure(f"RGB-D frame {w}x{h} (full model)", "mks RGBDCamera.capture",
                        lambda: cam.capture(scene, T, seed=0), repeat=5, is_mks=True))
    sw, sh = (256, 136) if quick else (1024, 544)
    stereo = StereoCamera(width=sw, height=sh, fx=610.0 * sw / 1024, fy=610.0 * sw / 1024)
    rows.append(measure(f"stereo frame {sw}x{sh} (full model)", "mks StereoCamera.capture",
                        lambda: stereo.capture(scene, T, seed=0), repeat=3, is_mks=True))
    laser = SpinningLaser(step_deg=1.0) if quick else SpinningLaser()
    T_body = look_at(scene.view["eye"], scene.view["target"], optical=False)
    rows.append(measure(f"laser sweep {laser.n_lines}x{laser.n_beams}", "mks SpinningLaser.capture",
                        lambda: laser.capture(scene, T_body, seed=0), repeat=3, is_mks=True))
    return rows, notes
