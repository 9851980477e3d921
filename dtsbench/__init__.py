"""dtsbench: a streaming benchmark for temporally consistent LiDAR semantic segmentation.

The public API, imported on first use: ``evaluate`` (``dtsbench.evaluation.evaluate``),
``open_dataset`` (``dtsbench.datasets.base``), ``Scan`` (``dtsbench.scan``), ``IGNORE`` and
``OBJECTS`` (``dtsbench.labels``).
"""
from __future__ import annotations

from dtsbench.runtime.threads import passive_wait as _passive_wait

__version__ = "0.1.0"
__all__ = ["Scan", "open_dataset", "IGNORE", "OBJECTS", "__version__", "evaluate"]

# Idle OpenMP threads sleep instead of spinning (effective when dtsbench is imported before torch,
# as the CLI does): see dtsbench.runtime.threads.
_passive_wait()


def __getattr__(name: str):
    if name == "evaluate":
        from dtsbench.evaluation.evaluate import evaluate

        return evaluate
    if name == "open_dataset":
        from dtsbench.datasets.base import open_dataset

        return open_dataset
    if name == "Scan":
        from dtsbench.scan import Scan

        return Scan
    if name in ("IGNORE", "OBJECTS"):
        from dtsbench import labels

        return getattr(labels, name)
    raise AttributeError(f"module 'dtsbench' has no attribute {name!r}")
