"""Fetching the larger real data files into the user's cache with pooch, checked against pinned sha256 sums.

Nothing is downloaded unless asked. ``fetch(names)`` gets each file from ``MKS_DATA_MIRROR`` (a folder or a
``file://`` URL laid out like the registry, e.g. a copy of the shared data folder) when that is set, else from the
file's pinned public URL, and keeps it only when its sha256 matches. Files land in ``MKS_DATA_DIR`` or, when that
is unset, pooch's per-user cache folder for ``mks``.
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path
from urllib.parse import unquote, urlparse

from mks.data.registry import REGISTRY
from mks.errors import InputError

MIRROR_ENV = "MKS_DATA_MIRROR"
CACHE_ENV = "MKS_DATA_DIR"


def cache_dir() -> Path:
    """The folder fetched files are kept in: ``$MKS_DATA_DIR`` or pooch's user cache for ``mks``."""
    env = os.environ.get(CACHE_ENV)
    if env:
        return Path(env).expanduser().resolve()
    import pooch

    return Path(pooch.os_cache("mks"))


def mirror() -> Path | None:
    """The local mirror folder named by ``$MKS_DATA_MIRROR`` (a path or a ``file://`` URL), or None."""
    env = os.environ.get(MIRROR_ENV)
    if not env:
        return None
    parsed = urlparse(env)
    if parsed.scheme == "file":
        return Path(unquote(parsed.path))
    if parsed.scheme and len(parsed.scheme) > 1:
        raise InputError(f"{MIRROR_ENV}={env}: a local mirror is a folder or a file:// URL")
    return Path(env).expanduser()


def resolve_names(names: list[str] | tuple[str, ...] = ()) -> list[str]:
    """Registry paths for ``names``: a path (``pcl/milk.pcd``), a folder (``terrain``) or a unique file name.

    No names means every file.
    """
    if not names:
        return sorted(REGISTRY)
    out: list[str] = []
    for name in names:
        key = name.strip("/")
        if key in REGISTRY:
            hits = [key]
        else:
            hits = sorted(p for p in REGISTRY if p.startswith(key + "/")) or \
                   sorted(p for p in REGISTRY if p.rsplit("/", 1)[-1] == key)
        if not hits:
            folders = sorted({p.split("/", 1)[0] for p in REGISTRY})
            raise InputError(f"no data set named {name!r}; give a file path such as pcl/milk.pcd or a folder: "
                             f"{', '.join(folders)} ('mks data list' lists them all)")
        out += [h for h in hits if h not in out]
    return out


def cached_path(name: str) -> Path | None:
    """The fetched copy of registry path ``name``, or None when it is not in the cache."""
    path = cache_dir() / name
    return path if path.is_file() else None


def _copy_local(url: str, output_file, pooch_obj=None) -> None:
    """A pooch downloader for ``file://`` URLs: copy the mirror's file into pooch's temporary file."""
    source = Path(unquote(urlparse(url).path))
    if not source.is_file():
        raise InputError(f"{source}: not in the mirror {os.environ.get(MIRROR_ENV)}")
    if isinstance(output_file, (str, os.PathLike)):
        shutil.copyfile(source, output_file)
    else:
        with open(source, "rb") as fh:
            shutil.copyfileobj(fh, output_file)


def fetch(names: list[str] | tuple[str, ...] = (), *, force: bool = False, progress=None) -> list[Path]:
    """Fetch registry files into :func:`cache_dir` and return their paths.

    Parameters
    ----------
    names : sequence of str
        Registry paths, folders or unique file names (see :func:`resolve_names`); empty means all.
    force : bool
        Fetch again even when a cached copy with the right sha256 exists.
    progress : callable, optional
        Called as ``progress(path, status)`` after each file, ``status`` one of ``"cached"``, ``"fetched"``.

    Raises
    ------
    InputError
        For an unknown name, a file with no pinned URL and no mirror, a file missing from the mirror, or a
        sha256 mismatch (the file is then not kept).
    """
    import pooch

    pooch.get_logger().setLevel("WARNING")  # one summary line from the caller, not a line per file
    src_root = mirror()
    dest = cache_dir()
    out = []
    for name in resolve_names(names):
        sha256, _size, url = REGISTRY[name]
        target = dest / name
        if target.is_file() and not force and pooch.file_hash(str(target)) == sha256:
            out.append(target)
            if progress is not None:
                progress(target, "cached")
            continue
        downloader = None
        if src_root is not None:
            url, downloader = (src_root / name).resolve().as_uri(), _copy_local
        elif url is None:
            raise InputError(f"{name}: no public URL is pinned for this file; set {MIRROR_ENV} to a folder "
                             "that holds it (a copy of the shared data folder)")
        if force and target.is_file():
            target.unlink()
        try:
            path = pooch.retrieve(url, known_hash=f"sha256:{sha256}", fname=target.name, path=target.parent,
                                  downloader=downloader, progressbar=False)
        except ValueError as exc:
            if "hash" not in str(exc).lower():
                raise
            got = pooch.file_hash(str(Path(unquote(urlparse(url).path)))) if downloader else "a different value"
            raise InputError(f"{name}: sha256 of the file from {url} is {got}, expected {sha256}; the source "
                             "changed or is damaged, so it was not kept") from None
        except OSError as exc:
            raise InputError(f"{name}: could not fetch {url}: {exc}") from None
        except Exception as exc:  # requests' errors: one line, no traceback
            if type(exc).__module__.startswith(("requests", "urllib3")):
                raise InputError(f"{name}: could not fetch {url}: {exc}") from None
            raise
        out.append(Path(path))
        if progress is not None:
            progress(Path(path), "fetched")
    return out
