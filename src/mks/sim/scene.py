"""Scenes: objects with a name, a class and a pose, described in TOML, with seeded random placement.

A scene file (see ``docs/simulation.md`` and the bundled examples in ``mks/sim/data/``)::

    [scene]
    name = "tabletop"
    seed = 0                      # placement seed when load_scene gets none

    [view]                        # default sensor pose for `mks simulate`
    eye = [-1.2, 0.0, 1.5]
    target = [0.0, 0.0, 0.8]
    touch = "drill"               # object the tactile pad touches by default

    [classes]                     # optional class ids; others get standard or new ids
    mug = 40

    [[object]]
    name = "table"
    library = "table"             # or primitive = "box" (+ size) or mesh = "file.ply" (+ scale)
    pose = { translation = [0, 0, 0], rpy_deg = [0, 0, 0] }

    [[object]]
    name = "drill"
    library = "drill"
    place = { on = "table", margin = 0.05 }   # random pose on the top of "table", without overlap

Each object is exactly one of ``primitive`` (plane, box, cylinder, sphere, cone, torus, capsule), ``library`` (a
procedural object of :mod:`mks.sim.objects`, with ``params``) or ``mesh`` (a file, relative to the scene file, with
``scale``). It has either a ``pose`` or a ``place``, or neither (the identity pose). Poses are written as in kernel
specs (:func:`mks.config.parse_pose`): ``translation`` with ``rpy_deg`` or ``quaternion_xyzw``, ``eye`` with
``target``, or ``matrix``; an unknown key is refused with a "did you mean" hint.

Object ids are the objects' order in the scene (0, 1, ...); -1 means "no object" in the per-point fields.
"""
from __future__ import annotations

import dataclasses
import inspect
import math
import os
from collections.abc import Mapping, Sequence
from importlib import resources
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import ConvexHull

from mks.config import check_keys, floats, parse_pose
from mks.errors import ConfigError, InputError, MksError
from mks.io.toml import read_toml
from mks.sim import objects as library
from mks.sim.primitives import (DEFAULT_COLOR, PRIMITIVES, _distance_to_polyline, _point_in_polygon, face_rgb, paint,
                                primitive_mesh)
from mks.sim.raycast import RayCaster
from mks.transform import check_transform, rotation_from_quaternion, rotation_from_rpy_deg, transform_points

# Class names with fixed ids, so that the same class has the same id in every bundled scene.
STANDARD_CLASSES = ("ground", "wall", "table", "drill", "valve", "hose_nozzle", "door", "debris", "stairs",
                    "box", "cylinder", "sphere", "cone", "torus", "capsule", "plane", "object")
NO_OBJECT = -1


@dataclasses.dataclass(frozen=True, eq=False)
class SceneObject:
    """One object of a scene.

    Attributes
    ----------
    name : str
        Unique within the scene.
    cls : str
        Class name (``"drill"``, ``"table"``, ...).
    mesh : trimesh.Trimesh
        Surface in the object's model frame, metres, with face colours.
    T_world_object : ndarray, shape (4, 4)
        Pose: ``p_world = T_world_object @ p_object``.
    source : str
        Where the geometry came from (``"library:drill"``, ``"primitive:box"``, ``"mesh:path"``).
    """

    name: str
    cls: str
    mesh: trimesh.Trimesh
    T_world_object: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(4))
    source: str = ""

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError(f"object names must be non-empty strings, got {self.name!r}")
        if not isinstance(self.cls, str) or not self.cls:
            raise ConfigError(f"object {self.name!r}: class must be a non-empty string, got {self.cls!r}")
        if not isinstance(self.mesh, trimesh.Trimesh) or len(self.mesh.faces) == 0:
            raise ConfigError(f"object {self.name!r}: mesh must be a trimesh.Trimesh with triangles")
        T = check_transform(self.T_world_object, f"object {self.name!r} T_world_object")
        T.setflags(write=False)
        object.__setattr__(self, "T_world_object", T)

    def world_mesh(self) -> trimesh.Trimesh:
        """The surface in the world frame (a copy)."""
        m = self.mesh.copy()
        m.apply_transform(self.T_world_object)
        return m

    def world_bounds(self) -> np.ndarray:
        """Axis-aligned bounds in the world frame, shape (2, 3)."""
        v = transform_points(self.T_world_object, np.asarray(self.mesh.vertices))
        return np.vstack([v.min(axis=0), v.max(axis=0)])


