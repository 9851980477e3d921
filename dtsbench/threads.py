"""How many threads torch and numba may use now: the free cores, re-read before every scan.

On a shared machine a stage that runs two threads on two cores, each waiting on the other at every
operation, collapses when a core is taken by someone else (issue 15 measured 4-30x per scan with a
competing two-thread job). Two things keep a run at its share instead:

- **No spinning at barriers.** ``OMP_WAIT_POLICY=PASSIVE`` (set by ``import dtsbench`` unless the
  environment already says otherwise, and before torch is imported where dtsbench is imported
  first, as the CLI does): an idle OpenMP thread sleeps instead of burning the core its partner
  needs.
- **Threads by measurement** (:func:`adapt`, called by the agent before each segmenter call):
  ``threads = usable cores - other runnable tasks``, at least 1 and at most the cap. The other
  runnable tasks come from the kernel's count of runnable threads in ``/proc/loadavg`` (minus
  the reader itself); it is re-read every scan, so a run takes both cores while the machine is
  quiet and drops to one thread while another job computes.

The cap is the thread count a run may use at most: the segmenter's ``threads=`` option, a
worker's single thread (``dtsbench.parallel.single_thread``) or ``set_cap``; by default the
usable cores. ``DTSBENCH_THREADS=fixed`` (or a fixed ``threads=``) turns the adaptation off.
"""
from __future__ import annotations

import os
import sys
from contextlib import contextmanager

_cap: int | None = None
_fixed = os.environ.get("DTSBENCH_THREADS", "").strip().lower() == "fixed"


def passive_wait() -> None:
    """Idle OpenMP threads sleep instead of spinning (only where the environment does not choose)."""
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


def usable_cores() -> int:
    """Cores this process may run on (its affinity mask), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def set_cap(n: int | None, fixed: bool = False) -> None:
    """At most ``n`` threads from now on (None: the usable cores); ``fixed``: exactly ``n``."""
    global _cap, _fixed
    _cap = None if n is None else max(1, int(n))
    _fixed = bool(fixed)
    if n is not None:
        _apply(_cap)


@contextmanager
def pinned(n: int):
    """Exactly ``n`` threads inside the ``with`` block (no adaptation), the previous cap after."""
    before = (_cap, _fixed)
    set_cap(n, fixed=True)
    try:
        yield
    finally:
        set_cap(before[0], fixed=before[1])
        if before[0] is None:
            adapt()


def cap() -> int:
    return _cap if _cap is not None else usable_cores()


def other_runnable(loadavg: str | None = None) -> int:
    """Runnable threads on the machine other than the caller, from ``/proc/loadavg`` (0 where the
    file is missing or unreadable: then nothing is known to compete)."""
    if loadavg is None:
        try:
            with open("/proc/loadavg") as f:
                loadavg = f.read()
        except OSError:
            return 0
    try:
        running = int(loadavg.split()[3].split("/")[0])
    except (IndexError, ValueError):
        return 0
    return max(0, running - 1)


def fair_threads(cores: int, others: int, limit: int) -> int:
    """Threads to run: the cores nobody else is running on, at least 1 and at most ``limit``."""
    return max(1, min(int(limit), int(cores) - int(others)))


def adapt() -> int:
    """Set torch's and numba's thread counts to the free cores now; returns the count."""
    n = cap()
    if not _fixed and n > 1:
        n = fair_threads(usable_cores(), other_runnable(), n)
    _apply(n)
    return n


def _apply(n: int) -> None:
    torch = sys.modules.get("torch")
    if torch is not None and torch.get_num_threads() != n:
        torch.set_num_threads(n)
    numba = sys.modules.get("numba")
    if numba is not None:
        try:
            if numba.get_num_threads() != min(n, numba.config.NUMBA_NUM_THREADS):
                numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))
        except (ValueError, RuntimeError, AttributeError):
            pass
