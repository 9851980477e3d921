"""dtsbench's compiled (numba) kernels: whether their on-disk cache is built.

The kernels of ``KERNEL_MODULES`` are ``numba.njit(cache=True)``: the first use in a fresh
environment compiles them (about a minute). ``dtsbench kernels`` builds the cache ahead;
``announce`` says before a run that they will compile, ``watch`` prints a line per kernel compiled.
"""
from __future__ import annotations

import importlib
import sys
import threading
import time
from contextlib import contextmanager
from typing import Callable, Iterator

KERNEL_MODULES = ("dtsbench.fusers.bayes", "dtsbench.fusers.nn_search", "dtsbench.fusers.objects",
                  "dtsbench.segmenters.dblidarnet.kernels")


def dispatchers() -> Iterator[tuple[str, object]]:
    """(module.name, dispatcher) of every cached numba kernel of ``KERNEL_MODULES``."""
    try:
        from numba.core.registry import CPUDispatcher
    except ImportError:
        return
    for modname in KERNEL_MODULES:
        try:
            mod = importlib.import_module(modname)
        except ImportError:
            continue
        seen = set()
        for name, obj in vars(mod).items():
            if not isinstance(obj, CPUDispatcher) or id(obj) in seen or getattr(obj, "_cache", None) is None:
                continue
            if getattr(obj, "targetoptions", {}).get("inline") == "always":
                continue  # compiled into its callers, never on its own
            seen.add(id(obj))
            yield f"{modname}.{name}", obj


def _cached(disp) -> bool:
    """Whether numba has a usable on-disk entry for this kernel (any signature, current source)."""
    try:
        return bool(disp._cache._cache_file._load_index())
    except Exception:  # numba's internals moved: say nothing rather than something wrong
        return True


def cache_dir(disp) -> str | None:
    """The folder numba's own locator chose for this kernel's cache; None where numba's internals moved."""
    try:
        return str(disp._cache._cache_path)
    except Exception:
        return None


def uncached() -> list[str]:
    """Kernels with no usable cache entry: they compile on first use."""
    return [name for name, d in dispatchers() if not _cached(d)]


def announce(log: Callable[[str], None] | None = None) -> list[str]:
    """One line before a run when kernels will compile (``dtsbench kernels`` builds the cache
    beforehand); returns the kernels it counted (empty: it said nothing)."""
    missing = uncached()
    if not missing:
        return missing
    where = sorted({d for name, disp in dispatchers() if name in missing and (d := cache_dir(disp))})
    msg = (f"dtsbench: {len(missing)} numba kernels are not cached yet (in {', '.join(where) or 'numba cache'}): "
           "those this run uses compile on first use (about a minute in all, longer on a busy machine); "
           "`dtsbench kernels` compiles them all once, and this line goes")
    (log or (lambda m: print(m, file=sys.stderr, flush=True)))(msg)
    return missing


@contextmanager
def watch(log: Callable[[str], None], names: list[str], every: float = 2.0, quiet: float | None = 8.0):
    """While the block runs: one line per kernel of ``names`` once its cache entry is on disk, and
    one after ``quiet`` seconds without any (None: never), so that compiling is never silent for 10 s."""
    stop, t0 = threading.Event(), time.perf_counter()

    def poll() -> None:
        left, last = set(names), t0
        while left:
            stopped, now = stop.wait(every), time.perf_counter()   # a last look once the block is done
            for name in sorted(left - set(uncached())):
                left.discard(name)
                last = now
                log(f"dtsbench: kernel {name} compiled ({len(names) - len(left)}/{len(names)}, {now - t0:.0f} s)")
            if left and quiet is not None and now - last >= quiet:
                last = now
                log(f"dtsbench: compiling numba kernels, {len(left)} to go ({now - t0:.0f} s)")
            if stopped:
                return

    thread = threading.Thread(target=poll, daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()
