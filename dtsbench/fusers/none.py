"""The ``none`` fuser: no temporal fusion, each scan keeps the segmenter's own probabilities."""
from __future__ import annotations

import numpy as np

from dtsbench.scan import Scan


class NoFuser:
    """Identity fuser, the per-scan baseline every temporal fuser is compared against."""

    name = "none"

    def reset(self) -> None:
        pass

    def update(self, scan: Scan, probs: np.ndarray) -> np.ndarray:
        return probs
