"""Progress display: a tqdm bar on a terminal, silent otherwise (pipes, CI, tests)."""
from __future__ import annotations

import sys
import threading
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
    Activity.hand_over()
    from tqdm import tqdm

    yield from tqdm(iterable, desc=desc, total=total, leave=False, file=sys.stderr, ncols=_columns())


def _columns() -> int:
    """Terminal width; a pseudo-terminal without a size reports 0, which would draw an empty bar."""
    import shutil

    return shutil.get_terminal_size((80, 24)).columns or 80


class Activity:
    """An elapsed-time bar for work of unknown length, shown only once it has run ``delay`` seconds.

    The CLI wraps every command in one, so that anything slower than about a second shows progress; a command
    that draws its own bar (:class:`Stages`, :func:`progress`) replaces it.
    """

    _current: "Activity | None" = None

    def __init__(self, desc: str, *, delay: float = 1.0, interval: float = 0.25, stream=None):
        self._desc, self._interval = desc, interval
        self._stream = sys.stderr if stream is None else stream
        self._stop = threading.Event()
        self._thread = None
        if enabled(self._stream):
            Activity._current = self
            self._thread = threading.Thread(target=self._run, args=(delay,), daemon=True)
            self._thread.start()

    def _run(self, delay: float) -> None:
        if self._stop.wait(delay):
            return
        from tqdm import tqdm

        bar = tqdm(total=None, desc=self._desc, leave=False, file=self._stream, bar_format="{desc}: {elapsed}",
                   ncols=_columns())
        while not self._stop.wait(self._interval):
            bar.refresh()
        bar.close()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if Activity._current is self:
            Activity._current = None

    @classmethod
    def hand_over(cls) -> None:
        """Stop the running activity bar: the caller draws its own."""
        if cls._current is not None:
            cls._current.close()

    def __enter__(self) -> "Activity":
        return self

    def __exit__(self, *exc) -> bool:
        self.close()
        return False


class Stages:
    """A bar over named pipeline stages; ``with stages.step("name"):`` advances it."""

    def __init__(self, names: list[str], *, desc: str = ""):
        self._bar = None
        if enabled():
            Activity.hand_over()
            from tqdm import tqdm

            self._bar = tqdm(total=len(names), desc=desc, leave=False, file=sys.stderr, ncols=_columns())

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


class StageTimer:
    """Times named stages of a pipeline, and advances a :class:`Stages` bar when one is given.

    One recorder replaces a copied ``t = perf_counter() ... seconds[name] = ...`` block per stage::

        timer = StageTimer(stages)
        with timer.stage("acquire"):
            ...
        timer.seconds  # {"acquire": 1.23}

    A stage entered again adds to its time.

    Parameters
    ----------
    stages : Stages, optional
        A progress bar advanced at each stage's end.
    clock : callable
        Seconds since an arbitrary origin (default :func:`time.perf_counter`).

    Attributes
    ----------
    seconds : dict
        Seconds per stage, in the order the stages first ran.
    """

    def __init__(self, stages: "Stages | None" = None, *, clock=None):
        import time

        self._stages = stages
        self._clock = time.perf_counter if clock is None else clock
        self.seconds: dict[str, float] = {}

    def stage(self, name: str):
        """A context manager timing the stage ``name`` (its time is recorded even when it raises)."""
        timer = self

        class _Stage:
            def __enter__(self_inner):
                self_inner._step = timer._stages.step(name) if timer._stages is not None else None
                if self_inner._step is not None:
                    self_inner._step.__enter__()
                self_inner._t0 = timer._clock()
                return self_inner

            def __exit__(self_inner, *exc):
                timer.seconds[name] = timer.seconds.get(name, 0.0) + (timer._clock() - self_inner._t0)
                if self_inner._step is not None:
                    self_inner._step.__exit__(*exc)
                return False

        return _Stage()

    @property
    def total(self) -> float:
        """Sum of the stages' seconds."""
        return float(sum(self.seconds.values()))
