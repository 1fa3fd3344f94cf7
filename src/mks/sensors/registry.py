"""The registries of drivers and programs, filled from the entry-point groups ``mks.drivers`` and ``mks.programs``.

The built-in drivers and programs are found exactly as plugins are: ``pyproject.toml`` declares them as entry
points, so this module imports none of them. A driver entry point is named after the driver and loads a
:class:`~mks.sensors.driver.DriverType`::

    [project.entry-points."mks.drivers"]
    file = "mks.sensors.drivers.file:DRIVER"

A program entry point names a collection and loads a :class:`~mks.sensors.program_type.Program`, an iterable of
them, or a callable returning either::

    [project.entry-points."mks.programs"]
    builtins = "mks.sensors.programs.builtins:PROGRAMS"

Entry points are read once per registry and loaded on first use of a name (driver entry points one by one, so a
spec that uses only files never imports the simulator). A plugin that fails to load is a warning, not fatal.
Code may also register at run time (:func:`register_driver`, :func:`register`, :func:`program`).
"""
from __future__ import annotations

import os
import typing
import warnings
from collections.abc import Callable, Iterable, Mapping
from importlib.metadata import EntryPoint, entry_points
from pathlib import Path

from mks.config import build_settings, did_you_mean
from mks.errors import ConfigError, InputError
from mks.sensors.driver import Driver, DriverType
from mks.sensors.program_type import Program

__all__ = ["DRIVER_ENTRY_POINT_GROUP", "ENTRY_POINT_GROUP", "PROGRAM_ENTRY_POINT_GROUP", "Registry", "DRIVERS",
           "PROGRAMS", "available", "drivers", "get", "get_driver", "lookup", "make_driver", "program", "register",
           "register_driver", "unregister", "unregister_driver"]

DRIVER_ENTRY_POINT_GROUP = "mks.drivers"
PROGRAM_ENTRY_POINT_GROUP = "mks.programs"
#: Kept under its older name.
ENTRY_POINT_GROUP = PROGRAM_ENTRY_POINT_GROUP


def lookup(table: Mapping, name: str, what: str):
    """``table[name]``, or a :class:`ConfigError` suggesting the closest of the ``what`` names."""
    if name not in table:
        raise ConfigError(f"unknown {what} {name!r}{did_you_mean(name, table)}; {what}s are {sorted(table)}")
    return table[name]


class Registry:
    """Named items of one kind, registered at run time or discovered through an entry-point group.

    Parameters
    ----------
    kind : str
        ``"driver"`` or ``"program"``, for messages.
    group : str
        The entry-point group.
    accept : callable
        ``accept(obj) -> list of items``: what an entry point's object contributes (raises ConfigError when it
        is of the wrong type).
    by_name : bool
        True when an entry point's name is the item's name (it then loads only when that name is asked for);
        False when entry points name collections, which all load on the first lookup.
    """

    def __init__(self, kind: str, group: str, accept: Callable[[typing.Any], list], *, by_name: bool):
        self.kind = kind
        self.group = group
        self._accept = accept
        self._by_name = by_name
        self._items: dict[str, typing.Any] = {}
        self._pending: dict[str, EntryPoint] = {}
        self._discovered = False

    # ------------------------------------------------------------------------------------------- entries
    def add_entry_points(self, eps: Iterable[EntryPoint]) -> None:
        """Queue entry points (as read from the installed metadata, or made by hand in tests)."""
        for ep in eps:
            self._pending[ep.name] = ep

    def _discover(self) -> None:
        if not self._discovered:
            self._discovered = True
            self.add_entry_points(entry_points(group=self.group))

    def _load(self, ep_name: str) -> None:
        ep = self._pending.pop(ep_name)
        try:
            obj = ep.load()
            items = self._accept(obj)
        except Exception as exc:
            warnings.warn(f"plugin entry point {ep.name!r} ({ep.value}) of {self.group} failed to load: {exc}",
                          stacklevel=3)
            return
        for item in items:
            if item.name not in self._items:  # run-time registrations win over entry points
                self._items[item.name] = item

    def _load_all(self) -> None:
        self._discover()
        for ep_name in list(self._pending):
            self._load(ep_name)

    # ------------------------------------------------------------------------------------------- queries
    def add(self, item, *, replace: bool = False):
        name = getattr(item, "name", None)
        if not name or not isinstance(name, str):
            raise ConfigError(f"a {self.kind} name must be a non-empty string, got {name!r}")
        if self._by_name:
            self._discover()
            if name in self._pending:  # an explicit registration replaces the installed one
                self._pending.pop(name)
        if name in self._items and not replace and self._items[name] is not item:
            raise ConfigError(f"a {self.kind} named {name!r} is already registered; pass replace=True")
        self._items[name] = item
        return item

    def remove(self, name: str) -> None:
        self._items.pop(name, None)

    def get(self, name: str):
        if name not in self._items:
            self._discover()
            if self._by_name and name in self._pending:
                self._load(name)
            elif not self._by_name:
                self._load_all()
        if name not in self._items and not self._items and not self._pending:
            raise ConfigError(f"unknown {self.kind} {name!r}: no {self.kind}s are registered; is mks installed "
                              f"(pip install -e .), so that the entry points of {self.group} are found?")
        return lookup(self._items, name, self.kind)

    def all(self) -> dict[str, typing.Any]:
        self._load_all()
        return dict(sorted(self._items.items()))

    def names(self) -> list[str]:
        """Every name, loaded or not (reads no plugin module for by-name registries)."""
        self._discover()
        if not self._by_name:
            self._load_all()
        return sorted(set(self._items) | set(self._pending))


