"""The procedural library: disaster-response objects built from primitives, at real sizes (metres).

Each function returns one ``trimesh.Trimesh`` in the object's own model frame, with face colours and no inner
faces (see :func:`mks.sim.primitives.union_mesh`), so that a PPF model sampled from it matches what a sensor
sees. Model frames follow REP 103: x forward, y left, z up, and the object rests on z = 0 (its lowest point).

==================  =========  ======================================================================
name                class      model frame
==================  =========  ======================================================================
``drill``           drill      cordless drill standing on its battery; origin under the battery's
                               centre, chuck pointing +x, belt clip on the +y side
``valve_wheel``     valve      pipe valve on a base plate; hand wheel facing +x, 0.24 m across
``hose_nozzle``     hose_nozzle fire-hose nozzle with a stub of hose, lying along x (tip at +x)
``door``            door       door leaf in the x-z plane, hinge edge on x = 0, lever handles on both
                               faces near x = width
``debris_block``    debris     cinder block, brick, lumber or slab (``kind``), long side along x
``stairs``          stairs     steps rising along +x from x = 0, centred in y
``table``           table      table top on four legs, centred in x and y
``wall``            wall       wall along x, thickness along y, centred, optional doorway
==================  =========  ======================================================================

:func:`library_mesh` builds any of them by name (cached: the same parameters give the same mesh).
"""
from __future__ import annotations

import functools
import math

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from mks.errors import ConfigError
from mks.sim.primitives import Part, paint, union_mesh

# colours (RGB)
DRILL_YELLOW = (235, 185, 25)
BLACK = (38, 38, 40)
DARK_GREY = (75, 75, 80)
STEEL = (190, 190, 198)
PIPE_GREY = (125, 128, 135)
VALVE_RED = (200, 32, 30)
HOSE_RED = (170, 40, 35)
BRASS = (190, 150, 60)
WOOD = (150, 108, 68)
CONCRETE = (165, 163, 158)
WALL_WHITE = (205, 203, 195)


def _T(xyz=(0.0, 0.0, 0.0), rpy_deg=(0.0, 0.0, 0.0)) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", rpy_deg, degrees=True).as_matrix()
    T[:3, 3] = xyz
    return T


