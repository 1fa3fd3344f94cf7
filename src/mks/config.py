"""The configuration layer: a TOML table becomes a frozen settings dataclass, with every key and type checked.

Specs, scenes, programs, drivers and models all read their tables through :func:`build_settings`:

- an unknown key is a :class:`~mks.errors.ConfigError` naming where it was found (file and table) and the key,
  with a "did you mean" hint;
- a value is checked against the field's type hint (``bool``, ``int``, ``float``, ``str``, ``Literal``, tuples,
  unions, tables, nested settings dataclasses); TOML lists become tuples where the hint asks for one;
- the dataclass itself holds the only defaults and may reject values in ``__post_init__`` (a ``ValueError``
  becomes a ``ConfigError`` naming ``where``).

Poses have one dialect everywhere (:func:`parse_pose`): a table with ``translation`` (metres) plus ``rpy_deg``
(roll, pitch, yaw about x, y, z, degrees) or ``quaternion_xyzw``; or ``eye`` plus ``target`` (plus ``up``) for
a camera looking at a point. The maths lives in :mod:`mks.transform`.

>>> import dataclasses
>>> @dataclasses.dataclass(frozen=True)
... class S:
...     radius: float = 0.05
>>> build_settings(S, {"radius": 1}, where="demo.toml [normals]")
S(radius=1.0)
"""
from __future__ import annotations

import dataclasses
import difflib
import math
import os
import types
import typing
from collections.abc import Iterable, Mapping, Sequence

import numpy as np

from mks.errors import ConfigError

__all__ = ["POSE_KEYS", "build_settings", "check_keys", "coerce", "derived_settings", "did_you_mean",
           "field_default", "floats",
           "parse_pose", "path_where", "settings_table"]


def did_you_mean(key: str, options: Iterable[str]) -> str:
    """`` (did you mean 'x'?)`` for the closest of ``options``, or an empty string."""
    hint = difflib.get_close_matches(str(key), list(options), n=1)
    return f" (did you mean {hint[0]!r}?)" if hint else ""


def check_keys(table: Mapping, allowed: Iterable[str], *, where: str, what: str = "key",
               renamed: Mapping[str, str] | None = None) -> None:
    """Refuse a key of ``table`` that is not in ``allowed``.

    ``renamed`` maps former spellings to the current keys, for the hint.

    Raises
    ------
    ConfigError
        ``"{where}: unknown {what} 'k' (did you mean 'kk'?); {what}s are [...]"``.
    """
    allowed = list(allowed)
    for key in table:
        if key not in allowed:
            hint = (f" (did you mean {renamed[key]!r}?)" if renamed and key in renamed
                    else did_you_mean(key, allowed))
            raise ConfigError(f"{where}: unknown {what} {key!r}{hint}; "
                              f"{what}s are {sorted(allowed) or 'none'}")