@dataclasses.dataclass(frozen=True)
class SceneHits:
    """What a set of rays hits in a scene (N rays; misses have ``t = inf`` and ids -1).

    Attributes
    ----------
    t : (N,) float64, metres along the unit rays
    face : (N,) int64, triangle of :meth:`Scene.mesh`
    object : (N,) int32, object id
    cls : (N,) int32, class id
    point : (N, 3) float64, world hit points (NaN on misses)
    normal : (N, 3) float64, unit surface normals facing the ray origin (NaN on misses)
    rgb : (N, 3) uint8, surface colour (0 on misses)
    cos_incidence : (N,) float64, cosine of the angle between the ray and the normal (0 on misses)
    """

    t: np.ndarray
    face: np.ndarray
    object: np.ndarray
    cls: np.ndarray
    point: np.ndarray
    normal: np.ndarray
    rgb: np.ndarray
    cos_incidence: np.ndarray

    @property
    def hit(self) -> np.ndarray:
        return self.face >= 0


class Scene:
    """A set of objects in a world frame ("world": z up, metres), ready for ray casting.

    Parameters
    ----------
    objects : sequence of SceneObject
        Their order defines the object ids.
    name : str
    classes : mapping of str to int, optional
        Explicit class ids; other classes get their :data:`STANDARD_CLASSES` index when free, else new ids.
    view : mapping, optional
        Default sensor placement: ``eye`` and ``target`` (3 numbers each), ``touch`` (an object name).
    seed : int, optional
        The placement seed the scene was built with.
    source : str, optional
        The file or example it came from.
    """

    def __init__(self, objects: Sequence[SceneObject], *, name: str = "scene",
                 classes: Mapping[str, int] | None = None, view: Mapping | None = None, seed: int | None = None,
                 source: str = ""):
        objects = tuple(objects)
        if not objects:
            raise ConfigError(f"scene {name!r} has no objects")
        names = [o.name for o in objects]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ConfigError(f"scene {name!r}: object names must be unique; repeated: {', '.join(dup)}")
        self.objects = objects
        self.name = str(name)
        self.view = dict(view or {})
        self.seed = seed
        self.source = source
        self.classes = _assign_class_ids([o.cls for o in objects], dict(classes or {}))
        self._mesh = None
        self._casters: dict[str, RayCaster] = {}

    def __repr__(self) -> str:
        return f"Scene({self.name!r}, {len(self.objects)} objects: {', '.join(self.names)})"

    @classmethod
    def single(cls, mesh: trimesh.Trimesh, *, name: str = "object", cls_name: str = "object",
               T_world_object: np.ndarray | None = None) -> "Scene":
        """A scene holding one object (at the identity pose unless given)."""
        return cls([SceneObject(name, cls_name, mesh, np.eye(4) if T_world_object is None else T_world_object)],
                   name=name)

    @property
    def names(self) -> list[str]:
        return [o.name for o in self.objects]

    def index(self, name: str) -> int:
        """Object id of the named object."""
        for i, o in enumerate(self.objects):
            if o.name == name:
                return i
        raise InputError(f"scene {self.name!r} has no object {name!r}; objects are {', '.join(self.names)}")

    def object(self, name: str) -> SceneObject:
        return self.objects[self.index(name)]

    def class_id(self, cls: str) -> int:
        if cls not in self.classes:
            raise InputError(f"scene {self.name!r} has no class {cls!r}; classes are {', '.join(self.classes)}")
        return self.classes[cls]

    @property
    def object_class_ids(self) -> np.ndarray:
        """Class id of each object, (n_objects,) int32."""
        return np.array([self.classes[o.cls] for o in self.objects], dtype=np.int32)

    def ground_truth(self) -> list[dict]:
        """Each object's ``name``, ``class``, ``object_id``, ``class_id`` and ``T_world_object`` (nested lists)."""
        return [{"name": o.name, "class": o.cls, "object_id": i, "class_id": self.classes[o.cls],
                 "T_world_object": o.T_world_object.tolist()} for i, o in enumerate(self.objects)]

    # ------------------------------------------------------------------------------------------ geometry
    def mesh(self) -> trimesh.Trimesh:
        """All objects' surfaces in the world frame as one mesh (cached; do not modify it)."""
        if self._mesh is None:
            parts = [o.world_mesh() for o in self.objects]
            counts = np.array([len(m.faces) for m in parts])
            rgb = np.vstack([face_rgb(m) for m in parts])
            verts = np.vstack([m.vertices for m in parts])
            offsets = np.concatenate([[0], np.cumsum([len(m.vertices) for m in parts])[:-1]])
            faces = np.vstack([m.faces + off for m, off in zip(parts, offsets)])
            mesh = trimesh.Trimesh(verts, faces, process=False)
            self._face_object = np.repeat(np.arange(len(parts), dtype=np.int32), counts)
            self._face_class = self.object_class_ids[self._face_object]
            self._face_rgb = rgb
            self._face_normals = np.asarray(mesh.face_normals, dtype=np.float64)
            self._mesh = mesh
        return self._mesh

    @property
    def face_object(self) -> np.ndarray:
        """Object id of each face of :meth:`mesh`, (F,) int32."""
        self.mesh()
        return self._face_object

    @property
    def face_rgb(self) -> np.ndarray:
        """Colour of each face of :meth:`mesh`, (F, 3) uint8."""
        self.mesh()
        return self._face_rgb

    @property
    def bounds(self) -> np.ndarray:
        return self.mesh().bounds

    def raycaster(self, engine: str = "auto") -> RayCaster:
        """The (cached) ray caster of :meth:`mesh`."""
        if engine not in self._casters:
            self._casters[engine] = RayCaster(self.mesh(), engine=engine)
        return self._casters[engine]

    def cast(self, origins: np.ndarray, directions: np.ndarray, *, max_range: float = np.inf,
             engine: str = "auto") -> SceneHits:
        """Cast rays (world frame) and report what they hit, with ground truth per ray."""
        caster = self.raycaster(engine)
        d = np.asarray(directions, dtype=np.float64)
        d = d / np.sqrt(np.einsum("ij,ij->i", d, d))[:, None]
        hits = caster.cast(origins, d, max_range=max_range)
        hit = hits.hit
        miss = ~hit
        o = np.asarray(origins, dtype=np.float64)
        self.mesh()
        # gather with a valid face index everywhere, then blank the misses: faster than masked assignments
        f = np.where(hit, hits.face, 0)
        normal = self._face_normals[f]
        c = -np.einsum("ij,ij->i", normal, d)
        # planes are two-sided: turn every normal towards the viewer
        normal *= np.where(c < 0, -1.0, 1.0)[:, None]
        cos_inc = np.where(hit, np.abs(c), 0.0)
        with np.errstate(invalid="ignore"):
            point = o + np.where(hit, hits.t, 0.0)[:, None] * d
        rgb = self._face_rgb[f]
        obj = np.where(hit, self._face_object[f], NO_OBJECT).astype(np.int32, copy=False)
        cls = np.where(hit, self._face_class[f], NO_OBJECT).astype(np.int32, copy=False)
        if miss.any():
            point[miss] = np.nan
            normal[miss] = np.nan
            rgb[miss] = 0
        return SceneHits(hits.t, hits.face, obj, cls, point, normal, rgb, cos_inc)


