"""dtsbench: a streaming benchmark for temporally consistent LiDAR semantic segmentation."""
from __future__ import annotations

__version__ = "0.1.0"

from dtsbench.datasets.base import open_dataset  # noqa: E402
from dtsbench.labels import IGNORE, OBJECTS  # noqa: E402
from dtsbench.scan import Scan  # noqa: E402

__all__ = ["Scan", "open_dataset", "IGNORE", "OBJECTS", "__version__", "evaluate"]


def evaluate(*args, **kwargs):
    """Run an evaluation and return its records (see ``dtsbench.evaluate.evaluate``)."""
    from dtsbench.evaluate import evaluate as _evaluate

    return _evaluate(*args, **kwargs)