def _accept_driver(obj) -> list[DriverType]:
    if callable(obj) and not isinstance(obj, DriverType):
        obj = obj()
    if not isinstance(obj, DriverType):
        raise ConfigError(f"a driver entry point must load a DriverType, got {type(obj).__name__}")
    return [obj]


def _accept_programs(obj) -> list[Program]:
    if callable(obj) and not isinstance(obj, Program):
        obj = obj()
    items = [obj] if isinstance(obj, Program) else list(obj or ())
    bad = [type(i).__name__ for i in items if not isinstance(i, Program)]
    if bad:
        raise ConfigError(f"a program entry point must load Programs, got {bad}")
    return items


#: The driver registry.
DRIVERS = Registry("driver", DRIVER_ENTRY_POINT_GROUP, _accept_driver, by_name=True)
#: The program registry.
PROGRAMS = Registry("program", PROGRAM_ENTRY_POINT_GROUP, _accept_programs, by_name=False)


# ------------------------------------------------------------------------------------------------ drivers
def register_driver(dtype: DriverType, *, replace: bool = False) -> DriverType:
    """Add a driver type at run time (``replace=True`` to override one of the same name)."""
    if not isinstance(dtype, DriverType):
        raise ConfigError(f"can only register a DriverType, got {type(dtype).__name__}")
    return DRIVERS.add(dtype, replace=replace)


def unregister_driver(name: str) -> None:
    DRIVERS.remove(name)


def get_driver(name: str) -> DriverType:
    """The driver type registered as ``name`` (ConfigError with the closest name otherwise)."""
    return DRIVERS.get(name)


def drivers() -> dict[str, DriverType]:
    """Every driver type, by name (loads every driver entry point)."""
    return DRIVERS.all()


def make_driver(name: str, params: Mapping | None, *, base_dir: str | os.PathLike = ".", where: str = "") -> Driver:
    """Build a driver from its registered name and a ``params`` table (paths relative to ``base_dir``).

    Raises
    ------
    ConfigError
        Naming ``where``, for an unknown driver, an unknown or ill-typed parameter, or a factory that rejects
        its settings.
    """
    dtype = get_driver(name)
    where = where or f"driver {name!r}"
    settings = build_settings(dtype.settings_type, params or {}, where=where)
    return build_driver(dtype, settings, base_dir=base_dir, where=where)


def build_driver(dtype: DriverType, settings, *, base_dir: str | os.PathLike = ".", where: str = "") -> Driver:
    """Call a driver type's factory on validated settings, with its errors naming ``where``."""
    where = where or f"driver {dtype.name!r}"
    try:
        drv = dtype.factory(settings, Path(base_dir))
    except (ConfigError, InputError, ValueError) as exc:
        msg = str(exc)
        raise ConfigError(msg if msg.startswith(where) else f"{where}: {msg}") from exc
    if not isinstance(drv, Driver):
        raise ConfigError(f"{where}: the factory of driver {dtype.name!r} returned {type(drv).__name__}, "
                          f"not a Driver")
    return drv


# ----------------------------------------------------------------------------------------------- programs
def register(prog: Program, *, replace: bool = False) -> Program:
    """Add a program at run time (``replace=True`` to override one of the same name)."""
    if not isinstance(prog, Program):
        raise ConfigError(f"can only register a Program, got {type(prog).__name__}")
    return PROGRAMS.add(prog, replace=replace)


def unregister(name: str) -> None:
    PROGRAMS.remove(name)


def program(name: str, **kwargs) -> Callable:
    """Decorator: register ``function`` as a :class:`Program` called ``name``; keyword arguments as Program's."""

    def deco(fn):
        desc = kwargs.pop("description", (fn.__doc__ or "").strip().split("\n")[0])
        register(Program(name=name, function=fn, description=desc, **kwargs), replace=True)
        return fn

    return deco


def get(name: str) -> Program:
    """The program registered as ``name``.

    Raises
    ------
    ConfigError
        If no such program exists; the message suggests the closest name.
    """
    return PROGRAMS.get(name)


def available() -> dict[str, Program]:
    """Every registered program, by name."""
    return PROGRAMS.all()
