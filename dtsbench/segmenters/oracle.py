"""The ``oracle`` segmenter: the ground truth as one-hot probabilities (a diagnostic, not a method:
it checks the pipeline with a known answer; reports mark it "(diagnostic)"). IGNORE points, and
every point of a scan without ground truth, get the uniform distribution.
"""
from __future__ import annotations

import numpy as np

from dtsbench.errors import PluginError
from dtsbench.labels import IGNORE, ClassSet, get_class_set
from dtsbench.scan import Scan


class OracleSegmenter:
    """Ground truth as one-hot probabilities. ``classes``: the class set name; left out (None), the
    class set of the data it is evaluated on (the loop assigns ``.classes``)."""

    name = "oracle"
    diagnostic = True
    needs_ground_truth = True

    def __init__(self, classes: str | None = None):
        self.classes: ClassSet | None = None if classes is None else get_class_set(str(classes))
        self.reset()

    def reset(self) -> None:
        self._labels, self._seen = None, False

    def observe_ground_truth(self, labels: np.ndarray | None) -> None:
        self._labels, self._seen = None if labels is None else np.asarray(labels), True

    def predict(self, scan: Scan) -> np.ndarray:
        if self.classes is None:
            raise PluginError("segmenter 'oracle': no class set; give classes=NAME or run it through dtsbench.evaluate")
        if not self._seen:
            raise PluginError("segmenter 'oracle': predict() without observe_ground_truth(); "
                              "the oracle needs the loop to hand it each scan's ground truth")
        labels, self._labels, self._seen = self._labels, None, False
        n, c = len(scan), self.classes.num_classes
        if labels is None:
            return np.full((n, c), 1.0 / c, dtype=np.float32)
        if labels.shape != (n,):
            raise PluginError(f"segmenter 'oracle': ground truth has {labels.size} points, the scan {n}")
        # One-hot rows gathered from an identity matrix whose extra last row is uniform (IGNORE).
        table = np.vstack([np.eye(c, dtype=np.float32), np.full((1, c), 1.0 / c, dtype=np.float32)])
        index = np.where(labels == IGNORE, c, labels).astype(np.int64, copy=False)
        return np.take(table, index, axis=0)
