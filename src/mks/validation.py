"""Checking and converting the arrays and frames that algorithms take, in the manner of scikit-learn's
``check_array``: one place decides shapes, dtypes and what happens to rows holding NaN or inf.

Every algorithm that takes points calls :func:`as_points` (and :func:`as_normals` for normals) with its own NaN
policy, stated in its docstring:

- ``nan="raise"``: a non-finite row is an :class:`~mks.errors.InputError` naming the argument;
- ``nan="drop"``: non-finite rows are removed (``return_index=True`` also gives the kept rows, so that results can
  be put back in place);
- ``nan="keep"``: rows are passed through as they are, for algorithms that carry NaN rows to NaN results.

Bad data (wrong shape, wrong dtype, too few points) raise :class:`~mks.errors.InputError`; bad settings (a
negative radius, a fraction out of range) raise :class:`SettingError`, a :class:`~mks.errors.ConfigError`.

>>> pts, rows = as_points([[0, 0, 0], [np.nan, 0, 0], [1, 2, 3]], nan="drop", return_index=True)
>>> pts.shape, rows.tolist()
((2, 3), [0, 2])
"""
from __future__ import annotations

import math
import numbers

import numpy as np

from mks.errors import ConfigError, InputError
from mks.frame import Frame

NAN_POLICIES = ("raise", "drop", "keep")

__all__ = ["NAN_POLICIES", "SettingError", "as_normals", "as_points", "check_choice", "check_fraction",
           "check_int", "check_positive", "finite_rows"]


class SettingError(ConfigError, InputError):
    """A bad setting of an algorithm (a threshold, a count, a choice).

    It is a :class:`~mks.errors.ConfigError`; it is also an :class:`~mks.errors.InputError`, because several
    algorithms reported bad keyword arguments as input errors before this layer existed, and code that catches
    those keeps working.
    """


def finite_rows(a: np.ndarray) -> np.ndarray:
    """Rows of a 2-D array whose entries are all finite, shape (N,), bool (column by column: numpy reduces the
    short last axis of an (N, 3) array slowly)."""
    a = np.asarray(a)
    if a.ndim != 2 or a.shape[1] == 0:
        return np.isfinite(a).reshape(len(a), -1).all(axis=1)
    out = np.isfinite(a[:, 0])
    for j in range(1, a.shape[1]):
        out &= np.isfinite(a[:, j])
    return out


def _array_of(X, name: str, field: str) -> np.ndarray:
    if isinstance(X, Frame):
        if field == "xyz":
            if not X.has_xyz:
                raise InputError(f"{name}: the frame has no x y z fields; fields are {X.names}")
            return np.asarray(X.xyz)
        if not X.has_normals:
            raise InputError(f"{name}: the frame has no normal_x normal_y normal_z fields; fields are {X.names}")
        return np.asarray(X.normals)
    try:
        return np.asarray(X)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected a Frame or an (N, 3) array of numbers, got {type(X).__name__}") \
            from None


