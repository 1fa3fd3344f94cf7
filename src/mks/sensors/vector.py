"""Characteristic output vectors: parsing them from a spec, and holding frames to them.

The MKS paper gives every sensor "a characteristic output vector that defines exactly the name and the allowed
range of data". Here that vector is a :class:`mks.schema.Schema`. A sensor whose frame lacks a declared field, or
holds a value outside a field's range, has failed; so whichever alternate produced a frame, the consumers see the
same vector.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence

from mks.errors import ConfigError, MksError, SchemaError
from mks.frame import Frame
from mks.schema import STANDARD_FIELDS, FieldSchema, Schema

_FIELD_KEYS = {"name", "dtype", "count", "unit", "valid_min", "valid_max", "resolution"}


def parse_output(items, *, where: str) -> Schema:
    """An output vector from a spec: a list whose entries are standard field names or field tables.

    ``["x", "y", "z", {name = "radius", unit = "px", valid_min = 0}]``: a string names a standard field (see
    :data:`mks.schema.STANDARD_FIELDS`); a table gives :class:`~mks.schema.FieldSchema` keys. A table whose name is
    standard starts from the standard schema and overrides the keys given.

    Raises
    ------
    ConfigError
        Naming ``where`` and the entry at fault.
    """
    if not isinstance(items, Sequence) or isinstance(items, str):
        raise ConfigError(f"{where}: expected a list of field names or field tables, got {items!r}")
    out: list[FieldSchema] = []
    for k, item in enumerate(items):
        at = f"{where}[{k}]"
        if isinstance(item, str):
            if item not in STANDARD_FIELDS:
                raise ConfigError(f"{at}: {item!r} is not a standard field; give it as a table "
                                  f"{{name = {item!r}, dtype = ..., unit = ...}} (standard fields are "
                                  f"{sorted(STANDARD_FIELDS)})")
            out.append(STANDARD_FIELDS[item])
            continue
        if not isinstance(item, Mapping):
            raise ConfigError(f"{at}: expected a field name or a table, got {item!r}")
        unknown = set(item) - _FIELD_KEYS
        if unknown:
            raise ConfigError(f"{at}: unknown key(s) {sorted(unknown)}; field keys are {sorted(_FIELD_KEYS)}")
        if "name" not in item:
            raise ConfigError(f"{at}: a field table needs a 'name'")
        base = STANDARD_FIELDS.get(item["name"])
        try:
            fs = base.replace(**{k: v for k, v in item.items() if k != "name"}) if base else FieldSchema(**item)
        except (MksError, TypeError, ValueError) as exc:
            raise ConfigError(f"{at}: {exc}") from exc
        out.append(fs)
    try:
        return Schema(out)
    except SchemaError as exc:
        raise ConfigError(f"{where}: {exc}") from exc


def compatible(a: FieldSchema, b: FieldSchema) -> bool:
    """Whether a value of schema ``a`` can stand for one of schema ``b``: same count, and same unit when both say."""
    return a.count == b.count and (not a.unit or not b.unit or a.unit == b.unit)


def describe_mismatch(got: Schema, want: Schema) -> str | None:
    """Why an output vector ``got`` cannot be held to ``want``, or None when it can."""
    missing = [n for n in want if n not in got]
    if missing:
        return f"lacks field(s) {missing} (has {list(got)})"
    for name, fs in want.items():
        if not compatible(got[name], fs):
            g = got[name]
            return (f"field {name!r} is {g.count} x {g.unit or 'unitless'}, but the output vector declares "
                    f"{fs.count} x {fs.unit or 'unitless'}")
    return None


def conform(frame: Frame, vector: Schema, *, where: str = "") -> Frame:
    """The frame restricted to the output vector's fields, in its order, cast to its dtypes.

    Raises
    ------
    SchemaError
        If a field is missing, has the wrong component count or unit, or holds a value outside its valid range.
    """
    prefix = f"{where}: " if where else ""
    why = describe_mismatch(frame.schema, vector)
    if why:
        raise SchemaError(f"{prefix}output {why}")
    if list(frame.schema.values()) == list(vector.values()):
        return frame
    fields = {}
    for name, fs in vector.items():
        fields[name] = fs.check(frame[name], source=where)
    return Frame(fields, schema=list(vector.values()), shape=frame.shape, frame_id=frame.frame_id,
                 stamp=frame.stamp, T_frame_sensor=frame.T_frame_sensor,
                 source_index=frame.source_index,
                 dont_care={k: v for k, v in frame.dont_care.items() if k in fields}, meta=frame.meta)


def same_vector(a: Schema, b: Schema) -> bool:
    """Whether two output vectors name the same fields with compatible counts and units (dtypes may differ)."""
    return set(a) == set(b) and all(compatible(a[n], b[n]) for n in a)
