"""The feature-location frame: one type for MKS feature vectors and ORC point clouds.

A :class:`Frame` holds N rows of named per-point fields (numpy arrays of shape ``(N,)`` or ``(N, count)``),
each with a :class:`~mks.schema.FieldSchema`. A row usually has a location ``x y z`` (metres, in the frame
``frame_id``) and any features measured there. A frame may be *organized*: ``shape = (height, width)`` with rows
stored row-major and NaN coordinates where the sensor had no return.

Frames are immutable: every operation returns a new frame and shares arrays where it can.
"""
from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

import numpy as np

from mks.errors import InputError, SchemaError
from mks.schema import NORMALS, XYZ, FieldSchema, Schema, coarser, coerce_values, infer_field_schema
from mks.transform import check_transform, transform_points, transform_vectors

_KEEP = object()
_IDENTITY = np.eye(4)
_IDENTITY.setflags(write=False)


def _readonly(arr: np.ndarray) -> np.ndarray:
    view = arr.view()
    view.setflags(write=False)
    return view


def _rgb_uint8(rgb, n: int) -> np.ndarray:
    """Colours as (n, 3) uint8: integers as they are, floats in [0, 1] scaled by 255 and rounded."""
    arr = np.asarray(rgb)
    if arr.ndim == 3:
        arr = arr.reshape(-1, arr.shape[2])
    if arr.shape != (n, 3):
        raise InputError(f"rgb must have shape ({n}, 3), got {np.asarray(rgb).shape}")
    if arr.dtype.kind == "f":
        if not np.isfinite(arr).all() or arr.min(initial=0.0) < 0 or arr.max(initial=0.0) > 1:
            raise InputError("float rgb values must be finite and in [0, 1] (or pass uint8 0..255)")
        return np.rint(arr * 255.0).astype(np.uint8)
    if arr.dtype.kind in "iu":
        if arr.size and (arr.min() < 0 or arr.max() > 255):
            raise InputError("integer rgb values must be in 0..255")
        return arr.astype(np.uint8, copy=False)
    raise InputError(f"rgb must be numbers, got dtype {arr.dtype}")


