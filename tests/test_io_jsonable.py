"""``mks.io.to_jsonable``. Oracle: :func:`json.dumps` accepts the result and :func:`json.loads` gives it back."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from mks.io import to_jsonable


def test_numpy_paths_and_non_finite_values():
    obj = {"a": np.arange(3, dtype=np.int32), 2: (np.float32(0.5), np.nan, -np.inf, Path("x/y")),
           "nested": [{"b": np.bool_(True)}]}
    out = to_jsonable(obj)
    assert out == {"a": [0, 1, 2], "2": [0.5, None, None, "x/y"], "nested": [{"b": True}]}
    assert json.loads(json.dumps(out, allow_nan=False)) == out
    assert to_jsonable(np.array([[1.0, np.nan]])) == [[1.0, None]]