def build_settings(cls: type, params: Mapping[str, typing.Any] | None, *, where: str,
                   what: str = "parameter") -> typing.Any:
    """Make the settings dataclass ``cls`` from a table of parameters.

    Parameters
    ----------
    cls : dataclass type
        The settings class; its field defaults are the only defaults.
    params : mapping
        The table (from TOML or keyword arguments).
    where : str
        Where the table was found, e.g. ``"robot.toml [logical.normals] params"``; every message starts with it.
    what : str
        What the keys are called in messages (``parameter``, ``key``).

    Returns
    -------
    settings : cls

    Raises
    ------
    ConfigError
        For an unknown key (with a "did you mean" hint), a value of the wrong type, a missing required key, or
        a value ``cls`` rejects.
    """
    params = {} if params is None else params
    if not isinstance(params, Mapping):
        raise ConfigError(f"{where}: expected a table of {what}s, got {type(params).__name__} {params!r}")
    if not (isinstance(cls, type) and dataclasses.is_dataclass(cls)):
        raise ConfigError(f"{where}: settings must be a dataclass type, got {cls!r}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    check_keys(params, fields, where=where, what=what)
    hints = _hints(cls)
    values = {key: coerce(value, hints.get(key), where=f"{where}: {what} {key!r}") for key, value in params.items()}
    missing = [n for n, f in fields.items() if f.default is dataclasses.MISSING
               and f.default_factory is dataclasses.MISSING and n not in values]
    if missing:
        raise ConfigError(f"{where}: missing {what} {missing[0]!r}" if len(missing) == 1 else
                          f"{where}: missing {what}s {missing}")
    try:
        return cls(**values)
    except ConfigError as exc:
        msg = str(exc)
        raise ConfigError(msg if msg.startswith(where) else f"{where}: {msg}") from exc
    except (ValueError, TypeError) as exc:
        raise ConfigError(f"{where}: {exc}") from exc


def settings_table(settings) -> dict:
    """The table that :func:`build_settings` would turn back into ``settings`` (nested dataclasses included)."""
    out = {}
    for f in dataclasses.fields(settings):
        if not f.init:
            continue
        v = getattr(settings, f.name)
        out[f.name] = settings_table(v) if dataclasses.is_dataclass(v) and not isinstance(v, type) else v
    return out


def field_default(cls: type, name: str):
    """The default of field ``name`` of the settings class ``cls`` (for CLI help and derived settings).

    Raises
    ------
    KeyError
        If ``cls`` has no such field or it has no default.
    """
    for f in dataclasses.fields(cls):
        if f.name == name:
            if f.default is not dataclasses.MISSING:
                return f.default
            if f.default_factory is not dataclasses.MISSING:
                return f.default_factory()
            break
    raise KeyError(f"{cls.__name__} has no default for {name!r}")


def derived_settings(name: str, source: type, fields: Iterable, *, also: Iterable = (), own: Iterable = (),
                     doc: str = "", module: str | None = None) -> type:
    """A frozen settings dataclass whose fields are fields of other settings classes, with their types and
    defaults: a program that exposes part of an algorithm's settings repeats no default.

    Parameters
    ----------
    name : str
        Name of the new class.
    source : dataclass type
        The class that holds the defaults.
    fields : iterable
        The fields to expose, in order: a field name of ``source``, or a pair ``(new_name, source_field)``.
    also : iterable of (dataclass type, fields)
        More sources, each with its fields as above.
    own : iterable of (name, type, default)
        Fields of the new class's own (settings of the program itself, not of the algorithm).
    doc : str
        The new class's docstring.
    module : str, optional
        ``__module__`` of the new class (for listings and pickling).

    Raises
    ------
    KeyError
        If a source has no such field, or it has no default.
    """
    spec = []
    for src, names in [(source, fields), *also]:
        hints = _hints(src)
        known = {f.name for f in dataclasses.fields(src)}
        for item in names:
            new, old = (item, item) if isinstance(item, str) else item
            if old not in known:
                raise KeyError(f"{src.__name__} has no field {old!r}")
            spec.append((new, hints.get(old, typing.Any), dataclasses.field(default=field_default(src, old))))
    spec += [(n, t, dataclasses.field(default=d)) for n, t, d in own]
    cls = dataclasses.make_dataclass(name, spec, frozen=True)
    if module:
        cls.__module__ = module
    cls.__doc__ = doc or f"Settings of {source.__name__} (its defaults)."
    return cls


def _hints(cls: type) -> dict:
    try:
        return typing.get_type_hints(cls)
    except Exception:  # unresolvable annotations: rely on the class's own validation
        return {}


def coerce(value, hint, *, where: str):
    """Check a TOML value against a type hint and convert it (lists to tuples, ints to floats).

    Raises
    ------
    ConfigError
        Naming ``where``, the expected type and the value.
    """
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
                return coerce(value, opt, where=where)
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
            return tuple(coerce(v, a, where=where) for v, a in zip(value, args))
        out = [coerce(v, item, where=f"{where}[{i}]") for i, v in enumerate(value)]
        return tuple(out) if origin is tuple or hint is tuple else out
    if origin in (dict, Mapping) or hint is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}: expected a table, got {type(value).__name__} {value!r}")
        return dict(value)
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        if isinstance(value, hint):
            return value
        return build_settings(hint, value, where=where, what="key")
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


# ------------------------------------------------------------------------------------------------- poses
#: The keys of a pose table.
POSE_KEYS = ("translation", "rpy_deg", "quaternion_xyzw", "eye", "target", "up", "matrix")
# Spellings of earlier versions, named in the hint of an unknown key.
_POSE_RENAMED = {"xyz": "translation", "position": "translation", "quat_xyzw": "quaternion_xyzw",
                 "quaternion": "quaternion_xyzw", "rpy": "rpy_deg"}


