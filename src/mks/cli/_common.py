"""Helpers shared by the command modules: output paths, JSON printing, key=value options."""
from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path

import numpy as np

from mks.errors import ConfigError
from mks.io._common import check_output_path  # noqa: F401  (re-exported: one rule for every writer)


def to_jsonable(obj):
    """Convert numpy values and non-finite floats for JSON output (NaN and inf become null)."""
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


def print_json(obj, stream=None) -> None:
    json.dump(to_jsonable(obj), sys.stdout if stream is None else stream, indent=2)
    (sys.stdout if stream is None else stream).write("\n")


def write_json(obj, path: str | os.PathLike, *, force: bool = True) -> None:
    """Write JSON to a path, or print it when the path is ``-``."""
    if str(path) == "-":
        print_json(obj)
        return
    out = check_output_path(path, force=force)
    with open(out, "w") as fh:
        json.dump(to_jsonable(obj), fh, indent=2)
        fh.write("\n")


def parse_key_values(text: str, option: str) -> dict[str, float]:
    """Parse ``a=1,b=2.5`` into ``{"a": 1.0, "b": 2.5}``, naming the option on error."""
    out: dict[str, float] = {}
    for item in filter(None, (s.strip() for s in text.split(","))):
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"{option}: expected NAME=VALUE, got {item!r}")
        try:
            out[key.strip()] = float(value)
        except ValueError:
            raise ConfigError(f"{option}: value of {key!r} is not a number: {value!r}") from None
    return out


def parse_floats(text: str, option: str, count: int | None = None) -> list[float]:
    """Parse ``1,2,3`` into floats, checking the count."""
    try:
        vals = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ConfigError(f"{option}: expected comma-separated numbers, got {text!r}") from None
    if count is not None and len(vals) != count:
        raise ConfigError(f"{option}: expected {count} numbers, got {len(vals)}")
    return vals