def _assign_class_ids(used: list[str], explicit: dict[str, int]) -> dict[str, int]:
    ids: dict[str, int] = {}
    for k, v in explicit.items():
        if not isinstance(v, int) or isinstance(v, bool) or v < 0:
            raise ConfigError(f"[classes]: id of class {k!r} must be a non-negative integer, got {v!r}")
        ids[k] = v
    rev = {}
    for k, v in ids.items():
        if v in rev:
            raise ConfigError(f"[classes]: classes {rev[v]!r} and {k!r} have the same id {v}")
        rev[v] = k
    taken = set(ids.values())
    nxt = len(STANDARD_CLASSES)
    for c in used:
        if c in ids:
            continue
        if c in STANDARD_CLASSES and STANDARD_CLASSES.index(c) not in taken:
            ids[c] = STANDARD_CLASSES.index(c)
        else:
            while nxt in taken:
                nxt += 1
            ids[c] = nxt
        taken.add(ids[c])
    return ids


# ================================================================================================ TOML files
_TOP_KEYS = {"scene", "view", "classes", "object"}
_OBJECT_KEYS = {"name", "class", "primitive", "library", "mesh", "scale", "params", "color", "pose", "place",
                "count", "size", "radius", "height", "tube"}
_PRIM_KEYS = {"size", "radius", "height", "tube"}


