"""Scores: the IoU confusion matrix (``confusion``), temporal consistency (``consistency``) and
latency-aware streaming IoU (``streaming``).

The per-fuser scorers that ``dtsbench.evaluate`` calls scan by scan follow the ``Scorer``
protocol in ``dtsbench.evaluate``.
"""
from __future__ import annotations

from importlib.util import find_spec

from dtsbench.metrics.confusion import ConfusionMatrix, scored_classes

__all__ = ["ConfusionMatrix", "scored_classes"]

# The streaming engineer's modules join the namespace once they exist (an import error inside
# one of them is not hidden: only a module that is not there yet is skipped).
for _name in ("consistency", "streaming"):
    if find_spec(f"dtsbench.metrics.{_name}") is not None:
        import importlib as _importlib

        _mod = _importlib.import_module(f"dtsbench.metrics.{_name}")
        for _sym in getattr(_mod, "__all__", ()):
            globals()[_sym] = getattr(_mod, _sym)
            __all__.append(_sym)