def as_points(X, *, nan: str = "raise", dtype=np.float64, min_points: int = 0, dim: int | None = 3,
              name: str = "points", return_index: bool = False):
    """Check points and return them as a C-contiguous ``(N, dim)`` array.

    Parameters
    ----------
    X : Frame or array_like, shape (N, dim)
        Coordinates in metres; a :class:`~mks.frame.Frame` gives its ``x y z``.
    nan : {"raise", "drop", "keep"}
        What to do with rows holding NaN or inf: raise an :class:`~mks.errors.InputError`, drop them, or keep
        them as they are.
    dtype : numpy dtype
        Floating dtype of the result (float64 by default; float32 to keep a frame's storage).
    min_points : int
        Fewest rows the result may have (after dropping); fewer raise an :class:`~mks.errors.InputError`.
    dim : int or None
        Number of columns required (3 for points); None accepts any number of at least one.
    name : str
        The argument's name, used in every error message.
    return_index : bool
        Also return the rows of ``X`` that were kept (all rows unless ``nan="drop"``).

    Returns
    -------
    points : ndarray, shape (M, dim)
        C-contiguous, of ``dtype``; no copy when ``X`` already is one.
    rows : ndarray of intp, shape (M,)
        Only with ``return_index``: ascending row numbers of ``X``.

    Raises
    ------
    InputError
        Not numeric, wrong shape, non-finite rows under ``nan="raise"``, or fewer than ``min_points`` rows.
    SettingError
        An unknown ``nan`` policy or a non-floating ``dtype``.
    """
    check_choice(nan, NAN_POLICIES, "nan")
    dt = np.dtype(dtype)
    if dt.kind != "f":
        raise SettingError(f"dtype must be a floating type, got {dt}")
    arr = _array_of(X, name, "xyz")
    if arr.dtype.kind not in "biuf":
        raise InputError(f"{name} must be numeric (an array of numbers), got dtype {arr.dtype}")
    if arr.ndim != 2 or (dim is not None and arr.shape[1] != dim) or (dim is None and arr.shape[1] < 1):
        want = f"(N, {dim})" if dim is not None else "(N, k)"
        raise InputError(f"{name} must have shape {want}, got {arr.shape}")
    arr = np.ascontiguousarray(arr, dtype=dt)
    rows = None
    if nan != "keep" and arr.size:
        ok = finite_rows(arr)
        if not ok.all():
            if nan == "raise":
                raise InputError(f"{name}: {int((~ok).sum())} of {len(arr)} row(s) hold NaN or inf; drop them "
                                 "first (Frame.finite())")
            rows = np.flatnonzero(ok)
            arr = np.ascontiguousarray(arr[rows])
    if len(arr) < min_points:
        raise InputError(f"{name}: needs at least {min_points} "
                         f"{'finite ' if nan == 'drop' else ''}points, got {len(arr)}")
    if return_index:
        return arr, (np.arange(len(arr), dtype=np.intp) if rows is None else rows.astype(np.intp))
    return arr


def as_normals(N, *, n: int | None = None, nan: str = "raise", normalize: bool = True, atol: float = 1e-3,
               dtype=np.float64, name: str = "normals") -> np.ndarray:
    """Check normals and return them as a C-contiguous ``(N, 3)`` array of unit vectors.

    Parameters
    ----------
    N : Frame or array_like, shape (N, 3)
        Normal vectors; a :class:`~mks.frame.Frame` gives its ``normal_x normal_y normal_z``.
    n : int, optional
        Number of rows required (the number of points they belong to).
    nan : {"raise", "keep"}
        Rows holding NaN or inf raise an :class:`~mks.errors.InputError`, or are kept (as NaN rows; a zero
        vector also becomes a NaN row then). Dropping is left to the caller, which must drop the points too.
    normalize : bool
        Scale each vector to unit length (a zero vector is an error under ``nan="raise"``). False instead
        requires every finite row to have unit length within ``atol``.
    atol : float
        Tolerance of the unit-length check when ``normalize`` is False.
    dtype : numpy dtype
        Floating dtype of the result.
    name : str
        The argument's name, used in every error message.

    Returns
    -------
    ndarray, shape (N, 3)

    Raises
    ------
    InputError
        Wrong shape or row count, non-finite or zero rows under ``nan="raise"``, or vectors that are not unit
        length with ``normalize=False``.
    """
    check_choice(nan, ("raise", "keep"), "nan")
    arr = np.ascontiguousarray(_array_of(N, name, "normals"), dtype=dtype)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise InputError(f"{name} must have shape (N, 3), got {arr.shape}")
    if n is not None and len(arr) != n:
        raise InputError(f"{name} must have {n} rows (one per point), got {len(arr)}")
    with np.errstate(invalid="ignore", over="ignore"):
        length = np.sqrt(np.einsum("ij,ij->i", arr, arr))
    # Unit vectors already (the common case, e.g. normals estimated by mks): returned without a copy.
    if np.all(np.abs(length - 1.0) <= 8 * np.finfo(arr.dtype).eps):
        return arr
    arr = arr.copy()  # never write into the caller's array
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        # Lengths of tiny or huge vectors without under- or overflow: scaled by their largest component.
        big = np.abs(arr).max(axis=1) if len(arr) else np.zeros(0)
        scaled = arr / np.where(big > 0, big, 1.0)[:, None]
        length = big * np.sqrt(np.einsum("ij,ij->i", scaled, scaled))
    bad = ~np.isfinite(length) | (length == 0)
    if bad.any() and nan == "raise":
        raise InputError(f"{name}: {int(bad.sum())} of {len(arr)} row(s) are NaN, inf or zero vectors")
    if normalize:
        with np.errstate(invalid="ignore", divide="ignore"):
            arr = scaled / np.sqrt(np.einsum("ij,ij->i", scaled, scaled))[:, None]
    elif (np.abs(length[~bad] - 1.0) > atol).any():
        worst = float(np.abs(length[~bad] - 1.0).max())
        raise InputError(f"{name} must be unit vectors (length within {atol} of 1); one is off by {worst:.3g}")
    arr[bad] = np.nan
    return arr


