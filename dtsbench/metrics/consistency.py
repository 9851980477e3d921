"""Temporal consistency: how often a point's predicted label flips between scans while its ground truth does not.

Consecutive scans are linked point to point by the fusers' association; a linked pair counts when
the ground truth calls it the same surface (same class, not IGNORE, same instance where the data
has instance ids). Over those pairs the flip rate and VC_n are defined in ``docs/metrics.md``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Iterable, Sequence

import numpy as np

from dtsbench.labels import IGNORE
from dtsbench.metrics.confusion import ratio, rounded, scored_classes
from dtsbench.scan import Scan

Associate = Callable[[Scan, Scan], np.ndarray]
"""``associate(prev, cur) -> (N_cur,) int64`` indices into prev's points, -1 where unmatched."""


def default_associate(gate: float | None = None) -> Associate:
    """The fusers' association (``dtsbench.fusers.association.associate``) with a fixed gate."""
    from dtsbench.fusers import association
    g = association.DEFAULT_GATE if gate is None else float(gate)
    return lambda prev, cur: association.associate(prev, cur, gate=g)


def same_surface(match: np.ndarray, gt_prev: np.ndarray, gt_cur: np.ndarray,
                 inst_prev: np.ndarray | None = None, inst_cur: np.ndarray | None = None) -> np.ndarray:
    """(N_cur,) bool: linked (``match >= 0``) to a previous point of the same ground-truth class
    (not IGNORE) and, when both scans carry instance ids, the same instance."""
    if len(gt_prev) == 0:
        return np.zeros(len(gt_cur), dtype=bool)
    src = np.maximum(match, 0)
    ok = (match >= 0) & (gt_cur != IGNORE) & (gt_prev[src] == gt_cur)
    if inst_prev is not None and inst_cur is not None:
        ok &= inst_prev[src] == inst_cur
    return ok


def _pooled(num: np.ndarray, den: np.ndarray, classes: Iterable[int] | None) -> float:
    idx = slice(None) if classes is None else np.asarray(list(classes), dtype=np.int64)
    d = int(np.sum(den[idx]))
    return float(np.sum(num[idx]) / d) if d else float("nan")


@dataclass(frozen=True)
class ConsistencyResult:
    """Counts and rates; NaN where a class had no pairs (absent, not perfect).

    ns             the window lengths n of VC_n (2 among them)
    windows        (len(ns), C) n-scan windows with a constant ground truth, by class
    steady         (len(ns), C) of those, windows whose prediction stayed constant too
    pairs, flips   (C,) the 2-scan windows (linked same-surface pairs) and how many flipped
    """

    ns: tuple[int, ...]
    windows: np.ndarray
    steady: np.ndarray

    @property
    def pairs(self) -> np.ndarray:
        return self.windows[self.ns.index(2)].copy()

    @property
    def flips(self) -> np.ndarray:
        k2 = self.ns.index(2)
        return self.windows[k2] - self.steady[k2]

    @property
    def num_classes(self) -> int:
        return int(self.windows.shape[1])

    def __add__(self, other: "ConsistencyResult") -> "ConsistencyResult":
        """The counts of both (e.g. two sequences) as one result."""
        if other.ns != self.ns or other.num_classes != self.num_classes:
            raise ValueError("cannot add consistency counts of different classes or windows")
        return ConsistencyResult(self.ns, self.windows + other.windows, self.steady + other.steady)

    def counts(self) -> dict:
        """The raw counts as JSON (what ``from_counts`` reads back)."""
        return {"ns": list(self.ns), "windows": self.windows.tolist(), "steady": self.steady.tolist()}

    @classmethod
    def from_counts(cls, counts: dict) -> "ConsistencyResult":
        return cls(tuple(int(v) for v in counts["ns"]), np.asarray(counts["windows"], dtype=np.int64),
                   np.asarray(counts["steady"], dtype=np.int64))

    @property
    def flip_rate_per_class(self) -> np.ndarray:
        return ratio(self.flips, self.pairs)

    def flip_rate(self, classes: Iterable[int] | None = None) -> float:
        """Flips / pairs pooled over ``classes`` (default all); NaN when there were no pairs."""
        return _pooled(self.flips, self.pairs, classes)

    def vc(self, n: int, classes: Iterable[int] | None = None) -> float:
        """VC_n pooled over ``classes`` (default all); NaN when no window qualified."""
        k = self.ns.index(int(n))
        return _pooled(self.steady[k], self.windows[k], classes)

    def as_record(self, names: Sequence[str], scored: Iterable[int] | None = None) -> dict:
        """JSON-ready numbers: pooled over the scored classes, over all classes, and per class."""
        scored = None if scored is None else list(scored)
        rec: dict = {"flip_rate": rounded(self.flip_rate(scored)), "flip_rate_all": rounded(self.flip_rate()),
                     "flip_rate_per_class": {n: rounded(v) for n, v in zip(names, self.flip_rate_per_class)}}
        for k, n in enumerate(self.ns):
            if n != 2:
                rec[f"vc{n}"] = rounded(self.vc(n, scored))
                rec[f"vc{n}_per_class"] = {
                    name: rounded(v) for name, v in zip(names, ratio(self.steady[k], self.windows[k]))}
        return rec