def floats(table: Mapping, key: str, n: int, *, where: str) -> np.ndarray:
    """``table[key]`` as ``n`` finite numbers (float64), or a ConfigError naming ``where`` and the key."""
    value = table[key]
    if not (isinstance(value, (list, tuple)) and len(value) == n
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)
            and all(math.isfinite(v) for v in value)):
        raise ConfigError(f"{where}: key {key!r}: expected {n} finite numbers, got {value!r}")
    return np.asarray(value, dtype=np.float64)


def parse_pose(table, *, where: str) -> np.ndarray:
    """A 4x4 rigid transform from a pose table, the one pose dialect of specs and scenes.

    Parameters
    ----------
    table : mapping or None
        ``{translation = [x, y, z], rpy_deg = [roll, pitch, yaw]}`` (metres; fixed-axis angles in degrees,
        ``R = Rz(yaw) Ry(pitch) Rx(roll)``, REP 103) or ``{translation, quaternion_xyzw = [x, y, z, w]}``; a
        missing translation is the origin and a missing rotation the identity. Or
        ``{eye = [x, y, z], target = [x, y, z], up = [x, y, z]}``: an optical frame (z forward, x right, y down)
        at ``eye`` looking at ``target`` (``up`` defaults to +z; :func:`mks.transform.look_at`). Or
        ``{matrix = [[...], ...]}``: the 4x4 rows themselves. None is the identity.
    where : str
        Names the file and table in messages, e.g. ``"robot.toml: [physical.laser] pose"``.

    Returns
    -------
    T : ndarray, shape (4, 4)

    Raises
    ------
    ConfigError
        For an unknown key (with a "did you mean" hint), a malformed vector, two rotation forms, a mix of
        dialects, a zero quaternion, coinciding eye and target, or a matrix that is not a rigid transform.
    """
    from mks.errors import MksError
    from mks.transform import check_transform, from_rotation_translation, look_at, rotation_from_quaternion, \
        rotation_from_rpy_deg

    if table is None:
        return np.eye(4)
    if not isinstance(table, Mapping):
        raise ConfigError(f"{where}: expected a table such as {{ translation = [x, y, z], rpy_deg = [r, p, y] }}, "
                          f"got {type(table).__name__} {table!r}")
    check_keys(table, POSE_KEYS, where=where, renamed=_POSE_RENAMED)
    if "matrix" in table:
        if len(table) != 1:
            raise ConfigError(f"{where}: key 'matrix' excludes the other keys")
        try:
            T = np.asarray(table["matrix"], dtype=np.float64)
            return check_transform(T, f"{where}: key 'matrix'")
        except (TypeError, ValueError) as exc:
            msg = str(exc)
            raise ConfigError(msg if msg.startswith(where) else f"{where}: key 'matrix': {msg}") from None
    if "eye" in table or "target" in table or "up" in table:
        mixed = [k for k in ("translation", "rpy_deg", "quaternion_xyzw") if k in table]
        if mixed:
            raise ConfigError(f"{where}: key {mixed[0]!r}: give eye/target or translation/rotation, not both")
        for key in ("eye", "target"):
            if key not in table:
                raise ConfigError(f"{where}: key {key!r}: a look-at pose needs both 'eye' and 'target'")
        up = floats(table, "up", 3, where=where) if "up" in table else (0.0, 0.0, 1.0)
        try:
            return look_at(floats(table, "eye", 3, where=where), floats(table, "target", 3, where=where), up)
        except MksError as exc:
            raise ConfigError(f"{where}: key 'target': {exc}") from None
    if "rpy_deg" in table and "quaternion_xyzw" in table:
        raise ConfigError(f"{where}: key 'quaternion_xyzw': give 'rpy_deg' or 'quaternion_xyzw', not both")
    t = floats(table, "translation", 3, where=where) if "translation" in table else np.zeros(3)
    R = np.eye(3)
    if "rpy_deg" in table:
        R = rotation_from_rpy_deg(floats(table, "rpy_deg", 3, where=where))
    elif "quaternion_xyzw" in table:
        q = floats(table, "quaternion_xyzw", 4, where=where)
        try:
            R = rotation_from_quaternion(q)
        except MksError as exc:
            raise ConfigError(f"{where}: key 'quaternion_xyzw': {exc}") from None
    return from_rotation_translation(R, t)


def path_where(path: str | os.PathLike | None, table: str) -> str:
    """``"file [table]"`` (or ``"[table]"`` without a file), the ``where`` of messages."""
    return f"{path} [{table}]" if path else f"[{table}]"
