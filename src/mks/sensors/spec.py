"""The kernel specification: a TOML file parsed into a frozen, declarative tree that builds nothing.

It declares what the MKS paper's section III asks to be specified: the physical and logical sensors, the
low-level representation ("formatting instructions": the SPG key fields, their scales, m and the threshold), the
high-level models, and the tasks. Programs and drivers are referenced by registered name; a spec never executes
code. Layout::

    [spec]                     name, description, base_frame, robot_pose (T_world_base)
    [physical.NAME]            driver, params, pose, rate, operational, output, frame_id, description
    [logical.NAME]             inputs, program, params, output, operational, description
    [[logical.NAME.alternates]] inputs, program, params
    [representation]           key, scales, m, threshold, match
    [models.NAME]              kind = "feature": sensor, reference, tolerance, scales
                               kind = "ppf": sensor, file, scale, params
                               kind = "hough": sensor, shape (line, circle, plane), params
    [tasks.NAME]               models, features, action, iterations, sensor, description
    [tasks.NAME.active]        model, iterations, margin, shrink, min_margin

Parsing checks every table through :mod:`mks.config` (unknown keys, types) and validates every driver's and
program's ``params`` into its settings dataclass, so a mistake is reported with the file, the table and the key
before anything runs. The result, a :class:`Spec`, holds names, driver types, programs, settings and poses: no
driver, no file handle, no cache. :meth:`mks.sensors.kernel.Kernel.load` builds those, afresh for each kernel,
so that kernels loaded from one spec are independent. See ``docs/kernel.md`` for every key.
"""
from __future__ import annotations

import dataclasses
import math
import re
import types
import typing
from collections.abc import Mapping
from importlib import resources
from pathlib import Path

import numpy as np

from mks.config import build_settings, check_keys, did_you_mean, parse_pose
from mks.errors import ConfigError
from mks.io.toml import read_toml
from mks.schema import Schema
from mks.sensors.driver import DriverType
from mks.sensors.logical import Alternate
from mks.sensors.registry import get_driver
from mks.sensors.vector import parse_output

DONT_CARE = "*"
MODEL_KINDS = ("feature", "ppf", "hough")
ACTIONS = ("report", "count", "locate")
MATCH_METHODS = ("tree", "spg")

_TOP = ("spec", "physical", "logical", "representation", "models", "tasks")
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_\-]*$")


def _frozen_map(d: Mapping) -> Mapping:
    return types.MappingProxyType(dict(d))


