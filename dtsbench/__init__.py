"""dtsbench: a streaming benchmark for temporally consistent LiDAR semantic segmentation."""
from __future__ import annotations

__version__ = "0.1.0"

# Idle OpenMP threads sleep instead of spinning (effective when dtsbench is imported before torch,
# as the CLI does): see dtsbench.threads.
from dtsbench.threads import passive_wait as _passive_wait  # noqa: E402

_passive_wait()

from dtsbench.datasets.base import open_dataset  # noqa: E402
from dtsbench.labels import IGNORE, OBJECTS  # noqa: E402
from dtsbench.scan import Scan  # noqa: E402

# Imported eagerly (it is light: no torch, open3d or matplotlib at import) so that the package
# attribute ``dtsbench.evaluate`` is the function, not the submodule of the same name.
from dtsbench.evaluate import evaluate  # noqa: E402

__all__ = ["Scan", "open_dataset", "IGNORE", "OBJECTS", "__version__", "evaluate"]
