"""The paper's fuser: per point and class a binary Bayes filter with a static state, in log odds
(``dtsbench.fusers.logodds``, docs/fusers.md): l_t = logit(xi_t) + l_{t-1}[match] - l_0, ``match``
the point's nearest previous point within ``gate`` metres after motion compensation
(``Associator.like_bayes``), l_{t-1} = l_0 (the prior) for a point without one. ``update`` returns
softmax(l_t) (default; exact ties at the clamp bound go to the current measurement), sigmoid(l_t)
(``output="belief"``) or l_t (``"logodds"``); ``fuser.logodds`` holds l_t. With a clamp (the
default) the update runs in odds, o = exp(l), as one compiled pass: o_t = xi / (1 - xi) *
o_{t-1}[match] / o_0 clipped to [exp(-clamp), exp(clamp)]; unbounded (``clamp="none"``, the
paper's filter) in log odds with numpy, where odds could overflow.
"""
from __future__ import annotations

import math
from typing import Any

import numba as nb
import numpy as np
from numba import prange

from dtsbench.fusers import logodds as lo
from dtsbench.fusers.association import DEFAULT_GATE, Associator
from dtsbench.fusers.nn_search import kernel_input
from dtsbench.fusers.options import as_float, as_optional_bound, as_prior, check_probs, row_sum, take_rows
from dtsbench.scan import Scan

OUTPUTS = ("softmax", "belief", "logodds")
_TIE_BREAK = 1e-3  # log-odds weight of the current measurement in the returned scores only
_ODDS_MAX_CLAMP = 30.0  # largest clamp run in odds (float32 odds stay far from overflow)


@nb.njit(cache=True, nogil=True, parallel=True)
def _odds_step(prev, match, xi, inv_o0, o_lo, o_hi, eps, tie, out, scores):
    """One filter step of every point in odds. ``prev`` and ``out`` are (N+1, C): row 0 holds the
    prior's odds (where a point without a match starts), row 1 + i point i's odds. ``scores``
    gets softmax(l_t) = o_t * (1 + tie * xi) / row sum (the tie factor only breaks exact ties).
    NaN probabilities count as 0.5, as ``logodds.logit`` does."""
    n, c = xi.shape
    e0, e1 = eps, 1.0 - eps
    for k in range(c):
        out[0, k] = prev[0, k]
    for i in prange(n):
        m = match[i] + 1
        total = 0.0
        for k in range(c):
            p = np.float64(xi[i, k])  # float64: 1 - p keeps its digits for p near 1
            p = 0.5 if p != p else min(max(p, e0), e1)
            o = p / (1.0 - p) * np.float64(prev[m, k]) * inv_o0[k]
            o = min(max(o, o_lo), o_hi)
            out[i + 1, k] = o
            v = o + o * tie * p
            scores[i, k] = v
            total += v
        inv = 1.0 / total
        for k in range(c):
            scores[i, k] *= inv


