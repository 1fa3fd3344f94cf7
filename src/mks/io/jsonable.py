"""Plain JSON values from the results of mks: numpy arrays and scalars, paths, and non-finite floats."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

__all__ = ["to_jsonable"]


def to_jsonable(obj):
    """``obj`` with numpy values made plain for :mod:`json`.

    Dicts (keys become strings), lists and tuples are converted element by element; arrays become nested lists,
    numpy scalars Python numbers, paths strings, and NaN or infinite floats ``None`` (JSON has no NaN).

    >>> to_jsonable({"a": np.arange(2), 1: float("nan")})
    {'a': [0, 1], '1': None}
    """
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    if isinstance(obj, Path):
        return str(obj)
    return obj
