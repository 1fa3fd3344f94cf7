"""What a logical-sensor program is: a registered algorithm, its settings, what it reads and what it delivers.

A :class:`Program` is a function ``function(inputs, settings, context) -> Frame`` with

- ``roles``: the names of its inputs (``None`` = any number, for fusion);
- ``settings``: a dataclass type whose fields are the program's parameters (the spec's ``params`` table);
- ``requires``: per input role, the fields the program reads, so that the kernel can check, before any data
  flows, that each producer's output vector provides them;
- ``output``: how the output vector follows from the input vectors and the settings.

Packages publish programs under the entry-point group ``mks.programs`` (see :mod:`mks.sensors.registry`): an
entry point loads a :class:`Program`, an iterable of them (a :class:`ProgramSet`), or a callable returning either.
A spec file names programs and never executes code.
"""
from __future__ import annotations

import dataclasses
import importlib.util
import typing
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path

import numpy as np

from mks.config import build_settings
from mks.errors import ConfigError, SchemaError
from mks.frame import Frame
from mks.schema import FieldSchema, Schema
from mks.sensors.cache import Cache
from mks.sensors.driver import FULL, Request

__all__ = ["Context", "EVERY_INPUT", "NoSettings", "Program", "ProgramSet", "adds_fields", "same_as_input"]

#: ``requires`` role that stands for every input of a variadic program.
EVERY_INPUT = "*"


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
    cache : Cache, optional
        The kernel's cache, for programs that load something once (a trained classifier); None outside a
        kernel.
    """

    sensor: str = ""
    base_frame: str = "base"
    pose: Callable[[str], np.ndarray] = lambda frame_id: np.eye(4)
    request: Request = FULL
    base_dir: Path = Path(".")
    cache: Cache | None = None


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


class ProgramSet:
    """An ordered collection of programs that a module defines and publishes through one entry point.

    >>> PROGRAMS = ProgramSet()
    >>> @PROGRAMS.program("identity", output=same_as_input())
    ... def _identity(inputs, settings, ctx):
    ...     return inputs["input"]
    >>> [p.name for p in PROGRAMS]
    ['identity']
    """

    def __init__(self) -> None:
        self._items: dict[str, Program] = {}

    def add(self, prog: Program) -> Program:
        if prog.name in self._items:
            raise ConfigError(f"program {prog.name!r} is defined twice")
        self._items[prog.name] = prog
        return prog

    def program(self, name: str, **kwargs) -> Callable:
        """Decorator: define ``function`` as a :class:`Program` called ``name`` (keyword arguments as Program's;
        the description defaults to the docstring's first line)."""

        def deco(fn):
            desc = kwargs.pop("description", (fn.__doc__ or "").strip().split("\n")[0])
            self.add(Program(name=name, function=fn, description=desc, **kwargs))
            return fn

        return deco

    def __iter__(self) -> Iterator[Program]:
        return iter(list(self._items.values()))

    def __len__(self) -> int:
        return len(self._items)

    def __getitem__(self, name: str) -> Program:
        return self._items[name]
