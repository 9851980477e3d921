"""How many threads torch and numba use, as the execution plan (``dtsbench.evaluation.plan``) decides.

A parallel plan's workers run one thread each (``pinned``, ``one_thread_process``); a serial plan
``adapt``s before each scan to the usable cores less the other runnable threads of
``/proc/loadavg`` (threads that wait on each other collapse when someone else takes a core).
"""
from __future__ import annotations

import os
import sys
from contextlib import contextmanager, suppress

ONE_THREAD_ENV = {k: "1" for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS", "NUMBA_NUM_THREADS")}
"""The environment of a single-threaded worker process: OpenMP (torch), MKL / OpenBLAS, numba."""


def passive_wait() -> None:
    """Idle OpenMP threads sleep instead of spinning (only where the environment does not choose)."""
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")


def usable_cores() -> int:
    """Cores this process may run on (its affinity mask), at least 1."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


@contextmanager
def pinned(n: int):
    """Exactly ``n`` threads inside the ``with`` block, the previous count after."""
    torch = sys.modules.get("torch")   # the count now: torch's, else the usable cores
    before = torch.get_num_threads() if torch is not None else usable_cores()
    apply(n)
    try:
        yield
    finally:
        apply(before)


def one_thread_process() -> None:
    """This process (a worker) runs torch, numba and BLAS on one thread from now on."""
    for k, v in ONE_THREAD_ENV.items():
        os.environ.setdefault(k, v)
    with suppress(ImportError):
        import torch  # noqa: F401  (so that apply() reaches it)
    apply(1)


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


def fair_threads(cores: int, others: int) -> int:
    """Threads to run: the cores nobody else is running on, at least 1."""
    return max(1, int(cores) - int(others))


def adapt() -> int:
    """Set torch's and numba's thread counts to the cores free now; returns the count."""
    n = fair_threads(usable_cores(), other_runnable())   # one core: 1 whatever the load
    apply(n)
    return n


def apply(n: int) -> None:
    """torch's and numba's thread counts to ``n`` (numba's at most its pool's size)."""
    n = max(1, int(n))
    torch = sys.modules.get("torch")
    if torch is not None and torch.get_num_threads() != n:
        torch.set_num_threads(n)
    numba = sys.modules.get("numba")
    with suppress(ValueError, RuntimeError, AttributeError):
        if numba is not None and numba.get_num_threads() != min(n, numba.config.NUMBA_NUM_THREADS):
            numba.set_num_threads(min(n, numba.config.NUMBA_NUM_THREADS))
