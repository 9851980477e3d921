"""dtsbench: a streaming benchmark for temporally consistent LiDAR semantic segmentation.

The public API, imported on first use: ``evaluate``, ``open_dataset``, ``Scan``, ``IGNORE``, ``OBJECTS``.
"""
from __future__ import annotations

import importlib

from dtsbench.runtime.threads import passive_wait as _passive_wait

__version__ = "0.1.0"
__all__ = ["Scan", "open_dataset", "IGNORE", "OBJECTS", "__version__", "evaluate"]

_HOMES = {"evaluate": "dtsbench.evaluation.evaluate", "open_dataset": "dtsbench.datasets.base",
          "Scan": "dtsbench.scan", "IGNORE": "dtsbench.labels", "OBJECTS": "dtsbench.labels"}

_passive_wait()  # idle OpenMP threads sleep (effective when dtsbench is imported before torch)


def __getattr__(name: str):
    if name not in _HOMES:
        raise AttributeError(f"module 'dtsbench' has no attribute {name!r}")
    return getattr(importlib.import_module(_HOMES[name]), name)
