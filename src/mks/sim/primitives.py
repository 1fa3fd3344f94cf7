"""Primitive solids as triangle meshes, with exact inside tests, and their surface union.

Every primitive is built in its own frame (metres):

- ``plane``: a rectangle ``size = (sx, sy)`` in z = 0, normal +z (a surface, not a solid);
- ``box``: extents ``size = (sx, sy, sz)``, centred on the origin;
- ``cylinder``: ``radius``, ``height``, axis z, centred;
- ``sphere``: ``radius``, centred;
- ``cone``: ``radius``, ``height``, base disc in z = 0, apex at z = height;
- ``torus``: major ``radius`` and ``tube`` radius, axis z, centred;
- ``capsule``: ``radius``, ``height`` (length of the straight part), axis z, centred;
- ``revolve``: a lathe ``profile`` of (r, z) points from the axis back to the axis, revolved about z.

A :class:`Part` is a primitive with a pose and a colour. :func:`union_mesh` joins parts into one surface: it keeps
only the faces that lie outside every other part, so that the result has no hidden inner faces (which would be
sampled into a PPF model but never seen by a sensor). The inside tests are analytic, not ray-based, so they are
exact and fast.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np
import trimesh

from mks.errors import ConfigError
from mks.transform import check_transform, invert, transform_points

PRIMITIVES = ("plane", "box", "cylinder", "sphere", "cone", "torus", "capsule", "revolve")
DEFAULT_COLOR = (180, 180, 180)


def _positive(kind: str, **values: float) -> None:
    for key, v in values.items():
        if not (isinstance(v, (int, float, np.floating, np.integer)) and np.isfinite(v) and v > 0):
            raise ConfigError(f"{kind}: {key} must be a positive number of metres, got {v!r}")


@dataclasses.dataclass(frozen=True, eq=False)
class Part:
    """One primitive solid with a pose in its object's frame.

    Parameters
    ----------
    kind : str
        One of :data:`PRIMITIVES`.
    params : dict
        The kind's dimensions in metres (see the module docstring): ``size``, ``radius``, ``height``, ``tube``,
        ``profile``.
    T : array_like, shape (4, 4)
        Pose of the primitive in the object frame, ``T_object_part``.
    color : (int, int, int)
        RGB, 0-255.
    sections : int
        Facets around round primitives; more is smoother and slower to ray-cast.
    """

    kind: str
    params: dict
    T: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(4))
    color: tuple = DEFAULT_COLOR
    sections: int = 48

    def __post_init__(self):
        if self.kind not in PRIMITIVES:
            raise ConfigError(f"unknown primitive {self.kind!r}; expected one of {', '.join(PRIMITIVES)}")
        object.__setattr__(self, "T", check_transform(self.T, f"{self.kind} pose"))
        _check_params(self.kind, self.params)

    def mesh(self) -> trimesh.Trimesh:
        """The part's surface in the object frame, with face colours."""
        m = primitive_mesh(self.kind, sections=self.sections, fine=True, **self.params)
        m.apply_transform(self.T)
        paint(m, self.color)
        return m

    def contains(self, points: np.ndarray, *, margin: float = 1e-6) -> np.ndarray:
        """Points (N, 3) in the object frame that lie inside the solid by more than ``margin``; (N,) bool."""
        q = transform_points(invert(self.T), np.asarray(points, dtype=np.float64))
        return primitive_contains(self.kind, q, margin=margin, **self.params)


