"""The trained PPF model: subsampled oriented points, the pair table, and save/load as NPZ (no pickle)."""
from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path

import numpy as np

from mks.errors import ConfigError, FormatError, InputError
from mks.models.ppf.cloud import OrientedCloud, prepare_cloud
from mks.models.descriptors import segment_extent
from mks.models.ppf.table import PairTable, build_pair_table
from mks.models.ppf.verify import view_coverage

FORMAT = "mks-ppf-model"
#: Largest dense key lookup table (4 bytes per possible feature key) a loaded model file may ask for.
MAX_KEY_TABLE_BYTES = 2**30
VERSION = 1


@dataclasses.dataclass(frozen=True)
class ModelSettings:
    """How a model is sampled and hashed (stored with the model; the scene is sampled the same way).

    Parameters
    ----------
    sampling_step : float
        PPF sampling step and distance bin, relative to the model diameter (Drost's tau_d).
    angle_bins : int
        Bins over [0, pi] for each feature angle.
    min_normal_angle_deg : float
        Pairs with normals closer than this are neither stored nor voted (flat patches).
    normal_cluster_deg : float
        Within a voxel, normals farther apart than this keep separate points (edges keep both faces).
    dense_fraction : float
        Voxel edge of the dense level (ICP and verification), relative to the sampling step.
    normal_radius : float
        PCA radius for estimated normals, relative to the sampling step.
    mesh_samples_per_voxel : float
        Surface samples drawn from a mesh per dense voxel area.
    max_bin_pairs : int
        At most this many model pairs per feature key (see :func:`build_pair_table`).
    """

    sampling_step: float = 0.05
    angle_bins: int = 30
    min_normal_angle_deg: float = 25.0
    normal_cluster_deg: float = 30.0
    dense_fraction: float = 0.5
    normal_radius: float = 1.0
    mesh_samples_per_voxel: float = 4.0
    max_bin_pairs: int = 256

    def __post_init__(self):
        if not 0 < self.sampling_step <= 0.5:
            raise ConfigError(f"sampling_step must be in (0, 0.5], got {self.sampling_step}")
        if int(self.angle_bins) != self.angle_bins or not 4 <= self.angle_bins <= 180:
            raise ConfigError(f"angle_bins must be an integer in [4, 180], got {self.angle_bins}")
        if not 0 <= self.min_normal_angle_deg < 90:
            raise ConfigError(f"min_normal_angle_deg must be in [0, 90), got {self.min_normal_angle_deg}")
        if not 0 < self.normal_cluster_deg <= 180:
            raise ConfigError(f"normal_cluster_deg must be in (0, 180], got {self.normal_cluster_deg}")
        if not 0 < self.dense_fraction <= 1:
            raise ConfigError(f"dense_fraction must be in (0, 1], got {self.dense_fraction}")
        if not self.normal_radius > 0:
            raise ConfigError(f"normal_radius must be positive, got {self.normal_radius}")
        if int(self.max_bin_pairs) != self.max_bin_pairs or self.max_bin_pairs < 1:
            raise ConfigError(f"max_bin_pairs must be a positive integer, got {self.max_bin_pairs}")
        if not self.mesh_samples_per_voxel > 0:
            raise ConfigError(f"mesh_samples_per_voxel must be positive, got {self.mesh_samples_per_voxel}")