def _frozen_array(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.setflags(write=False)
    return a


# ------------------------------------------------------------------------------------- the tables as written
@dataclasses.dataclass(frozen=True)
class _SpecTable:
    name: str | None = None
    description: str = ""
    base_frame: str = "base"
    robot_pose: dict | None = None


@dataclasses.dataclass(frozen=True)
class _PhysicalTable:
    driver: str
    params: dict = dataclasses.field(default_factory=dict)
    pose: dict | None = None
    rate: float = 10.0
    operational: bool = True
    output: list | None = None
    frame_id: str = ""
    description: str = ""

    def __post_init__(self):
        if not (math.isfinite(self.rate) and self.rate > 0):
            raise ConfigError(f"key 'rate': must be > 0 frames per second, got {self.rate}")


@dataclasses.dataclass(frozen=True)
class _LogicalTable:
    program: str
    inputs: list | dict | str
    params: dict = dataclasses.field(default_factory=dict)
    output: list | None = None
    operational: bool = True
    description: str = ""
    alternates: list = dataclasses.field(default_factory=list)


@dataclasses.dataclass(frozen=True)
class _AlternateTable:
    program: str
    inputs: list | dict | str
    params: dict = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class _FeatureModelTable:
    reference: dict
    kind: str = "feature"
    sensor: str = ""
    tolerance: float | None = None
    scales: dict = dataclasses.field(default_factory=dict)
    description: str = ""


@dataclasses.dataclass(frozen=True)
class _PPFModelTable:
    file: str
    kind: str = "ppf"
    sensor: str = ""
    scale: float = 1.0
    params: dict = dataclasses.field(default_factory=dict)
    description: str = ""

    def __post_init__(self):
        if not (math.isfinite(self.scale) and self.scale > 0):
            raise ConfigError(f"key 'scale': must be > 0, got {self.scale}")


@dataclasses.dataclass(frozen=True)
class _HoughModelTable:
    shape: str
    kind: str = "hough"
    sensor: str = ""
    params: dict = dataclasses.field(default_factory=dict)
    description: str = ""


@dataclasses.dataclass(frozen=True)
class _TaskTable:
    models: list | str = dataclasses.field(default_factory=list)
    features: list | str = dataclasses.field(default_factory=list)
    action: typing.Literal["report", "count", "locate"] = "report"
    iterations: int = 1
    sensor: str = ""
    description: str = ""
    active: dict | None = None

    def __post_init__(self):
        if self.iterations < 1:
            raise ConfigError(f"key 'iterations': must be >= 1, got {self.iterations}")


# ------------------------------------------------------------------------------------------- the spec tree
@dataclasses.dataclass(frozen=True)
class Representation:
    """The low-level representation: how fused frames are keyed into the spatial proximity graph.

    Parameters
    ----------
    key : tuple of str
        SPG key fields; empty means each model's defined fields (its fields that are not "don't care").
    scales : dict of str to float
        Each key field is divided by its scale before distances are taken.
    m : int or None
        Neighbours per node; None for no limit (a radius graph; ``m = inf`` in TOML).
    threshold : float
        Distance threshold over the scaled key fields; ``inf`` for a pure m-NN graph.
    match : {"tree", "spg"}
        How feature models are matched: ``spg`` inserts the model vector into the detected vectors and takes its
        SPG neighbours (the paper's way, with this m); ``tree`` queries a k-d tree of models (same matches when m
        is unlimited, and fast on large frames).
    """

    key: tuple[str, ...] = ()
    scales: Mapping[str, float] = dataclasses.field(default_factory=dict)
    m: int | float | None = 12
    threshold: float = math.inf
    match: typing.Literal["tree", "spg"] = "tree"

    def __post_init__(self):
        m = self.m
        if isinstance(m, float) and math.isinf(m) and m > 0:
            object.__setattr__(self, "m", None)
        elif m is not None and (isinstance(m, bool) or not isinstance(m, int) or m < 1):
            raise ConfigError(f"key 'm': the number of neighbours must be an integer >= 1 or inf, got {m!r}")
        if not self.threshold >= 0:
            raise ConfigError(f"key 'threshold': must be >= 0 (or inf), got {self.threshold}")
        object.__setattr__(self, "key", tuple(self.key))
        object.__setattr__(self, "scales", _frozen_map(self.scales))


@dataclasses.dataclass(frozen=True)
class PhysicalSpec:
    """A declared physical sensor: its driver type and validated settings, pose, rate and output vector.

    Attributes
    ----------
    name : str
    driver : str
        The registered driver name.
    driver_type : DriverType
        What builds the driver (:meth:`mks.sensors.kernel.Kernel.load` calls its factory).
    settings : dataclass instance
        The validated ``params`` table.
    params : mapping
        ``params`` as written, for listings and :meth:`~mks.sensors.kernel.Kernel.set_params`.
    T_base_sensor : ndarray, shape (4, 4)
        Read-only pose on the robot.
    rate : float
        Frames per second.
    operational : bool
        The initial operational state.
    output : Schema or None
        The declared output vector.
    frame_id : str
        The sensor's coordinate frame (default: its name).
    description, where : str
    """

    name: str
    driver: str
    driver_type: DriverType
    settings: typing.Any
    params: Mapping = dataclasses.field(default_factory=dict)
    T_base_sensor: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(4))
    rate: float = 10.0
    operational: bool = True
    output: Schema | None = None
    frame_id: str = ""
    description: str = ""
    where: str = ""

    kind = "physical"

    def __post_init__(self):
        object.__setattr__(self, "params", _frozen_map(self.params))
        object.__setattr__(self, "T_base_sensor", _frozen_array(self.T_base_sensor))
        object.__setattr__(self, "frame_id", self.frame_id or self.name)


