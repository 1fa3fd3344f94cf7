"""The kernel specification: a TOML file, validated with errors that name the file, the table and the key.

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
    [tasks.NAME]               models, features, action, iterations, sensor, description
    [tasks.NAME.active]        model, iterations, margin, shrink, min_margin

See ``docs/kernel.md`` for every key.
"""
from __future__ import annotations

import dataclasses
import difflib
import math
import re
from collections.abc import Mapping
from importlib import resources
from pathlib import Path

import numpy as np

from mks.errors import ConfigError, FormatError, MksError
from mks.io.toml import read_toml
from mks.sensors.logical import Alternate, LogicalSensor
from mks.sensors.physical import PhysicalSensor, get_driver, make_driver
from mks.sensors.vector import parse_output
from mks.sim.poses import look_at, pose_from_xyz_rpy
from mks.transform import check_transform, from_quaternion

DONT_CARE = "*"
MODEL_KINDS = ("feature", "ppf")
ACTIONS = ("report", "count", "locate")

_TOP = {"spec", "physical", "logical", "representation", "models", "tasks"}
_SPEC_KEYS = {"name", "description", "base_frame", "robot_pose"}
_PHYSICAL_KEYS = {"driver", "params", "pose", "rate", "operational", "output", "frame_id", "description"}
_LOGICAL_KEYS = {"inputs", "program", "params", "output", "operational", "description", "alternates"}
_ALTERNATE_KEYS = {"inputs", "program", "params"}
_REPRESENTATION_KEYS = {"key", "scales", "m", "threshold", "match"}
MATCH_METHODS = ("tree", "spg")
_FEATURE_MODEL_KEYS = {"kind", "sensor", "reference", "tolerance", "scales", "description"}
_PPF_MODEL_KEYS = {"kind", "sensor", "file", "scale", "params", "description"}
_TASK_KEYS = {"models", "features", "action", "iterations", "sensor", "description", "active"}
_ACTIVE_KEYS = {"model", "iterations", "margin", "shrink", "min_margin"}
_POSE_KEYS = {"translation", "rpy_deg", "quaternion", "matrix", "eye", "target", "up"}
_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_\-]*$")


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
        Neighbours per node; None for no limit (a radius graph).
    threshold : float
        Distance threshold over the scaled key fields; ``inf`` for a pure m-NN graph.
    match : {"tree", "spg"}
        How feature models are matched: ``spg`` inserts the model vector into the detected vectors and takes its
        SPG neighbours (the paper's way, with this m); ``tree`` queries a k-d tree of models (same matches when m
        is unlimited, and fast on large frames).
    """

    key: tuple[str, ...] = ()
    scales: Mapping[str, float] = dataclasses.field(default_factory=dict)
    m: int | None = 12
    threshold: float = math.inf
    match: str = "tree"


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

    @property
    def defined(self) -> tuple[str, ...]:
        """The fields that carry a value."""
        return tuple(k for k, v in self.reference.items() if v is not None)


@dataclasses.dataclass(frozen=True)
class PPFModelSpec:
    """A point-pair-feature model, given by a file (a mesh, a cloud or a trained model)."""

    name: str
    file: Path
    sensor: str = ""
    scale: float = 1.0
    params: Mapping = dataclasses.field(default_factory=dict)
    description: str = ""
    where: str = ""

    kind = "ppf"

    @property
    def defined(self) -> tuple[str, ...]:
        return ("x", "y", "z", "normal_x", "normal_y", "normal_z")


@dataclasses.dataclass(frozen=True)
class ActiveSpec:
    """Active acquisition: after the first pass, acquire only around the matches of ``model``.

    Parameters
    ----------
    model : str
        The model whose matches define the region of interest.
    iterations : int
        Passes in all (the first over the whole field of view).
    margin : float
        Metres added around the matched points' box at the second pass.
    shrink : float
        Factor on the margin at each further pass, as the answer settles (0 < shrink < 1).
    min_margin : float
        The margin never goes below this (metres).
    """

    model: str
    iterations: int = 3
    margin: float = 0.2
    shrink: float = 0.5
    min_margin: float = 0.0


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


@dataclasses.dataclass
class Spec:
    """A validated specification."""

    name: str = ""
    description: str = ""
    base_frame: str = "base"
    physical: dict[str, PhysicalSensor] = dataclasses.field(default_factory=dict)
    logical: dict[str, LogicalSensor] = dataclasses.field(default_factory=dict)
    representation: Representation = dataclasses.field(default_factory=Representation)
    models: dict[str, FeatureModelSpec | PPFModelSpec] = dataclasses.field(default_factory=dict)
    tasks: dict[str, TaskSpec] = dataclasses.field(default_factory=dict)
    path: Path | None = None
    base_dir: Path = Path(".")
    robot_pose: np.ndarray = dataclasses.field(default_factory=lambda: np.eye(4))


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
    _check_keys(doc, _TOP, f"{label}: top level", what="table")
    spec = Spec(path=path, base_dir=base)
    head = _table(doc.get("spec", {}), f"{label}: [spec]")
    _check_keys(head, _SPEC_KEYS, f"{label}: [spec]")
    spec.name = _string(head, "name", f"{label}: [spec]", default=path.stem if path else "")
    spec.description = _string(head, "description", f"{label}: [spec]", default="")
    spec.base_frame = _string(head, "base_frame", f"{label}: [spec]", default="base")
    spec.robot_pose = parse_pose(head.get("robot_pose"), where=f"{label}: [spec] robot_pose")

    names: dict[str, str] = {}
    for name, table in _table(doc.get("physical", {}), f"{label}: [physical]").items():
        where = f"{label}: [physical.{name}]"
        _check_name(name, where, names, "physical")
        spec.physical[name] = parse_physical(name, _table(table, where), where=where, base_dir=base)
    for name, table in _table(doc.get("logical", {}), f"{label}: [logical]").items():
        where = f"{label}: [logical.{name}]"
        _check_name(name, where, names, "logical")
        spec.logical[name] = parse_logical(name, _table(table, where), where=where)
    if not names:
        raise ConfigError(f"{label}: the spec declares no sensor; add [physical.NAME] and [logical.NAME] tables")

    rep_where = f"{label}: [representation]"
    spec.representation = parse_representation(_table(doc.get("representation", {}), rep_where), where=rep_where)

    for name, table in _table(doc.get("models", {}), f"{label}: [models]").items():
        where = f"{label}: [models.{name}]"
        _check_name(name, where, {}, "model")
        spec.models[name] = parse_model(name, _table(table, where), where=where, base_dir=base,
                                        sensors=names)
    for name, table in _table(doc.get("tasks", {}), f"{label}: [tasks]").items():
        where = f"{label}: [tasks.{name}]"
        _check_name(name, where, {}, "task")
        spec.tasks[name] = parse_task(name, _table(table, where), where=where, models=spec.models,
                                      sensors=names)
    return spec


def parse_physical(name: str, t: Mapping, *, where: str, base_dir: Path) -> PhysicalSensor:
    _check_keys(t, _PHYSICAL_KEYS, where)
    driver = _string(t, "driver", where)
    params = _table(t.get("params", {}), f"{where} params")
    try:
        get_driver(driver)
    except ConfigError as exc:
        raise ConfigError(f"{where} driver: {exc}") from None
    drv = make_driver(driver, params, base_dir=base_dir, where=f"{where} params")
    pose = parse_pose(t.get("pose"), where=f"{where} pose")
    rate = _number(t, "rate", where, default=10.0)
    if not rate > 0:
        raise ConfigError(f"{where} rate: must be > 0 frames per second, got {rate}")
    output = parse_output(t["output"], where=f"{where} output") if "output" in t else None
    return PhysicalSensor(name=name, driver=drv, T_base_sensor=pose, rate=rate,
                          operational=_bool(t, "operational", where, default=True), output=output,
                          params=dict(params), driver_name=driver,
                          frame_id=_string(t, "frame_id", where, default=name), where=where)


def parse_logical(name: str, t: Mapping, *, where: str) -> LogicalSensor:
    _check_keys(t, _LOGICAL_KEYS, where)
    alts = [parse_alternate(t, where=where, keys=_LOGICAL_KEYS)]
    raw = t.get("alternates", [])
    if not isinstance(raw, list):
        raise ConfigError(f"{where} alternates: expected an array of tables [[logical.{name}.alternates]], "
                          f"got {type(raw).__name__}")
    for k, alt in enumerate(raw, 1):
        aw = f"{where} alternates[{k}]"
        if not isinstance(alt, Mapping):
            raise ConfigError(f"{aw}: expected a table with inputs, program and params")
        alts.append(parse_alternate(alt, where=aw, keys=_ALTERNATE_KEYS))
    output = parse_output(t["output"], where=f"{where} output") if "output" in t else None
    return LogicalSensor(name=name, alternates=alts, output=output,
                         operational=_bool(t, "operational", where, default=True), where=where)


def parse_alternate(t: Mapping, *, where: str, keys: set[str]) -> Alternate:
    _check_keys(t, keys, where)
    prog = _string(t, "program", where)
    if "inputs" not in t:
        raise ConfigError(f"{where}: missing key 'inputs' (the sensors the program reads)")
    inputs = t["inputs"]
    if isinstance(inputs, str):
        inputs = [inputs]
    if not isinstance(inputs, (list, Mapping)):
        raise ConfigError(f"{where} inputs: expected a list of sensor names or a table role = sensor, got "
                          f"{inputs!r}")
    params = _table(t.get("params", {}), f"{where} params")
    return Alternate.build(prog, inputs, params, where=where)


def parse_representation(t: Mapping, *, where: str) -> Representation:
    _check_keys(t, _REPRESENTATION_KEYS, where)
    key = _strings(t, "key", where, default=())
    scales = _scales(t.get("scales", {}), f"{where} scales")
    if key:
        extra = [k for k in scales if k not in key]
        if extra:
            raise ConfigError(f"{where} scales: field(s) {extra} are not SPG key fields {list(key)}")
    m = t.get("m", 12)
    if isinstance(m, float) and math.isinf(m) and m > 0:
        m = None
    elif isinstance(m, bool) or not isinstance(m, int) or m < 1:
        raise ConfigError(f"{where} m: the number of neighbours must be an integer >= 1 or inf, got {m!r}")
    threshold = _number(t, "threshold", where, default=math.inf)
    if not threshold >= 0:
        raise ConfigError(f"{where} threshold: must be >= 0 (or inf), got {threshold}")
    match = _string(t, "match", where, default="tree")
    if match not in MATCH_METHODS:
        raise ConfigError(f"{where} match: must be one of {list(MATCH_METHODS)}, got {match!r}")
    return Representation(key=key, scales=scales, m=m, threshold=threshold, match=match)


def parse_model(name: str, t: Mapping, *, where: str, base_dir: Path,
                sensors: Mapping[str, str]) -> FeatureModelSpec | PPFModelSpec:
    kind = _string(t, "kind", where, default="feature")
    if kind not in MODEL_KINDS:
        raise ConfigError(f"{where} kind: must be one of {list(MODEL_KINDS)}, got {kind!r}")
    _check_keys(t, _FEATURE_MODEL_KEYS if kind == "feature" else _PPF_MODEL_KEYS, where)
    sensor = _string(t, "sensor", where, default="")
    if sensor and sensor not in sensors:
        raise ConfigError(f"{where} sensor: unknown sensor {sensor!r}{_suggest(sensor, sensors)}")
    desc = _string(t, "description", where, default="")
    if kind == "ppf":
        file = base_dir / _string(t, "file", where)
        if not file.is_file():
            raise ConfigError(f"{where} file: model file {file} does not exist")
        scale = _number(t, "scale", where, default=1.0)
        if not scale > 0:
            raise ConfigError(f"{where} scale: must be > 0, got {scale}")
        return PPFModelSpec(name, file, sensor=sensor, scale=scale,
                            params=_table(t.get("params", {}), f"{where} params"), description=desc, where=where)
    ref = t.get("reference")
    if not isinstance(ref, Mapping) or not ref:
        raise ConfigError(f"{where} reference: a feature model needs a reference table, e.g. "
                          "reference = { x = \"*\", radius = 2 }")
    values: dict[str, float | None] = {}
    for field, v in ref.items():
        if v == DONT_CARE:
            values[field] = None
        elif isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            raise ConfigError(f"{where} reference.{field}: must be a finite number or \"*\" (don't care), got {v!r}")
        else:
            values[field] = float(v)
    if all(v is None for v in values.values()):
        raise ConfigError(f"{where} reference: every field is \"*\"; a model needs at least one value")
    tol = t.get("tolerance")
    if tol is not None and (isinstance(tol, bool) or not isinstance(tol, (int, float)) or not tol >= 0):
        raise ConfigError(f"{where} tolerance: must be a number >= 0, got {tol!r}")
    scales = _scales(t.get("scales", {}), f"{where} scales")
    extra = [k for k in scales if k not in values]
    if extra:
        raise ConfigError(f"{where} scales: field(s) {extra} are not in the reference vector")
    return FeatureModelSpec(name, values, sensor=sensor, tolerance=None if tol is None else float(tol),
                            scales=scales, description=desc, where=where)


def parse_task(name: str, t: Mapping, *, where: str, models: Mapping, sensors: Mapping[str, str]) -> TaskSpec:
    _check_keys(t, _TASK_KEYS, where)
    mnames = _strings(t, "models", where, default=())
    for m in mnames:
        if m not in models:
            raise ConfigError(f"{where} models: unknown model {m!r}{_suggest(m, models)}")
    features = _strings(t, "features", where, default=())
    if not mnames and not features:
        raise ConfigError(f"{where}: a task needs 'models' or 'features'")
    action = _string(t, "action", where, default="report")
    if action not in ACTIONS:
        raise ConfigError(f"{where} action: must be one of {list(ACTIONS)}, got {action!r}")
    iterations = _integer(t, "iterations", where, default=1)
    if iterations < 1:
        raise ConfigError(f"{where} iterations: must be >= 1, got {iterations}")
    sensor = _string(t, "sensor", where, default="")
    if sensor and sensor not in sensors:
        raise ConfigError(f"{where} sensor: unknown sensor {sensor!r}{_suggest(sensor, sensors)}")
    active = None
    if "active" in t:
        aw = f"{where.rstrip(']')}.active]"
        a = _table(t["active"], aw)
        _check_keys(a, _ACTIVE_KEYS, aw)
        model = _string(a, "model", aw, default=mnames[0] if mnames else "")
        if model not in mnames:
            raise ConfigError(f"{aw} model: must be one of the task's models {list(mnames)}, got {model!r}")
        active = ActiveSpec(model=model, iterations=_integer(a, "iterations", aw, default=3),
                            margin=_number(a, "margin", aw, default=0.2), shrink=_number(a, "shrink", aw, default=0.5),
                            min_margin=_number(a, "min_margin", aw, default=0.0))
        if active.iterations < 2:
            raise ConfigError(f"{aw} iterations: active acquisition needs >= 2 passes, got {active.iterations}")
        if not 0 < active.shrink < 1:
            raise ConfigError(f"{aw} shrink: must be in (0, 1), got {active.shrink}")
        if not (active.margin >= 0 and active.min_margin >= 0):
            raise ConfigError(f"{aw}: margin and min_margin must be >= 0")
        iterations = max(iterations, active.iterations)
    return TaskSpec(name, models=mnames, features=features, action=action, iterations=iterations, sensor=sensor,
                    active=active, description=_string(t, "description", where, default=""), where=where)


# -------------------------------------------------------------------------------------------------- poses
def parse_pose(t, *, where: str) -> np.ndarray:
    """A pose table: ``{translation, rpy_deg}`` (roll, pitch, yaw about fixed x, y, z, REP 103),
    ``{translation, quaternion = [x, y, z, w]}``, ``{matrix = 4x4 rows}`` or ``{eye, target, up}`` (a camera
    optical frame looking at a point). Absent: the identity."""
    if t is None:
        return np.eye(4)
    if not isinstance(t, Mapping):
        raise ConfigError(f"{where}: expected a table such as {{ translation = [x, y, z], rpy_deg = [r, p, y] }}")
    _check_keys(t, _POSE_KEYS, where)
    try:
        if "matrix" in t:
            if len(t) != 1:
                raise ConfigError(f"{where}: 'matrix' excludes the other keys")
            return check_transform(np.asarray(t["matrix"], dtype=np.float64), where)
        if "eye" in t:
            if set(t) - {"eye", "target", "up"} or "target" not in t:
                raise ConfigError(f"{where}: 'eye' needs 'target' (and optionally 'up') and nothing else")
            return look_at(_vec(t, "eye", where), _vec(t, "target", where),
                           _vec(t, "up", where) if "up" in t else (0, 0, 1))
        trans = _vec(t, "translation", where) if "translation" in t else np.zeros(3)
        if "rpy_deg" in t and "quaternion" in t:
            raise ConfigError(f"{where}: give 'rpy_deg' or 'quaternion', not both")
        if "quaternion" in t:
            q = np.asarray(t["quaternion"], dtype=np.float64)
            if q.shape != (4,) or not abs(np.linalg.norm(q) - 1) < 1e-6:
                raise ConfigError(f"{where} quaternion: expected a unit quaternion [x, y, z, w], got {t['quaternion']}")
            return from_quaternion(q, trans)
        rpy = _vec(t, "rpy_deg", where) if "rpy_deg" in t else np.zeros(3)
        return pose_from_xyz_rpy(trans, rpy)
    except ConfigError:
        raise
    except (MksError, ValueError, TypeError) as exc:
        raise ConfigError(f"{where}: {exc}") from None


def _vec(t: Mapping, key: str, where: str) -> np.ndarray:
    v = t[key]
    if not isinstance(v, list) or len(v) != 3 or not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v):
        raise ConfigError(f"{where} {key}: expected 3 finite numbers, got {v!r}")
    return np.asarray(v, dtype=np.float64)


# ------------------------------------------------------------------------------------------------ helpers
def _suggest(name: str, options) -> str:
    hint = difflib.get_close_matches(name, list(options), n=1)
    return f" (did you mean {hint[0]!r}?)" if hint else f"; known: {sorted(options)}"


def _check_keys(t: Mapping, allowed: set[str], where: str, *, what: str = "key") -> None:
    for key in t:
        if key not in allowed:
            hint = difflib.get_close_matches(key, sorted(allowed), n=1)
            raise ConfigError(f"{where}: unknown {what} {key!r}"
                              + (f" (did you mean {hint[0]!r}?)" if hint else "")
                              + f"; allowed: {sorted(allowed)}")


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


_MISSING = object()


def _get(t: Mapping, key: str, where: str, default):
    if key in t:
        return t[key]
    if default is _MISSING:
        raise ConfigError(f"{where}: missing key {key!r}")
    return default


def _string(t: Mapping, key: str, where: str, *, default=_MISSING) -> str:
    v = _get(t, key, where, default)
    if not isinstance(v, str):
        raise ConfigError(f"{where} {key}: expected a string, got {v!r}")
    return v


def _strings(t: Mapping, key: str, where: str, *, default=_MISSING) -> tuple[str, ...]:
    v = _get(t, key, where, default)
    if isinstance(v, str):
        v = [v]
    if not isinstance(v, (list, tuple)) or not all(isinstance(x, str) and x for x in v):
        raise ConfigError(f"{where} {key}: expected a list of names, got {v!r}")
    if len(set(v)) != len(v):
        raise ConfigError(f"{where} {key}: a name is listed twice in {list(v)}")
    return tuple(v)


def _number(t: Mapping, key: str, where: str, *, default=_MISSING) -> float:
    v = _get(t, key, where, default)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or math.isnan(v):
        raise ConfigError(f"{where} {key}: expected a number, got {v!r}")
    return float(v)


def _integer(t: Mapping, key: str, where: str, *, default=_MISSING) -> int:
    v = _get(t, key, where, default)
    if isinstance(v, bool) or not isinstance(v, int):
        raise ConfigError(f"{where} {key}: expected an integer, got {v!r}")
    return v


def _bool(t: Mapping, key: str, where: str, *, default=_MISSING) -> bool:
    v = _get(t, key, where, default)
    if not isinstance(v, bool):
        raise ConfigError(f"{where} {key}: expected true or false, got {v!r}")
    return v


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
    "ActiveSpec", "FeatureModelSpec", "PPFModelSpec", "Representation", "Spec", "TaskSpec",
    "example_path", "examples", "load_spec", "parse_pose", "parse_spec",
]
