"""Help texts that show the defaults of the library's settings classes, read when the help is printed.

The settings dataclasses hold the only defaults. A help text names one as ``<<field>>``; the formatter fills it
in only when ``--help`` is shown, so that the command line does not import the algorithms on every start.
"""
from __future__ import annotations

import argparse
import dataclasses
import re
from collections.abc import Callable

_FIELD = re.compile(r"<<(\w+)>>")


def settings_defaults(*instances) -> dict[str, object]:
    """Field name to default value of settings dataclass instances (made with no arguments)."""
    return {f.name: getattr(obj, f.name) for obj in instances for f in dataclasses.fields(obj)}


def _text(value) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    if value is None:
        return "none"
    return str(value)


def settings_formatter(defaults: Callable[[], dict[str, object]]) -> type[argparse.HelpFormatter]:
    """A help formatter filling ``<<field>>`` with ``defaults()[field]`` (called once, when help is shown)."""

    class SettingsHelp(argparse.HelpFormatter):
        _cache: dict | None = None

        def _get_help_string(self, action):
            text = super()._get_help_string(action) or ""
            if "<<" not in text:
                return text
            if SettingsHelp._cache is None:
                SettingsHelp._cache = defaults()
            return _FIELD.sub(lambda m: _text(SettingsHelp._cache[m.group(1)]), text)

    return SettingsHelp