@dataclasses.dataclass(frozen=True)
class LogicalSpec:
    """A declared logical sensor: its primary and alternates (program, settings, bound inputs) and output vector.

    Attributes
    ----------
    name : str
    alternates : tuple of Alternate
        ``alternates[0]`` is the primary.
    output : Schema or None
    operational : bool
    description, where : str
    """

    name: str
    alternates: tuple[Alternate, ...]
    output: Schema | None = None
    operational: bool = True
    description: str = ""
    where: str = ""

    kind = "logical"

    def __post_init__(self):
        object.__setattr__(self, "alternates", tuple(
            dataclasses.replace(a, inputs=_frozen_map(a.inputs)) for a in self.alternates))

    @property
    def primary(self) -> Alternate:
        return self.alternates[0]

    def dependencies(self) -> set[str]:
        return {s for alt in self.alternates for s in alt.sources}


@dataclasses.dataclass(frozen=True)
class FeatureModelSpec:
    """A feature model: a reference vector whose fields are values or "don't care" (None)."""

    name: str
    reference: Mapping[str, float | None]
    sensor: str = ""
    tolerance: float | None = None
    scales: Mapping[str, float] = dataclasses.field(default_factory=dict)
    description: str = ""
    where: str = ""

    kind = "feature"

    def __post_init__(self):
        object.__setattr__(self, "reference", _frozen_map(self.reference))
        object.__setattr__(self, "scales", _frozen_map(self.scales))

    @property
    def defined(self) -> tuple[str, ...]:
        """The fields that carry a value."""
        return tuple(k for k, v in self.reference.items() if v is not None)


@dataclasses.dataclass(frozen=True)
class PPFModelSpec:
    """A point-pair-feature model, given by a file (a mesh, a cloud or a trained model).

    Attributes
    ----------
    params : mapping
        As written: fields of :class:`mks.models.ppf.ModelSettings` and of :class:`mks.models.ppf.MatchSettings`.
    model_settings, match_settings : settings dataclasses, or None
        ``params`` validated (None when the spec was built by hand without them: the defaults apply).
    """

    name: str
    file: Path
    sensor: str = ""
    scale: float = 1.0
    params: Mapping = dataclasses.field(default_factory=dict)
    description: str = ""
    where: str = ""
    model_settings: typing.Any = None
    match_settings: typing.Any = None

    kind = "ppf"

    def __post_init__(self):
        object.__setattr__(self, "params", _frozen_map(self.params))

    @property
    def defined(self) -> tuple[str, ...]:
        return ("x", "y", "z", "normal_x", "normal_y", "normal_z")


@dataclasses.dataclass(frozen=True)
class HoughModelSpec:
    """A Hough shape model (the MKS paper's second kind of feature model): lines, circles or planes found by
    voting in the matched sensor's points (:func:`mks.models.hough.hough_shapes`).

    Attributes
    ----------
    shape : {"line", "circle", "plane"}
    settings : mks.models.hough.HoughSettings
        ``shape`` and ``params`` validated.
    """

    name: str
    shape: str
    sensor: str = ""
    params: Mapping = dataclasses.field(default_factory=dict)
    description: str = ""
    where: str = ""
    settings: typing.Any = None

    kind = "hough"

    def __post_init__(self):
        object.__setattr__(self, "params", _frozen_map(self.params))

    @property
    def defined(self) -> tuple[str, ...]:
        return ("x", "y", "z") if self.shape == "plane" else ("x", "y")


