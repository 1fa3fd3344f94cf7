"""The program registry: the algorithms a logical sensor may run, referenced from a spec by name only.

A :class:`Program` is a registered function ``function(inputs, settings, context) -> Frame`` with

- ``roles``: the names of its inputs (``None`` = any number, for fusion);
- ``settings``: a dataclass type whose fields are the program's parameters (the spec's ``params`` table);
- ``requires``: per input role, the fields the program reads, so that the kernel can check, before any data
  flows, that each producer's output vector provides them;
- ``output``: how the output vector follows from the input vectors and the settings.

The registry holds the built-ins (:mod:`mks.sensors.builtins`) and the programs that installed packages publish
through the Python entry-point group ``mks.programs``: each entry point loads a :class:`Program` or a callable
returning one or a list of them. A spec file names programs and never executes code.
"""
from __future__ import annotations

import dataclasses
import difflib
import importlib.util
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from importlib.metadata import entry_points
from pathlib import Path

import numpy as np

from mks.errors import ConfigError, SchemaError
from mks.frame import Frame
from mks.schema import FieldSchema, Schema

ENTRY_POINT_GROUP = "mks.programs"

#: ``requires`` role that stands for every input of a variadic program.
EVERY_INPUT = "*"


@dataclasses.dataclass(frozen=True)
class Request:
    """What a consumer asks of an acquisition: the active-acquisition controls of a task.

    Parameters
    ----------
    roi : (ndarray, ndarray), optional
        Axis-aligned box ``(lo, hi)``, each shape (3,), metres, in the kernel's base frame. Drivers that can aim
        acquire only there; others crop after reading.
    resolution : float
        Sampling density relative to the sensor's own (2 = twice as fine along each axis), for drivers that can
        change it.
    fields : tuple of str
        Features the consumer still needs; empty means all.
    """

    roi: tuple[np.ndarray, np.ndarray] | None = None
    resolution: float = 1.0
    fields: tuple[str, ...] = ()

    def __post_init__(self):
        if self.roi is not None:
            lo, hi = (np.asarray(v, dtype=np.float64).reshape(3) for v in self.roi)
            if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo <= hi)):
                raise ConfigError(f"request roi must be a finite box with lo <= hi, got {lo} {hi}")
            lo.setflags(write=False)
            hi.setflags(write=False)
            object.__setattr__(self, "roi", (lo, hi))
        if not (self.resolution > 0 and np.isfinite(self.resolution)):
            raise ConfigError(f"request resolution must be > 0, got {self.resolution}")
        object.__setattr__(self, "fields", tuple(self.fields))

    @property
    def key(self) -> tuple:
        """A hashable identity, for the kernel's cache."""
        roi = None if self.roi is None else (tuple(self.roi[0].tolist()), tuple(self.roi[1].tolist()))
        return (roi, float(self.resolution), self.fields)

    @property
    def is_default(self) -> bool:
        return self.roi is None and self.resolution == 1.0 and not self.fields


FULL = Request()


@dataclasses.dataclass
class Context:
    """What a running program may know of the kernel besides its inputs.

    Attributes
    ----------
    sensor : str
        Name of the logical sensor running the program.
    base_frame : str
        Name of the robot base frame.
    pose : callable
        ``pose(frame_id) -> T_base_frame`` (4, 4), the kernel's transform table.
    request : Request
        The acquisition request this frame is computed for.
    base_dir : Path
        Folder that relative file parameters resolve against (the spec's folder).
    """

    sensor: str = ""
    base_frame: str = "base"
    pose: Callable[[str], np.ndarray] = lambda frame_id: np.eye(4)
    request: Request = FULL
    base_dir: Path = Path(".")


@dataclasses.dataclass(frozen=True)
class NoSettings:
    """Settings of a program without parameters."""


ProgramFunction = Callable[[Mapping[str, Frame], typing.Any, Context], Frame]
OutputRule = Callable[[Mapping[str, "Schema | None"], typing.Any], "Schema | None"]


