"""A hysteresis fuser: a point keeps the label it had unless another class beats it by a margin.

Each point inherits the label of its match in the previous scan (dtsbench's data association:
ego-motion from the poses, nearest previous point within ``gate`` metres). The inherited label
gets a bonus of ``margin`` on top of the segmenter's probability, so a label changes only when
the segmenter prefers another class by more than ``margin``; a point without a match takes the
segmenter's arg-max. Rows of the result sum to 1.
"""
from __future__ import annotations

import numpy as np

from dtsbench.fusers.association import DEFAULT_GATE, Associator

__all__ = ["HysteresisFuser"]


class HysteresisFuser:
    """Label hysteresis along the data association.

    margin  probability a new class must win by before a point's label changes (default 0.2)
    gate    metres, as for the built-in fusers (default 0.5)
    """

    name = "hysteresis"

    def __init__(self, margin: float = 0.2, gate: float = DEFAULT_GATE):
        self.margin = float(margin)
        if not 0.0 <= self.margin <= 1.0:
            raise ValueError(f"margin must lie in [0, 1], got {margin!r}")
        self.associator = Associator(gate=float(gate))
        self.reset()

    def reset(self) -> None:
        """A new sequence: forget the previous scan and its labels."""
        self.associator.reset()
        self.labels = None

    def update(self, scan, probs: np.ndarray) -> np.ndarray:
        """(N, C) scores for ``scan`` from the segmenter's (N, C) probabilities."""
        probs = np.asarray(probs, dtype=np.float32)
        match = self.associator.step(scan)  # (N,) index into the previous scan, -1 if none
        scores = probs.copy()
        if self.labels is not None:
            matched = np.flatnonzero(match >= 0)
            scores[matched, self.labels[match[matched]]] += self.margin
            scores /= scores.sum(axis=1, keepdims=True)
        self.labels = scores.argmax(axis=1)
        return scores