class Frame:
    """N rows of named per-point fields with a schema, an optional organized shape and a sensor pose.

    Parameters
    ----------
    fields : mapping of str to array_like
        Each value has shape ``(N,)`` or ``(N, count)``. Arrays whose dtype matches the schema are not copied.
    schema : Schema or mapping or iterable of FieldSchema, optional
        Schemas of some or all fields; the others are the standard schema for their name, or inferred.
    shape : (int, int), optional
        Organized shape ``(height, width)``, with ``height * width == N``.
    frame_id : str
        Name of the coordinate frame the locations are expressed in.
    stamp : float
        Acquisition time in seconds.
    T_frame_sensor : array_like, shape (4, 4), optional
        Pose of the sensor in ``frame_id``: ``p_frame = T_frame_sensor @ p_sensor``. Default identity.
    source_index : array_like of int, shape (N,), optional
        For each row, its row in the frame this one was selected from (composed through chains of selections).
    dont_care : mapping of str to array_like of bool, optional
        Per field, the rows whose value is "don't care" (a model reference vector's unused entries).
    meta : mapping, optional
        Free-form provenance (file format, encoding, ...).
    on_range : {"error", "clip"}
        What to do with values outside a field's valid range.
    """

    __slots__ = ("_fields", "_schema", "_shape", "frame_id", "stamp", "_T", "_source_index", "_dont_care",
                 "meta", "_xyz")

    def __init__(
        self,
        fields: Mapping[str, np.ndarray] | None = None,
        *,
        schema: Schema | Mapping[str, FieldSchema] | Iterable[FieldSchema] | None = None,
        shape: tuple[int, int] | None = None,
        frame_id: str = "",
        stamp: float = 0.0,
        T_frame_sensor: np.ndarray | None = None,
        source_index: np.ndarray | None = None,
        dont_care: Mapping[str, np.ndarray] | None = None,
        meta: Mapping | None = None,
        on_range: str = "error",
    ):
        fields = dict(fields or {})
        given = schema if isinstance(schema, Schema) else Schema(schema if schema is not None else ())
        unknown = [n for n in given if n not in fields]
        if unknown:
            raise SchemaError(f"schema names field(s) {unknown} that the frame does not have")
        n = None
        checked: dict[str, np.ndarray] = {}
        schemas: list[FieldSchema] = []
        for name, values in fields.items():
            if not isinstance(name, str) or not name:
                raise SchemaError(f"field names must be non-empty strings, got {name!r}")
            arr = np.asarray(values)
            if arr.ndim == 0:
                raise SchemaError(f"field {name!r} is a scalar; expected an array of shape (N,) or (N, count)")
            if arr.ndim > 2:
                arr = arr.reshape(arr.shape[0], -1)
            if arr.ndim == 2 and arr.shape[1] == 1 and (name not in given or given[name].count == 1):
                arr = arr[:, 0]
            if n is None:
                n = arr.shape[0]
            elif arr.shape[0] != n:
                raise SchemaError(f"field {name!r} has {arr.shape[0]} rows, but other fields have {n}")
            fs = given[name] if name in given else infer_field_schema(name, arr)
            checked[name] = _readonly(fs.check(arr, on_range=on_range))
            schemas.append(fs)
        n = 0 if n is None else n
        self._fields = checked
        self._schema = Schema(schemas)
        if shape is not None:
            try:
                h, w = (int(s) for s in shape)
            except (TypeError, ValueError):
                raise SchemaError(f"organized shape must be (height, width), got {shape!r}") from None
            if h < 0 or w < 0 or h * w != n:
                raise SchemaError(f"organized shape {h}x{w} does not match {n} points")
            shape = (h, w)
        self._shape = shape
        self.frame_id = str(frame_id)
        self.stamp = float(stamp)
        # (the shared read-only identity, which derived frames pass on, needs no check)
        self._T = (_IDENTITY if T_frame_sensor is None or T_frame_sensor is _IDENTITY
                   else _readonly(check_transform(T_frame_sensor, "T_frame_sensor")))
        if source_index is not None:
            source_index = np.asarray(source_index, dtype=np.int64)
            if source_index.shape != (n,):
                raise SchemaError(f"source_index has shape {source_index.shape}, expected ({n},)")
            source_index = _readonly(source_index)
        self._source_index = source_index
        dc: dict[str, np.ndarray] = {}
        for name, mask in (dont_care or {}).items():
            if name not in checked:
                raise SchemaError(f"dont_care names unknown field {name!r}")
            mask = np.asarray(mask, dtype=bool)
            if mask.shape != (n,):
                raise SchemaError(f"dont_care mask of field {name!r} has shape {mask.shape}, expected ({n},)")
            if mask.any():
                dc[name] = _readonly(mask)
        self._dont_care = dc
        self.meta = dict(meta or {})
        self._xyz = None

    # ----------------------------------------------------------------------------------------------- access
    def __len__(self) -> int:
        return self.n

    @property
    def n(self) -> int:
        """Number of rows (points or feature vectors)."""
        if self._shape is not None:
            return self._shape[0] * self._shape[1]
        for arr in self._fields.values():
            return arr.shape[0]
        return 0

    def __contains__(self, name: object) -> bool:
        return name in self._fields

    def __getitem__(self, name: str) -> np.ndarray:
        try:
            return self._fields[name]
        except KeyError:
            raise KeyError(f"frame has no field {name!r}; fields are {list(self._fields)}") from None

    def __repr__(self) -> str:
        org = f", organized {self._shape[0]}x{self._shape[1]}" if self._shape else ""
        return f"Frame({self.n} rows, fields={list(self._fields)}{org}, frame_id={self.frame_id!r})"

    @property
    def names(self) -> list[str]:
        return list(self._fields)

    @property
    def fields(self) -> Mapping[str, np.ndarray]:
        """Read-only views of the field arrays."""
        return dict(self._fields)

    @property
    def schema(self) -> Schema:
        return self._schema

    @property
    def shape(self) -> tuple[int, int] | None:
        """Organized shape ``(height, width)``, or None."""
        return self._shape

    @property
    def is_organized(self) -> bool:
        return self._shape is not None

    @property
    def T_frame_sensor(self) -> np.ndarray:
        """Sensor pose in this frame, shape (4, 4)."""
        return self._T

    @property
    def sensor_origin(self) -> np.ndarray:
        """Sensor position in this frame, shape (3,), metres."""
        return np.asarray(self._T[:3, 3])

    @property
    def source_index(self) -> np.ndarray:
        """For each row, its row in the source frame; ``arange(N)`` if this frame was not selected from another."""
        if self._source_index is None:
            return np.arange(self.n, dtype=np.int64)
        return self._source_index

    @property
    def dont_care(self) -> Mapping[str, np.ndarray]:
        """Per field with any "don't care" entry, the boolean mask of those rows."""
        return dict(self._dont_care)

    @property
    def has_xyz(self) -> bool:
        return all(c in self._fields for c in XYZ)

    @property
    def has_normals(self) -> bool:
        return all(c in self._fields for c in NORMALS)

    @property
    def xyz(self) -> np.ndarray:
        """Locations, shape (N, 3), metres. A view when the frame was made from an (N, 3) array."""
        if self._xyz is None:
            if not self.has_xyz:
                raise SchemaError(f"frame has no location fields x y z; fields are {self.names}")
            self._xyz = _readonly(np.column_stack([self._fields[c] for c in XYZ]))
        return self._xyz

    @property
    def normals(self) -> np.ndarray:
        """Normals, shape (N, 3)."""
        if not self.has_normals:
            raise SchemaError(f"frame has no normal fields normal_x normal_y normal_z; fields are {self.names}")
        return _readonly(np.column_stack([self._fields[c] for c in NORMALS]))

    def finite_mask(self) -> np.ndarray:
        """Rows whose location is finite, shape (N,), bool."""
        if not self.has_xyz:
            return np.ones(self.n, dtype=bool)
        # Column by column: np.isfinite(xyz).all(axis=1) is ~10x slower on (N, 3) arrays in numpy 2.
        x, y, z = (self._fields[c] for c in XYZ)
        return np.isfinite(x) & np.isfinite(y) & np.isfinite(z)

    def image(self, name: str) -> np.ndarray:
        """A field as an image of shape (height, width) or (height, width, count); a view."""
        if self._shape is None:
            raise InputError("image() needs an organized frame")
        arr = self[name]
        return arr.reshape(self._shape + arr.shape[1:])

    # ----------------------------------------------------------------------------------------- construction
    def _derive(self, fields: Mapping[str, np.ndarray], *, schema=None, shape=_KEEP, source_index=_KEEP,
                dont_care=_KEEP, **kw) -> "Frame":
        if schema is None:
            schema = [self._schema[n] for n in fields if n in self._schema]
        return Frame(
            fields,
            schema=schema,
            shape=self._shape if shape is _KEEP else shape,
            frame_id=kw.get("frame_id", self.frame_id),
            stamp=kw.get("stamp", self.stamp),
            T_frame_sensor=kw.get("T_frame_sensor", self._T),
            source_index=self._source_index if source_index is _KEEP else source_index,
            dont_care=({k: v for k, v in self._dont_care.items() if k in fields} if dont_care is _KEEP
                       else dont_care),
            meta=kw.get("meta", self.meta),
        )

    @classmethod
    def from_xyz(cls, points: np.ndarray, *, shape: tuple[int, int] | None = None, **kwargs) -> "Frame":
        """A frame whose ``x y z`` fields are views of the columns of ``points``.

        Parameters
        ----------
        points : array_like, shape (N, 3) or (H, W, 3)
            Locations in metres. An (H, W, 3) array makes an organized frame.
        **kwargs
            ``normals``, ``rgb`` and ``intensity`` as for :meth:`from_numpy`, other fields (as keyword
            ``fields=``) and any :class:`Frame` argument. :meth:`from_numpy` is the documented constructor.
        """
        pts = np.asarray(points)
        if pts.ndim == 3 and pts.shape[2] == 3 and shape is None:
            shape = pts.shape[:2]
            pts = pts.reshape(-1, 3)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise InputError(f"points must have shape (N, 3), got {pts.shape}")
        if pts.dtype.kind != "f":
            pts = pts.astype(np.float64)
        extra = dict(kwargs.pop("fields", {}) or {})
        if kwargs.get("rgb") is not None:
            extra["rgb"] = _rgb_uint8(kwargs.pop("rgb"), pts.shape[0])
        if kwargs.get("intensity") is not None:
            extra["intensity"] = np.asarray(kwargs.pop("intensity"), dtype=np.float32).reshape(-1)
        kwargs.pop("rgb", None), kwargs.pop("intensity", None)
        fields = {"x": pts[:, 0], "y": pts[:, 1], "z": pts[:, 2], **extra}
        if "normals" in kwargs:
            nrm = np.asarray(kwargs.pop("normals"), dtype=pts.dtype)
            if nrm.shape != pts.shape:
                raise InputError(f"normals must have shape {pts.shape}, got {nrm.shape}")
            fields.update(normal_x=nrm[:, 0], normal_y=nrm[:, 1], normal_z=nrm[:, 2])
        frame = cls(fields, shape=shape, **kwargs)
        if frame.schema["x"].np_dtype == pts.dtype:
            frame._xyz = _readonly(pts)
        return frame

    @classmethod
    def from_numpy(cls, xyz: np.ndarray, *, rgb: np.ndarray | None = None, normals: np.ndarray | None = None,
                   intensity: np.ndarray | None = None, shape: tuple[int, int] | None = None, frame_id: str = "",
                   stamp: float = 0.0, T_frame_sensor: np.ndarray | None = None, meta: Mapping | None = None,
                   **fields) -> "Frame":
        """A frame from numpy arrays: locations, the common per-point fields by keyword, any others by name.

        Parameters
        ----------
        xyz : array_like, shape (N, 3) or (H, W, 3)
            Locations in metres; an (H, W, 3) array makes an organized frame of that shape. Float arrays are
            kept (float32 stays float32), others become float64.
        rgb : array_like, shape (N, 3), optional
            Colours: uint8 0..255, or floats in [0, 1] (as Open3D keeps them), stored as the uint8 field ``rgb``.
        normals : array_like, shape (N, 3), optional
            Unit normals, stored as ``normal_x normal_y normal_z``.
        intensity : array_like, shape (N,), optional
            Return strength, stored as the float32 field ``intensity``.
        shape, frame_id, stamp, T_frame_sensor, meta
            As for :class:`Frame`.
        **fields : array_like, shape (N,) or (N, count)
            Any other per-point fields by name, e.g. ``label=labels``.

        Returns
        -------
        Frame

        Examples
        --------
        >>> import numpy as np
        >>> from mks import Frame
        >>> f = Frame.from_numpy(np.zeros((4, 3)), rgb=np.full((4, 3), 0.5), intensity=np.ones(4))
        >>> f.names
        ['x', 'y', 'z', 'rgb', 'intensity']
        >>> f.to_numpy()["rgb"][0].tolist()
        [128, 128, 128]
        """
        pts = np.asarray(xyz)
        if pts.ndim == 3 and pts.shape[2] == 3:
            shape = pts.shape[:2] if shape is None else shape
            pts = pts.reshape(-1, 3)
        if pts.ndim != 2 or pts.shape[1] != 3:
            raise InputError(f"xyz must have shape (N, 3) or (H, W, 3), got {pts.shape}")
        n = pts.shape[0]
        extra: dict[str, np.ndarray] = {}
        if rgb is not None:
            extra["rgb"] = _rgb_uint8(rgb, n)
        if normals is not None:
            nrm = np.asarray(normals)
            if nrm.ndim == 3:
                nrm = nrm.reshape(-1, 3)
            if nrm.shape != (n, 3):
                raise InputError(f"normals must have shape ({n}, 3), got {nrm.shape}")
            if nrm.dtype.kind != "f":
                nrm = nrm.astype(np.float64)
            extra.update(normal_x=nrm[:, 0], normal_y=nrm[:, 1], normal_z=nrm[:, 2])
        if intensity is not None:
            inten = np.asarray(intensity).reshape(-1)
            if inten.shape != (n,):
                raise InputError(f"intensity must have shape ({n},), got {np.asarray(intensity).shape}")
            extra["intensity"] = inten.astype(np.float32, copy=False)
        for name, values in fields.items():
            arr = np.asarray(values)
            if arr.ndim >= 2 and arr.shape[0] * arr.shape[1] == n and shape is not None and arr.shape[0] != n:
                arr = arr.reshape(n, *arr.shape[2:])  # an (H, W[, count]) image of an organized frame
            extra[name] = arr
        return cls.from_xyz(pts, shape=shape, fields=extra, frame_id=frame_id, stamp=stamp,
                            T_frame_sensor=T_frame_sensor, meta=meta)

    def to_numpy(self) -> dict[str, np.ndarray]:
        """The frame's fields as numpy arrays, keyed as :meth:`from_numpy` takes them.

        Returns
        -------
        dict of str to ndarray
            ``"xyz"`` (N, 3) when the frame has locations, ``"normals"`` (N, 3) when it has normals, and every
            other field by its name (``"rgb"`` (N, 3) uint8, ``"intensity"`` (N,), ...). The arrays are
            read-only. ``Frame.from_numpy(**frame.to_numpy(), shape=frame.shape)`` rebuilds the fields.
        """
        out: dict[str, np.ndarray] = {}
        skip: set[str] = set()
        if self.has_xyz:
            out["xyz"] = self.xyz
            skip.update(XYZ)
        if self.has_normals:
            out["normals"] = self.normals
            skip.update(NORMALS)
        for name, values in self._fields.items():
            if name not in skip:
                out[name] = values
        return out

    @classmethod
    def from_open3d(cls, pcd, **kwargs) -> "Frame":
        """A frame of an Open3D point cloud, legacy or tensor (needs ``mks[open3d]``).

        See :func:`mks.interop.open3d.from_open3d`; ``kwargs`` are :class:`Frame` settings such as ``frame_id``.
        """
        from mks.interop.open3d import from_open3d

        return from_open3d(pcd, **kwargs)

    def to_open3d(self, *, tensor: bool = False):
        """This frame as an Open3D point cloud: legacy (``tensor=False``) or tensor with every field.

        See :func:`mks.interop.open3d.to_open3d`.
        """
        from mks.interop.open3d import to_open3d

        return to_open3d(self, tensor=tensor)

    @classmethod
    def from_structured(cls, array: np.ndarray, **kwargs) -> "Frame":
        """A frame whose fields are views of a structured array's fields."""
        arr = np.asarray(array)
        if arr.dtype.names is None:
            raise InputError("from_structured needs a structured array (a dtype with named fields)")
        shape = kwargs.pop("shape", arr.shape if arr.ndim == 2 else None)
        flat = arr.reshape(-1)
        return cls({name: flat[name] for name in arr.dtype.names}, shape=shape, **kwargs)

    def to_structured(self) -> np.ndarray:
        """The fields as one structured array of shape (N,) (a copy: the layout changes)."""
        dt = np.dtype([(n, s.np_dtype, (s.count,)) if s.count > 1 else (n, s.np_dtype)
                       for n, s in self._schema.items()])
        out = np.empty(self.n, dtype=dt)
        for name, arr in self._fields.items():
            out[name] = arr
        return out

    def with_fields(self, fields: Mapping[str, np.ndarray] | None = None, *,
                    schema: Iterable[FieldSchema] | None = None, on_range: str = "error", **more) -> "Frame":
        """A frame with fields added or replaced (other fields are shared, not copied)."""
        new = {**self._fields, **(fields or {}), **more}
        given = {s.name: s for s in (schema or ())}
        sch = [given.get(n, self._schema[n] if (n in self._schema and n not in (fields or {}) and n not in more)
                         else None) for n in new]
        sch = [s if s is not None else infer_field_schema(n, new[n]) for n, s in zip(new, sch)]
        out = Frame(new, schema=sch, shape=self._shape, frame_id=self.frame_id, stamp=self.stamp,
                    T_frame_sensor=self._T, source_index=self._source_index,
                    dont_care={k: v for k, v in self._dont_care.items() if k in new}, meta=self.meta,
                    on_range=on_range)
        return out

    def without_fields(self, *names: str) -> "Frame":
        missing = [n for n in names if n not in self._fields]
        if missing:
            raise KeyError(f"frame has no field(s) {missing}")
        return self._derive({k: v for k, v in self._fields.items() if k not in names})

    def with_meta(self, **changes) -> "Frame":
        """A frame with ``frame_id``, ``stamp``, ``T_frame_sensor`` or ``meta`` changed."""
        bad = set(changes) - {"frame_id", "stamp", "T_frame_sensor", "meta"}
        if bad:
            raise TypeError(f"with_meta got unexpected argument(s) {sorted(bad)}")
        # The fields, schema and masks are this frame's, already checked and read-only: share them rather than
        # check every field again (a driver's frame is re-stamped on every acquisition).
        out = Frame.__new__(Frame)
        for name in Frame.__slots__:
            setattr(out, name, getattr(self, name))
        out.frame_id = str(changes.get("frame_id", self.frame_id))
        out.stamp = float(changes.get("stamp", self.stamp))
        if "T_frame_sensor" in changes:
            T = changes["T_frame_sensor"]
            out._T = (_IDENTITY if T is None or T is _IDENTITY
                      else _readonly(check_transform(T, "T_frame_sensor")))
        out.meta = dict(changes.get("meta", self.meta) or {})
        return out

    # ------------------------------------------------------------------------------------------ operations
    def select(self, index: np.ndarray | Sequence[int] | slice) -> "Frame":
        """The rows picked by a boolean mask, an index array or a slice (an unorganized frame).

        ``source_index`` of the result maps each row back to the source of this frame.
        """
        idx = _as_index(index, self.n)
        fields = {k: v[idx] for k, v in self._fields.items()}
        block = None
        if self._xyz is not None:
            # Keep x y z as columns of one block, so that the result's xyz is a view too.
            block = self._xyz[idx]
            fields.update(x=block[:, 0], y=block[:, 1], z=block[:, 2])
        dc = {k: v[idx] for k, v in self._dont_care.items()}
        out = self._derive(fields, shape=None, source_index=self.source_index[idx], dont_care=dc)
        out._xyz = None if block is None else _readonly(block)
        return out

    def masked(self, keep: np.ndarray) -> "Frame":
        """Keep the organized layout, and set the location (and normals) of rows not kept to NaN."""
        keep = np.asarray(keep, dtype=bool)
        if keep.shape != (self.n,):
            raise InputError(f"mask has shape {keep.shape}, expected ({self.n},)")
        fields = dict(self._fields)
        for name in XYZ + NORMALS:
            if name in fields and fields[name].dtype.kind == "f":
                arr = fields[name].copy()
                arr[~keep] = np.nan
                fields[name] = arr
        return self._derive(fields)

    def finite(self) -> "Frame":
        """The rows with a finite location."""
        return self.select(self.finite_mask())

    def transformed(self, T_target_frame: np.ndarray, *, frame_id: str | None = None) -> "Frame":
        """This frame expressed in another coordinate frame.

        Parameters
        ----------
        T_target_frame : array_like, shape (4, 4)
            Pose of this frame in the target: ``p_target = T_target_frame @ p_frame``.
        frame_id : str, optional
            Name of the target frame.

        Returns
        -------
        Frame
            Locations and normals transformed; ``T_frame_sensor`` becomes ``T_target_frame @ T_frame_sensor``.
        """
        T = check_transform(T_target_frame, "T_target_frame")
        fields = dict(self._fields)
        if self.has_xyz:
            p = transform_points(T, self.xyz)
            fields.update(x=p[:, 0], y=p[:, 1], z=p[:, 2])
        if self.has_normals:
            nrm = transform_vectors(T, self.normals)
            fields.update(normal_x=nrm[:, 0], normal_y=nrm[:, 1], normal_z=nrm[:, 2])
        out = self._derive(fields, T_frame_sensor=T @ self._T,
                           frame_id=self.frame_id if frame_id is None else frame_id)
        if self.has_xyz:
            out._xyz = _readonly(p)
        return out

    def coerced(self, schema: Mapping[str, FieldSchema] | Iterable[FieldSchema]) -> "Frame":
        """Values of the named fields forced onto the given (coarser) schemas; see :func:`mks.schema.coerce_values`."""
        sch = schema if isinstance(schema, Mapping) else {s.name: s for s in schema}
        fields = dict(self._fields)
        for name, fs in sch.items():
            if name in fields:
                fields[name] = coerce_values(fields[name], fs)
        return self._derive(fields, schema=[sch.get(n, self._schema[n]) for n in fields])