class _Where:
    """Builds error messages that name the file, the table and the key."""

    def __init__(self, path: str, table: str):
        self.path, self.table = path, table

    def error(self, key: str | None, msg: str) -> ConfigError:
        at = f"{self.path}: {self.table}" + (f": key {key!r}" if key else "")
        return ConfigError(f"{at}: {msg}")

    @property
    def where(self) -> str:
        return f"{self.path}: {self.table}"

    def floats(self, table: Mapping, key: str, n: int, *, positive: bool = False) -> list[float]:
        out = floats(table, key, n, where=self.where).tolist()
        if positive and not all(x > 0 for x in out):
            raise self.error(key, f"must be positive, got {table[key]!r}")
        return out

    def number(self, table: Mapping, key: str, *, positive: bool = False, minimum: float | None = None) -> float:
        v = table[key]
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
            raise self.error(key, f"must be a finite number, got {v!r}")
        if positive and v <= 0:
            raise self.error(key, f"must be positive, got {v!r}")
        if minimum is not None and v < minimum:
            raise self.error(key, f"must be >= {minimum}, got {v!r}")
        return float(v)

    def string(self, table: Mapping, key: str) -> str:
        v = table[key]
        if not isinstance(v, str) or not v:
            raise self.error(key, f"must be a non-empty string, got {v!r}")
        return v

    def table_of(self, table: Mapping, key: str) -> dict:
        v = table[key]
        if not isinstance(v, dict):
            raise self.error(key, f"must be a table, got {v!r}")
        return v

    def unknown(self, table: Mapping, allowed: set, *, renamed: Mapping[str, str] | None = None) -> None:
        check_keys(table, allowed, where=self.where, renamed=renamed)


def examples_dir() -> Path:
    """The folder of the bundled example scenes."""
    return Path(str(resources.files("mks.sim") / "data"))


def list_examples() -> list[str]:
    """Names of the bundled example scenes (``tabletop``, ``drc``, ``rubble``, ...)."""
    return sorted(p.stem for p in examples_dir().glob("*.toml"))


def example_path(name: str) -> Path:
    """Path of a bundled example scene."""
    p = examples_dir() / f"{name}.toml"
    if not p.is_file():
        raise InputError(f"no bundled example scene {name!r}; examples are {', '.join(list_examples())}")
    return p


def load_scene(source: str | os.PathLike, *, seed: int | None = None, allow_paths=None) -> Scene:
    """Load a scene from a TOML file, or a bundled example by name.

    Parameters
    ----------
    source : path-like or str
        A ``.toml`` file, or the name of an example (see :func:`list_examples`).
    seed : int, optional
        Seed of the random placements; default the file's ``[scene] seed``, else 0.
    allow_paths : sequence of path-like, optional
        Folders whose files ``mesh`` entries may name besides the scene's own folder (see :mod:`mks.paths`).

    Raises
    ------
    FormatError
        If the file is not valid TOML (the message names the line).
    ConfigError
        If the description is invalid (the message names the file, table and key).
    """
    p = Path(source)
    if not p.suffix and not p.exists() and isinstance(source, str) and source in list_examples():
        p = example_path(source)
    if p.is_dir():
        raise InputError(f"{p}: is a directory, expected a scene .toml file")
    if not p.is_file():
        raise InputError(f"{p}: no such scene file (bundled examples: {', '.join(list_examples())})")
    from mks.paths import allowed_paths

    with allowed_paths(allow_paths):
        return parse_scene(read_toml(p), path=p, seed=seed)


