"""Test-time adaptation of a network's BatchNorm statistics over a stream (``adapt=bn``).

Before a scan is predicted, its input updates the running mean and variance of every BatchNorm
layer (the weights never change): ``stat <- (1 - m) stat + m batch_stat`` with
``m = max(1 / (t + 1 + prior), momentum)``, where ``t`` counts the scans adapted to since the last
``reset()``. ``prior`` is the weight of the checkpoint's (source) statistics, in scans: with
``prior=0`` the first scan's statistics replace them, with ``prior=4`` the first scan counts for
a fifth; after that the statistics are a running mean over the stream, then an exponential one
with ``momentum`` (its memory is about ``1 / momentum`` scans). This is online and causal: scan
``t`` is predicted with statistics of scans ``0..t`` only, as a streaming benchmark allows.

``reset()`` restores the checkpoint's statistics, so every sequence adapts afresh and a result
does not depend on which sequences ran before it or on which worker ran it.

Cost: one extra forward pass of the plain module per scan (the statistics pass) and a refold of
the fast runners' weights. The statistics are those of the whole range image, empty pixels
included, as in training (``dtsbench.training.data`` normalises every pixel the same way).
"""
from __future__ import annotations

import torch
from torch import nn


class BNAdapter:
    """Online BatchNorm statistics of ``model`` over a stream of inputs (see the module doc)."""

    def __init__(self, model: nn.Module, prior: float = 0.0, momentum: float = 0.1):
        if not prior >= 0:
            raise ValueError(f"adapt_prior must be >= 0, got {prior!r}")
        if not 0 < momentum <= 1:
            raise ValueError(f"adapt_momentum must be in (0, 1], got {momentum!r}")
        self.model = model
        self.prior = float(prior)
        self.momentum = float(momentum)
        self.layers = [m for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
        if not self.layers:
            raise ValueError("adapt=bn: the network has no BatchNorm layers")
        self._source = [(bn.running_mean.detach().clone(), bn.running_var.detach().clone())
                        for bn in self.layers]
        self.steps = 0

    def reset(self) -> None:
        """Back to the checkpoint's statistics."""
        with torch.no_grad():
            for bn, (mean, var) in zip(self.layers, self._source):
                bn.running_mean.copy_(mean)
                bn.running_var.copy_(var)
        self.steps = 0

    def rate(self) -> float:
        """The weight the next input's statistics get."""
        return max(1.0 / (self.steps + 1.0 + self.prior), self.momentum)

    def update(self, x: torch.Tensor) -> None:
        """Fold the statistics of input ``x`` (a normalised (1, C, H, W) image) into every layer;
        the module stays in eval mode (dropout off) apart from this pass's BatchNorm layers."""
        m = self.rate()
        was_training = self.model.training
        self.model.eval()
        saved = [bn.momentum for bn in self.layers]
        try:
            for bn in self.layers:
                bn.train()
                bn.momentum = m
            with torch.no_grad():
                self.model(x)
        finally:
            for bn, mom in zip(self.layers, saved):
                bn.momentum = mom
                bn.eval()
            self.model.train(was_training)
        self.steps += 1
