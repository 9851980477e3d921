"""Progress on stderr: a tqdm bar on a terminal, plain lines elsewhere (a CI log, a pipe).

``progress_bar(**tqdm_options)`` takes tqdm's options. Where stderr is not a terminal it returns a
``PlainLines`` bar instead: one line ``dtsbench: <desc>: <n>/<total> <unit>s (<elapsed>)`` when it
starts, then one every ``DTSBENCH_PROGRESS_INTERVAL`` seconds (default 9), whether or not it
advanced (a first scan that waits for compiled kernels or for Ray's workers still shows the run is
alive: no silence over 10 s), and one when it completes; no carriage returns, no cursor movement.
On a terminal the tqdm bar is redrawn every second by the same heartbeat, so its clock ticks
while a step takes long.
"""
from __future__ import annotations

import os
import sys
import threading
import time

from tqdm import tqdm


def _interval() -> float:
    try:
        return max(0.0, float(os.environ.get("DTSBENCH_PROGRESS_INTERVAL", "9")))
    except ValueError:
        return 9.0


def _clock(seconds: float) -> str:
    seconds = int(seconds)
    return f"{seconds // 60}:{seconds % 60:02d}" if seconds >= 60 else f"{seconds} s"


class Heartbeat:
    """Calls ``bar.refresh()`` every ``every`` seconds from a daemon thread until ``stop()``."""

    def __init__(self, bar, every: float = 1.0):
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, args=(bar, every), daemon=True,
                                        name="dtsbench-progress")
        self._thread.start()

    def _run(self, bar, every: float) -> None:
        while not self._stop.wait(every):
            try:
                bar.refresh()
            except Exception:  # a bar closed under us: nothing more to draw
                return

    def stop(self) -> None:
        self._stop.set()


class Bar(tqdm):
    """tqdm with a heartbeat: redrawn every second while open (its clock ticks)."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        every = min(1.0, max(getattr(self, "_interval", 1.0), 0.05))
        self._heartbeat = None if self.disable else Heartbeat(self, every)

    def close(self):
        if getattr(self, "_heartbeat", None) is not None:
            self._heartbeat.stop()
        super().close()


class PlainLines(Bar):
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
        due = now - self._printed_at >= self._interval   # also a heartbeat when nothing advanced
        if self.n == self._printed_n and not due:
            return
        if not done and self._printed_n >= 0 and not due:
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
    return Bar(*args, **kwargs) if terminal else PlainLines(*args, **kwargs)
