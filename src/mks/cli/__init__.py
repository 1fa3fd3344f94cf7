"""The ``mks`` command line: one entry point, one module per command group.

Each module in this package defines ``register(subparsers)``, which adds its commands and sets ``func`` on each
parser to a callable taking the parsed arguments and returning an exit status. Modules are found by name, so a new
command group is a new module and nothing else.
"""
from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import sys
import warnings

from mks.errors import MksError

EXIT_OK = 0
EXIT_BAD_INPUT = 2


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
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
    from mks.progress import Activity

    try:
        with Activity(f"mks {args.command}"):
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
    except KeyboardInterrupt:
        print("mks: interrupted", file=sys.stderr)
        return 130
    return EXIT_OK if status is None else int(status)


def _describe(exc: BaseException) -> str:
    if isinstance(exc, OSError) and exc.filename is not None:
        reason = exc.strerror or str(exc)
        return f"{exc.filename}: {reason}"
    return str(exc)


def entry() -> None:
    sys.exit(main())
