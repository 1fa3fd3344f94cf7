"""Logical sensors after Henderson's Logical Sensor Specification.

A logical sensor has named inputs (physical or logical sensors), a program (a registered algorithm with its
parameters) and a characteristic output vector. Its ordered list of *alternates* holds other (inputs, program)
pairs that deliver the same output vector: when the primary cannot run, because an input is non-operational or
the program fails, the next alternate does. The kernel (:mod:`mks.sensors.kernel`) evaluates them.
"""
from __future__ import annotations

import dataclasses
import typing
from collections.abc import Mapping, Sequence

from mks.errors import ConfigError
from mks.schema import Schema
from mks.sensors import registry
from mks.sensors.program_type import Program


@dataclasses.dataclass(frozen=True)
class Alternate:
    """One way for a logical sensor to produce its output: a program run on some inputs.

    Parameters
    ----------
    program : Program
    settings : dataclass instance
        The program's validated parameters.
    inputs : mapping of role to sensor name
        Which sensor feeds each of the program's input roles.
    where : str
        Where it was declared, for error messages.
    """

    program: Program
    settings: typing.Any
    inputs: Mapping[str, str]
    where: str = ""

    @classmethod
    def build(cls, program: str | Program, inputs: Sequence[str] | Mapping[str, str],
              params: Mapping | None = None, *, where: str = "") -> "Alternate":
        """Resolve a program name, bind the inputs to its roles and validate the parameters.

        ``inputs`` is a list of sensor names (bound to the program's roles in order; for a program with any number
        of inputs each role is the sensor's name) or a table ``{role = sensor}``.
        """
        try:
            prog = program if isinstance(program, Program) else registry.get(program)
        except ConfigError as exc:
            raise ConfigError(f"{where} program: {exc}") from None
        bound = bind_inputs(prog, inputs, where=where)
        settings = prog.make_settings(params, where=f"{where} params")
        return cls(prog, settings, bound, where)

    @property
    def sources(self) -> tuple[str, ...]:
        return tuple(self.inputs.values())

    def describe(self) -> str:
        return f"{self.program.name}({', '.join(f'{r}={s}' if r != s else s for r, s in self.inputs.items())})"


def bind_inputs(prog: Program, inputs: Sequence[str] | Mapping[str, str], *, where: str) -> dict[str, str]:
    """Map a program's input roles to sensor names, with errors naming ``where``."""
    if isinstance(inputs, str):
        inputs = [inputs]
    if isinstance(inputs, Mapping):
        bound = {str(k): v for k, v in inputs.items()}
        if prog.roles is not None:
            unknown = [r for r in bound if r not in prog.roles]
            if unknown:
                raise ConfigError(f"{where}: inputs: program {prog.name!r} has no input role(s) {unknown}; its "
                                  f"roles are {list(prog.roles)}")
            missing = [r for r in prog.roles if r not in bound]
            if missing:
                raise ConfigError(f"{where}: inputs: program {prog.name!r} needs input role(s) {missing}")
    else:
        names = list(inputs)
        if prog.roles is None:
            if not names:
                raise ConfigError(f"{where}: inputs: program {prog.name!r} needs at least one input")
            if len(set(names)) != len(names):
                raise ConfigError(f"{where}: inputs: a sensor is listed twice in {names}")
            bound = {n: n for n in names}
        else:
            if len(names) != len(prog.roles):
                raise ConfigError(f"{where}: inputs: program {prog.name!r} takes {len(prog.roles)} input(s) "
                                  f"{list(prog.roles)}, got {len(names)}: {names}")
            bound = dict(zip(prog.roles, names))
    for role, src in bound.items():
        if not isinstance(src, str) or not src:
            raise ConfigError(f"{where}: inputs: role {role!r} must name a sensor, got {src!r}")
    return bound


@dataclasses.dataclass
class LogicalSensor:
    """A logical sensor: a primary (inputs, program) pair and its ordered alternates.

    Parameters
    ----------
    name : str
    alternates : list of Alternate
        ``alternates[0]`` is the primary; the others are tried in order.
    output : Schema, optional
        The declared characteristic output vector. When None, the primary's inferred vector is used.
    operational : bool
        A non-operational logical sensor delivers nothing (its consumers fall back in turn).
    where : str
        Where it was declared, for error messages.
    """

    name: str
    alternates: list[Alternate]
    output: Schema | None = None
    operational: bool = True
    where: str = ""
    active: int | None = dataclasses.field(default=None, compare=False)

    kind = "logical"

    def __post_init__(self):
        if not self.name:
            raise ConfigError("a sensor needs a name")
        if not self.alternates:
            raise ConfigError(f"{self.where or self.name}: a logical sensor needs a program")

    @property
    def primary(self) -> Alternate:
        return self.alternates[0]

    @property
    def inputs(self) -> tuple[str, ...]:
        """Inputs of the primary."""
        return self.primary.sources

    def dependencies(self) -> set[str]:
        """Every sensor any alternate reads."""
        return {s for alt in self.alternates for s in alt.sources}

    def describe(self) -> str:
        state = "" if self.operational else " [non-operational]"
        alts = "".join(f"; alternate {k}: {a.describe()}" for k, a in enumerate(self.alternates[1:], 1))
        return f"logical {self.name}: {self.primary.describe()}{alts}{state}"
