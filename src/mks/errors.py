"""The project's own exception types.

Every error that bad user input can cause is an :class:`MksError`, so that the CLI can print one line and exit 2,
and library users can catch one type. Each message names the file, field, line or key at fault.
"""
from __future__ import annotations

import os


class MksError(Exception):
    """Base class of every error mks raises on bad input."""


class FormatError(MksError, ValueError):
    """A file is malformed: the message names the file and, where known, the line or field."""

    def __init__(self, path: str | os.PathLike | None, message: str, *, line: int | None = None):
        self.path = None if path is None else os.fspath(path)
        self.line = line
        where = self.path or "<input>"
        if line is not None:
            where = f"{where}:{line}"
        super().__init__(f"{where}: {message}")


class SchemaError(MksError, ValueError):
    """A field's values or layout break its schema (dtype, count, valid range, shape)."""


class ConfigError(MksError, ValueError):
    """A settings value or specification entry is invalid; the message names the key."""


class InputError(MksError, ValueError):
    """An argument to an algorithm is unusable: wrong shape, too few points, degenerate data."""