# ------------------------------------------------------------------------------------------- settings
def _number(value, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (numbers.Real, np.floating, np.integer)):
        raise SettingError(f"{name} must be a number, got {value!r}")
    return float(value)


def check_positive(value, name: str, *, allow_zero: bool = False, allow_inf: bool = False) -> float:
    """``value`` as a float, checked to be > 0 (>= 0 with ``allow_zero``) and finite (or inf with
    ``allow_inf``); otherwise a :class:`SettingError` naming ``name``."""
    v = _number(value, name)
    if math.isnan(v) or v < 0 or (v == 0 and not allow_zero) or (math.isinf(v) and not allow_inf):
        what = "non-negative" if allow_zero else "positive"
        raise SettingError(f"{name} must be a {what} {'' if allow_inf else 'finite '}number, got {value!r}")
    return v


def check_fraction(value, name: str, *, low: float = 0.0, high: float = 1.0, low_open: bool = False,
                   high_open: bool = False) -> float:
    """``value`` as a float in the interval from ``low`` to ``high`` (closed unless ``*_open``)."""
    v = _number(value, name)
    ok = (v > low if low_open else v >= low) and (v < high if high_open else v <= high)
    if not ok:
        raise SettingError(f"{name} must be in {'(' if low_open else '['}{low:g}, {high:g}"
                           f"{')' if high_open else ']'}, got {value!r}")
    return v


def check_int(value, name: str, *, minimum: int | None = None, maximum: int | None = None) -> int:
    """``value`` as an int (an integral float is accepted), within ``[minimum, maximum]``."""
    if isinstance(value, bool):
        raise SettingError(f"{name} must be an integer, got {value!r}")
    try:
        ok = int(value) == value
    except (TypeError, ValueError, OverflowError):
        ok = False
    if not ok:
        raise SettingError(f"{name} must be an integer, got {value!r}")
    v = int(value)
    if (minimum is not None and v < minimum) or (maximum is not None and v > maximum):
        lo = "" if minimum is None else f" >= {minimum}"
        hi = "" if maximum is None else f"{' and' if lo else ''} <= {maximum}"
        raise SettingError(f"{name} must be an integer{lo}{hi}, got {value!r}")
    return v


def check_choice(value, choices, name: str):
    """``value`` if it is one of ``choices``; otherwise a :class:`SettingError` listing them."""
    if not isinstance(value, str) or value not in choices:
        raise SettingError(f"{name} must be one of {', '.join(map(repr, choices))}; got {value!r}")
    return value
