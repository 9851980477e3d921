"""Progress on stderr: a tqdm bar on a terminal, plain lines elsewhere (a CI log, a pipe).

``progress_bar(**tqdm_options)`` takes tqdm's options. Where stderr is not a terminal it returns a
``PlainLines`` bar instead: one line ``dtsbench: <desc>: <n>/<total> <unit>s (<elapsed>)`` when it
starts, then at most one every ``DTSBENCH_PROGRESS_INTERVAL`` seconds (default 30) while it
advances, and one when it completes; no carriage returns, no cursor movement, so a log shows the
run is alive without filling up.
"""
from __future__ import annotations

import os
import sys
import time

from tqdm import tqdm


def _interval() -> float:
    try:
        return max(0.0, float(os.environ.get("DTSBENCH_PROGRESS_INTERVAL", "30")))
    except ValueError:
        return 30.0


def _clock(seconds: float) -> str:
    seconds = int(seconds)
    return f"{seconds // 60}:{seconds % 60:02d}" if seconds >= 60 else f"{seconds} s"


class PlainLines(tqdm):
    """A tqdm bar that prints plain, complete lines (see the module doc)."""

    def __init__(self, *args, **kwargs):
        self._interval = _interval()
        self._printed_at = -float("inf")
        self._printed_n = -1
        kwargs["file"] = kwargs.get("file") or sys.stderr
        kwargs["dynamic_ncols"] = False
        kwargs["mininterval"] = min(self._interval, 1.0)  # tqdm asks display() this often at most
        # closing: tqdm then calls display(msg="") to clear the bar (printed here as the last
        # line when it is new) and writes "\r" only if display returns True; it would write "\n"
        # after a bar it leaves: none is left
        kwargs["leave"] = False
        super().__init__(*args, **kwargs)

    def display(self, msg=None, pos=None):
        self._print_line()
        return msg != ""

    def _print_line(self) -> None:
        done = self.total is not None and self.n >= self.total
        now = time.monotonic()
        if self.n == self._printed_n or (not done and self.n and now - self._printed_at < self._interval):
            return
        self._printed_at, self._printed_n = now, self.n
        total = "?" if self.total is None else f"{self.total:g}"
        elapsed = self.format_dict.get("elapsed", 0.0) or 0.0
        self.fp.write(f"dtsbench: {self.desc}: {self.n:g}/{total} {self.unit}s ({_clock(elapsed)})\n")
        self.fp.flush()

    def clear(self, nolock=False):  # nothing to erase: every line stays
        pass

    def moveto(self, n):  # no cursor movement in a log
        pass


def progress_bar(*args, **kwargs) -> tqdm:
    """A tqdm bar (``tqdm(*args, **kwargs)``) on a terminal; ``PlainLines`` where stderr is not one."""
    if kwargs.get("disable"):
        return tqdm(*args, **kwargs)
    stream = kwargs.get("file") or sys.stderr
    try:
        terminal = stream.isatty()
    except (AttributeError, ValueError):
        terminal = False
    return tqdm(*args, **kwargs) if terminal else PlainLines(*args, **kwargs)
