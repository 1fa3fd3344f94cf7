"""Ray casting against a triangle mesh: the first hit of each ray.

The default engine is Intel Embree through ``embreex`` (a 14 MB wheel, already a dependency of mks via trimesh's
ray module). It is called directly rather than through ``trimesh.ray.ray_pyembree``, which asks for every hit and
works in float64 copies; one call here returns the hit distance and triangle of every ray. Embree computes
in float32, so rays are cast relative to the mesh's centre. ``bench/bench_raycast.py``
measures it against trimesh's wrapper and Open3D's ``RaycastingScene``; ``docs/simulation.md`` gives the figures
and the reasons for the choice.

Two other engines are available: ``"open3d"`` (if Open3D is installed) and ``"numpy"``, a brute-force
Moller-Trumbore test of every ray against every triangle: slow (small meshes only) but dependency-free and
independent of Embree, which the tests use as an oracle. (trimesh's own numpy intersector needs ``rtree``.)
"""
from __future__ import annotations

import dataclasses

import numpy as np
import trimesh

from mks.errors import ConfigError, InputError

ENGINES = ("auto", "embree", "open3d", "numpy")


@dataclasses.dataclass(frozen=True)
class RayHits:
    """First hits of N rays.

    Attributes
    ----------
    t : ndarray, shape (N,), float64
        Distance along the (unit) ray direction to the hit, metres; ``inf`` where the ray hits nothing.
    face : ndarray, shape (N,), int64
        Index of the triangle hit; -1 where the ray hits nothing.
    """

    t: np.ndarray
    face: np.ndarray

    @property
    def hit(self) -> np.ndarray:
        """Rays that hit something, (N,) bool."""
        return self.face >= 0


def _embree_available() -> bool:
    try:
        import embreex.rtcore_scene  # noqa: F401
    except Exception:
        return False
    return True


