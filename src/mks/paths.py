"""Path containment: the files a spec or scene names must lie inside its own folder or an allowed one.

A kernel spec or a scene file is a document that may come from elsewhere; the files it names (driver inputs,
sequence globs, PPF model files, classifier models, meshes) are resolved relative to the document's folder, and
refused with a :class:`~mks.errors.ConfigError` naming the key when they resolve (after ``..`` and every symbolic
link) to a place outside that folder and outside every folder allowed explicitly: ``--allow-path DIR`` on the
command line, ``allow_paths=`` in Python, or an enclosing :func:`allowed_paths` block::

    with mks.paths.allowed_paths(["/data/models"]):
        kernel = mks.sensors.load_spec("spec.toml")

Absolute paths are accepted only inside those folders too. The check uses the resolved path, so a symlink
inside the folder that points outside is refused, and ``a/../b`` inside it is fine.
"""
from __future__ import annotations

import contextlib
import contextvars
import glob as _glob
import os
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

from mks.errors import ConfigError

__all__ = ["allowed_paths", "current_allowed", "resolve_inside", "check_inside", "glob_inside", "is_inside"]

_ALLOWED: contextvars.ContextVar[tuple[Path, ...]] = contextvars.ContextVar("mks_allowed_paths", default=())


def _real(p: str | os.PathLike) -> Path:
    return Path(os.path.realpath(os.path.expanduser(os.fspath(p))))


def current_allowed() -> tuple[Path, ...]:
    """The folders allowed besides a document's own (resolved), from enclosing :func:`allowed_paths` blocks."""
    return _ALLOWED.get()


@contextlib.contextmanager
def allowed_paths(dirs: Iterable[str | os.PathLike] | None) -> Iterator[tuple[Path, ...]]:
    """Allow the files under ``dirs`` (besides each document's own folder) inside the block.

    Raises
    ------
    ConfigError
        If an entry is not an existing folder.
    """
    extra = []
    for d in dirs or ():
        r = _real(d)
        if not r.is_dir():
            raise ConfigError(f"--allow-path {d}: not an existing folder")
        extra.append(r)
    token = _ALLOWED.set(tuple(dict.fromkeys((*_ALLOWED.get(), *extra))))
    try:
        yield _ALLOWED.get()
    finally:
        _ALLOWED.reset(token)


def is_inside(path: str | os.PathLike, root: str | os.PathLike) -> bool:
    """True if ``path`` resolves (symlinks followed) to ``root`` or below it."""
    p, r = _real(path), _real(root)
    return p == r or r in p.parents


def _roots(base: Path, allow: Sequence[str | os.PathLike] | None) -> list[Path]:
    return [_real(base), *current_allowed(), *(_real(a) for a in (allow or ()))]


def check_inside(path: str | os.PathLike, *, base: str | os.PathLike, key: str, where: str = "",
                 allow: Sequence[str | os.PathLike] | None = None, shown: str | None = None) -> Path:
    """``path`` if it resolves inside ``base`` or an allowed folder; else a :class:`ConfigError` naming ``key``."""
    roots = _roots(Path(base), allow)
    real = _real(path)
    if any(real == r or r in real.parents for r in roots):
        return Path(path)
    prefix = f"{where}: " if where else ""
    what = shown if shown is not None else os.fspath(path)
    why = "an absolute path" if os.path.isabs(what) else ("a path with '..'" if ".." in Path(what).parts
                                                         else "a symbolic link")
    raise ConfigError(f"{prefix}{key} = {what!r} is {why} that leads outside {Path(base)} (to {real}); files "
                      "named by a spec or scene must lie under its folder or a folder given with --allow-path "
                      "DIR (allow_paths= in Python)")


def resolve_inside(value: str | os.PathLike, *, base: str | os.PathLike, key: str, where: str = "",
                   allow: Sequence[str | os.PathLike] | None = None) -> Path:
    """The path a document names, relative to its folder ``base``, checked by :func:`check_inside`.

    Parameters
    ----------
    value : path-like
        As written in the document (relative to ``base``, or absolute).
    base : path-like
        The document's folder.
    key : str
        The document key that holds ``value``, for the message.
    where : str
        The document (its path), for the message.
    allow : sequence of path-like, optional
        Folders allowed besides ``base`` and those of :func:`allowed_paths`.
    """
    text = os.fspath(value)
    p = Path(os.path.expanduser(text))
    full = p if p.is_absolute() else Path(base) / p
    return check_inside(full, base=base, key=key, where=where, allow=allow, shown=text)


def glob_inside(pattern: str, *, base: str | os.PathLike, key: str, where: str = "",
                allow: Sequence[str | os.PathLike] | None = None) -> list[Path]:
    """Sorted files matching ``pattern`` (relative to ``base``), each checked by :func:`check_inside`.

    The folder part of the pattern must itself stay inside, and so must every match (a symlink among the matches
    that points outside is refused).
    """
    p = Path(os.path.expanduser(pattern))
    full = p if p.is_absolute() else Path(base) / p
    # The leading parts without wildcards (the folder the glob searches) must stay inside.
    lead = []
    for part in full.parts:
        if _glob.has_magic(part):
            break
        lead.append(part)
    fixed = Path(*lead) if lead else Path(base)
    check_inside(fixed, base=base, key=key, where=where, allow=allow, shown=pattern)
    out = []
    for m in sorted(_glob.glob(os.fspath(full))):
        out.append(check_inside(m, base=base, key=key, where=where, allow=allow,
                                shown=os.path.relpath(m, base)))
    return out