def _check_params(kind: str, p: dict) -> None:
    need = {
        "plane": ("size",), "box": ("size",), "cylinder": ("radius", "height"), "sphere": ("radius",),
        "cone": ("radius", "height"), "torus": ("radius", "tube"), "capsule": ("radius", "height"),
        "revolve": ("profile",),
    }[kind]
    missing = [k for k in need if k not in p]
    extra = sorted(set(p) - set(need))
    if missing:
        raise ConfigError(f"{kind}: missing key(s) {', '.join(missing)}")
    if extra:
        raise ConfigError(f"{kind}: unknown key(s) {', '.join(extra)}; expected {', '.join(need)}")
    if kind in ("plane", "box"):
        size = p["size"]
        n = 2 if kind == "plane" else 3
        if not isinstance(size, (list, tuple, np.ndarray)) or len(size) != n:
            raise ConfigError(f"{kind}: size must be {n} numbers (metres), got {size!r}")
        _positive(kind, **{f"size[{i}]": v for i, v in enumerate(size)})
    elif kind == "revolve":
        prof = np.asarray(p["profile"], dtype=np.float64)
        if prof.ndim != 2 or prof.shape[1] != 2 or len(prof) < 3 or not np.isfinite(prof).all():
            raise ConfigError("revolve: profile must be at least 3 finite (r, z) points")
        if (prof[:, 0] < 0).any() or prof[0, 0] != 0 or prof[-1, 0] != 0:
            raise ConfigError("revolve: profile radii must be >= 0 and start and end on the axis (r = 0)")
    else:
        _positive(kind, **{k: p[k] for k in need})
        if kind == "torus" and p["tube"] >= p["radius"]:
            raise ConfigError(f"torus: tube ({p['tube']}) must be smaller than radius ({p['radius']})")


