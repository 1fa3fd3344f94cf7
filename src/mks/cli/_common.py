"""Helpers shared by the command modules: output paths, JSON printing, key=value options."""
from __future__ import annotations

import contextlib
import json
import os
import sys

from mks.errors import ConfigError, FormatError, InputError, MksError, SchemaError
from mks.io.jsonable import to_jsonable  # noqa: F401  (re-exported for the commands)
from mks.io.atomic import atomic_writer, check_output_path, check_output_paths, write_text  # noqa: F401
# (re-exported: one rule, and one atomic writer, for every output of every command)


def print_json(obj, stream=None) -> None:
    json.dump(to_jsonable(obj), sys.stdout if stream is None else stream, indent=2)
    (sys.stdout if stream is None else stream).write("\n")


def write_json(obj, path: str | os.PathLike, *, force: bool = True) -> None:
    """Write JSON to a path atomically (see :func:`mks.io.atomic.atomic_writer`), or print it for ``-``."""
    if str(path) == "-":
        print_json(obj)
        return
    text = json.dumps(to_jsonable(obj), indent=2) + "\n"
    write_text(path, text, force=force)


def add_allow_path(parser) -> None:
    """The ``--allow-path DIR`` option of commands that read specs or scenes (see :mod:`mks.paths`)."""
    parser.add_argument("--allow-path", action="append", default=[], metavar="DIR", dest="allow_path",
                        help="also let the spec or scene name files under DIR (repeatable; by default only files "
                             "under its own folder)")


@contextlib.contextmanager
def about_file(path, role: str):
    """Make every :class:`~mks.errors.MksError` raised inside name ``path`` (as ``role PATH: ...``) unless its
    message already does, so that a command reading several files says which one is at fault."""
    try:
        yield
    except MksError as exc:
        msg = str(exc)
        if str(path) in msg:
            raise
        if isinstance(exc, FormatError):
            raise FormatError(path, f"{role}: {msg}") from None
        cls = type(exc) if type(exc) in (InputError, ConfigError, SchemaError) else InputError
        raise cls(f"{role} {path}: {msg}") from None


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