class RayCaster:
    """First-hit ray queries on one triangle mesh.

    Parameters
    ----------
    mesh : trimesh.Trimesh
        The scene surface (metres). It is not copied; do not change it while the caster is in use.
    engine : {"auto", "embree", "open3d", "numpy"}
        ``"auto"`` picks Embree, or the brute-force numpy intersector when ``embreex`` cannot be imported.
    robust : bool
        Embree's robust (watertight) traversal. Off by default: it costs about 20 % more time, and without it
        1 in 360,000 rays aimed exactly at a vertex or an edge slipped through a closed mesh (measured, see
        ``docs/simulation.md``), which is far below any sensor's dropout rate.
    """

    def __init__(self, mesh: trimesh.Trimesh, *, engine: str = "auto", robust: bool = False):
        if engine not in ENGINES:
            raise ConfigError(f"ray-casting engine must be one of {', '.join(ENGINES)}, got {engine!r}")
        if len(mesh.faces) == 0:
            raise InputError("cannot ray-cast an empty mesh (no triangles)")
        if engine == "auto":
            engine = "embree" if _embree_available() else "numpy"
        self.mesh = mesh
        self.engine = engine
        # Embree and Open3D work in float32: cast relative to the scene centre to keep precision far from the origin.
        self._offset = mesh.bounds.mean(axis=0)
        verts = np.asarray(mesh.vertices, dtype=np.float64) - self._offset
        faces = np.asarray(mesh.faces)
        if engine == "embree":
            from embreex import rtcore_scene
            from embreex.mesh_construction import TriangleMesh

            self._scene = rtcore_scene.EmbreeScene(robust=bool(robust))
            TriangleMesh(scene=self._scene, vertices=verts.astype(np.float32), indices=faces.astype(np.int32))
        elif engine == "open3d":
            try:
                import open3d as o3d
            except Exception as exc:  # pragma: no cover - depends on the environment
                raise ConfigError(f"ray-casting engine 'open3d' needs the open3d package: {exc}") from None
            self._o3d = o3d
            self._scene = o3d.t.geometry.RaycastingScene()
            self._scene.add_triangles(o3d.core.Tensor(verts.astype(np.float32)),
                                      o3d.core.Tensor(faces.astype(np.uint32)))
        else:
            self._scene = None

    @property
    def n_faces(self) -> int:
        return len(self.mesh.faces)

    def cast(self, origins: np.ndarray, directions: np.ndarray, *, max_range: float = np.inf) -> RayHits:
        """First hit of each ray.

        Parameters
        ----------
        origins : array_like, shape (N, 3) or (3,)
            Ray origins, metres; one origin is shared by all rays.
        directions : array_like, shape (N, 3)
            Unit ray directions (normalised here if they are not).
        max_range : float
            Hits farther than this count as misses.

        Returns
        -------
        RayHits
        """
        d = np.asarray(directions, dtype=np.float64)
        if d.ndim != 2 or d.shape[1] != 3:
            raise InputError(f"ray directions must have shape (N, 3), got {d.shape}")
        o = np.asarray(origins, dtype=np.float64)
        if o.shape != (3,) and o.shape != d.shape:
            raise InputError(f"ray origins have shape {o.shape}, directions {d.shape}")
        if not (np.isfinite(o).all() and np.isfinite(d).all()):
            raise InputError("ray origins and directions must be finite")
        norm = np.sqrt(np.einsum("ij,ij->i", d, d))
        if (norm == 0).any():
            raise InputError("ray directions must be non-zero")
        if not np.allclose(norm, 1.0, rtol=0, atol=1e-9):
            d = d / norm[:, None]
        n = len(d)
        if n == 0:
            return RayHits(np.zeros(0), np.zeros(0, dtype=np.int64))
        if self.engine == "embree":
            t, face = self._cast_embree(o - self._offset, d)
        elif self.engine == "open3d":
            t, face = self._cast_open3d(o - self._offset, d)
        else:
            t, face = self._cast_numpy(np.array(np.broadcast_to(o, d.shape)), d)
        miss = (face < 0) | ~(t <= max_range)
        t[miss] = np.inf
        face[miss] = -1
        return RayHits(t, face)

    def _cast_embree(self, o: np.ndarray, d: np.ndarray):
        o32 = np.empty(d.shape, dtype=np.float32)
        o32[:] = o  # one origin is broadcast to all rays
        out = self._scene.run(o32, np.ascontiguousarray(d, dtype=np.float32), output=1)
        # float32 distances: 0.1 um at 1 m, far below any sensor noise and the float32 output coordinates
        return out["tfar"].astype(np.float64), out["primID"].astype(np.int64)

    def _cast_open3d(self, o: np.ndarray, d: np.ndarray):
        rays = np.empty((len(d), 6), dtype=np.float32)
        rays[:, :3] = o
        rays[:, 3:] = d
        rays = self._o3d.core.Tensor(rays)
        out = self._scene.cast_rays(rays)
        t = out["t_hit"].numpy().astype(np.float64)
        face = out["primitive_ids"].numpy().astype(np.int64)
        face[~np.isfinite(t)] = -1
        face[face == self._o3d.t.geometry.RaycastingScene.INVALID_ID] = -1
        return t, face

    def _cast_numpy(self, o: np.ndarray, d: np.ndarray, *, chunk: int = 2_000_000):
        """Brute-force Moller-Trumbore over all ray-triangle pairs (small meshes only)."""
        v = np.asarray(self.mesh.vertices, dtype=np.float64)[np.asarray(self.mesh.faces)]
        v0, e1, e2 = v[:, 0], v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]
        n, f = len(d), len(v0)
        t_best = np.full(n, np.inf)
        face = np.full(n, -1, dtype=np.int64)
        step = max(1, chunk // max(f, 1))
        for s in range(0, n, step):
            dd, oo = d[s:s + step, None, :], o[s:s + step, None, :]
            p = np.cross(dd, e2)
            det = np.einsum("rfk,fk->rf", p, e1)
            with np.errstate(divide="ignore", invalid="ignore"):
                inv = 1.0 / det
                tv = oo - v0
                u = np.einsum("rfk,rfk->rf", tv, p) * inv
                q = np.cross(tv, e1)
                w = np.einsum("rk,rfk->rf", d[s:s + step], q) * inv
                t = np.einsum("fk,rfk->rf", e2, q) * inv
            ok = (np.abs(det) > 1e-15) & (u >= 0) & (w >= 0) & (u + w <= 1) & (t > 0)
            t = np.where(ok, t, np.inf)
            k = np.argmin(t, axis=1)
            tk = t[np.arange(len(k)), k]
            hit = np.isfinite(tk)
            t_best[s:s + step][hit] = tk[hit]
            face[s:s + step][hit] = k[hit]
        return t_best, face

    def occluded(self, origins: np.ndarray, targets: np.ndarray, *, tolerance: float = 1e-4) -> np.ndarray:
        """Whether the segment from each origin to its target is blocked before the target, (N,) bool.

        A hit within ``tolerance`` (plus 1e-4 of the distance) of the target counts as the target itself.
        """
        tg = np.asarray(targets, dtype=np.float64)
        o = np.asarray(origins, dtype=np.float64)
        o = np.broadcast_to(o, tg.shape) if o.shape == (3,) else o
        vec = tg - o
        dist = np.linalg.norm(vec, axis=1)
        ok = dist > 0
        out = np.zeros(len(tg), dtype=bool)
        if not ok.any():
            return out
        hits = self.cast(o[ok], vec[ok] / dist[ok, None])
        out[ok] = hits.t < dist[ok] - (tolerance + 1e-4 * dist[ok])
        return out
