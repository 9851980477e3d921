"""dtsbench: a streaming benchmark for temporally consistent LiDAR semantic segmentation.

The public API, imported on first use: ``evaluate`` (``dtsbench.evaluation.evaluate``),
``open_dataset`` (``dtsbench.datasets.base``), ``Scan`` (``dtsbench.scan``), ``IGNORE`` and
``OBJECTS`` (``dtsbench.labels``).
"""
from __future__ import annotations

from dtsbench.runtime.threads import passive_wait as _passive_wait

__version__ = "0.1.0"
__all__ = ["Scan", "open_dataset", "IGNORE", "OBJECTS", "__version__", "evaluate"]

_passive_wait()  # idle OpenMP threads sleep (effective when dtsbench is imported before torch)


def __getattr__(name: str):
    if name == "evaluate":
        from dtsbench.evaluation.evaluate import evaluate as value
    elif name == "open_dataset":
        from dtsbench.datasets.base import open_dataset as value
    elif name == "Scan":
        from dtsbench.scan import Scan as value
    elif name in ("IGNORE", "OBJECTS"):
        from dtsbench import labels

        value = getattr(labels, name)
    else:
        raise AttributeError(f"module 'dtsbench' has no attribute {name!r}")
    return value
