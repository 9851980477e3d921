"""Streaming IoU (after Li, Wang and Ramanan, ECCV 2020): every scan scored against the output the
agent had ready by its deadline.

The streaming clock (``dtsbench.evaluation.streaming_clock``) decides which output that is; this
module scores it. A point no output covered in time is ``MISSING``: a false negative of its true
class, in the extra last column of the (C, C+1) counts (``docs/metrics.md``).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable, Sequence

import numpy as np

from dtsbench.labels import IGNORE
from dtsbench.metrics.confusion import iou_of, mean_present, rounded

MISSING = -2
"""The label of a point that no output covered in time: matches no class (never IGNORE)."""


def carry_labels(labels_prev: np.ndarray, match: np.ndarray) -> np.ndarray:
    """Labels of a previous scan carried onto the current one: ``MISSING`` where unmatched."""
    labels_prev = np.asarray(labels_prev, dtype=np.int64)
    match = np.asarray(match, dtype=np.int64)
    if labels_prev.size == 0:
        return np.full(match.shape, MISSING, dtype=np.int64)
    return np.where(match >= 0, labels_prev[np.maximum(match, 0)], MISSING)


@dataclass(frozen=True)
class StreamingResult:
    """Streaming IoU and how stale the scored outputs were.

    confusion   (C, C+1) counts: ground truth by prediction, last column = missing
    scans       scans scored; processed: scans the agent ran on; points: scored points
    missing     scored points that no output covered in time
    staleness   mean number of scans between a scored scan and its output (None if none)
    latency     what the latency model was (for the record)
    """

    confusion: np.ndarray
    scans: int
    processed: int
    missing: int
    points: int
    staleness_sum: int
    staleness_count: int
    latency: dict = field(default_factory=dict)
    latency_sum: float = 0.0

    COUNTS = ("scans", "processed", "missing", "points", "staleness_sum", "staleness_count",
              "latency_sum")

    @property
    def mean_latency_s(self) -> float | None:
        return self.latency_sum / self.processed if self.processed else None

    def counts(self) -> dict:
        """The raw counts as JSON (what ``from_counts`` and totals read back)."""
        return {**{k: getattr(self, k) for k in self.COUNTS}, "confusion": self.confusion.tolist()}

    @classmethod
    def from_counts(cls, counts: dict, latency: dict | None = None) -> "StreamingResult":
        return cls(confusion=np.asarray(counts["confusion"], dtype=np.int64),
                   latency=dict(latency or {}), **{k: counts[k] for k in cls.COUNTS})

    def __add__(self, other: "StreamingResult") -> "StreamingResult":
        return StreamingResult(confusion=self.confusion + other.confusion, latency=dict(self.latency),
                               **{k: getattr(self, k) + getattr(other, k) for k in self.COUNTS})

    @property
    def num_classes(self) -> int:
        return int(self.confusion.shape[0])

    @property
    def iou(self) -> np.ndarray:
        c = self.num_classes  # a (C+1, C+1) matrix whose "missing" row is empty
        return iou_of(np.vstack([self.confusion, np.zeros((1, c + 1), np.int64)]))[:c]

    def miou(self, classes: Iterable[int] | None = None) -> float:
        return mean_present(self.iou, classes)

    @property
    def staleness(self) -> float | None:
        return self.staleness_sum / self.staleness_count if self.staleness_count else None

    def as_record(self, names: Sequence[str], scored: Iterable[int] | None = None) -> dict:
        return {"stream_iou": {n: rounded(v) for n, v in zip(names, self.iou)},
                "stream_miou": rounded(self.miou(scored)),
                "stream_scans_processed": self.processed, "stream_scans_scored": self.scans,
                "stream_missing_fraction": rounded(self.missing / self.points) if self.points else None,
                "stream_staleness_scans": None if self.staleness is None else round(self.staleness, 6),
                "stream_latency_ms": None if self.mean_latency_s is None else round(self.mean_latency_s * 1000, 4)}


class StreamingCounts:
    """The counts behind a ``StreamingResult``, accumulated scan by scan (by ``StreamingScorer``): ``add_output``
    once per output of the agent, ``add_scan`` once per labelled scan; ``merge`` adds other sequences'."""

    def __init__(self, num_classes: int, *, latency: dict | None = None) -> None:
        self.num_classes = int(num_classes)
        self.latency = dict(latency or {})
        self.reset()

    def reset(self) -> None:
        c = self.num_classes
        self.confusion = np.zeros((c, c + 1), dtype=np.int64)
        self.scans = self.processed = self.missing = self.points = 0
        self.staleness_sum = self.staleness_count = 0
        self.latency_sum = 0.0

    def add_output(self, latency_s: float) -> None:
        """One output of the agent, which took ``latency_s`` seconds."""
        self.processed += 1
        self.latency_sum += latency_s

    def add_scan(self, gt: np.ndarray, labels: np.ndarray, staleness: int | None) -> None:
        """Score one scan: ``gt`` (N,) its ground truth, ``labels`` (N,) what was ready by its deadline,
        ``staleness`` the scans between it and the output those labels came from (None: none was ready)."""
        gt = np.asarray(gt, dtype=np.int64)
        if gt.shape != (len(labels),):
            raise ValueError(f"ground truth must be ({len(labels)},), got {gt.shape}")
        keep = gt != IGNORE
        g, p = gt[keep], labels[keep]
        c = self.num_classes
        col = np.where(p == MISSING, c, p)
        if g.size and (g.min() < 0 or g.max() >= c or col.min() < 0 or col.max() > c):
            raise ValueError(f"class ids must be in 0..{c - 1}")
        self.confusion += np.bincount(g * (c + 1) + col, minlength=c * (c + 1)).reshape(c, c + 1)
        self.scans += 1
        self.points += int(g.size)
        self.missing += int(np.count_nonzero(p == MISSING))
        if staleness is not None:
            self.staleness_sum += staleness
            self.staleness_count += 1

    def merge(self, other: "StreamingCounts") -> "StreamingCounts":
        if other.num_classes != self.num_classes:
            raise ValueError("cannot merge streaming scores of different class sets")
        self.confusion += other.confusion
        for k in StreamingResult.COUNTS:
            setattr(self, k, getattr(self, k) + getattr(other, k))
        return self

    def compute(self) -> StreamingResult:
        return StreamingResult(confusion=self.confusion.copy(), latency=dict(self.latency),
                               **{k: getattr(self, k) for k in StreamingResult.COUNTS})


__all__ = ["MISSING", "StreamingCounts", "StreamingResult", "carry_labels"]
