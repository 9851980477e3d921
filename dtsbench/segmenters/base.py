"""The Segmenter protocol: one scan in, (N, C) class probabilities for that scan alone out."""
from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from dtsbench.labels import ClassSet
from dtsbench.scan import Scan


@runtime_checkable
class Segmenter(Protocol):
    """A per-scan segmenter.

    ``classes``  the class set its probabilities are over (column c is ``classes.names[c]``).
    ``predict``  (N, C) float32 probabilities, rows summing to 1, for the N points of ``scan``.
    ``reset``    called at the start of every sequence (most segmenters keep no state).
    A diagnostic segmenter that needs the ground truth (the oracle) sets
    ``needs_ground_truth = True``; the loop then calls ``observe_ground_truth(labels)`` before
    ``predict`` — it is the only component the loop hands ground truth to.
    """

    name: str
    classes: ClassSet

    def reset(self) -> None: ...

    def predict(self, scan: Scan) -> np.ndarray: ...