def primitive_mesh(kind: str, *, sections: int = 48, fine: bool = False, **params) -> trimesh.Trimesh:
    """A primitive's surface in its own frame (see the module docstring for the conventions).

    ``fine`` splits the sides of round primitives into near-square faces (needed by :func:`union_mesh`);
    otherwise they are single long facets, fewer triangles for the ray caster.
    """
    _check_params(kind, params)
    if kind == "plane":
        sx, sy = (float(v) / 2 for v in params["size"])
        v = np.array([[-sx, -sy, 0], [sx, -sy, 0], [sx, sy, 0], [-sx, sy, 0]], dtype=np.float64)
        return trimesh.Trimesh(v, np.array([[0, 1, 2], [0, 2, 3]]), process=False)
    if kind == "box":
        return trimesh.creation.box(extents=[float(v) for v in params["size"]])
    if kind == "cylinder":
        r, h = params["radius"], params["height"]
        return _lathe([(0.0, -h / 2), (r, -h / 2), (r, h / 2), (0.0, h / 2)], sections, fine)
    if kind == "sphere":
        # An icosphere has near-uniform triangles; 4 subdivisions keep the chord error below 0.1 % of the radius.
        return trimesh.creation.icosphere(subdivisions=4 if sections >= 32 else 3, radius=params["radius"])
    if kind == "cone":
        r, h = params["radius"], params["height"]
        return _lathe([(0.0, 0.0), (r, 0.0), (0.0, h)], sections, fine)
    if kind == "torus":
        return trimesh.creation.torus(params["radius"], params["tube"], major_sections=2 * sections,
                                      minor_sections=max(12, sections // 2))
    if kind == "capsule":
        r, h = params["radius"], params["height"]
        a = np.linspace(-np.pi / 2, np.pi / 2, max(4, sections // 4) + 1)
        lower = [(r * np.cos(t), -h / 2 + r * np.sin(t)) for t in a if t <= 0]
        upper = [(r * np.cos(t), h / 2 + r * np.sin(t)) for t in a if t >= 0]
        return _lathe(lower + upper, sections, fine)
    return _lathe([tuple(p) for p in params["profile"]], sections, fine)


def _lathe(profile: list[tuple[float, float]], sections: int, fine: bool = True) -> trimesh.Trimesh:
    """Revolve an (r, z) outline about z; ``fine`` splits its segments so that the side faces are near-square.

    Near-square faces matter for :func:`union_mesh`, which splits faces along seams: long slivers would multiply.
    """
    prof = np.asarray(profile, dtype=np.float64)
    if _signed_area(prof) < 0:
        prof = prof[::-1]  # revolve wants a counter-clockwise (r, z) outline for outward normals
    step = 2 * np.pi * max(float(prof[:, 0].max()), 1e-9) / sections if fine else np.inf
    pts = [prof[0]]
    for a, b in zip(prof[:-1], prof[1:]):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        pts += [a + (b - a) * k / n for k in range(1, n + 1)]
    return trimesh.creation.revolve(np.asarray(pts), sections=sections)


def _signed_area(poly: np.ndarray) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def primitive_contains(kind: str, q: np.ndarray, *, margin: float = 1e-6, **params) -> np.ndarray:
    """Points (N, 3) in the primitive's frame strictly inside it by more than ``margin``; (N,) bool."""
    x, y, z = q[:, 0], q[:, 1], q[:, 2]
    if kind == "plane":
        return np.zeros(len(q), dtype=bool)
    if kind == "box":
        half = np.asarray(params["size"], dtype=np.float64) / 2 - margin
        return np.all(np.abs(q) < half, axis=1)
    r_xy = np.hypot(x, y)
    if kind == "cylinder":
        return (r_xy < params["radius"] - margin) & (np.abs(z) < params["height"] / 2 - margin)
    if kind == "sphere":
        return np.linalg.norm(q, axis=1) < params["radius"] - margin
    if kind == "cone":
        R, h = params["radius"], params["height"]
        # distance to the slanted side, measured perpendicular to it
        side = (R * (1 - z / h) - r_xy) * h / np.hypot(R, h)
        return (z > margin) & (side > margin)
    if kind == "torus":
        return np.hypot(r_xy - params["radius"], z) < params["tube"] - margin
    if kind == "capsule":
        zc = np.clip(z, -params["height"] / 2, params["height"] / 2)
        return np.hypot(r_xy, z - zc) < params["radius"] - margin
    prof = np.asarray(params["profile"], dtype=np.float64)
    rz = np.column_stack([r_xy, z])
    inside = _point_in_polygon(rz, prof)
    if margin > 0:
        inside &= _distance_to_polyline(rz, prof, closed=True) > margin
    elif margin < 0:
        inside |= _distance_to_polyline(rz, prof, closed=True) < -margin
    return inside


def _point_in_polygon(pts: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd rule, vectorised over points and edges."""
    a = poly
    b = np.roll(poly, -1, axis=0)
    px, py = pts[:, 0:1], pts[:, 1:2]
    crosses = (a[:, 1] > py) != (b[:, 1] > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        x_at = a[:, 0] + (py - a[:, 1]) * (b[:, 0] - a[:, 0]) / (b[:, 1] - a[:, 1])
    return (np.count_nonzero(crosses & (px < x_at), axis=1) % 2) == 1


def _distance_to_polyline(pts: np.ndarray, poly: np.ndarray, *, closed: bool) -> np.ndarray:
    a = poly
    b = np.roll(poly, -1, axis=0) if closed else poly[1:]
    a = a[: len(b)]
    ab = b - a
    L2 = np.maximum((ab ** 2).sum(axis=1), 1e-300)
    t = np.clip(((pts[:, None, :] - a) * ab).sum(axis=2) / L2, 0, 1)
    proj = a + t[..., None] * ab
    return np.sqrt(((pts[:, None, :] - proj) ** 2).sum(axis=2)).min(axis=1)


def paint(mesh: trimesh.Trimesh, color: Sequence[int]) -> trimesh.Trimesh:
    """Give every face of ``mesh`` one RGB colour (in place); returns the mesh."""
    rgb = np.asarray(color, dtype=np.float64)
    if rgb.shape != (3,) or not np.isfinite(rgb).all() or (rgb < 0).any() or (rgb > 255).any():
        raise ConfigError(f"color must be 3 integers in 0..255, got {color!r}")
    rgba = np.empty((len(mesh.faces), 4), dtype=np.uint8)
    rgba[:, :3] = np.round(rgb).astype(np.uint8)
    rgba[:, 3] = 255
    mesh.visual = trimesh.visual.ColorVisuals(mesh, face_colors=rgba)
    return mesh


def face_rgb(mesh: trimesh.Trimesh, default: Sequence[int] = DEFAULT_COLOR) -> np.ndarray:
    """Per-face RGB colours (F, 3) uint8 of a mesh; ``default`` where the mesh carries no face colours."""
    vis = mesh.visual
    if isinstance(vis, trimesh.visual.ColorVisuals) and vis.kind == "face":
        return np.asarray(vis.face_colors[:, :3], dtype=np.uint8)
    if isinstance(vis, trimesh.visual.ColorVisuals) and vis.kind == "vertex":
        vc = np.asarray(vis.vertex_colors[:, :3], dtype=np.float64)
        return np.round(vc[mesh.faces].mean(axis=1)).astype(np.uint8)
    return np.tile(np.asarray(default, dtype=np.uint8), (len(mesh.faces), 1))


def union_mesh(parts: Sequence[Part], *, max_edge: float | None = None, margin: float = 1e-6) -> trimesh.Trimesh:
    """The outer surface of a union of parts, as one mesh with face colours.

    Each part's surface is split into triangles no longer than ``max_edge`` (so that the cut along another part
    follows it closely), and a face is dropped when its centroid lies inside another part. The result has no inner
    faces; along the seams it has gaps no wider than ``max_edge``, invisible to the simulated sensors.

    Parameters
    ----------
    parts : sequence of Part
    max_edge : float, optional
        Longest triangle edge in metres; default 1/40 of the union's bounding-box diagonal.
    margin : float
        A centroid this close to another part's surface counts as outside it.
    """
    if not parts:
        raise ConfigError("union_mesh needs at least one part")
    meshes = [p.mesh() for p in parts]
    if max_edge is None:
        lo = np.min([m.bounds[0] for m in meshes], axis=0)
        hi = np.max([m.bounds[1] for m in meshes], axis=0)
        max_edge = float(np.linalg.norm(hi - lo)) / 40
    if len(parts) == 1:
        return meshes[0]
    boxes = [m.bounds for m in meshes]
    kept = []
    for i, (part, m) in enumerate(zip(parts, meshes)):
        others = [j for j in range(len(parts)) if j != i and parts[j].kind != "plane"
                  and _boxes_overlap(boxes[i], boxes[j], margin)]
        tri = m.vertices[m.faces]
        lo, hi = tri.min(axis=1), tri.max(axis=1)
        # only faces that may cross another part need the fine split; the rest stay as built
        near = np.zeros(len(m.faces), dtype=bool)
        for j in others:
            near |= np.all((lo <= boxes[j][1] + margin) & (hi >= boxes[j][0] - margin), axis=1)
        colors = np.asarray(m.visual.face_colors)
        v, f, idx = trimesh.remesh.subdivide_to_size(m.vertices, m.faces[near], max_edge=max_edge, max_iter=12,
                                                     return_index=True)
        f = np.vstack([f, m.faces[~near] + len(v)])
        v = np.vstack([v, m.vertices])
        colors = np.vstack([colors[near][idx], colors[~near]])
        centroids = v[f].mean(axis=1)
        normals = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        normals /= np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
        hidden = np.zeros(len(f), dtype=bool)
        for j in others:
            hidden |= _hidden_by(parts[j], centroids, normals, margin, keep_coplanar=j > i)
        sub = trimesh.Trimesh(v, f[~hidden], process=False)
        sub.visual = trimesh.visual.ColorVisuals(sub, face_colors=colors[~hidden])
        sub.remove_unreferenced_vertices()
        kept.append(sub)
    out = trimesh.util.concatenate(kept)
    out.merge_vertices()
    return out


def _hidden_by(other: Part, c: np.ndarray, n: np.ndarray, margin: float, *, keep_coplanar: bool) -> np.ndarray:
    """Faces (centroids ``c``, unit normals ``n``) that ``other`` hides: inside it, lying against one of its faces,
    or (when not ``keep_coplanar``) duplicating one of its faces in the same plane and orientation."""
    hidden = other.contains(c, margin=margin)
    boundary = ~hidden & other.contains(c, margin=-margin)
    if boundary.any():
        step = max(100 * margin, 1e-5)
        cb, nb = c[boundary], n[boundary]
        out_in = other.contains(cb + step * nb, margin=0.0)   # facing into the other part: a contact face
        in_in = other.contains(cb - step * nb, margin=0.0)    # backed by the other part: a coplanar duplicate
        hidden[np.flatnonzero(boundary)] = out_in | (in_in & ~keep_coplanar)
    return hidden


def _boxes_overlap(a: np.ndarray, b: np.ndarray, margin: float) -> bool:
    return bool(np.all(a[0] <= b[1] + margin) and np.all(b[0] <= a[1] + margin))
