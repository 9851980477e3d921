"""Plain progress lines (dtsbench.runtime.progress): a heartbeat line while nothing advances, so a run that
waits (compiling kernels, starting Ray workers) never falls silent for longer than the interval."""
from __future__ import annotations

import io
import time

from dtsbench.runtime.progress import Bar, PlainLines, progress_bar


def test_plain_lines_beat_while_a_step_takes_long(monkeypatch):
    monkeypatch.setenv("DTSBENCH_PROGRESS_INTERVAL", "0.3")
    out = io.StringIO()
    bar = progress_bar(total=3, desc="all sequences", unit="scan", file=out)
    assert isinstance(bar, PlainLines)
    time.sleep(1.4)                      # the first scan waits: nothing advances
    bar.update(1)
    bar.update(2)
    bar.close()
    lines = out.getvalue().splitlines()
    waiting = [ln for ln in lines if ln.startswith("dtsbench: all sequences: 0/3 scans")]
    assert len(waiting) >= 3, lines      # the start line and heartbeats while at 0
    assert lines[-1].startswith("dtsbench: all sequences: 3/3 scans")
    assert "\r" not in out.getvalue()


def test_plain_lines_do_not_repeat_between_beats(monkeypatch):
    monkeypatch.setenv("DTSBENCH_PROGRESS_INTERVAL", "60")
    out = io.StringIO()
    bar = progress_bar(total=100, desc="x", unit="scan", file=out)
    for _ in range(99):
        bar.update(1)
    bar.update(1)
    bar.close()
    assert [ln.split(" (")[0] for ln in out.getvalue().splitlines()] == ["dtsbench: x: 0/100 scans",
                                                                          "dtsbench: x: 100/100 scans"]


def test_a_terminal_bar_is_redrawn_by_its_heartbeat():
    class Tty(io.StringIO):
        def isatty(self):
            return True

    out = Tty()
    bar = progress_bar(total=2, desc="t", file=out)
    assert isinstance(bar, Bar) and not isinstance(bar, PlainLines)
    time.sleep(2.3)
    n_before_update = out.getvalue().count("\r")
    bar.close()
    assert n_before_update >= 3          # drawn at start, then redrawn about every second