@dataclasses.dataclass(frozen=True)
class Program:
    """A registered algorithm a logical sensor can run.

    Parameters
    ----------
    name : str
        The name a spec uses.
    function : callable
        ``function(inputs: dict[role, Frame], settings, context: Context) -> Frame``.
    roles : tuple of str or None
        Input roles in order; None accepts any number of inputs, whose roles are the producers' names.
    settings : dataclass type, or callable returning one
        Parameters; a callable defers importing the module that defines them.
    requires : mapping of role to field names, or callable ``settings -> mapping``
        Fields read from each input; the role ``"*"`` means every input.
    output : callable, optional
        ``output(input_schemas, settings) -> Schema | None``; None when the output cannot be known before running.
    needs : tuple of str
        Modules the program imports; it is unavailable while one of them is missing.
    description : str
        One line for ``mks sensors`` listings.
    """

    name: str
    function: ProgramFunction
    roles: tuple[str, ...] | None = ("input",)
    settings: typing.Any = NoSettings
    requires: Mapping[str, Sequence[str]] | Callable[[typing.Any], Mapping[str, Sequence[str]]] = \
        dataclasses.field(default_factory=dict)
    output: OutputRule | None = None
    needs: tuple[str, ...] = ()
    description: str = ""

    @property
    def settings_type(self) -> type:
        st = self.settings
        if not dataclasses.is_dataclass(st):
            st = st()
        if not (isinstance(st, type) and dataclasses.is_dataclass(st)):
            raise ConfigError(f"program {self.name!r}: settings must be a dataclass type, got {st!r}")
        return st

    @property
    def available(self) -> bool:
        """Whether every module the program needs is importable."""
        return all(_module_exists(m) for m in self.needs)

    def missing(self) -> list[str]:
        return [m for m in self.needs if not _module_exists(m)]

    def make_settings(self, params: Mapping[str, typing.Any] | None, *, where: str = "") -> typing.Any:
        """Validate a ``params`` table into this program's settings object.

        Raises
        ------
        ConfigError
            Naming ``where`` and the key, for an unknown key, a value of the wrong type, or a value the settings
            class rejects.
        """
        return build_settings(self.settings_type, params or {}, where=where or f"program {self.name!r}")

    def required_fields(self, settings) -> dict[str, tuple[str, ...]]:
        req = self.requires(settings) if callable(self.requires) else self.requires
        return {role: tuple(fields) for role, fields in req.items()}

    def check(self, input_schemas: Mapping[str, Schema | None], settings) -> Schema | None:
        """Check the inputs' output vectors against what the program reads; return its output vector.

        Inputs whose schema is unknown (None) are not checked.

        Raises
        ------
        SchemaError
            Naming the input role and the missing fields.
        """
        for role, fields in self.required_fields(settings).items():
            roles = list(input_schemas) if role == EVERY_INPUT else [role]
            for r in roles:
                sch = input_schemas.get(r)
                if sch is None:
                    continue
                missing = [f for f in fields if f not in sch]
                if missing:
                    raise SchemaError(f"program {self.name!r} reads field(s) {missing} from input {r!r}, whose "
                                      f"output vector has {list(sch)}")
        if self.output is None:
            return None
        return self.output(input_schemas, settings)

    def run(self, inputs: Mapping[str, Frame], settings, context: Context) -> Frame:
        missing = self.missing()
        if missing:
            raise ConfigError(f"program {self.name!r} needs module(s) {missing}, which are not installed")
        out = self.function(inputs, settings, context)
        if not isinstance(out, Frame):
            raise SchemaError(f"program {self.name!r} returned {type(out).__name__}, expected a Frame")
        return out


def _module_exists(name: str) -> bool:
    try:
        return importlib.util.find_spec(name) is not None
    except (ImportError, ValueError):
        return False


# ---------------------------------------------------------------------------------------------- settings
def build_settings(cls: type, params: Mapping[str, typing.Any], *, where: str) -> typing.Any:
    """Make a settings dataclass from a table of parameters, with errors naming ``where`` and the key."""
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = [k for k in params if k not in fields]
    if unknown:
        key = unknown[0]
        hint = difflib.get_close_matches(key, list(fields), n=1)
        raise ConfigError(f"{where}: unknown parameter {key!r}"
                          + (f" (did you mean {hint[0]!r}?)" if hint else "")
                          + f"; parameters are {sorted(fields) or 'none'}")
    try:
        hints = typing.get_type_hints(cls)
    except Exception:  # unresolvable annotations: rely on the class's own validation
        hints = {}
    values = {}
    for key, value in params.items():
        values[key] = _coerce_param(value, hints.get(key), where=f"{where}: parameter {key!r}")
    missing = [n for n, f in fields.items() if f.default is dataclasses.MISSING
               and f.default_factory is dataclasses.MISSING and n not in values]
    if missing:
        raise ConfigError(f"{where}: missing required parameter(s) {missing}")
    try:
        return cls(**values)
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{where}: {exc}") from exc


def _coerce_param(value, hint, *, where: str):
    """Check a TOML value against a simple type hint; lists become tuples when the hint asks for one."""
    if hint is None or hint is typing.Any:
        return value
    origin = typing.get_origin(hint)
    if origin in (typing.Union, types.UnionType):
        options = typing.get_args(hint)
        if value is None and type(None) in options:
            return None
        errors = []
        for opt in options:
            if opt is type(None):
                continue
            try:
                return _coerce_param(value, opt, where=where)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0] if len(errors) == 1 else
                          f"{where}: {value!r} matches none of {_type_name(hint)}")
    if origin is typing.Literal:
        allowed = typing.get_args(hint)
        if value not in allowed:
            raise ConfigError(f"{where}: must be one of {list(allowed)}, got {value!r}")
        return value
    if origin in (tuple, list, Sequence) or hint in (tuple, list):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {type(value).__name__} {value!r}")
        args = typing.get_args(hint)
        item = args[0] if args and (origin is not tuple or (len(args) == 2 and args[1] is Ellipsis)) else None
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(args) != len(value):
                raise ConfigError(f"{where}: expected {len(args)} values, got {len(value)}")
            return tuple(_coerce_param(v, a, where=where) for v, a in zip(value, args))
        out = [_coerce_param(v, item, where=where) for v in value]
        return tuple(out) if origin is tuple or hint is tuple else out
    if origin in (dict, Mapping) or hint is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}: expected a table, got {type(value).__name__} {value!r}")
        return dict(value)
    check = _SCALARS.get(hint)
    if check is not None:
        ok, what = check
        if not ok(value):
            raise ConfigError(f"{where}: expected {what}, got {value!r}")
        return float(value) if hint is float else value
    return value


