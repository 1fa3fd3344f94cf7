"""Progress display: drawn on a terminal after the delay, silent elsewhere. Oracle: what reaches the stream."""
from __future__ import annotations

import io
import time

from mks.progress import Activity, Stages


class _Tty(io.StringIO):
    def isatty(self):
        return True


def test_activity_draws_on_a_terminal_after_its_delay():
    out = _Tty()
    with Activity("mks work", delay=0.05, interval=0.02, stream=out):
        time.sleep(0.3)
    assert "mks work" in out.getvalue()


def test_activity_is_silent_for_quick_work_and_off_a_terminal():
    out = _Tty()
    with Activity("mks quick", delay=5.0, stream=out):
        pass
    assert out.getvalue() == ""
    plain = io.StringIO()
    with Activity("mks piped", delay=0.0, interval=0.01, stream=plain):
        time.sleep(0.05)
    assert plain.getvalue() == ""


def test_stages_hand_over_from_the_activity(monkeypatch):
    out = _Tty()
    act = Activity("mks demo", delay=10.0, stream=out)
    monkeypatch.setattr("mks.progress.enabled", lambda stream=None: True)
    monkeypatch.setattr("sys.stderr", out)
    stages = Stages(["a"], desc="demo")
    assert Activity._current is None and act._stop.is_set()
    stages.close()


def test_stage_timer_records_each_stage_and_advances_the_bar():
    """Oracle: a scripted clock (each stage's time is the clock's difference across it)."""
    from mks.progress import StageTimer

    class Bar:
        def __init__(self):
            self.done = []

        def step(self, name):
            bar = self

            class _Step:
                def __enter__(self):
                    return self

                def __exit__(self, *exc):
                    bar.done.append(name)
                    return False

            return _Step()

    bar = Bar()
    timer = StageTimer(bar, clock=iter([0.0, 1.5, 2.0, 2.25, 3.0, 4.0]).__next__)
    with timer.stage("acquire"):
        pass
    with timer.stage("detect"):
        pass
    try:
        with timer.stage("acquire"):
            raise RuntimeError("recorded anyway")
    except RuntimeError:
        pass
    assert timer.seconds == {"acquire": 2.5, "detect": 0.25} and list(timer.seconds) == ["acquire", "detect"]
    assert timer.total == 2.75 and bar.done == ["acquire", "detect", "acquire"]