def parse_scene(doc: Mapping, *, path: str | os.PathLike | None = None, seed: int | None = None) -> Scene:
    """Build a scene from a parsed TOML document (see the module docstring); ``path`` resolves mesh files."""
    where_file = str(path) if path is not None else "<scene>"
    base = Path(path).parent if path is not None else Path(".")
    top = _Where(where_file, "(top level)")
    top.unknown(doc, _TOP_KEYS)
    meta = doc.get("scene", {})
    w = _Where(where_file, "[scene]")
    if not isinstance(meta, dict):
        raise top.error("scene", "must be a table")
    w.unknown(meta, {"name", "seed", "description"})
    name = w.string(meta, "name") if "name" in meta else (Path(path).stem if path is not None else "scene")
    if seed is None:
        seed = meta.get("seed", 0)
        if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
            raise w.error("seed", f"must be a non-negative integer, got {seed!r}")
    elif not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ConfigError(f"seed must be a non-negative integer, got {seed!r}")
    view = _parse_view(doc.get("view", {}), where_file)
    classes = doc.get("classes", {})
    if not isinstance(classes, dict):
        raise top.error("classes", "must be a table of class name = id")
    entries = doc.get("object", [])
    if not isinstance(entries, list) or not entries:
        raise top.error("object", "the scene needs at least one [[object]] table")
    rng = np.random.default_rng(int(seed))
    placed: list[SceneObject] = []
    hulls: dict[str, tuple] = {}
    for i, entry in enumerate(entries):
        label = f"[[object]] #{i + 1}"
        if isinstance(entry, dict) and isinstance(entry.get("name"), str):
            label += f" ({entry['name']!r})"
        ow = _Where(where_file, label)
        if not isinstance(entry, dict):
            raise ow.error(None, "must be a table")
        for obj in _parse_object(entry, ow, base, rng, placed, hulls):
            placed.append(obj)
    if "touch" in view and view["touch"] not in {o.name for o in placed}:
        raise _Where(where_file, "[view]").error("touch", f"no object named {view['touch']!r}")
    try:
        return Scene(placed, name=name, classes=classes, view=view, seed=int(seed), source=where_file)
    except ConfigError as exc:
        raise ConfigError(f"{where_file}: {exc}") from None


def _parse_view(view, path: str) -> dict:
    w = _Where(path, "[view]")
    if not isinstance(view, dict):
        raise _Where(path, "(top level)").error("view", "must be a table")
    w.unknown(view, {"eye", "target", "touch"})
    out = {}
    for key in ("eye", "target"):
        if key in view:
            out[key] = w.floats(view, key, 3)
    if ("eye" in out) != ("target" in out):
        raise w.error("eye" if "eye" not in out else "target", "eye and target must be given together")
    if "eye" in out and np.allclose(out["eye"], out["target"]):
        raise w.error("target", "must differ from eye")
    if "touch" in view:
        out["touch"] = w.string(view, "touch")
    return out


