"""Majority vote over the last k associated labels (a simple fuser to compare against): each point
carries its newest-first (k,) arg-max history (-1 past the chain of matches); ``update`` returns
each class's share of the votes, the current measurement at half a vote so that ties go to it.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from dtsbench.fusers.association import DEFAULT_GATE, Associator
from dtsbench.fusers.options import as_float, as_int, check_probs, row_sum, take_rows
from dtsbench.scan import Scan


class MajorityVoteFuser:
    """Majority of the last ``k`` labels along each point's chain of matches.

    k       votes kept per point, the current scan's included (default 5).
    gate, motion, pose, method: the Bayes fuser's association (``Associator.like_bayes``).
    """

    name = "vote"

    def __init__(self, k: Any = 5, gate: Any = DEFAULT_GATE, motion: str = "object",
                 pose: str = "auto", method: str = "projection"):
        self.k = as_int(k, "k")
        self.associator = Associator.like_bayes(gate=as_float(gate, "gate", positive=True),
                                                motion=motion, pose=pose, method=method)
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
            carried = take_rows(self.history, np.maximum(match, 0))[:, : self.k - 1]
            hist[ok, 1:] = carried[ok]
        self.history = hist
        flat = (hist.astype(np.int64) + (np.arange(n, dtype=np.int64) * c)[:, None])[hist >= 0]
        votes = np.bincount(flat, minlength=n * c).reshape(n, c).astype(np.float32)
        votes += 0.5 * p
        votes /= row_sum(votes)[:, None]
        return votes