def _along(a, b) -> np.ndarray:
    """Pose of a z-axis primitive centred between points a and b, its axis along b - a."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    axis = (b - a) / np.linalg.norm(b - a)
    R, _ = Rotation.align_vectors([axis], [[0.0, 0.0, 1.0]])
    T = np.eye(4)
    T[:3, :3] = R.as_matrix()
    T[:3, 3] = (a + b) / 2
    return T


def _rod(a, b, radius, color, kind="cylinder", sections=32) -> Part:
    length = float(np.linalg.norm(np.subtract(b, a)))
    return Part(kind, {"radius": radius, "height": length}, _along(a, b), color, sections)


def _box(center, size, color, rpy_deg=(0.0, 0.0, 0.0)) -> Part:
    return Part("box", {"size": list(size)}, _T(center, rpy_deg), color)


def _rest_on_ground(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    mesh.apply_translation([0.0, 0.0, -mesh.bounds[0, 2]])
    return mesh


def drill_parts() -> list[Part]:
    """The cordless drill as primitives (about 0.28 m long, 0.25 m tall, 1.1 kg-class 18 V drill)."""
    z_motor = 0.215
    x_axis = (0.0, 90.0, 0.0)  # turns a z-axis primitive onto x
    handle_bottom, handle_top = (-0.012, 0.0, 0.080), (0.018, 0.0, 0.195)
    chuck_profile = [(0.0, 0.0), (0.023, 0.0), (0.023, 0.012), (0.019, 0.030), (0.012, 0.050), (0.0, 0.050)]
    return [
        _box((0.005, 0.0, 0.035), (0.118, 0.082, 0.070), BLACK),                       # battery pack
        _box((0.010, 0.0, 0.077), (0.110, 0.072, 0.018), DRILL_YELLOW),                # foot above the battery
        _rod(handle_bottom, handle_top, 0.0185, BLACK, kind="capsule"),                # grip, tilted forward
        Part("cylinder", {"radius": 0.034, "height": 0.125}, _T((-0.0025, 0.0, z_motor), x_axis),
             DRILL_YELLOW, 40),                                                        # motor housing
        Part("sphere", {"radius": 0.034}, _T((-0.065, 0.0, z_motor)), DRILL_YELLOW),   # rounded rear cap
        Part("cylinder", {"radius": 0.030, "height": 0.026}, _T((0.073, 0.0, z_motor), x_axis),
             BLACK, 24),                                                               # clutch ring
        Part("revolve", {"profile": chuck_profile}, _T((0.086, 0.0, z_motor), x_axis), DARK_GREY, 32),  # chuck
        _rod((0.130, 0.0, z_motor), (0.185, 0.0, z_motor), 0.004, STEEL, sections=12),  # bit
        _box((0.040, 0.0, 0.168), (0.020, 0.012, 0.030), BLACK, (0.0, 15.0, 0.0)),      # trigger
        _rod((0.010, -0.030, 0.190), (0.010, 0.030, 0.190), 0.006, BLACK, sections=16),  # direction switch
        _box((0.010, 0.046, 0.062), (0.060, 0.008, 0.014), STEEL),                      # belt clip, +y side only
    ]


def drill(*, scale: float = 1.0) -> trimesh.Trimesh:
    """The cordless drill, the ORC target (see :func:`drill_parts`)."""
    return library_mesh("drill", scale=scale)


def valve_wheel_parts(*, wheel_radius: float = 0.12, spokes: int = 3) -> list[Part]:
    """A gate valve on a vertical pipe, its hand wheel facing +x (DRC task 4: locate and close a valve)."""
    zc = 0.40
    x_axis = (0.0, 90.0, 0.0)
    x_wheel = 0.140
    parts = [
        _box((0.0, 0.0, 0.01), (0.18, 0.18, 0.02), PIPE_GREY),                           # base plate
        _rod((0.0, 0.0, 0.015), (0.0, 0.0, 0.56), 0.030, PIPE_GREY),                      # pipe
        Part("sphere", {"radius": 0.058}, _T((0.0, 0.0, zc)), PIPE_GREY),                 # valve body
        _rod((0.0, 0.0, zc), (0.080, 0.0, zc), 0.030, PIPE_GREY, sections=6),             # hex bonnet
        _rod((0.070, 0.0, zc), (x_wheel + 0.02, 0.0, zc), 0.011, STEEL),                  # stem
        Part("cylinder", {"radius": 0.024, "height": 0.032}, _T((x_wheel, 0.0, zc), x_axis), VALVE_RED),  # hub
        Part("torus", {"radius": wheel_radius, "tube": 0.011}, _T((x_wheel, 0.0, zc), x_axis), VALVE_RED, 48),
    ]
    for k in range(spokes):
        a = 2 * math.pi * k / spokes + math.pi / 2
        tip = (x_wheel, wheel_radius * math.cos(a), zc + wheel_radius * math.sin(a))
        parts.append(_rod((x_wheel, 0.0, zc), tip, 0.0075, VALVE_RED, sections=16))
    return parts


def hose_nozzle_parts(*, hose_length: float = 0.25) -> list[Part]:
    """A 1.5-inch fire-hose nozzle (hex coupling, tapered barrel, rubber tip, bail handle) on a hose stub."""
    x_axis = (0.0, 90.0, 0.0)
    r0 = 0.033  # the largest radius: the nozzle's axis height when it lies on a table
    barrel = [(0.0, 0.0), (0.029, 0.0), (0.029, 0.030), (0.025, 0.060), (0.019, 0.125), (0.0, 0.125)]
    return [
        _rod((-hose_length, 0.0, r0), (0.002, 0.0, r0), 0.025, HOSE_RED),                 # hose
        _rod((0.0, 0.0, r0), (0.038, 0.0, r0), r0, BRASS, sections=6),                    # hex coupling
        Part("revolve", {"profile": barrel}, _T((0.036, 0.0, r0), x_axis), BRASS, 40),     # barrel
        _rod((0.150, 0.0, r0), (0.185, 0.0, r0), 0.027, BLACK),                           # rubber bumper tip
        _rod((0.078, -0.033, r0 + 0.004), (0.078, 0.033, r0 + 0.004), 0.006, BLACK, sections=16),  # bail pivot
        _box((0.060, 0.0, r0 + 0.030), (0.070, 0.010, 0.010), BLACK, (0.0, -20.0, 0.0)),  # bail handle
    ]


def door_parts(*, width: float = 0.9, height: float = 2.0, thickness: float = 0.04,
               handle_height: float = 1.0) -> list[Part]:
    """A door leaf with lever handles on both faces and three hinges on the x = 0 edge."""
    x_h = width - 0.08
    t2 = thickness / 2
    parts = [_box((width / 2, 0.0, height / 2), (width, thickness, height), WOOD)]
    for s in (1.0, -1.0):
        parts += [
            _rod((x_h, s * (t2 - 0.002), handle_height), (x_h, s * (t2 + 0.012), handle_height), 0.027, STEEL),
            _rod((x_h, s * t2, handle_height), (x_h, s * (t2 + 0.055), handle_height), 0.009, STEEL),
            _rod((x_h + 0.005, s * (t2 + 0.055), handle_height), (x_h - 0.125, s * (t2 + 0.055), handle_height),
                 0.010, STEEL, kind="capsule"),
        ]
    for z in (0.25, height / 2, height - 0.25):
        parts.append(_rod((0.0, t2, z - 0.05), (0.0, t2, z + 0.05), 0.009, STEEL, sections=16))
    return parts


DEBRIS_KINDS = ("cinder", "brick", "lumber", "slab")


def debris_block_parts(*, kind: str = "cinder", seed: int = 0) -> list[Part]:
    """One piece of rubble; ``kind`` is one of :data:`DEBRIS_KINDS` or ``"random"`` (picked by ``seed``).

    Sizes: cinder block 0.39 x 0.19 x 0.19 m with two cores, brick 0.215 x 0.1025 x 0.065 m, lumber a 2x4 of
    0.4-0.9 m and a concrete slab of 0.3-0.6 x 0.2-0.4 x 0.05-0.1 m (both drawn from ``seed``).
    """
    rng = np.random.default_rng(seed)
    if kind == "random":
        kind = DEBRIS_KINDS[int(rng.integers(len(DEBRIS_KINDS)))]
    if kind == "cinder":
        L, W, H, wall, web = 0.390, 0.190, 0.190, 0.032, 0.026
        parts = [_box((0.0, s * (W / 2 - wall / 2), H / 2), (L, wall, H), CONCRETE) for s in (1, -1)]
        # webs reach into the shells and stop short of the faces, as in a real block
        for x in (-(L - web) / 2, 0.0, (L - web) / 2):
            parts.append(_box((x, 0.0, (0.010 + H - 0.015) / 2), (web, W - 0.03, H - 0.025), CONCRETE))
        return parts
    if kind == "brick":
        return [_box((0.0, 0.0, 0.0325), (0.215, 0.1025, 0.065), (160, 70, 50))]
    if kind == "lumber":
        L = float(rng.uniform(0.4, 0.9))
        return [_box((0.0, 0.0, 0.019), (L, 0.089, 0.038), WOOD)]
    if kind == "slab":
        size = (float(rng.uniform(0.3, 0.6)), float(rng.uniform(0.2, 0.4)), float(rng.uniform(0.05, 0.1)))
        return [_box((0.0, 0.0, size[2] / 2), size, CONCRETE)]
    raise ConfigError(f"debris_block: kind must be one of {', '.join(DEBRIS_KINDS)}, got {kind!r}")


def stairs_mesh(*, steps: int = 4, rise: float = 0.18, run: float = 0.28, width: float = 0.9) -> trimesh.Trimesh:
    """Solid stairs: the step profile in the x-z plane, extruded over ``width`` along y (one closed mesh)."""
    if not (isinstance(steps, int) and steps >= 1):
        raise ConfigError(f"stairs: steps must be a positive integer, got {steps!r}")
    for key, v in (("rise", rise), ("run", run), ("width", width)):
        if not (v > 0 and math.isfinite(v)):
            raise ConfigError(f"stairs: {key} must be a positive number of metres, got {v!r}")
    # 2-D triangulation of the profile: one column per step, fanned from its top-right corner
    verts: list[tuple[float, float]] = []
    index: dict[tuple[float, float], int] = {}

    def vid(p):
        if p not in index:
            index[p] = len(verts)
            verts.append(p)
        return index[p]

    faces = []
    for i in range(steps):
        x0, x1, top = i * run, (i + 1) * run, (i + 1) * rise
        ring = [(x1, top), (x0, top)] + ([(x0, i * rise)] if i else []) + [(x0, 0.0), (x1, 0.0)]
        ids = [vid(p) for p in ring]
        faces += [(ids[0], ids[k], ids[k + 1]) for k in range(1, len(ids) - 1)]
    v2 = np.asarray(verts, dtype=np.float64)
    f2 = np.asarray(faces, dtype=np.int64)
    # extrude_triangulation wants counter-clockwise triangles in its xy plane
    a, b, c = v2[f2[:, 0]], v2[f2[:, 1]], v2[f2[:, 2]]
    cw = ((b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])) < 0
    f2[cw] = f2[cw][:, ::-1]
    m = trimesh.creation.extrude_triangulation(v2, f2, height=width)
    # profile (x, z) lies in the extrusion's (x, y); extrusion axis becomes y, centred
    T = np.array([[1, 0, 0, 0], [0, 0, -1, width / 2], [0, 1, 0, 0], [0, 0, 0, 1]], dtype=np.float64)
    m.apply_transform(T)
    return paint(m, CONCRETE)


def table_parts(*, size=(1.2, 0.8), height: float = 0.75, top: float = 0.04, leg: float = 0.05) -> list[Part]:
    """A table: a top slab on four square legs, the legs set in 3 cm from the edges."""
    sx, sy = size
    parts = [_box((0.0, 0.0, height - top / 2), (sx, sy, top), WOOD)]
    for cx in (sx / 2 - 0.03 - leg / 2, -(sx / 2 - 0.03 - leg / 2)):
        for cy in (sy / 2 - 0.03 - leg / 2, -(sy / 2 - 0.03 - leg / 2)):
            # legs reach 5 mm into the top so that their upper faces are hidden and dropped
            parts.append(_box((cx, cy, (height - top + 0.005) / 2), (leg, leg, height - top + 0.005), DARK_GREY))
    return parts


def wall_parts(*, size=(4.0, 0.15, 2.5), doorway: tuple | None = None) -> list[Part]:
    """A wall along x; ``doorway = (x_centre, width, height)`` leaves an opening on the floor."""
    L, T, H = size
    if doorway is None:
        return [_box((0.0, 0.0, H / 2), (L, T, H), WALL_WHITE)]
    xc, w, h = doorway
    if not (-L / 2 < xc - w / 2 and xc + w / 2 < L / 2 and 0 < h < H):
        raise ConfigError(f"wall: doorway {doorway} does not fit in a wall of size {size}")
    left = (xc - w / 2) - (-L / 2)
    right = L / 2 - (xc + w / 2)
    return [
        _box((-L / 2 + left / 2, 0.0, H / 2), (left, T, H), WALL_WHITE),
        _box((L / 2 - right / 2, 0.0, H / 2), (right, T, H), WALL_WHITE),
        _box((xc, 0.0, h + (H - h) / 2), (w + 0.01, T, H - h), WALL_WHITE),
    ]


# name -> (builder of parts or mesh, default class, union edge length)
_LIBRARY = {
    "drill": (drill_parts, "drill", 0.006),
    "valve_wheel": (valve_wheel_parts, "valve", 0.010),
    "hose_nozzle": (hose_nozzle_parts, "hose_nozzle", 0.008),
    "door": (door_parts, "door", 0.10),
    "debris_block": (debris_block_parts, "debris", 0.02),
    "stairs": (stairs_mesh, "stairs", None),
    "table": (table_parts, "table", 0.05),
    "wall": (wall_parts, "wall", 0.10),
}


def library_names() -> list[str]:
    """Names of the procedural objects."""
    return list(_LIBRARY)


def library_class(name: str) -> str:
    """The default class of a procedural object."""
    _check_name(name)
    return _LIBRARY[name][1]


def _check_name(name: str) -> None:
    if name not in _LIBRARY:
        raise ConfigError(f"unknown library object {name!r}; known: {', '.join(_LIBRARY)}")


def _freeze(v):
    if isinstance(v, (list, tuple, np.ndarray)):
        return tuple(_freeze(x) for x in v)
    return v


@functools.lru_cache(maxsize=64)
def _build(name: str, frozen: tuple, scale: float) -> trimesh.Trimesh:
    builder, _, edge = _LIBRARY[name]
    params = dict(frozen)
    try:
        out = builder(**params)
    except TypeError as exc:
        raise ConfigError(f"library object {name!r}: bad parameters {sorted(params)}: {exc}") from None
    mesh = out if isinstance(out, trimesh.Trimesh) else union_mesh(out, max_edge=edge)
    _rest_on_ground(mesh)
    if scale != 1.0:
        mesh.apply_scale(scale)
    return mesh


def library_mesh(name: str, *, scale: float = 1.0, **params) -> trimesh.Trimesh:
    """A procedural object by name, in its model frame (a fresh copy; the build is cached).

    Parameters
    ----------
    name : str
        One of :func:`library_names`.
    scale : float
        Uniform scale factor (1 = real size).
    **params
        The builder's keyword arguments (e.g. ``steps=5`` for ``stairs``, ``kind="brick"`` for ``debris_block``).
    """
    _check_name(name)
    if not (isinstance(scale, (int, float)) and scale > 0 and math.isfinite(scale)):
        raise ConfigError(f"library object {name!r}: scale must be a positive number, got {scale!r}")
    frozen = tuple(sorted((k, _freeze(v)) for k, v in params.items()))
    return _build(name, frozen, float(scale)).copy()