def _parse_object(e: dict, w: _Where, base: Path, rng: np.random.Generator, placed: list[SceneObject],
                  hulls: dict) -> list[SceneObject]:
    w.unknown(e, _OBJECT_KEYS)
    if "name" not in e:
        raise w.error("name", "is required")
    name = w.string(e, "name")
    kinds = [k for k in ("primitive", "library", "mesh") if k in e]
    if len(kinds) != 1:
        raise w.error(None, "needs exactly one of the keys 'primitive', 'library' or 'mesh'"
                            + (f" (got {', '.join(kinds)})" if kinds else ""))
    kind = kinds[0]
    if "pose" in e and "place" in e:
        raise w.error("place", "give either 'pose' or 'place', not both")
    count = 1
    if "count" in e:
        count = e["count"]
        if not isinstance(count, int) or isinstance(count, bool) or count < 1:
            raise w.error("count", f"must be a positive integer, got {count!r}")
        from mks.io.limits import current_limits

        if count > current_limits().max_scene_objects:
            raise w.error("count", f"{count} copies is more than the limit {current_limits().max_scene_objects} "
                          "(ReadLimits.max_scene_objects)")
        if count > 1 and "place" not in e:
            raise w.error("count", "more than one copy needs 'place' (random placement)")
    prim_keys = sorted(set(e) & _PRIM_KEYS)
    if kind != "primitive" and prim_keys:
        raise w.error(prim_keys[0], "only primitives take size keys")
    if kind == "mesh" and "params" in e:
        raise w.error("params", "only library objects take params")
    if kind == "primitive" and ("params" in e or "scale" in e):
        raise w.error("params" if "params" in e else "scale", "primitives take size keys, not params or scale")
    scale = w.number(e, "scale", positive=True) if "scale" in e else 1.0
    color = w.floats(e, "color", 3) if "color" in e else None
    if color is not None and not all(0 <= c <= 255 for c in color):
        raise w.error("color", f"must be 3 numbers in 0..255, got {e['color']!r}")
    existing = {o.name for o in placed}
    names = [name] if count == 1 else [f"{name}_{k}" for k in range(count)]
    for n in names:
        if n in existing:
            raise w.error("name", f"object name {n!r} is used twice")
    out = []
    for k, n in enumerate(names):
        mesh, cls, source = _object_mesh(e, kind, w, base, scale, rng)
        if color is not None:
            paint(mesh, color)
        if "class" in e:
            cls = w.string(e, "class")
        if "place" in e:
            T = _place(mesh, n, w.table_of(e, "place"), w, rng, placed + out, hulls)
        elif "pose" in e:
            T = _parse_pose(w.table_of(e, "pose"), w)
        else:
            T = np.eye(4)
        obj = SceneObject(n, cls, mesh, T, source)
        out.append(obj)
    return out


def _object_mesh(e: dict, kind: str, w: _Where, base: Path, scale: float,
                 rng: np.random.Generator) -> tuple[trimesh.Trimesh, str, str]:
    if kind == "primitive":
        prim = w.string(e, "primitive")
        if prim not in PRIMITIVES or prim == "revolve":
            allowed = [p for p in PRIMITIVES if p != "revolve"]
            raise w.error("primitive", f"unknown primitive {prim!r}; expected one of {', '.join(allowed)}")
        params = {}
        for key in sorted(set(e) & _PRIM_KEYS):
            if key == "size":
                params[key] = w.floats(e, key, 2 if prim == "plane" else 3, positive=True)
            else:
                params[key] = w.number(e, key, positive=True)
        try:
            mesh = primitive_mesh(prim, **params)
        except ConfigError as exc:
            raise w.error("primitive", str(exc)) from None
        paint(mesh, DEFAULT_COLOR)
        return mesh, prim, f"primitive:{prim}"
    if kind == "library":
        lib = w.string(e, "library")
        if lib not in library.library_names():
            raise w.error("library", f"unknown library object {lib!r}; known: {', '.join(library.library_names())}")
        params = dict(w.table_of(e, "params")) if "params" in e else {}
        builder = library._LIBRARY[lib][0]
        accepts = inspect.signature(builder).parameters
        bad = sorted(set(params) - set(accepts))
        if bad:
            raise w.error("params", f"{lib} has no parameter {bad[0]!r}; parameters are {', '.join(accepts)}")
        if "seed" in accepts and "seed" not in params:
            params["seed"] = int(rng.integers(2**31))  # each copy of a random object differs, reproducibly
        try:
            mesh = library.library_mesh(lib, scale=scale, **params)
        except (ConfigError, TypeError, ValueError) as exc:
            raise w.error("params", str(exc)) from None
        return mesh, library.library_class(lib), f"library:{lib}"
    rel = w.string(e, "mesh")
    from mks.io import read_mesh
    from mks.paths import resolve_inside

    try:
        p = resolve_inside(rel, base=base, key="mesh")
    except ConfigError as exc:
        raise w.error("mesh", str(exc)) from None

    try:
        mesh = read_mesh(p)
    except MksError as exc:
        raise w.error("mesh", str(exc)) from None
    mesh = mesh.copy()
    if scale != 1.0:
        mesh.apply_scale(scale)
    if not isinstance(mesh.visual, trimesh.visual.ColorVisuals) or mesh.visual.kind is None:
        paint(mesh, DEFAULT_COLOR)
    return mesh, "mesh", f"mesh:{p}"


