"""Majority vote over the last k associated labels: a simple temporal fuser to compare against.

Each point carries a (k,) history of arg-max labels through the data association (the newest
first; -1 where the chain of matches is shorter than k). ``update`` returns, per class, its share
of the votes, with the current measurement added at half a vote's weight so that ties go to the
class the segmenter prefers now; rows sum to 1.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from dtsbench.fusers.association import DEFAULT_GATE, Associator
from dtsbench.fusers.options import as_float, as_int, check_probs
from dtsbench.scan import Scan


class MajorityVoteFuser:
    """Majority of the last ``k`` labels along each point's chain of matches.

    k       votes kept per point, the current scan's included (default 5).
    gate, motion, pose, method: as for the Bayes fuser (``dtsbench.fusers.bayes``).
    """

    name = "vote"

    def __init__(self, k: Any = 5, gate: Any = DEFAULT_GATE, motion: str = "ego",
                 pose: str = "auto", method: str = "projection"):
        self.k = as_int(k, "k")
        self.associator = Associator(gate=as_float(gate, "gate", positive=True), motion=motion,
                                     pose=pose, method=method)
        self.reset()

    def reset(self) -> None:
        self.associator.reset()
        self.history: np.ndarray | None = None  # (N_prev, k) int16 labels, -1 = no vote

    def update(self, scan: Scan, probs: np.ndarray) -> np.ndarray:
        p = check_probs(scan, probs)
        n, c = p.shape
        match = self.associator.step(scan)
        hist = np.full((n, self.k), -1, np.int16)
        hist[:, 0] = p.argmax(axis=1) if n else 0
        if self.history is not None and self.k > 1:
            ok = match >= 0
            hist[ok, 1:] = self.history[match[ok], : self.k - 1]
        self.history = hist
        votes = np.zeros((n, c), np.float32)
        rows = np.repeat(np.arange(n), self.k)
        cols = hist.reshape(-1).astype(np.int64)
        valid = cols >= 0
        np.add.at(votes, (rows[valid], cols[valid]), 1.0)
        votes += 0.5 * p
        votes /= votes.sum(axis=1, keepdims=True)
        return votes