def _as_index(index, n: int) -> np.ndarray:
    if isinstance(index, slice):
        return np.arange(n, dtype=np.int64)[index]
    idx = np.asarray(index)
    if idx.dtype == bool:
        if idx.shape != (n,):
            raise InputError(f"boolean mask has shape {idx.shape}, expected ({n},)")
        return np.flatnonzero(idx)
    if idx.size == 0:
        return np.zeros(0, dtype=np.int64)
    if idx.dtype.kind not in "iu" or idx.ndim != 1:
        raise InputError(f"index must be a 1-D integer array or a boolean mask, got {idx.dtype} {idx.shape}")
    if idx.min() < -n or idx.max() >= n:
        raise InputError(f"index out of range for a frame of {n} rows")
    return np.where(idx < 0, idx + n, idx).astype(np.int64)


def common_schema(frames: Sequence[Frame]) -> dict[str, FieldSchema]:
    """For each field that several frames share, the coarser of their schemas (see :func:`mks.schema.coarser`)."""
    out: dict[str, FieldSchema] = {}
    for fr in frames:
        for name, fs in fr.schema.items():
            out[name] = coarser(out[name], fs) if name in out else fs
    return out


def concatenate(frames: Sequence[Frame], *, coerce: bool = False, frame_id: str | None = None) -> Frame:
    """Stack the rows of frames that have the same fields.

    Parameters
    ----------
    frames : sequence of Frame
        All must be in the same coordinate frame (transform them first) and have the same field names.
    coerce : bool
        If True, fields whose schemas differ are coerced to the coarser schema; if False they must be equal.

    Returns
    -------
    Frame
        Unorganized, unless every input is organized with the same width (then the images are stacked
        vertically). ``source_index`` is the row within its own input frame.
    """
    frames = list(frames)
    if not frames:
        raise InputError("concatenate needs at least one frame")
    names = frames[0].names
    for k, fr in enumerate(frames[1:], 1):
        if set(fr.names) != set(names):
            raise SchemaError(f"frame {k} has fields {fr.names}, frame 0 has {names}")
        if fr.frame_id != frames[0].frame_id:
            raise SchemaError(f"frame {k} is in {fr.frame_id!r}, frame 0 in {frames[0].frame_id!r}; "
                              "transform them into one frame first")
    if coerce:
        target = common_schema(frames)
        frames = [fr.coerced(target) for fr in frames]
    else:
        for k, fr in enumerate(frames[1:], 1):
            for name in names:
                if fr.schema[name] != frames[0].schema[name]:
                    raise SchemaError(f"field {name!r}: frame {k} has schema {fr.schema[name]}, frame 0 has "
                                      f"{frames[0].schema[name]}; pass coerce=True to coerce to the coarser")
    fields = {n: np.concatenate([fr[n] for fr in frames]) for n in names}
    dc = {}
    for n in {k for fr in frames for k in fr.dont_care}:
        dc[n] = np.concatenate([fr.dont_care.get(n, np.zeros(fr.n, dtype=bool)) for fr in frames])
    shape = None
    if all(fr.is_organized for fr in frames) and len({fr.shape[1] for fr in frames}) == 1:
        shape = (sum(fr.shape[0] for fr in frames), frames[0].shape[1])
    src = np.concatenate([fr.source_index for fr in frames])
    return Frame(fields, schema=[frames[0].schema[n] for n in names], shape=shape,
                 frame_id=frames[0].frame_id if frame_id is None else frame_id, stamp=max(fr.stamp for fr in frames),
                 T_frame_sensor=frames[0].T_frame_sensor, source_index=src, dont_care=dc)
