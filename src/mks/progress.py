"""Progress display: a tqdm bar on a terminal, silent otherwise (pipes, CI, tests)."""
from __future__ import annotations

import sys
from collections.abc import Iterable, Iterator
from typing import TypeVar

T = TypeVar("T")


def enabled(stream=None) -> bool:
    stream = sys.stderr if stream is None else stream
    return bool(getattr(stream, "isatty", lambda: False)())


def progress(iterable: Iterable[T], *, desc: str = "", total: int | None = None) -> Iterator[T]:
    """Wrap an iterable in a progress bar when stderr is a terminal."""
    if not enabled():
        yield from iterable
        return
    from tqdm import tqdm

    yield from tqdm(iterable, desc=desc, total=total, leave=False, file=sys.stderr)


class Stages:
    """A bar over named pipeline stages; ``with stages.step("name"):`` advances it."""

    def __init__(self, names: list[str], *, desc: str = ""):
        self._bar = None
        if enabled():
            from tqdm import tqdm

            self._bar = tqdm(total=len(names), desc=desc, leave=False, file=sys.stderr)

    def step(self, name: str):
        bar = self._bar

        class _Step:
            def __enter__(self_inner):
                if bar is not None:
                    bar.set_postfix_str(name)

            def __exit__(self_inner, *exc):
                if bar is not None:
                    bar.update(1)
                return False

        return _Step()

    def close(self):
        if self._bar is not None:
            self._bar.close()