@dataclasses.dataclass(frozen=True)
class ActiveSpec:
    """Active acquisition: after the first pass, acquire only around the matches of ``model``.

    Parameters
    ----------
    model : str
        The model whose matches define the region of interest (default: the task's first model).
    iterations : int
        Passes in all (the first over the whole field of view).
    margin : float
        Metres added around the matched points' box at the second pass.
    shrink : float
        Factor on the margin at each further pass, as the answer settles (0 < shrink < 1).
    min_margin : float
        The margin never goes below this (metres).
    """

    model: str = ""
    iterations: int = 3
    margin: float = 0.2
    shrink: float = 0.5
    min_margin: float = 0.0

    def __post_init__(self):
        if self.iterations < 2:
            raise ConfigError(f"key 'iterations': active acquisition needs >= 2 passes, got {self.iterations}")
        if not 0 < self.shrink < 1:
            raise ConfigError(f"key 'shrink': must be in (0, 1), got {self.shrink}")
        if not (self.margin >= 0 and self.min_margin >= 0):
            raise ConfigError("keys 'margin' and 'min_margin' must be >= 0")


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    """A task: the models or features it needs and what to do with the matches."""

    name: str
    models: tuple[str, ...] = ()
    features: tuple[str, ...] = ()
    action: str = "report"
    iterations: int = 1
    sensor: str = ""
    active: ActiveSpec | None = None
    description: str = ""
    where: str = ""


@dataclasses.dataclass(frozen=True)
class Spec:
    """A validated specification: a frozen tree of declarations (see the module docstring)."""

    name: str = ""
    description: str = ""
    base_frame: str = "base"
    physical: Mapping[str, PhysicalSpec] = dataclasses.field(default_factory=dict)
    logical: Mapping[str, LogicalSpec] = dataclasses.field(default_factory=dict)
    representation: Representation = dataclasses.field(default_factory=Representation)
    models: Mapping[str, FeatureModelSpec | PPFModelSpec] = dataclasses.field(default_factory=dict)
    tasks: Mapping[str, TaskSpec] = dataclasses.field(default_factory=dict)
    path: Path | None = None
    base_dir: Path = Path(".")
    robot_pose: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(4))

    def __post_init__(self):
        for name in ("physical", "logical", "models", "tasks"):
            object.__setattr__(self, name, _frozen_map(getattr(self, name)))
        object.__setattr__(self, "robot_pose", _frozen_array(self.robot_pose))

    @property
    def sensors(self) -> Mapping[str, PhysicalSpec | LogicalSpec]:
        """Every declared sensor, physical first."""
        return _frozen_map({**self.physical, **self.logical})


# ------------------------------------------------------------------------------------------------ loading
def load_spec(path: str | Path) -> Spec:
    """Read and validate a spec file.

    Raises
    ------
    FormatError
        If the file is not valid TOML (the message gives the line).
    ConfigError
        If a table or key is unknown, missing or invalid; the message names the file, the table and the key.
    """
    path = Path(path)
    return parse_spec(read_toml(path), path=path)


def parse_spec(doc: Mapping, *, path: str | Path | None = None, base_dir: str | Path | None = None) -> Spec:
    """Validate a parsed TOML document (a dict) into a :class:`Spec`; paths resolve against ``base_dir``
    (default: the spec file's folder)."""
    path = Path(path) if path is not None else None
    label = str(path) if path is not None else "<spec>"
    base = Path(base_dir) if base_dir is not None else (path.parent if path is not None else Path("."))
    check_keys(doc, _TOP, where=f"{label}: top level", what="table")
    hw = f"{label}: [spec]"
    head = build_settings(_SpecTable, _table(doc.get("spec", {}), hw), where=hw, what="key")
    robot_pose = parse_pose(head.robot_pose, where=f"{hw} robot_pose")

    names: dict[str, str] = {}
    physical: dict[str, PhysicalSpec] = {}
    logical: dict[str, LogicalSpec] = {}
    for name, table in _table(doc.get("physical", {}), f"{label}: [physical]").items():
        where = f"{label}: [physical.{name}]"
        _check_name(name, where, names, "physical")
        physical[name] = parse_physical(name, _table(table, where), where=where)
    for name, table in _table(doc.get("logical", {}), f"{label}: [logical]").items():
        where = f"{label}: [logical.{name}]"
        _check_name(name, where, names, "logical")
        logical[name] = parse_logical(name, _table(table, where), where=where)
    if not names:
        raise ConfigError(f"{label}: the spec declares no sensor; add [physical.NAME] and [logical.NAME] tables")

    rep_where = f"{label}: [representation]"
    representation = parse_representation(_table(doc.get("representation", {}), rep_where), where=rep_where)

    models: dict = {}
    for name, table in _table(doc.get("models", {}), f"{label}: [models]").items():
        where = f"{label}: [models.{name}]"
        _check_name(name, where, {}, "model")
        models[name] = parse_model(name, _table(table, where), where=where, base_dir=base, sensors=names)
    tasks: dict = {}
    for name, table in _table(doc.get("tasks", {}), f"{label}: [tasks]").items():
        where = f"{label}: [tasks.{name}]"
        _check_name(name, where, {}, "task")
        tasks[name] = parse_task(name, _table(table, where), where=where, models=models, sensors=names)
    return Spec(name=head.name if head.name is not None else (path.stem if path else ""),
                description=head.description, base_frame=head.base_frame, physical=physical, logical=logical,
                representation=representation, models=models, tasks=tasks, path=path, base_dir=base,
                robot_pose=robot_pose)


