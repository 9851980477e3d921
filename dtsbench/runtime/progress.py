"""Progress on stderr: a tqdm bar on a terminal (redrawn every second, so its clock ticks), plain lines elsewhere.

Off a terminal a ``PlainLines`` bar prints ``dtsbench: <desc>: <n>/<total> <unit>s (<elapsed>)``
when it starts, every ``DTSBENCH_PROGRESS_INTERVAL`` seconds (default 9) whether or not it
advanced (a run waiting for workers never falls silent), and when it completes.
"""
from __future__ import annotations

import os
import sys
import threading
import time

from tqdm import tqdm


def _clock(seconds: float) -> str:
    seconds = int(seconds)
    return f"{seconds // 60}:{seconds % 60:02d}" if seconds >= 60 else f"{seconds} s"


class Bar(tqdm):
    """tqdm with a heartbeat: a daemon thread redraws it every second while open (its clock ticks)."""

    def __init__(self, *args, **kwargs):
        self._heartbeat = threading.Event()  # set: stop beating
        super().__init__(*args, **kwargs)
        if not self.disable:
            every = min(1.0, max(getattr(self, "_interval", 1.0), 0.05))
            threading.Thread(target=self._beat, args=(every,), daemon=True, name="dtsbench-progress").start()

    def _beat(self, every: float) -> None:
        while not self._heartbeat.wait(every):
            try:
                self.refresh()
            except Exception:  # a bar closed under us: nothing more to draw
                return

    def close(self):
        if hasattr(self, "_heartbeat"):
            self._heartbeat.set()
        super().close()


class PlainLines(Bar):
    """A tqdm bar that prints plain, complete lines (see the module doc)."""

    def __init__(self, *args, **kwargs):
        try:
            self._interval = max(0.0, float(os.environ.get("DTSBENCH_PROGRESS_INTERVAL", "9")))
        except ValueError:
            self._interval = 9.0
        self._printed_at, self._printed_n = -float("inf"), -1
        # tqdm asks display() every mininterval at most; on close it calls display(msg="") and writes
        # "\r" only if that returns True ("\n" too with leave)
        kwargs.update(file=kwargs.get("file") or sys.stderr, dynamic_ncols=False,
                      mininterval=min(self._interval, 1.0), leave=False)
        super().__init__(*args, **kwargs)

    def display(self, msg=None, pos=None):
        now = time.monotonic()
        due = now - self._printed_at >= self._interval   # also a heartbeat when nothing advanced
        done = self.total is not None and self.n >= self.total
        if due or (self.n != self._printed_n and (done or self._printed_n < 0)):
            self._printed_at, self._printed_n = now, self.n
            total = "?" if self.total is None else f"{self.total:g}"
            elapsed = self.format_dict.get("elapsed", 0.0) or 0.0
            self.fp.write(f"dtsbench: {self.desc}: {self.n:g}/{total} {self.unit}s ({_clock(elapsed)})\n")
            self.fp.flush()
        return msg != ""

    def clear(self, nolock=False):  # nothing to erase: every line stays
        pass

    def moveto(self, n):  # no cursor movement in a log
        pass


def progress_bar(*args, **kwargs) -> tqdm:
    """A tqdm bar (``tqdm(*args, **kwargs)``) on a terminal; ``PlainLines`` where stderr is not one."""
    if kwargs.get("disable"):
        return tqdm(*args, **kwargs)
    try:
        terminal = (kwargs.get("file") or sys.stderr).isatty()
    except (AttributeError, ValueError):
        terminal = False
    return Bar(*args, **kwargs) if terminal else PlainLines(*args, **kwargs)