class BayesFuser:
    """Binary Bayes filters (one per point and class) carried through data association.

    prior   "uniform" (default: 1/C per class), one probability for every class, or one per class
    gate    metres; matches farther than this are dropped (default 0.5)
    clamp   |log odds| bound, or "none" for unbounded as in the paper (default 3)
    eps     probabilities are clipped to [eps, 1 - eps] before the logit (default 0.05)
    motion  "object" (default: ego-motion plus each moving object's own rigid motion) or "ego"
    pose    "auto" (data poses; ICP where every pose is the identity), "data" or "icp"
    method  association search: "projection" (default, exact), "fast" or "kdtree"
    output  "softmax" (default), "belief" or "logodds": what ``update`` returns
    docs/fusers.md ("Defaults") says why each default.
    """

    name = "bayes"

    def __init__(self, prior: Any = "uniform", gate: Any = DEFAULT_GATE, clamp: Any = lo.DEFAULT_CLAMP,
                 eps: Any = lo.DEFAULT_EPS, motion: str = "object", pose: str = "auto",
                 method: str = "projection", output: str = "softmax"):
        self.prior = as_prior(prior)
        self.clamp = as_optional_bound(clamp, "clamp")
        self.eps = as_float(eps, "eps", positive=True)
        if not self.eps < 0.5:
            raise ValueError(f"eps must be below 0.5, got {eps!r}")
        if output not in OUTPUTS:
            raise ValueError(f"output must be one of {', '.join(OUTPUTS)}, got {output!r}")
        self.output = output
        self.associator = Associator.like_bayes(gate=as_float(gate, "gate", positive=True),
                                                motion=motion, pose=pose, method=method)
        if not isinstance(self.prior, str):  # a bad probability fails now, not at the first scan
            lo.prior_logodds(self.prior, np.size(self.prior))
        self.reset()

    def reset(self) -> None:
        self.associator.reset()
        self._logodds: np.ndarray | None = None
        self._odds: np.ndarray | None = None  # (N+1, C): prior odds, then each point's
        self._l0: np.ndarray | None = None

    @property
    def logodds(self) -> np.ndarray | None:
        """(N, C) log odds l_t of the last scan's points (None before the first update)."""
        if self._logodds is None and self._odds is not None:
            self._logodds = np.log(self._odds[1:])
        return self._logodds

    def update(self, scan: Scan, probs: np.ndarray) -> np.ndarray:
        xi = check_probs(scan, probs)
        n, c = xi.shape
        if self._l0 is None or self._l0.shape[0] != c:
            if (self._logodds is not None or self._odds is not None) and self._l0 is not None:
                raise ValueError(f"the number of classes changed from {self._l0.shape[0]} to {c} within a sequence")
            self._l0 = lo.prior_logodds(self.prior, c).astype(np.float32)
        l0 = self._l0
        match = self.associator.step(scan)
        if self.clamp is not None and self.clamp <= _ODDS_MAX_CLAMP:
            return self._update_odds(match, xi)
        if self._logodds is None:
            l_prev = np.broadcast_to(l0, (n, c))
        else:
            l_prev = take_rows(self._logodds, np.maximum(match, 0))
            l_prev[match < 0] = l0  # no correspondence: start from the prior
        l_t = lo.update(l_prev, xi, l0, eps=self.eps, clamp=self.clamp).astype(np.float32, copy=False)
        self._logodds = l_t
        return self._scores(l_t, xi)

    def _update_odds(self, match: np.ndarray, xi: np.ndarray) -> np.ndarray:
        n, c = xi.shape
        prev = self._odds
        if prev is None:  # first scan: every point starts from the prior (match is all -1)
            prev = np.exp(self._l0.astype(np.float64)).astype(np.float32)[None, :]
            match = np.full(n, -1, np.int64)
        out, scores = np.empty((n + 1, c), np.float32), np.empty((n, c), np.float32)
        _odds_step(prev, np.ascontiguousarray(match, dtype=np.int64), kernel_input(xi, np.float32),
                   np.exp(-self._l0.astype(np.float64)), math.exp(-self.clamp), math.exp(self.clamp),
                   float(self.eps), _TIE_BREAK, out, scores)
        self._odds, self._logodds = out, None
        if self.output == "logodds":
            return self.logodds.copy()
        if self.output == "belief":
            return out[1:] / (np.float32(1.0) + out[1:])
        return scores

    def _scores(self, l_t: np.ndarray, xi: np.ndarray) -> np.ndarray:
        if self.output == "logodds":
            return l_t.copy()
        if self.output == "belief":
            return lo.sigmoid(l_t).astype(np.float32)
        z = l_t + np.float32(_TIE_BREAK) * xi
        if self.clamp is None or self.clamp > 80:  # exp could overflow: shift by the row maximum
            z -= z.max(axis=1, keepdims=True)
        np.exp(z, out=z)
        z /= row_sum(z)[:, None]
        return z
