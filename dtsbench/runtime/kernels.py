"""dtsbench's compiled (numba) kernels: whether their on-disk cache is built.

The Bayes update, the association's grid search, the object fusers' cluster sums and
DBLiDARNet's ``fast-numba`` kernels are ``numba.njit(cache=True)``: the first use in a fresh
environment compiles them (about a minute); ``dtsbench kernels`` builds the cache ahead and
``announce`` says in one line, before a run, that they will compile now.
"""
from __future__ import annotations

import importlib
import sys
from typing import Callable, Iterator

KERNEL_MODULES = (
    "dtsbench.fusers.bayes",
    "dtsbench.fusers.nn_search",
    "dtsbench.fusers.objects",
    "dtsbench.segmenters.dblidarnet.kernels",
)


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
        cache_file = disp._cache._cache_file
        return bool(cache_file._load_index())
    except Exception:  # numba's internals moved: say nothing rather than something wrong
        return True


def uncached() -> list[str]:
    """Kernels with no usable cache entry: they compile on first use."""
    return [name for name, d in dispatchers() if not _cached(d)]


def announce(log: Callable[[str], None] | None = None) -> bool:
    """One line before a run when kernels will compile (``dtsbench kernels`` builds the cache
    beforehand); returns whether it said so."""
    missing = uncached()
    if not missing:
        return False
    msg = (f"dtsbench: {len(missing)} numba kernels are not cached yet: each compiles on its first use in this "
           "run (about a minute in all, longer on a busy machine; cached afterwards; "
           "`dtsbench kernels` builds the cache ahead)")
    (log or (lambda m: print(m, file=sys.stderr, flush=True)))(msg)
    return True
