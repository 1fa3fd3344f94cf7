"""TOML documents (scene descriptions, kernel specs): parsed with tomllib, errors naming the file and line."""
from __future__ import annotations

import os
import re
import tomllib

from mks.errors import FormatError
from mks.io._common import check_input_path


def read_toml(path: str | os.PathLike) -> dict:
    """Parse a TOML file; a :class:`~mks.errors.FormatError` names the file (and the line of a syntax error)."""
    path = check_input_path(path)  # a FIFO or device would block or never end
    with open(path, "rb") as fh:
        data = fh.read()
    try:
        return tomllib.loads(data.decode("utf-8"))
    except UnicodeDecodeError as exc:
        raise FormatError(path, f"not UTF-8 text: {exc}") from None
    except RecursionError:
        raise FormatError(path, "invalid TOML: nested too deeply") from None
    except tomllib.TOMLDecodeError as exc:
        m = re.search(r"line (\d+)", str(exc))
        raise FormatError(path, f"invalid TOML: {exc}", line=int(m.group(1)) if m else None) from None
