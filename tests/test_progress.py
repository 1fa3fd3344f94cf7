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