def _rotation(table: Mapping, w: _Where) -> np.ndarray:
    """The rotation of a ``place`` table: ``rpy_deg`` or ``quaternion_xyzw`` (identity when neither)."""
    if "rpy_deg" in table and "quaternion_xyzw" in table:
        raise w.error("quaternion_xyzw", "give either rpy_deg or quaternion_xyzw, not both")
    if "quaternion_xyzw" in table:
        try:
            return rotation_from_quaternion(w.floats(table, "quaternion_xyzw", 4))
        except InputError as exc:
            raise w.error("quaternion_xyzw", str(exc)) from None
    if "rpy_deg" in table:
        return rotation_from_rpy_deg(w.floats(table, "rpy_deg", 3))
    return np.eye(3)


def _parse_pose(pose: dict, w: _Where) -> np.ndarray:
    return parse_pose(pose, where=f"{w.where}: pose")


def _footprint(points_xy: np.ndarray) -> np.ndarray:
    """Convex hull of 2-D points, (K, 2) counter-clockwise."""
    try:
        hull = ConvexHull(points_xy)
        return points_xy[hull.vertices]
    except Exception:  # flat or tiny: fall back to the bounding rectangle
        lo, hi = points_xy.min(axis=0), points_xy.max(axis=0) + 1e-9
        return np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])


def _separated(a: np.ndarray, b: np.ndarray, gap: float) -> bool:
    """Whether two convex polygons are at least ``gap`` apart along some edge normal (separating axis test)."""
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        normals = np.column_stack([edges[:, 1], -edges[:, 0]])
        norm = np.linalg.norm(normals, axis=1)
        normals = normals[norm > 0] / norm[norm > 0, None]
        pa, pb = a @ normals.T, b @ normals.T
        if np.any((pa.min(axis=0) - pb.max(axis=0) >= gap) | (pb.min(axis=0) - pa.max(axis=0) >= gap)):
            return True
    return False


def _hull_of(obj: SceneObject, hulls: dict) -> tuple[np.ndarray, float, float]:
    key = (obj.name, id(obj))
    if key not in hulls:
        v = transform_points(obj.T_world_object, np.asarray(obj.mesh.vertices))
        hulls[key] = (_footprint(v[:, :2]), float(v[:, 2].min()), float(v[:, 2].max()))
    return hulls[key]


def _resting_height(v: np.ndarray, R: np.ndarray, fp: np.ndarray, xy: np.ndarray, object_caster: RayCaster,
                    support_caster: RayCaster, above: float, com_xy: np.ndarray, *,
                    grid: int = 24) -> float | None:
    """Height of the object origin at which its underside just rests on the support (vertical drop).

    The underside (rays up through the rotated object) and the support's top (rays down onto it) are sampled on a
    grid over the footprint; the object sits where the largest support-minus-underside gap closes.
    """
    lo, hi = fp.min(axis=0), fp.max(axis=0)
    gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], grid), np.linspace(lo[1], hi[1], grid))
    pts = np.column_stack([gx.ravel(), gy.ravel()])
    lowest = v[np.argsort(v[:, 2])[:64], :2]
    pts = np.vstack([pts, fp * 0.999, lowest])
    z_below = float(v[:, 2].min()) - 1.0
    n = len(pts)
    # underside of the rotated object, cast in its model frame (no rebuild per rotation)
    o_rot = np.column_stack([pts, np.full(n, z_below)])
    up = object_caster.cast(o_rot @ R, np.tile(R.T @ [0.0, 0.0, 1.0], (n, 1)))
    h_obj = z_below + up.t
    down = support_caster.cast(np.column_stack([pts + xy, np.full(n, above)]), np.tile([0.0, 0.0, -1.0], (n, 1)))
    h_sup = above - down.t
    both = np.isfinite(h_obj) & np.isfinite(h_sup)
    if not both.any():
        return None
    gap = h_sup[both] - h_obj[both]
    z0 = float(gap.max())
    # statically stable: the centre of mass is over (or within 1 cm of) the polygon of contact points
    contact = pts[both][gap >= z0 - 0.003]
    if not _over_support(com_xy, contact, tol=0.01):
        return None
    return z0