def parse_physical(name: str, t: Mapping, *, where: str) -> PhysicalSpec:
    """A ``[physical.NAME]`` table; the driver's ``params`` are validated into its settings (nothing is built)."""
    tab = build_settings(_PhysicalTable, t, where=where, what="key")
    try:
        dtype = get_driver(tab.driver)
    except ConfigError as exc:
        raise ConfigError(f"{where} driver: {exc}") from None
    settings = build_settings(dtype.settings_type, tab.params, where=f"{where} params")
    output = parse_output(tab.output, where=f"{where} output") if tab.output is not None else None
    return PhysicalSpec(name=name, driver=tab.driver, driver_type=dtype, settings=settings, params=tab.params,
                        T_base_sensor=parse_pose(tab.pose, where=f"{where} pose"), rate=tab.rate,
                        operational=tab.operational, output=output, frame_id=tab.frame_id or name,
                        description=tab.description, where=where)


def parse_logical(name: str, t: Mapping, *, where: str) -> LogicalSpec:
    """A ``[logical.NAME]`` table with its ``[[logical.NAME.alternates]]``."""
    if "inputs" not in t and "program" in t:  # name the key a program needs before any other check
        check_keys(t, [f.name for f in dataclasses.fields(_LogicalTable)], where=where)
        raise ConfigError(f"{where}: missing key 'inputs' (the sensors the program reads)")
    tab = build_settings(_LogicalTable, t, where=where, what="key")
    alts = [_alternate(tab.program, tab.inputs, tab.params, where=where)]
    for k, alt in enumerate(tab.alternates, 1):
        aw = f"{where} alternates[{k}]"
        if not isinstance(alt, Mapping):
            raise ConfigError(f"{aw}: expected a table with inputs, program and params")
        if "inputs" not in alt and "program" in alt:
            check_keys(alt, [f.name for f in dataclasses.fields(_AlternateTable)], where=aw)
            raise ConfigError(f"{aw}: missing key 'inputs' (the sensors the program reads)")
        at = build_settings(_AlternateTable, alt, where=aw, what="key")
        alts.append(_alternate(at.program, at.inputs, at.params, where=aw))
    output = parse_output(tab.output, where=f"{where} output") if tab.output is not None else None
    return LogicalSpec(name=name, alternates=tuple(alts), output=output, operational=tab.operational,
                       description=tab.description, where=where)


def _alternate(program: str, inputs, params: Mapping, *, where: str) -> Alternate:
    if isinstance(inputs, Mapping):
        bad = {k: v for k, v in inputs.items() if not isinstance(v, str)}
        if bad:
            raise ConfigError(f"{where} inputs: expected role = sensor name, got {bad}")
    return Alternate.build(program, inputs, params, where=where)