class TemporalConsistency:
    """Flip rate and VC_n accumulated over the scans of a sequence, mergeable across sequences.

    ``update(frame, pred)`` in scan order; a new sequence id starts a new chain, a frame without ground
    truth counts nothing and breaks the chain. ``n``: the window length(s) of VC_n (each >= 2; 2 is
    always kept); ``associate``: default the fusers' with ``gate``; ``use_instances``: same instance too.
    """

    def __init__(self, num_classes: int, n: int | Sequence[int] = 5, *, associate: Associate | None = None,
                 gate: float | None = None, use_instances: bool = True) -> None:
        ns = {int(n)} if np.isscalar(n) else {int(v) for v in n}
        if any(v < 2 for v in ns):
            raise ValueError(f"VC_n needs windows of n >= 2 scans, got {sorted(ns)}")
        self.num_classes = int(num_classes)
        self.ns = tuple(sorted(ns | {2}))
        self._associate, self._gate, self.use_instances = associate, gate, use_instances
        self.reset()

    def reset(self) -> None:
        """Forget all counts and the chain."""
        self.windows = np.zeros((len(self.ns), self.num_classes), dtype=np.int64)
        self.steady = np.zeros_like(self.windows)
        self._prev: tuple | None = None

    def merge(self, other: "TemporalConsistency") -> "TemporalConsistency":
        """Add another accumulator's counts into this one (same classes and windows)."""
        if other.num_classes != self.num_classes or other.ns != self.ns:
            raise ValueError("cannot merge consistency counts of different classes or windows")
        self.windows += other.windows
        self.steady += other.steady
        return self

    def update(self, frame, pred: np.ndarray, match: np.ndarray | None = None) -> None:
        """Count one scan; ``match`` = a precomputed association with the previous scan."""
        scan: Scan = frame.scan
        n_pts = len(scan)
        pred = np.asarray(pred)
        if pred.shape != (n_pts,):
            raise ValueError(f"predicted labels must be ({n_pts},), got {pred.shape}")
        gt = np.full(n_pts, IGNORE, dtype=np.int64) if frame.labels is None else np.asarray(frame.labels, np.int64)
        if gt.shape != (n_pts,):
            raise ValueError(f"ground-truth labels must be ({n_pts},), got {gt.shape}")
        inst = getattr(frame, "instances", None) if self.use_instances else None
        inst = None if inst is None else np.asarray(inst, dtype=np.int64)
        valid = (gt != IGNORE) & (gt >= 0) & (gt < self.num_classes)
        gt_run = valid.astype(np.int64)
        pred_run = np.ones(n_pts, dtype=np.int64)
        prev = self._prev
        if prev is not None and prev[0].sequence == scan.sequence and n_pts:
            p_scan, p_gt, p_inst, p_pred, p_gt_run, p_pred_run = prev
            if match is None:
                if self._associate is None:
                    self._associate = default_associate(self._gate)
                match = self._associate(p_scan, scan)
            match = np.asarray(match, dtype=np.int64)
            if match.shape != (n_pts,):
                raise ValueError(f"associate returned {match.shape}, expected ({n_pts},)")
            if len(p_scan):
                src = np.maximum(match, 0)
                gt_run = np.where(same_surface(match, p_gt, gt, p_inst, inst) & valid, p_gt_run[src] + 1, gt_run)
                pred_run = np.where((match >= 0) & (p_pred[src] == pred), p_pred_run[src] + 1, 1)
        if n_pts:
            cls = np.where(valid, gt, 0)
            for k, win in enumerate(self.ns):
                in_window = gt_run >= win
                self.windows[k] += np.bincount(cls[in_window], minlength=self.num_classes)
                self.steady[k] += np.bincount(cls[in_window & (pred_run >= win)], minlength=self.num_classes)
        self._prev = (scan, gt, inst, pred, gt_run, pred_run)

    def compute(self) -> ConsistencyResult:
        return ConsistencyResult(self.ns, self.windows.copy(), self.steady.copy())


class ConsistencyScorer:
    """Flip rate and VC_n of every fuser, a scorer of the evaluation (the association computed once per scan);
    each record gets ``record["consistency"]``: ``as_record``'s numbers and the raw ``counts``."""

    name = "consistency"

    def __init__(self, n: int | Sequence[int] = 5, *, gate: float | None = None,
                 associate: Associate | None = None, use_instances: bool = True) -> None:
        self.n, self.gate, self.use_instances, self._associate = n, gate, use_instances, associate
        self._tc: dict[str, TemporalConsistency] = {}
        self._prev: Scan | None = None

    @property
    def config(self) -> dict:
        ns = TemporalConsistency(1, self.n).ns
        return {"consistency": {"n": list(ns), "gate": self.gate, "use_instances": self.use_instances}}

    def reset(self, sequence, classes, fusers) -> None:
        if self._associate is None:
            self._associate = default_associate(self.gate)
        self._tc = {f: TemporalConsistency(len(classes), self.n, associate=self._associate,
                                           use_instances=self.use_instances) for f in fusers}
        self._prev = None

    def update(self, out) -> None:
        scan = out.scan
        match = None
        if self._prev is not None and len(scan) and self._prev.sequence == scan.sequence:
            match = self._associate(self._prev, scan)
        for f, tc in self._tc.items():
            tc.update(out.frame, out.step.labels[f], match=match)
        self._prev = scan

    def state(self) -> dict[str, ConsistencyResult]:
        return {f: tc.compute() for f, tc in self._tc.items()}

    @staticmethod
    def fields(r: ConsistencyResult, classes) -> dict:
        names, scored = tuple(classes.names), scored_classes(classes)
        rec = r.as_record(names, scored)
        rec["counts"] = {**r.counts(), "classes": list(names), "scored": list(scored)}
        return {"consistency": rec}

    @staticmethod
    def restore(record: dict) -> ConsistencyResult | None:
        counts = (record.get("consistency") or {}).get("counts")
        return None if not counts else ConsistencyResult.from_counts(counts)


__all__ = ["Associate", "ConsistencyResult", "ConsistencyScorer", "TemporalConsistency", "default_associate",
           "same_surface"]
