"""Exponential moving average of class probabilities through the data association (a baseline against
the Bayes filter): p_t = alpha * probs_t + (1 - alpha) * p_{t-1}[match], probs_t where no match."""
from __future__ import annotations

from typing import Any

import numpy as np

from dtsbench.fusers.association import DEFAULT_GATE, Associator
from dtsbench.fusers.options import as_float, check_probs, take_rows
from dtsbench.scan import Scan


class EMAFuser:
    """Exponential moving average of probabilities along each point's chain of matches.

    alpha   weight of the current scan's probabilities, in (0, 1] (default 0.5; 1 = no fusion).
    gate, motion, pose, method: the Bayes fuser's association (``Associator.like_bayes``).
    """

    name = "ema"

    def __init__(self, alpha: Any = 0.5, gate: Any = DEFAULT_GATE, motion: str = "object",
                 pose: str = "auto", method: str = "projection"):
        self.alpha = as_float(alpha, "alpha", positive=True)
        if self.alpha > 1:
            raise ValueError(f"alpha must lie in (0, 1], got {alpha!r}")
        self.associator = Associator.like_bayes(gate=as_float(gate, "gate", positive=True),
                                                motion=motion, pose=pose, method=method)
        self.reset()

    def reset(self) -> None:
        self.associator.reset()
        self.state: np.ndarray | None = None

    def update(self, scan: Scan, probs: np.ndarray) -> np.ndarray:
        p = check_probs(scan, probs)
        match = self.associator.step(scan)
        out = p.copy()
        if self.state is not None:
            ok = match >= 0
            a = np.float32(self.alpha)
            blend = a * p + (np.float32(1) - a) * take_rows(self.state, np.maximum(match, 0))
            out[ok] = blend[ok]
        self.state = out
        return out.copy()