_SCALARS = {
    bool: (lambda v: isinstance(v, bool), "true or false"),
    int: (lambda v: isinstance(v, int) and not isinstance(v, bool), "an integer"),
    float: (lambda v: isinstance(v, (int, float)) and not isinstance(v, bool), "a number"),
    str: (lambda v: isinstance(v, str), "a string"),
}


def _type_name(hint) -> str:
    return getattr(hint, "__name__", str(hint))


# ------------------------------------------------------------------------------------- output-rule helpers
def same_as_input(role: str = "input") -> OutputRule:
    """Output rule: the program returns its input's output vector unchanged."""
    return lambda schemas, settings: schemas.get(role)


def adds_fields(*added: FieldSchema, role: str = "input") -> OutputRule:
    """Output rule: the input's vector with ``added`` fields appended (or replaced)."""

    def rule(schemas, settings):
        base = schemas.get(role)
        if base is None:
            return None
        return Schema([s for n, s in base.items() if n not in {a.name for a in added}] + list(added))

    return rule


# ------------------------------------------------------------------------------------------------ registry
_REGISTRY: dict[str, Program] = {}
_LOADED = {"builtins": False, "entry_points": False}


def register(prog: Program, *, replace: bool = False) -> Program:
    """Add a program to the registry (``replace=True`` to override one of the same name)."""
    if not isinstance(prog, Program):
        raise ConfigError(f"can only register a Program, got {type(prog).__name__}")
    if not prog.name or not isinstance(prog.name, str):
        raise ConfigError(f"program name must be a non-empty string, got {prog.name!r}")
    if prog.name in _REGISTRY and not replace and _REGISTRY[prog.name] is not prog:
        raise ConfigError(f"a program named {prog.name!r} is already registered; pass replace=True")
    _REGISTRY[prog.name] = prog
    return prog


def unregister(name: str) -> None:
    _REGISTRY.pop(name, None)


def program(name: str, **kwargs) -> Callable[[ProgramFunction], ProgramFunction]:
    """Decorator: register ``function`` as a :class:`Program` called ``name``; keyword arguments as Program's."""

    def deco(fn: ProgramFunction) -> ProgramFunction:
        register(Program(name=name, function=fn, description=kwargs.pop("description", (fn.__doc__ or "")
                                                                          .strip().split("\n")[0]), **kwargs),
                 replace=True)
        return fn

    return deco


def _ensure_loaded() -> None:
    if not _LOADED["builtins"]:
        _LOADED["builtins"] = True
        import mks.sensors.builtins  # noqa: F401  (registers on import)
    if not _LOADED["entry_points"]:
        _LOADED["entry_points"] = True
        load_plugins(ENTRY_POINT_GROUP, _register_plugin)


def load_plugins(group: str, accept: Callable[[str, typing.Any], None]) -> None:
    """Load every entry point of ``group`` and hand its object to ``accept(name, obj)``; a plugin that fails to
    load is reported as a warning, not fatal."""
    for ep in entry_points(group=group):
        try:
            obj = ep.load()
        except Exception as exc:
            import warnings

            warnings.warn(f"plugin entry point {ep.name!r} ({ep.value}) of {group} failed to load: {exc}")
            continue
        accept(ep.name, obj)


def _register_plugin(name: str, obj) -> None:
    items = obj() if callable(obj) and not isinstance(obj, Program) else obj
    if isinstance(items, Program):
        items = [items]
    for item in items or ():
        if isinstance(item, Program):
            register(item, replace=True)


def get(name: str) -> Program:
    """The program registered as ``name``.

    Raises
    ------
    ConfigError
        If no such program exists; the message suggests the closest name.
    """
    _ensure_loaded()
    return lookup(_REGISTRY, name, "program")


def lookup(table: Mapping, name: str, what: str):
    """``table[name]``, or a :class:`ConfigError` suggesting the closest of the ``what`` names."""
    if name not in table:
        hint = difflib.get_close_matches(name, list(table), n=1)
        raise ConfigError(f"unknown {what} {name!r}" + (f" (did you mean {hint[0]!r}?)" if hint else "")
                          + f"; {what}s are {sorted(table)}")
    return table[name]


def available() -> dict[str, Program]:
    """Every registered program, by name."""
    _ensure_loaded()
    return dict(sorted(_REGISTRY.items()))
