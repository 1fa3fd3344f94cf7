"""Field schemas: the characteristic output vector of a sensor.

A :class:`FieldSchema` states, for one named per-point field, its dtype, its number of components, its unit, its
valid range and its resolution (the smallest difference the sensor can report). A :class:`Schema` is the ordered
set of a frame's field schemas. Coercion (:func:`coarser`, :func:`coerce_values`) forces same-named fields of
different precision onto the coarser of the two, as the MKS paper asks of fusion.
"""
from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Iterator, Mapping

import numpy as np

from mks.errors import SchemaError

RANGE_POLICIES = ("error", "clip")


@dataclasses.dataclass(frozen=True)
class FieldSchema:
    """Schema of one per-point field.

    Parameters
    ----------
    name : str
        Field name, for example ``"x"``, ``"normal_x"`` or ``"fpfh"``.
    dtype : str
        numpy dtype name of the stored values, for example ``"float32"``.
    count : int
        Number of components per point (33 for a 33-bin histogram).
    unit : str
        Physical unit (``"m"`` for coordinates); empty for unitless values.
    valid_min, valid_max : float
        Inclusive valid range. NaN is always allowed in floating fields: it marks a missing value.
    resolution : float
        Smallest step the source can resolve, in ``unit``; 0 means the full precision of ``dtype``.
    """

    name: str
    dtype: str = "float32"
    count: int = 1
    unit: str = ""
    valid_min: float = -math.inf
    valid_max: float = math.inf
    resolution: float = 0.0

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise SchemaError(f"field name must be a non-empty string, got {self.name!r}")
        try:
            dt = np.dtype(self.dtype)
        except TypeError as exc:
            raise SchemaError(f"field {self.name!r}: unknown dtype {self.dtype!r}") from exc
        if dt.kind not in "biuf":
            raise SchemaError(f"field {self.name!r}: dtype {dt} is not numeric")
        object.__setattr__(self, "dtype", dt.name)
        if int(self.count) != self.count or self.count < 1:
            raise SchemaError(f"field {self.name!r}: count must be a positive integer, got {self.count!r}")
        object.__setattr__(self, "count", int(self.count))
        lo, hi = float(self.valid_min), float(self.valid_max)
        if math.isnan(lo) or math.isnan(hi) or lo > hi:
            raise SchemaError(f"field {self.name!r}: invalid range [{self.valid_min}, {self.valid_max}]")
        object.__setattr__(self, "valid_min", lo)
        object.__setattr__(self, "valid_max", hi)
        res = float(self.resolution)
        if not (res >= 0 and math.isfinite(res)):
            raise SchemaError(f"field {self.name!r}: resolution must be finite and >= 0, got {self.resolution!r}")
        object.__setattr__(self, "resolution", res)

    @property
    def np_dtype(self) -> np.dtype:
        return np.dtype(self.dtype)

    @property
    def is_float(self) -> bool:
        return self.np_dtype.kind == "f"

    def replace(self, **changes) -> "FieldSchema":
        """A copy with some attributes changed."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    def check(self, values: np.ndarray, *, on_range: str = "error", source: str = "") -> np.ndarray:
        """Validate ``values`` against this schema and return them as this schema's dtype.

        Parameters
        ----------
        values : ndarray, shape (N,) or (N, count)
        on_range : {"error", "clip"}
            What to do with finite values outside ``[valid_min, valid_max]``.
        source : str
            Where the values come from, for the error message.

        Returns
        -------
        ndarray
            The values, cast without a copy when the dtype already matches; clipped values are a new array.
        """
        where = f"{source}: " if source else ""
        if on_range not in RANGE_POLICIES:
            raise SchemaError(f"on_range must be one of {RANGE_POLICIES}, got {on_range!r}")
        arr = np.asarray(values)
        expected = (arr.shape[0],) if self.count == 1 else (arr.shape[0], self.count) if arr.ndim else ()
        if arr.ndim == 0 or arr.shape != expected:
            want = "(N,)" if self.count == 1 else f"(N, {self.count})"
            raise SchemaError(f"{where}field {self.name!r} has shape {arr.shape}, expected {want}")
        if arr.dtype.kind not in "biuf":
            raise SchemaError(f"{where}field {self.name!r} has non-numeric dtype {arr.dtype}")
        dt = self.np_dtype
        if arr.dtype != dt:
            if dt.kind in "iub" and arr.dtype.kind == "f":
                if not np.all(np.isfinite(arr)):
                    raise SchemaError(f"{where}field {self.name!r} ({dt}) holds NaN or inf")
                if not np.array_equal(arr, np.round(arr)):
                    raise SchemaError(f"{where}field {self.name!r} ({dt}) holds non-integer values")
            if dt.kind in "iu" and arr.size and arr.dtype.kind in "iuf":
                # A cast that wraps around (-1 -> 4294967295) would be silent garbage.
                info = np.iinfo(dt)
                lo, hi = arr.min(), arr.max()
                if lo < info.min or hi > info.max:
                    raise SchemaError(f"{where}field {self.name!r}: values [{lo}, {hi}] do not fit {dt}")
            with np.errstate(over="ignore"):
                cast = arr.astype(dt)
            if dt.kind == "f" and arr.dtype.kind == "f" and np.any(np.isinf(cast) & np.isfinite(arr)):
                raise SchemaError(f"{where}field {self.name!r}: values overflow {dt}")
            arr = cast
        if arr.size and (math.isfinite(self.valid_min) or math.isfinite(self.valid_max)) and not (
                dt.kind in "iu" and self.valid_min <= np.iinfo(dt).min and self.valid_max >= np.iinfo(dt).max):
            # (an integer dtype whose every value is in range, e.g. uint8 in [0, 255], needs no check)
            arr = self._check_range(arr, on_range, where)
        return arr

    def _check_range(self, arr: np.ndarray, on_range: str, where: str) -> np.ndarray:
        lo, hi = self.valid_min, self.valid_max
        if self.is_float:
            # Allow a few ulps of rounding, so that a normalised vector is not rejected for 1.0000001.
            tol = 4 * np.finfo(arr.dtype).eps * max(1.0, abs(lo) if math.isfinite(lo) else 0.0,
                                                      abs(hi) if math.isfinite(hi) else 0.0)
            with np.errstate(invalid="ignore"):
                bad = (arr < lo - tol) | (arr > hi + tol)
        else:
            bad = (arr < lo) | (arr > hi)
        if not bad.any():
            return arr
        if on_range == "clip":
            with np.errstate(invalid="ignore"):
                return np.clip(arr, lo, hi).astype(arr.dtype, copy=False)
        rows = np.flatnonzero(bad.reshape(bad.shape[0], -1).any(axis=1))
        first = rows[0]
        raise SchemaError(
            f"{where}field {self.name!r}: {rows.size} value(s) outside the valid range [{lo:g}, {hi:g}] "
            f"{self.unit}".rstrip()
            + f" (first at row {first}: {arr[first].tolist()}); pass on_range='clip' to clip them"
        )


# Schemas of the fields that mks knows by name. Anything else gets a schema inferred from its array.
_INF = math.inf
STANDARD_FIELDS: dict[str, FieldSchema] = {
    s.name: s
    for s in (
        FieldSchema("x", "float32", unit="m"),
        FieldSchema("y", "float32", unit="m"),
        FieldSchema("z", "float32", unit="m"),
        FieldSchema("normal_x", "float32", valid_min=-1.0, valid_max=1.0),
        FieldSchema("normal_y", "float32", valid_min=-1.0, valid_max=1.0),
        FieldSchema("normal_z", "float32", valid_min=-1.0, valid_max=1.0),
        FieldSchema("curvature", "float32", valid_min=0.0, valid_max=1.0),
        FieldSchema("rgb", "uint8", count=3, valid_min=0, valid_max=255),
        FieldSchema("alpha", "uint8", valid_min=0, valid_max=255),
        FieldSchema("intensity", "float32"),
        FieldSchema("label", "uint32"),
        FieldSchema("segment", "int32", valid_min=-1),
        FieldSchema("object", "int32", valid_min=-1),
        FieldSchema("class", "int32", valid_min=-1),
        FieldSchema("ground", "uint8", valid_min=0, valid_max=1),
        FieldSchema("flat", "uint8", valid_min=0, valid_max=1),
    )
}

XYZ = ("x", "y", "z")
NORMALS = ("normal_x", "normal_y", "normal_z")


def infer_field_schema(name: str, values: np.ndarray) -> FieldSchema:
    """The schema of a field: the standard one for a known name, else inferred from the array."""
    arr = np.asarray(values)
    if name in STANDARD_FIELDS:
        std = STANDARD_FIELDS[name]
        if arr.ndim >= 1 and (std.count == 1) == (arr.ndim == 1):
            # Keep a float64 location or normal as float64; the standard dtype is only the default.
            if std.is_float and arr.dtype.kind == "f" and arr.dtype != std.np_dtype:
                return std.replace(dtype=arr.dtype.name)
            return std
    count = 1 if arr.ndim <= 1 else int(np.prod(arr.shape[1:]))
    dtype = arr.dtype.name if arr.dtype.kind in "biuf" else "float64"
    if arr.dtype.kind == "b":
        dtype = "uint8"
    return FieldSchema(name, dtype, count=count)


class Schema(Mapping[str, FieldSchema]):
    """An ordered, immutable mapping from field name to :class:`FieldSchema`."""

    __slots__ = ("_fields",)

    def __init__(self, fields: Iterable[FieldSchema] | Mapping[str, FieldSchema] = ()):
        items = list(fields.values()) if isinstance(fields, Mapping) else list(fields)
        out: dict[str, FieldSchema] = {}
        for f in items:
            if not isinstance(f, FieldSchema):
                raise SchemaError(f"schema entries must be FieldSchema, got {type(f).__name__}")
            if f.name in out:
                raise SchemaError(f"field {f.name!r} appears twice in the schema")
            out[f.name] = f
        self._fields = out

    def __getitem__(self, name: str) -> FieldSchema:
        try:
            return self._fields[name]
        except KeyError:
            raise KeyError(name) from None

    def __iter__(self) -> Iterator[str]:
        return iter(self._fields)

    def __len__(self) -> int:
        return len(self._fields)

    def __repr__(self) -> str:
        return "Schema(" + ", ".join(f"{f.name}:{f.dtype}x{f.count}" for f in self._fields.values()) + ")"

    def __eq__(self, other) -> bool:
        return isinstance(other, Schema) and list(self._fields.values()) == list(other._fields.values())

    def __hash__(self):
        return hash(tuple(self._fields.values()))

    def to_list(self) -> list[dict]:
        return [f.to_dict() for f in self._fields.values()]

    @classmethod
    def from_list(cls, items: Iterable[Mapping]) -> "Schema":
        try:
            return cls(FieldSchema(**dict(item)) for item in items)
        except TypeError as exc:
            raise SchemaError(f"bad schema entry: {exc}") from exc


def coarser(a: FieldSchema, b: FieldSchema) -> FieldSchema:
    """The common schema of two reports of the same field: the coarser resolution and the narrower range.

    This is the paper's coercion that "forces a higher precision range to become a lower one". The dtype is the
    one of the coarser report (the smaller one on a tie).

    Raises
    ------
    SchemaError
        If the fields differ in name, component count or unit, or their valid ranges do not overlap.
    """
    if a.name != b.name:
        raise SchemaError(f"cannot coerce field {a.name!r} with field {b.name!r}")
    if a.count != b.count:
        raise SchemaError(f"field {a.name!r}: cannot coerce {a.count} components with {b.count}")
    if a.unit != b.unit:
        raise SchemaError(f"field {a.name!r}: cannot coerce unit {a.unit!r} with {b.unit!r}")
    lo, hi = max(a.valid_min, b.valid_min), min(a.valid_max, b.valid_max)
    if lo > hi:
        raise SchemaError(f"field {a.name!r}: valid ranges [{a.valid_min}, {a.valid_max}] and "
                          f"[{b.valid_min}, {b.valid_max}] do not overlap")
    if a.resolution != b.resolution:
        coarse = a if a.resolution > b.resolution else b
    else:
        coarse = a if a.np_dtype.itemsize <= b.np_dtype.itemsize else b
    return coarse.replace(valid_min=lo, valid_max=hi)


def coerce_values(values: np.ndarray, schema: FieldSchema) -> np.ndarray:
    """Force values onto a (coarser) schema: clip to its range, round to its resolution, cast to its dtype.

    Parameters
    ----------
    values : ndarray, shape (N,) or (N, count)
    schema : FieldSchema

    Returns
    -------
    ndarray
        A new array of ``schema.dtype``; NaN stays NaN in floating fields.
    """
    arr = np.asarray(values, dtype=np.float64)
    lo, hi, res = schema.valid_min, schema.valid_max, schema.resolution
    with np.errstate(invalid="ignore"):
        arr = np.clip(arr, lo, hi)
        if res > 0:
            arr = np.round(arr / res) * res
            # Rounding may step past a bound that is not on the grid: use the last grid value inside instead.
            g_lo, g_hi = math.ceil(lo / res) * res if math.isfinite(lo) else lo, \
                math.floor(hi / res) * res if math.isfinite(hi) else hi
            arr = np.clip(arr, g_lo, g_hi) if g_lo <= g_hi else np.clip(arr, lo, hi)
    dt = schema.np_dtype
    if dt.kind in "iub":
        if not np.all(np.isfinite(arr)):
            raise SchemaError(f"field {schema.name!r}: NaN cannot be coerced to {dt}")
        arr = np.round(arr)
    return arr.astype(dt)
