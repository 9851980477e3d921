"""The binary Bayes filter with a static state, in log odds, as pure functions.

The paper's update for one point and class c is l_t = logit(xi_t) + l_{t-1} - l_0: xi_t the
segmenter's probability of c, l_{t-1} the belief carried over from the associated point of the
previous scan (l_0 for a point without one) and l_0 = logit(prior).
Probabilities are clipped to [eps, 1 - eps] before the logit so that 0 and 1 stay finite, and
the log odds may be clamped to [-clamp, clamp] so that a long-held belief can be overturned.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

DEFAULT_EPS = 0.05
"""Probability clipping: one measurement moves the log odds by at most 2.94 (docs/fusers.md, "Defaults")."""

DEFAULT_CLAMP = 3.0
"""Log-odds bound (belief in [0.047, 0.953]): one or two confident contrary measurements overturn a
belief at the bound (docs/fusers.md, "Defaults")."""


def logit(p: np.ndarray, eps: float = DEFAULT_EPS) -> np.ndarray:
    """log(p / (1 - p)) of p clipped to [eps, 1 - eps]; NaN probabilities count as 0.5."""
    p = np.asarray(p)
    if p.dtype not in (np.float32, np.float64):
        p = p.astype(np.float64)
    p = np.clip(np.nan_to_num(p, nan=0.5), eps, 1.0 - eps)
    return np.log(p / (1.0 - p))


def sigmoid(l: np.ndarray) -> np.ndarray:
    """The belief 1 / (1 + exp(-l)) of log odds ``l`` (stable for large |l|)."""
    return 0.5 * (1.0 + np.tanh(0.5 * np.asarray(l)))


def prior_logodds(prior: "str | float | Sequence[float]", num_classes: int) -> np.ndarray:
    """(C,) log odds l_0 of a prior: "uniform" (1/C per class), one probability, or one per class."""
    if isinstance(prior, str):
        if prior != "uniform":
            raise ValueError(f"prior must be 'uniform', a probability or one per class, got {prior!r}")
        p = np.full(num_classes, 1.0 / num_classes)
    else:
        p = np.asarray(prior, dtype=np.float64).reshape(-1)
        if p.size == 1:
            p = np.full(num_classes, float(p[0]))
        if p.size != num_classes:
            raise ValueError(f"prior has {p.size} values for {num_classes} classes")
    if not np.all((p > 0) & (p < 1)):
        raise ValueError(f"prior probabilities must lie strictly between 0 and 1, got {p.tolist()}")
    return np.log(p) - np.log1p(-p)


def update(l_prev: np.ndarray, xi: np.ndarray, l0: np.ndarray, *, eps: float = DEFAULT_EPS,
           clamp: float | None = DEFAULT_CLAMP) -> np.ndarray:
    """One filter step: logit(xi) + l_prev - l0, clamped to [-clamp, clamp] (None: unbounded);
    shapes broadcast: (N, C) measurements, (N, C) previous log odds, (C,) prior log odds."""
    l = logit(xi, eps) + l_prev - l0
    if clamp is not None:
        np.clip(l, -clamp, clamp, out=l)
    return l


def fuse(xis: Sequence[np.ndarray], l0: np.ndarray, *, eps: float = DEFAULT_EPS,
         clamp: float | None = DEFAULT_CLAMP, l_start: np.ndarray | None = None) -> np.ndarray:
    """Log odds after the measurements ``xis`` of one static point, in order, starting from
    ``l_start`` (default the prior l0)."""
    l = np.asarray(l0, dtype=np.float64) if l_start is None else np.asarray(l_start)
    for xi in xis:
        l = update(l, xi, l0, eps=eps, clamp=clamp)
    return l
