"""Atomic output files: every writer of mks goes through :func:`atomic_writer`.

The data go to a hidden temporary file in the output's own folder (``.NAME.PID.XXXX.part``), which is flushed,
``fsync``-ed and then renamed onto the output path, so that a reader sees either the old file or the complete new
one, never a truncated one. On any error (a full disk, ``File too large``, an exception of the writer, Ctrl-C) the
temporary file is removed and the error names the output path. A process killed with ``kill -9`` cannot clean up;
its ``.part`` file is removed by the next write of the same output (the owner's pid is in the name, so the
temporary file of a writer that is still running is left alone).
"""
from __future__ import annotations

import contextlib
import os
import re
import tempfile
from collections.abc import Iterator
from pathlib import Path

from mks.errors import InputError

__all__ = ["check_output_path", "check_output_paths", "atomic_writer", "write_bytes", "write_text",
           "clean_stale_parts"]

_PART_SUFFIX = ".part"


def check_output_path(path: str | os.PathLike, *, force: bool = False) -> Path:
    """Refuse to overwrite an existing file without ``force``, and require the parent folder to exist.

    The path ``-`` (standard output) is returned unchanged.

    Raises
    ------
    InputError
        Naming the path, if it is a directory, exists (and ``force`` is false), or its folder does not exist.
    """
    out = Path(path)
    if str(path) == "-":
        return out
    if out.is_dir():
        raise InputError(f"{out}: is a directory, expected an output file path")
    if (out.exists() or out.is_symlink()) and not force:
        raise InputError(f"{out}: already exists; pass force=True to overwrite it")
    if out.exists() and not out.is_file():
        raise InputError(f"{out}: exists and is not a regular file; refusing to replace it")
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise InputError(f"{out}: output folder {parent} does not exist")
    return out


def check_output_paths(*paths: str | os.PathLike | None, force: bool = False) -> list[Path]:
    """Check every output of a command before any is written (``None`` entries are skipped).

    Two outputs naming the same file are refused too, since the second would silently replace the first.
    """
    checked, seen = [], {}
    for p in paths:
        if p is None:
            continue
        out = check_output_path(p, force=force)
        if str(p) != "-":
            key = os.path.abspath(out)
            if key in seen:
                raise InputError(f"{out}: named as two different outputs ({seen[key]} and {p})")
            seen[key] = str(p)
        checked.append(out)
    return checked


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clean_stale_parts(path: str | os.PathLike) -> list[Path]:
    """Remove the temporary files that killed writers of ``path`` left behind; returns those removed."""
    out = Path(path)
    folder = out.parent if str(out.parent) else Path(".")
    pattern = re.compile(rf"^\.{re.escape(out.name)}\.(\d+)\.[^.]+{re.escape(_PART_SUFFIX)}$")
    removed = []
    try:
        entries = list(os.scandir(folder))
    except OSError:
        return removed
    for entry in entries:
        m = pattern.match(entry.name)
        if m is None or not entry.is_file(follow_symlinks=False):
            continue
        if int(m.group(1)) == os.getpid() or _pid_alive(int(m.group(1))):
            continue
        with contextlib.suppress(OSError):
            os.unlink(entry.path)
            removed.append(Path(entry.path))
    return removed


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_writer(path: str | os.PathLike, *, force: bool = False, text: bool = False,
                  encoding: str = "utf-8") -> Iterator:
    """Open a temporary file beside ``path``; move it onto ``path`` only when the block succeeds.

    Parameters
    ----------
    path : path-like
        The output. Checked with :func:`check_output_path` before anything is written.
    force : bool
        Replace an existing file.
    text : bool
        Yield a text stream (``encoding``) instead of a binary one.

    Raises
    ------
    InputError
        For a bad output path, or when writing fails (``OSError``): the message names ``path``, and no partial
        file is left behind.
    """
    out = check_output_path(path, force=force)
    folder = out.parent if str(out.parent) else Path(".")
    clean_stale_parts(out)
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.{os.getpid()}.", suffix=_PART_SUFFIX, dir=folder)
    except OSError as exc:
        raise InputError(f"{out}: cannot create the output file: {exc.strerror or exc}") from None
    try:
        with os.fdopen(fd, "w" if text else "wb", **({"encoding": encoding, "newline": ""} if text else {})) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        # mkstemp creates the file 0600; give it the mode a plain open() would (0666 less the umask).
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, out)
    except BaseException as exc:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(exc, OSError) and not isinstance(exc, (BrokenPipeError,)):
            raise InputError(f"{out}: writing failed: {exc.strerror or exc}") from None
        raise
    with contextlib.suppress(OSError):
        # Make the rename itself durable.
        dfd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)


def write_bytes(path: str | os.PathLike, data: bytes, *, force: bool = False) -> Path:
    """Write ``data`` to ``path`` atomically (see :func:`atomic_writer`)."""
    with atomic_writer(path, force=force) as fh:
        fh.write(data)
    return Path(path)


def write_text(path: str | os.PathLike, text: str, *, force: bool = False, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically (see :func:`atomic_writer`)."""
    with atomic_writer(path, force=force, text=True, encoding=encoding) as fh:
        fh.write(text)
    return Path(path)