@dataclasses.dataclass(frozen=True)
class PPFModel:
    """A trained model.

    Attributes
    ----------
    points, normals : ndarray, shape (M, 3)
        PPF-level model points (metres, model frame) and unit normals; the table indexes these.
    dense_points, dense_normals : ndarray, shape (D, 3)
        Dense level, for ICP and verification.
    diameter : float
        Largest distance between two model points, metres.
    coverage : float
        Largest fraction of the dense model visible from one viewpoint (:func:`view_coverage`).
    table : PairTable
        Quantized features -> model pairs.
    settings : ModelSettings
    """

    points: np.ndarray
    normals: np.ndarray
    dense_points: np.ndarray
    dense_normals: np.ndarray
    diameter: float
    coverage: float
    table: PairTable
    settings: ModelSettings

    @property
    def step(self) -> float:
        """Sampling step and distance bin, metres."""
        return self.settings.sampling_step * self.diameter

    @property
    def centroid(self) -> np.ndarray:
        return self.dense_points.mean(axis=0)

    # ------------------------------------------------------------------------------------------ training
    @classmethod
    def from_cloud(cls, cloud: OrientedCloud, diameter: float, settings: ModelSettings) -> "PPFModel":
        """Hash an already prepared cloud."""
        step = settings.sampling_step * diameter
        table = build_pair_table(cloud.points, cloud.normals, distance_step=step,
                                 distance_bins=int(np.floor(1.0 / settings.sampling_step)) + 1,
                                 angle_bins=settings.angle_bins,
                                 min_normal_angle=np.radians(settings.min_normal_angle_deg),
                                 max_bin_pairs=int(settings.max_bin_pairs))
        coverage = view_coverage(cloud.dense_points, cloud.dense_normals, step)
        return cls(cloud.points, cloud.normals, cloud.dense_points, cloud.dense_normals, float(diameter), coverage,
                   table, settings)

    @classmethod
    def from_points(cls, points: np.ndarray, normals: np.ndarray | None = None, *,
                    settings: ModelSettings | None = None, viewpoint: np.ndarray | None = None,
                    orient: bool = True) -> "PPFModel":
        """Train from a cloud (N, 3) with optional normals (N, 3); normals are estimated when missing."""
        settings = settings or ModelSettings()
        p = np.asarray(points, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3:
            raise InputError(f"model points must have shape (N, 3), got {p.shape}")
        finite = p[np.isfinite(p).all(axis=1)]
        if len(finite) < 10:
            raise InputError(f"a model needs at least 10 finite points, got {len(finite)}")
        diameter = segment_extent(finite)
        if not diameter > 0:
            raise InputError("the model points all coincide: its diameter is 0")
        step = settings.sampling_step * diameter
        cloud = prepare_cloud(p, normals, step=step, dense_fraction=settings.dense_fraction,
                              normal_radius=settings.normal_radius * step,
                              normal_cluster_deg=settings.normal_cluster_deg, viewpoint=viewpoint, orient=orient)
        return cls.from_cloud(cloud, diameter, settings)

    @classmethod
    def from_mesh(cls, mesh, *, settings: ModelSettings | None = None, seed: int = 0) -> "PPFModel":
        """Train from a triangle mesh (``trimesh.Trimesh``), sampled by area with face normals."""
        settings = settings or ModelSettings()
        vertices = np.asarray(getattr(mesh, "vertices", np.zeros((0, 3))), dtype=np.float64)
        if len(vertices) < 3 or len(getattr(mesh, "faces", ())) == 0:
            raise InputError("the model mesh has no triangles")
        diameter = segment_extent(vertices)
        step = settings.sampling_step * diameter
        dense = step * settings.dense_fraction
        n = int(np.clip(settings.mesh_samples_per_voxel * float(mesh.area) / dense ** 2, 2000, 500_000))
        points, normals = _sample_mesh(mesh, n, seed)
        cloud = prepare_cloud(points, normals, step=step, dense_fraction=settings.dense_fraction,
                              normal_radius=settings.normal_radius * step,
                              normal_cluster_deg=settings.normal_cluster_deg, viewpoint=None, orient=False)
        return cls.from_cloud(cloud, diameter, settings)

    def scaled(self, factor: float) -> "PPFModel":
        """The same model in other units (``factor`` 0.001 turns millimetres into metres)."""
        if not factor > 0:
            raise ConfigError(f"model scale must be positive, got {factor}")
        return dataclasses.replace(self, points=self.points * factor, dense_points=self.dense_points * factor,
                                   diameter=self.diameter * factor,
                                   table=self.table.with_distance_step(self.table.distance_step * factor))

    # ------------------------------------------------------------------------------------------ files
    def save(self, path: str | os.PathLike) -> None:
        """Write the model as an uncompressed NPZ of plain arrays and a JSON header."""
        header = {"format": FORMAT, "version": VERSION, "diameter": self.diameter, "coverage": self.coverage,
                  "settings": dataclasses.asdict(self.settings),
                  "distance_step": self.table.distance_step, "distance_bins": self.table.distance_bins}
        from mks.io.atomic import atomic_writer

        with atomic_writer(path, force=True) as fh:  # callers check for an existing file; no partial model
            np.savez(fh, header=np.array(json.dumps(header)), points=self.points, normals=self.normals,
                     dense_points=self.dense_points, dense_normals=self.dense_normals,
                     table_keys=self.table.keys, table_offsets=self.table.offsets,
                     table_reference=self.table.reference, table_phi=self.table.phi)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "PPFModel":
        """Read a model written by :meth:`save`; a file that is not one raises :class:`FormatError`.

        Everything the file supplies is checked before use, each failure a :class:`FormatError` naming the file
        and the field: the header's types and ranges (``diameter``, ``coverage``, ``distance_step``,
        ``distance_bins``, which must be the one the settings give, so that no crafted bin count can size the
        table), every array's shape and dtype (declared shapes are checked against :class:`~mks.io.ReadLimits`
        before they are decompressed), finite points and unit normals, and table references within the points.
        """
        from mks.io import check_input_path
        from mks.io.limits import current_limits, loads_json
        from mks.io.npz import load_members

        path = check_input_path(path)
        lim = current_limits()
        names = {"header", "points", "normals", "dense_points", "dense_normals", "table_keys", "table_offsets",
                 "table_reference", "table_phi"}

        def check(name, shape, dtype):
            if name == "header":
                if shape != () or dtype.kind != "U" or dtype.itemsize > 4 * lim.max_text_bytes:
                    raise FormatError(path, "PPF model field 'header' must be one JSON string")
            elif name in ("points", "normals", "dense_points", "dense_normals"):
                if len(shape) != 2 or shape[1] != 3 or dtype.kind != "f" or shape[0] > lim.max_points:
                    raise FormatError(path, f"PPF model field {name!r} must be (M, 3) floats with M <= "
                                      f"{lim.max_points}, got {shape} {dtype}")
            elif len(shape) != 1 or dtype.kind not in ("f" if name == "table_phi" else "iu"):
                raise FormatError(path, f"PPF model field {name!r} must be a 1-D "
                                  f"{'float' if name == 'table_phi' else 'integer'} array, got {shape} {dtype}")

        def load(only):
            try:
                return load_members(path, check=check, only=only, what="saved PPF model")
            except FormatError as exc:
                raise FormatError(path, f"not a saved PPF model ({str(exc).split(': ', 1)[-1]})") from None

        # The header first: a file that is not a model costs no decompression of its other arrays.
        arrays = load(lambda name: name == "header")
        if "header" not in arrays:
            raise FormatError(path, "not a saved PPF model: no valid header")
        header = loads_json(str(arrays.pop("header")), path, "PPF model header")
        if not isinstance(header, dict):
            raise FormatError(path, "not a saved PPF model: no valid header")
        if header.get("format") != FORMAT:
            raise FormatError(path, f"not a saved PPF model (format {header.get('format')!r:.60})")
        if header.get("version") != VERSION:
            raise FormatError(path, f"PPF model version {header.get('version')!r:.40} is not supported "
                              f"(need {VERSION})")
        arrays = load(lambda name: name in names and name != "header")
        missing = sorted(names - {"header"} - set(arrays))
        if missing:
            raise FormatError(path, f"PPF model lacks array(s) {missing}")

        def number(key, *, low=0.0, low_open=True, high=math.inf, default=None):
            v = header.get(key, default)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or not (v > low if low_open else v >= low) or v > high:
                raise FormatError(path, f"PPF model field {key!r} must be a finite number "
                                  f"{'>' if low_open else '>='} {low:g}{f' and <= {high:g}' if high < math.inf else ''}"
                                  f", got {v!r:.40}")
            return float(v)

        diameter = number("diameter")
        coverage = number("coverage", low=0.0, low_open=False, high=1.0, default=1.0)
        distance_step = number("distance_step")
        st = header.get("settings")
        if not isinstance(st, dict):
            raise FormatError(path, "PPF model field 'settings' must be an object")
        fields = {f.name for f in dataclasses.fields(ModelSettings)}
        unknown = sorted(set(st) - fields)
        if unknown:
            raise FormatError(path, f"PPF model field 'settings' has unknown key(s) {unknown}")
        bad = [k for k, v in st.items() if isinstance(v, bool) or not isinstance(v, (int, float))]
        if bad:
            raise FormatError(path, f"PPF model field 'settings.{bad[0]}' must be a number, got {st[bad[0]]!r:.40}")
        try:
            settings = ModelSettings(**st)
        except (ConfigError, TypeError, ValueError) as exc:
            raise FormatError(path, f"PPF model field 'settings': {exc}") from None
        bins = header.get("distance_bins")
        want = int(np.floor(1.0 / settings.sampling_step)) + 1
        if isinstance(bins, bool) or not isinstance(bins, int) or bins != want:
            raise FormatError(path, f"PPF model field 'distance_bins' must be {want} (from sampling_step "
                              f"{settings.sampling_step:g}), got {bins!r:.40}")
        n_keys = bins * settings.angle_bins ** 3
        if n_keys * 4 > MAX_KEY_TABLE_BYTES:
            raise FormatError(path, f"PPF model fields 'settings' and 'distance_bins' make {n_keys} feature keys, a "
                              f"{n_keys * 4} byte lookup table (more than {MAX_KEY_TABLE_BYTES}); use fewer bins")
        pts = arrays["points"]
        if arrays["normals"].shape != pts.shape or arrays["dense_normals"].shape != arrays["dense_points"].shape:
            raise FormatError(path, "PPF model fields 'points'/'normals' (and 'dense_points'/'dense_normals') "
                              "must have the same shape (M, 3)")
        if len(pts) == 0 or len(arrays["dense_points"]) == 0:
            raise FormatError(path, "PPF model field 'points' (or 'dense_points') is empty")
        for key in ("points", "normals", "dense_points", "dense_normals"):
            if not np.all(np.isfinite(arrays[key])):
                raise FormatError(path, f"PPF model field {key!r} holds NaN or inf")
        for key in ("normals", "dense_normals"):
            norm = np.linalg.norm(arrays[key], axis=1)
            if np.any(np.abs(norm - 1.0) > 1e-3):
                raise FormatError(path, f"PPF model field {key!r} must hold unit vectors")
        ref = arrays["table_reference"]
        if ref.size and (int(ref.min()) < 0 or int(ref.max()) >= len(pts)):
            raise FormatError(path, f"PPF model field 'table_reference' must index the {len(pts)} stored points, "
                              f"got values {int(ref.min())}..{int(ref.max())}")
        phi = arrays["table_phi"]
        if phi.size and (not np.all(np.isfinite(phi)) or np.abs(phi).max() > np.pi + 1e-5):
            raise FormatError(path, "PPF model field 'table_phi' must hold finite angles in [-pi, pi]")
        try:
            table = PairTable(arrays["table_keys"], arrays["table_offsets"], ref, phi, distance_step, bins,
                              settings.angle_bins)
        except (TypeError, ValueError, InputError, ConfigError) as exc:
            raise FormatError(path, f"PPF model table is invalid: {exc}") from None
        return cls(pts.astype(np.float64), arrays["normals"].astype(np.float64),
                   arrays["dense_points"].astype(np.float64), arrays["dense_normals"].astype(np.float64),
                   diameter, coverage, table, settings)


def _sample_mesh(mesh, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    try:
        from mks.io import sample_mesh
    except ImportError:
        sample_mesh = None
    if sample_mesh is not None:
        frame = sample_mesh(mesh, n, seed=seed)
        return np.asarray(frame.xyz, dtype=np.float64), np.asarray(frame.normals, dtype=np.float64)
    import trimesh

    points, faces = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(points, dtype=np.float64), np.asarray(mesh.face_normals[faces], dtype=np.float64)



def is_saved_model(path: str | os.PathLike) -> bool:
    """True if ``path`` is an NPZ written by :meth:`PPFModel.save` (checked by its header, not its name)."""
    p = Path(path)
    if not p.is_file() or p.suffix.lower() != ".npz":
        return False
    from mks.errors import MksError
    from mks.io.limits import loads_json
    from mks.io.npz import load_members

    try:
        got = load_members(p, only=lambda name: name == "header")
        if "header" not in got or got["header"].shape != () or got["header"].dtype.kind != "U":
            return False
        head = loads_json(str(got["header"]), p, "PPF model header")
        return isinstance(head, dict) and head.get("format") == FORMAT
    except (MksError, OSError):
        return False


def read_model_source(path: str | os.PathLike):
    """What a model file holds: a :class:`PPFModel` (saved model), a ``trimesh.Trimesh`` (a mesh file with
    triangles) or a :class:`~mks.frame.Frame` (a point cloud, PLY without faces included)."""
    from mks.io import read
    from mks.io.mesh import MESH_EXTENSIONS, read_mesh

    p = Path(path)
    if is_saved_model(p):
        return PPFModel.load(p)
    if p.suffix.lower() in MESH_EXTENSIONS:
        try:
            return read_mesh(p)
        except FormatError:
            if p.suffix.lower() != ".ply":
                raise
    return read(p)