def parse_representation(t: Mapping, *, where: str) -> Representation:
    """The ``[representation]`` table."""
    check_keys(t, [f.name for f in dataclasses.fields(Representation)], where=where)
    t = dict(t)
    if "scales" in t:
        t["scales"] = _scales(t["scales"], f"{where} scales")
    key = t.get("key", ())
    if isinstance(key, str):
        t["key"] = key = [key]
    rep = build_settings(Representation, t, where=where, what="key")
    if rep.key:
        extra = [k for k in rep.scales if k not in rep.key]
        if extra:
            raise ConfigError(f"{where} scales: field(s) {extra} are not SPG key fields {list(rep.key)}")
    return rep


def parse_model(name: str, t: Mapping, *, where: str, base_dir: Path,
                sensors: Mapping[str, str]) -> FeatureModelSpec | PPFModelSpec:
    """A ``[models.NAME]`` table: a feature model or a PPF model (whose ``params`` are validated)."""
    kind = t.get("kind", "feature")
    if kind not in MODEL_KINDS:
        raise ConfigError(f"{where}: key 'kind': must be one of {list(MODEL_KINDS)}, got {kind!r}")
    if kind == "hough":
        from mks.models.hough import HoughSettings

        tab = build_settings(_HoughModelTable, t, where=where, what="key")
        _check_sensor(tab.sensor, sensors, where)
        settings = build_settings(HoughSettings, {**dict(tab.params), "shape": tab.shape}, where=f"{where} params",
                                  what="key")
        return HoughModelSpec(name, tab.shape, sensor=tab.sensor, params=tab.params, description=tab.description,
                              where=where, settings=settings)
    if kind == "ppf":
        tab = build_settings(_PPFModelTable, t, where=where, what="key")
        _check_sensor(tab.sensor, sensors, where)
        from mks.paths import resolve_inside

        file = resolve_inside(tab.file, base=base_dir, key="file", where=where)
        if not file.is_file():
            raise ConfigError(f"{where} file: model file {file} does not exist")
        model_settings, match_settings = ppf_settings(tab.params, where=f"{where} params")
        return PPFModelSpec(name, file, sensor=tab.sensor, scale=tab.scale, params=tab.params,
                            description=tab.description, where=where, model_settings=model_settings,
                            match_settings=match_settings)
    if "reference" in t and (not isinstance(t["reference"], Mapping) or not t["reference"]):
        raise ConfigError(f"{where} reference: a feature model needs a reference table, e.g. "
                          "reference = { x = \"*\", radius = 2 }")
    tab = build_settings(_FeatureModelTable, t, where=where, what="key")
    _check_sensor(tab.sensor, sensors, where)
    values: dict[str, float | None] = {}
    for field, v in tab.reference.items():
        if v == DONT_CARE:
            values[field] = None
        elif isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ConfigError(f"{where} reference.{field}: must be a finite number or \"*\" (don't care), got {v!r}")
        else:
            values[field] = float(v)
    if all(v is None for v in values.values()):
        raise ConfigError(f"{where} reference: every field is \"*\"; a model needs at least one value")
    if tab.tolerance is not None and not tab.tolerance >= 0:
        raise ConfigError(f"{where} tolerance: must be a number >= 0, got {tab.tolerance!r}")
    scales = _scales(tab.scales, f"{where} scales")
    extra = [k for k in scales if k not in values]
    if extra:
        raise ConfigError(f"{where} scales: field(s) {extra} are not in the reference vector")
    return FeatureModelSpec(name, values, sensor=tab.sensor, tolerance=tab.tolerance, scales=scales,
                            description=tab.description, where=where)


def ppf_settings(params: Mapping, *, where: str):
    """Split a PPF model's ``params`` into :class:`~mks.models.ppf.ModelSettings` and
    :class:`~mks.models.ppf.MatchSettings`; an unknown key is refused with a hint over both."""
    from mks.models.ppf.detector import MatchSettings
    from mks.models.ppf.model import ModelSettings

    model_keys = [f.name for f in dataclasses.fields(ModelSettings)]
    match_keys = [f.name for f in dataclasses.fields(MatchSettings)]
    check_keys(params, model_keys + match_keys, where=where, what="parameter")
    model = build_settings(ModelSettings, {k: v for k, v in params.items() if k in model_keys}, where=where)
    match = build_settings(MatchSettings, {k: v for k, v in params.items() if k in match_keys}, where=where)
    return model, match


