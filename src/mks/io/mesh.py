"""Triangle meshes (OBJ, STL, PLY, OFF, ...) through trimesh, and area-weighted surface sampling into frames.

trimesh already reads these formats well (and triangulates polygons), so mks only wraps it: errors become
:class:`~mks.errors.FormatError` naming the file, and a file without triangles is rejected.
"""
from __future__ import annotations

import os

import numpy as np

from mks.errors import FormatError, InputError
from mks.frame import Frame
from mks.io._common import check_input_path
from mks.io.limits import current_limits

MESH_EXTENSIONS = (".obj", ".stl", ".ply", ".off", ".glb", ".gltf")


def read_mesh(path: str | os.PathLike, *, process: bool = False):
    """Load a triangle mesh.

    Parameters
    ----------
    path : path-like
        OBJ, STL, PLY, OFF (or any format trimesh reads). Several geometries in one file are merged.
    process : bool
        Let trimesh merge duplicate vertices and drop degenerate faces. Off by default, so vertex order and
        count are the file's.

    Returns
    -------
    trimesh.Trimesh
        Vertices in the file's units.

    Raises
    ------
    FormatError
        If trimesh cannot read the file or it holds no triangles.
    """
    import trimesh

    p = check_input_path(path)
    if p.stat().st_size == 0:
        raise FormatError(p, "file is empty")
    try:
        mesh = trimesh.load(p, force="mesh", process=process)
    except Exception as exc:  # trimesh raises many types (ValueError, KeyError, IndexError, ...) on bad files
        raise FormatError(p, f"cannot read mesh: {type(exc).__name__}: {exc}") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise FormatError(p, "holds no triangles (a point cloud? read it with mks.io.read)")
    check_mesh(mesh, p)
    return mesh


def check_mesh(mesh, path) -> None:
    """Validate what a mesh file supplied: vertex and face shapes, face indices, finite values, sizes, and a
    surface of non-zero area.

    Raises
    ------
    FormatError
        Naming the file and what is wrong (a short ``v`` line gives vertices that are not (N, 3); all vertices at
        one point give a degenerate mesh).
    """
    lim = current_limits()
    v = np.asarray(mesh.vertices)
    f = np.asarray(mesh.faces)
    if v.ndim != 2 or v.shape[1] != 3:
        raise FormatError(path, f"mesh vertices have shape {v.shape}, expected (N, 3) (a vertex line with fewer "
                          "than 3 coordinates?)")
    if f.ndim != 2 or f.shape[1] != 3 or f.dtype.kind not in "iu":
        raise FormatError(path, f"mesh faces have shape {f.shape} ({f.dtype}), expected (M, 3) integers")
    if len(v) > lim.max_points or len(f) > lim.max_faces:
        raise FormatError(path, f"mesh has {len(v)} vertices and {len(f)} faces, more than the limits "
                          f"(ReadLimits.max_points {lim.max_points}, max_faces {lim.max_faces})")
    if f.size and (int(f.min()) < 0 or int(f.max()) >= len(v)):
        raise FormatError(path, f"face vertex index out of range for {len(v)} vertices "
                          f"(indices {int(f.min())}..{int(f.max())})")
    if not np.all(np.isfinite(v)):
        raise FormatError(path, "mesh vertices hold NaN or inf")
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    area = 0.5 * np.linalg.norm(np.cross(b - a, c - a), axis=1).sum()
    if not np.isfinite(area):
        raise FormatError(path, "mesh coordinates are too large: its surface area overflows float64")
    if not area > 0:
        raise FormatError(path, f"degenerate mesh: its {len(f)} faces have no surface area (all vertices on one "
                          "point or line?)")


def sample_mesh(mesh, n_points: int, *, seed: int = 0, dtype=np.float32, frame_id: str = "",
                with_face_index: bool = False) -> Frame:
    """Sample points uniformly over a mesh's surface (area-weighted), each with its face's normal.

    Parameters
    ----------
    mesh : trimesh.Trimesh
    n_points : int
        Number of samples (>= 0).
    seed : int
        Seed of the random generator; equal seeds give equal samples.
    dtype : numpy dtype
        Float dtype of locations and normals.
    frame_id : str
        Coordinate frame of the result.
    with_face_index : bool
        Add an int32 field ``face`` with the face each point lies on.

    Returns
    -------
    Frame
        ``n_points`` rows with ``x y z`` (mesh units) and unit ``normal_x normal_y normal_z``.
    """
    import trimesh

    if not isinstance(mesh, trimesh.Trimesh):
        raise InputError(f"sample_mesh needs a trimesh.Trimesh, got {type(mesh).__name__}")
    if int(n_points) != n_points or n_points < 0:
        raise InputError(f"n_points must be a non-negative integer, got {n_points!r}")
    n_points = int(n_points)
    if len(mesh.faces) == 0 or not mesh.area > 0:
        raise InputError("cannot sample a mesh of zero surface area")
    pts, face = trimesh.sample.sample_surface(mesh, n_points, seed=seed)
    normals = np.asarray(mesh.face_normals)[face]
    fields = {"face": face.astype(np.int32)} if with_face_index else {}
    return Frame.from_xyz(np.asarray(pts, dtype=dtype), normals=normals.astype(dtype), fields=fields,
                          frame_id=frame_id, meta={"format": "mesh-sample", "seed": seed})
