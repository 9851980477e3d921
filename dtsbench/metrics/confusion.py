"""The IoU scorer: a confusion matrix accumulated over scans, merged over sequences, read as IoU.

Rows are ground truth, columns predictions; ground truth ``IGNORE`` (-1) is not counted. IoU of a class is
TP / (TP + FP + FN) on counts summed over every scan (and sequence) before dividing (``docs/metrics.md``);
a class absent from both ground truth and predictions has no IoU (NaN here, "-" in tables, ``null`` in JSON).
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from dtsbench.labels import IGNORE, ClassSet


def ratio(num: np.ndarray, den: np.ndarray) -> np.ndarray:
    """``num / den`` elementwise as float64, NaN where ``den`` is not positive."""
    return np.divide(num, den, out=np.full(np.shape(num), np.nan), where=np.asarray(den) > 0)


def iou_of(matrix: np.ndarray) -> np.ndarray:
    """(C,) float64 IoU per class of a (C, C) matrix (rows truth, columns prediction) of counts or
    weights; NaN where a class is absent from both."""
    m = np.asarray(matrix, np.float64)
    tp = np.diag(m)
    return ratio(tp, m.sum(axis=0) + m.sum(axis=1) - tp)


def mean_present(iou: np.ndarray, classes: Sequence[int] | None = None) -> float:
    """Mean of ``iou`` over ``classes`` (default all) that are not NaN; NaN if none is."""
    iou = iou if classes is None else iou[list(classes)]
    iou = iou[~np.isnan(iou)]
    return float(iou.mean()) if iou.size else float("nan")


def rounded(x: float) -> float | None:
    """``x`` for a JSON record: rounded to 6 places, None for NaN."""
    return None if np.isnan(x) else round(float(x), 6)


def scored_classes(classes: ClassSet) -> tuple[int, ...]:
    """The class ids that enter the mean IoU: every class except one named ``background``
    (car, pedestrian and cyclist of the paper's OBJECTS; all 19 of ``semantic-kitti-19``)."""
    return tuple(i for i, n in enumerate(classes.names) if n != "background")


class ConfusionMatrix:
    """A (C, C) int64 count matrix with ``update``, ``compute``, ``merge`` and ``reset``."""

    def __init__(self, num_classes: int, matrix: np.ndarray | None = None):
        if int(num_classes) < 1:
            raise ValueError(f"num_classes must be at least 1, got {num_classes}")
        self.num_classes = c = int(num_classes)
        if matrix is None:
            self.matrix = np.zeros((c, c), dtype=np.int64)
        else:
            m = np.asarray(matrix, dtype=np.int64)
            if m.shape != (c, c):
                raise ValueError(f"matrix must be {c}x{c}, got {m.shape}")
            self.matrix = m.copy()

    def update(self, gt: np.ndarray, pred: np.ndarray) -> "ConfusionMatrix":
        """Count one scan: ``gt`` and ``pred`` are (N,) class ids; gt == IGNORE is dropped."""
        self.matrix += self.counts(gt, pred)
        return self

    def counts(self, gt: np.ndarray, pred: np.ndarray) -> np.ndarray:
        """The (C, C) matrix of one scan, without accumulating it."""
        gt = np.asarray(gt, dtype=np.int64).reshape(-1)
        pred = np.asarray(pred, dtype=np.int64).reshape(-1)
        if gt.shape != pred.shape:
            raise ValueError(f"ground truth has {gt.size} points but the prediction {pred.size}")
        c = self.num_classes
        if gt.size == 0:
            return np.zeros((c, c), dtype=np.int64)
        lo, hi = int(gt.min()), int(gt.max())
        if (lo < 0 and lo != IGNORE) or hi >= c:
            raise ValueError(f"ground truth ids must be in 0..{c - 1} or IGNORE ({IGNORE})")
        plo, phi = int(pred.min()), int(pred.max())
        if plo < 0 or phi >= c:
            raise ValueError(f"predicted ids must be in 0..{c - 1}, got {plo}..{phi}")
        # Ignored points go to one extra bin that is cut off (cheaper than masking both arrays).
        cell = gt * c + pred
        if lo == IGNORE:
            cell = np.where(gt == IGNORE, c * c, cell)
        return np.bincount(cell, minlength=c * c + 1)[: c * c].reshape(c, c)

    def merge(self, other: "ConfusionMatrix") -> "ConfusionMatrix":
        """Add another matrix's counts into this one (in place; returns self)."""
        if other.num_classes != self.num_classes:
            raise ValueError(f"cannot merge a {other.num_classes}-class matrix into a {self.num_classes}-class one")
        self.matrix += other.matrix
        return self

    def __add__(self, other: "ConfusionMatrix") -> "ConfusionMatrix":
        return ConfusionMatrix(self.num_classes, self.matrix).merge(other)

    def __eq__(self, other: object) -> bool:
        return isinstance(other, ConfusionMatrix) and np.array_equal(self.matrix, other.matrix)

    def reset(self) -> None:
        self.matrix[:] = 0

    @property
    def total(self) -> int:
        """Number of scored points counted."""
        return int(self.matrix.sum())

    def compute(self) -> np.ndarray:
        """(C,) float64 IoU per class; NaN where a class is absent from gt and predictions."""
        return iou_of(self.matrix)

    def miou(self, classes: Sequence[int] | None = None) -> float:
        """Mean IoU over ``classes`` (default all) that are present; NaN if none is."""
        return mean_present(self.compute(), classes)

    def miou_absent_zero(self, classes: Sequence[int] | None = None) -> float:
        """Mean IoU over ``classes`` (default all), a class absent from ground truth and
        predictions counting 0: the SemanticKITTI API's mean (``evaluate_semantics.py``)."""
        return mean_present(np.nan_to_num(self.compute(), nan=0.0), classes)

    def tolist(self) -> list[list[int]]:
        return self.matrix.tolist()

    @classmethod
    def fromlist(cls, rows: list[list[int]]) -> "ConfusionMatrix":
        m = np.asarray(rows, dtype=np.int64)
        return cls(m.shape[0], m)