def parse_task(name: str, t: Mapping, *, where: str, models: Mapping, sensors: Mapping[str, str]) -> TaskSpec:
    """A ``[tasks.NAME]`` table with its optional ``[tasks.NAME.active]``."""
    tab = build_settings(_TaskTable, t, where=where, what="key")
    mnames = _names(tab.models, f"{where} models")
    for m in mnames:
        if m not in models:
            raise ConfigError(f"{where} models: unknown model {m!r}{_suggest(m, models)}")
    features = _names(tab.features, f"{where} features")
    if not mnames and not features:
        raise ConfigError(f"{where}: a task needs 'models' or 'features'")
    _check_sensor(tab.sensor, sensors, where)
    iterations = tab.iterations
    active = None
    if tab.active is not None:
        aw = f"{where.rstrip(']')}.active]"
        active = build_settings(ActiveSpec, tab.active, where=aw, what="key")
        model = active.model or (mnames[0] if mnames else "")
        if model not in mnames:
            raise ConfigError(f"{aw} model: must be one of the task's models {list(mnames)}, got {model!r}")
        active = dataclasses.replace(active, model=model)
        iterations = max(iterations, active.iterations)
    return TaskSpec(name, models=mnames, features=features, action=tab.action, iterations=iterations,
                    sensor=tab.sensor, active=active, description=tab.description, where=where)


# ------------------------------------------------------------------------------------------------ helpers
def _suggest(name: str, options) -> str:
    return did_you_mean(name, options) or f"; known: {sorted(options)}"


def _check_sensor(sensor: str, sensors: Mapping[str, str], where: str) -> None:
    if sensor and sensor not in sensors:
        raise ConfigError(f"{where} sensor: unknown sensor {sensor!r}{_suggest(sensor, sensors)}")


def _check_name(name: str, where: str, seen: dict[str, str], kind: str) -> None:
    if not _NAME.match(name):
        raise ConfigError(f"{where}: invalid {kind} name {name!r} (letters, digits, _ and -; not starting "
                          "with a digit)")
    if name in seen:
        raise ConfigError(f"{where}: sensor name {name!r} is already declared as a {seen[name]} sensor")
    seen[name] = kind


def _table(v, where: str) -> Mapping:
    if not isinstance(v, Mapping):
        raise ConfigError(f"{where}: expected a table, got {type(v).__name__} {v!r}")
    return v


def _names(v, where: str) -> tuple[str, ...]:
    if isinstance(v, str):
        v = [v]
    if not all(isinstance(x, str) and x for x in v):
        raise ConfigError(f"{where}: expected a list of names, got {v!r}")
    if len(set(v)) != len(v):
        raise ConfigError(f"{where}: a name is listed twice in {list(v)}")
    return tuple(v)


def _scales(t, where: str) -> dict[str, float]:
    t = _table(t, where)
    out = {}
    for k, v in t.items():
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (v > 0 and math.isfinite(v)):
            raise ConfigError(f"{where}.{k}: a scale must be a finite number > 0, got {v!r}")
        out[k] = float(v)
    return out


# ----------------------------------------------------------------------------------------------- examples
def examples() -> list[str]:
    """Names of the bundled example specs."""
    root = resources.files("mks.sensors") / "examples"
    return sorted(p.name[:-5] for p in root.iterdir() if p.name.endswith(".toml") and not p.name.startswith("_"))


def example_path(name: str) -> Path:
    """Path of a bundled example spec."""
    names = examples()
    if name not in names:
        raise ConfigError(f"unknown example {name!r}{_suggest(name, names)}; examples are {names}")
    return Path(str(resources.files("mks.sensors") / "examples" / f"{name}.toml"))


__all__ = [
    "ActiveSpec", "FeatureModelSpec", "HoughModelSpec", "LogicalSpec", "PPFModelSpec", "PhysicalSpec", "Representation", "Spec",
    "TaskSpec", "example_path", "examples", "load_spec", "parse_pose", "parse_spec", "ppf_settings",
]
