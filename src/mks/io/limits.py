"""Read limits: the largest sizes a file may declare before mks takes memory for them.

Every size a file declares (header counts, widths and heights, component counts, NPZ member shapes and
decompressed sizes, PPF table sizes, mesh sizes) is checked against the bytes actually present in the file and
against these limits *before* any memory is allocated, so that a crafted file of a few bytes gets a one-line
:class:`~mks.errors.FormatError` instead of exhausting memory. The defaults fit real data (a 2·10⁹-point cloud
reads); lower them for untrusted input::

    with mks.io.read_limits(mks.io.ReadLimits(max_points=10_000_000)):
        frame = mks.io.read("upload.pcd")

or pass ``limits=`` to :func:`mks.io.read`.
"""
from __future__ import annotations

import contextlib
import contextvars
import dataclasses
import json
import os
from collections.abc import Iterator

from mks.errors import ConfigError, FormatError

__all__ = ["ReadLimits", "DEFAULT_LIMITS", "current_limits", "read_limits", "loads_json"]


@dataclasses.dataclass(frozen=True)
class ReadLimits:
    """The largest sizes a file may declare.

    Parameters
    ----------
    max_points : int
        Points (rows, vertices) of one cloud, table or mesh.
    max_values_per_point : int
        Values of one point summed over its fields (a PCD ``COUNT``, a CSV's columns, an mks comment's
        ``counts``).
    max_fields : int
        Fields (columns, properties) of one file.
    max_member_bytes : int
        Decompressed bytes of one NPZ member (and of an LZF block).
    max_compression_ratio : float
        Decompressed over compressed size of one member; deflate and LZF reach about 1,000:1 on constant
        data, so only a crafted or corrupt file exceeds the default.
    max_text_bytes : int
        A JSON header or comment (an NPZ ``__mks__`` entry, a PPF model header).
    max_json_depth : int
        Nesting of a JSON header or comment, and of a TOML document.
    max_faces : int
        Faces of one mesh.
    max_scene_objects : int
        Objects a scene file may ask for (the sum of their ``count`` values).
    max_image_pixels : int
        Pixels of one simulated camera image (``width x height``).
    max_grid_cells : int
        Cells of one 2-D grid that a command allocates (``ground``).
    """

    max_points: int = 2_000_000_000
    max_values_per_point: int = 4096
    max_fields: int = 1024
    max_member_bytes: int = 64 * 2**30
    max_compression_ratio: float = 1100.0
    max_text_bytes: int = 64 * 2**20
    max_json_depth: int = 64
    max_faces: int = 2_000_000_000
    max_scene_objects: int = 10_000
    max_image_pixels: int = 100_000_000
    max_grid_cells: int = 50_000_000

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not v > 0:
                raise ConfigError(f"ReadLimits.{f.name} must be a positive number, got {v!r}")


DEFAULT_LIMITS = ReadLimits()
_CURRENT: contextvars.ContextVar[ReadLimits] = contextvars.ContextVar("mks_read_limits", default=DEFAULT_LIMITS)


def current_limits() -> ReadLimits:
    """The limits in force (the defaults unless inside :func:`read_limits`)."""
    return _CURRENT.get()


@contextlib.contextmanager
def read_limits(limits: ReadLimits | None) -> Iterator[ReadLimits]:
    """Apply ``limits`` to every read inside the block (``None`` keeps the current ones)."""
    if limits is None:
        yield current_limits()
        return
    if not isinstance(limits, ReadLimits):
        raise ConfigError(f"limits must be a ReadLimits, got {type(limits).__name__}")
    token = _CURRENT.set(limits)
    try:
        yield limits
    finally:
        _CURRENT.reset(token)


def json_depth(text: str) -> int:
    """Nesting depth of brackets in JSON text (brackets inside strings are skipped)."""
    depth = best = 0
    in_str = esc = False
    for ch in text:
        if in_str:
            if esc:
                esc = False
            elif ch == "\\":
                esc = True
            elif ch == '"':
                in_str = False
        elif ch == '"':
            in_str = True
        elif ch in "[{":
            depth += 1
            if depth > best:
                best = depth
        elif ch in "]}":
            depth -= 1
    return best


def loads_json(text: str | bytes, path: str | os.PathLike | None, what: str):
    """Parse JSON that a file supplies, with its size and nesting checked first.

    Raises
    ------
    FormatError
        Naming ``path`` and ``what`` (the member or comment) if the text is too long, too deeply nested or not
        JSON.
    """
    lim = current_limits()
    if isinstance(text, bytes):
        try:
            text = text.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise FormatError(path, f"{what} is not UTF-8 text: {exc.reason}") from None
    if len(text) > lim.max_text_bytes:
        raise FormatError(path, f"{what} is {len(text)} characters long, more than the limit "
                          f"{lim.max_text_bytes} (ReadLimits.max_text_bytes)")
    # Cheap pre-scan: the JSON parser recurses once per level.
    if text.count("[") + text.count("{") > lim.max_json_depth and json_depth(text) > lim.max_json_depth:
        raise FormatError(path, f"{what} is nested more than {lim.max_json_depth} levels deep "
                          "(ReadLimits.max_json_depth)")
    try:
        return json.loads(text)
    except RecursionError:
        raise FormatError(path, f"{what} is nested too deeply") from None
    except json.JSONDecodeError as exc:
        raise FormatError(path, f"{what} is not valid JSON: {exc}") from None