def _over_support(p: np.ndarray, contact: np.ndarray, *, tol: float) -> bool:
    if len(contact) >= 3:
        poly = _footprint(contact)
        if len(poly) >= 3 and _point_in_polygon(p[None, :], poly)[0]:
            return True
        ring = poly
    else:
        ring = contact
    if len(ring) == 1:
        return bool(np.linalg.norm(ring[0] - p) <= tol)
    return bool(_distance_to_polyline(p[None, :], ring, closed=len(ring) > 2)[0] <= tol)


def _place(mesh: trimesh.Trimesh, name: str, place: dict, w: _Where, rng: np.random.Generator,
           placed: list[SceneObject], hulls: dict, *, tries: int = 500) -> np.ndarray:
    sub = _Where(w.path, w.table + ": place")
    sub.unknown(place, {"on", "margin", "gap", "yaw_deg", "rpy_deg", "quaternion_xyzw", "region"},
                renamed={"quat_xyzw": "quaternion_xyzw"})
    if "on" not in place:
        raise sub.error("on", "is required: the name of the supporting object (defined earlier)")
    on = sub.string(place, "on")
    support = next((o for o in placed if o.name == on), None)
    if support is None:
        raise sub.error("on", f"no earlier object named {on!r} to place {name!r} on")
    margin = sub.number(place, "margin", minimum=0.0) if "margin" in place else 0.02
    gap = sub.number(place, "gap", minimum=0.0) if "gap" in place else 0.02
    yaw = place.get("yaw_deg", [0.0, 360.0])
    if isinstance(yaw, (int, float)) and not isinstance(yaw, bool):
        yaw_range = (sub.number(place, "yaw_deg"),) * 2
    elif "yaw_deg" in place:
        yaw_range = tuple(sub.floats(place, "yaw_deg", 2))
    else:
        yaw_range = (0.0, 360.0)
    R_base = _rotation(place, sub)
    sb = support.world_bounds()
    lo_xy, hi_xy = sb[0, :2] + margin, sb[1, :2] - margin
    if "region" in place:
        r = sub.floats(place, "region", 4)
        if r[0] >= r[1] or r[2] >= r[3]:
            raise sub.error("region", f"must be [xmin, xmax, ymin, ymax] with min < max, got {r}")
        lo_xy = np.maximum(lo_xy, [r[0], r[2]])
        hi_xy = np.minimum(hi_xy, [r[1], r[3]])
    verts = np.asarray(mesh.vertices, dtype=np.float64)
    others = [o for o in placed if o is not support]
    key = ("caster", support.name, id(support))
    if key not in hulls:
        hulls[key] = RayCaster(support.world_mesh())
    support_caster = hulls[key]
    object_caster = RayCaster(mesh)
    com = np.asarray(mesh.centroid, dtype=np.float64)  # area-weighted surface centroid: a fair centre of mass
    above = float(sb[1, 2]) + 1.0
    for _ in range(tries):
        a = math.radians(rng.uniform(*yaw_range))
        R = rotation_from_rpy_deg((0.0, 0.0, math.degrees(a))) @ R_base
        v = verts @ R.T
        fp = _footprint(v[:, :2])
        flo, fhi = fp.min(axis=0), fp.max(axis=0)
        # origin positions that keep the whole footprint inside the region
        xlo, xhi = lo_xy - flo, hi_xy - fhi
        if np.any(xlo > xhi):
            continue
        xy = rng.uniform(xlo, xhi)
        z0 = _resting_height(v, R, fp, xy, object_caster, support_caster, above, (R @ com)[:2])
        if z0 is None:
            continue  # nothing of the support under the object, or it would tip over
        cand = fp + xy
        zlo, zhi = z0 + float(v[:, 2].min()), z0 + float(v[:, 2].max())
        ok = True
        for o in others:
            ofp, ozlo, ozhi = _hull_of(o, hulls)
            if ozhi <= zlo + 1e-6 or ozlo >= zhi - 1e-6:
                continue  # no common height: cannot collide
            if not _separated(cand, ofp, gap):
                ok = False
                break
        if ok:
            T = np.eye(4)
            T[:3, :3] = R
            T[:3, 3] = [xy[0], xy[1], z0]
            return T
    raise sub.error(None, f"could not place {name!r} on {on!r} without overlap in {tries} tries; enlarge the "
                          f"support or region, or reduce 'count', 'margin' or 'gap'")
