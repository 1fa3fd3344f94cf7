"""The ``mks`` command line: one entry point, one module per command group.

Each module in this package defines ``register(subparsers)``, which adds its commands and sets ``func`` on each
parser to a callable taking the parsed arguments and returning an exit status. Modules are found by name, so a new
command group is a new module and nothing else.
"""
from __future__ import annotations

import argparse
import importlib
import logging
import os
import pkgutil
import re
import sys
import warnings

from mks.errors import MksError

EXIT_OK = 0
EXIT_BAD_INPUT = 2


# A value such as "-0.5,-0.5,0" (a list of numbers starting with a negative one) is a value, not an option: argparse
# alone only knows single negative numbers, so "--crop -0.5,..." would need "--crop=-0.5,...".
_NUMBER = r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?"
_NEGATIVE_NUMBERS = re.compile(rf"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?(,({_NUMBER})?)*$")


class Parser(argparse.ArgumentParser):
    """The parser of ``mks`` and of each command: reads negative number lists as values."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = _NEGATIVE_NUMBERS


def build_parser() -> argparse.ArgumentParser:
    """The ``mks`` parser with every command module's commands.

    Each module is imported to register its commands, so a module's top-level imports are kept light (argparse,
    :mod:`mks.errors`); heavy libraries are imported inside the functions that run a command.
    """
    parser = Parser(
        prog="mks", description="mks: a multisensor kernel for 3-D perception on robots.")
    parser.add_argument("--debug", action="store_true", help="show the full traceback on errors")
    parser.add_argument("--version", action="version", version=f"mks {_version()}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{__name__}.{info.name}")
        register = getattr(module, "register", None)
        if register is not None:
            register(sub)
    return parser


class _OneLine(logging.Handler):
    """Log records of other libraries as one ``mks: warning:`` line each, without their tracebacks."""

    def emit(self, record) -> None:
        try:
            text = " ".join(str(record.getMessage()).split())
        except Exception:  # a library's bad format string must not end the command
            text = str(record.msg)
        print(f"mks: warning: {record.name.split('.')[0]}: {text[:300]}", file=sys.stderr)


def _third_party_logs(*, debug: bool) -> None:
    """Warnings and errors that libraries log (trimesh on a textured mesh, ...) become one line; --debug shows
    them in full."""
    if debug:
        logging.basicConfig(level=logging.WARNING)
        return
    handler = _OneLine(level=logging.WARNING)
    for name in ("trimesh", "PIL", "numba", "pooch", "rosbags", "laspy", "zenoh"):
        log = logging.getLogger(name)
        log.handlers[:] = [handler]
        log.propagate = False


def _version() -> str:
    from mks import __version__

    return __version__


def _warning_line(message, category, filename, lineno, file=None, line=None):
    print(f"mks: warning: {message}", file=sys.stderr if file is None else file)


def main(argv: list[str] | None = None) -> int:
    """Run the CLI; returns the exit status (0 ok, 2 bad input)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if getattr(args, "func", None) is None:
        parser.print_help()
        return EXIT_BAD_INPUT
    warnings.showwarning = _warning_line
    _third_party_logs(debug=args.debug)
    from mks.io import _common as _io_common
    from mks.paths import allowed_paths
    from mks.progress import Activity

    _io_common.last_input = None  # the input a later error names is one this command read

    try:
        with Activity(f"mks {args.command}"), allowed_paths(getattr(args, "allow_path", None)):
            status = args.func(args)
            sys.stdout.flush()
    except BrokenPipeError:
        # The reader of our output went away (`mks info --json | head`): not an error of ours or the user's.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return EXIT_OK
    except (MksError, OSError) as exc:
        if args.debug:
            raise
        print(f"mks: error: {_describe(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (MemoryError, RecursionError) as exc:
        if args.debug:
            raise
        print(f"mks: error: {_resource_message(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        print("mks: interrupted", file=sys.stderr)
        return 130
    return EXIT_OK if status is None else int(status)


def _resource_message(exc: BaseException) -> str:
    """One line for a MemoryError or RecursionError, naming the input being read when it happened."""
    from mks.io import _common

    where = f"{_common.last_input}: " if _common.last_input is not None else ""
    if isinstance(exc, MemoryError):
        return (f"{where}out of memory (the file may declare more data than it holds, or the input is too large "
                "for this machine; see mks.io.ReadLimits)")
    return f"{where}input nested too deeply to process (RecursionError)"


# Library messages name Python keywords; on the command line the same setting is a flag.
_KEYWORD_FLAGS = {"pass force=True": "pass --force", "pass name=TASK": "pass --task TASK"}


def _describe(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.filename is not None:
        reason = exc.strerror or str(exc)
        return f"{exc.filename}: {reason}"
    text = str(exc)
    for keyword, flag in _KEYWORD_FLAGS.items():
        text = text.replace(keyword, flag)
    from mks.errors import ConfigError, InputError

    if isinstance(exc, InputError) and not isinstance(exc, ConfigError) and not _names_a_file(text):
        # A data error raised deep in an algorithm ("needs at least 3 points"): name the input it came from.
        from mks.io import _common

        if _common.last_input is not None:
            return f"{_common.last_input}: {text}"
    return text


def _names_a_file(msg: str) -> bool:
    for token in msg.replace("'", " ").replace('"', " ").split():
        token = token.strip(":,;()[]")
        if "." in token[1:] and os.path.splitext(token)[1].lower() in _FILE_SUFFIXES:
            return True
        if os.sep in token and os.path.exists(token):
            return True
    return False


_FILE_SUFFIXES = {".pcd", ".ply", ".npz", ".csv", ".tsv", ".las", ".laz", ".xyz", ".pts", ".e57", ".obj", ".stl",
                  ".off", ".glb", ".gltf", ".toml", ".json", ".skops", ".mcap", ".bag", ".db3", ".dot", ".png",
                  ".rrd", ".txt"}


def entry() -> None:
    sys.exit(main())
