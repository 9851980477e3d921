"""The terms of the training loss: weighted cross-entropy, distillation, L2 on the convolutions, class weights.

The paper's recipe: weighted softmax cross-entropy plus ``l2 * sum(w^2) / 2`` over the convolution weights only.
"""
from __future__ import annotations

import numpy as np

from dtsbench.errors import DtsbenchError

SQUEEZESEG_WEIGHTS = (1.0, 4.0, 10.0, 20.0)
"""The authors' class weights on the SqueezeSeg data (background, car, pedestrian, cyclist)."""


def class_weights(spec: str, freq: np.ndarray) -> np.ndarray:
    """Per-class loss weights from a spec and the training pixels' class frequencies.

    inverse-sqrt  sqrt(f_0 / f_c) (background 1; rarer classes heavier)
    median-freq   median(f) / f_c (Eigen & Fergus), normalised so background is 1
    squeezeseg    the authors' [1, 4, 10, 20] (4 classes only)
    none          all 1
    "a,b,c,d"     explicit weights
    A class absent from the training frames gets the largest weight of the others.
    """
    c = len(freq)
    spec = spec.strip().lower()
    if spec == "none":
        return np.ones(c)
    if spec == "squeezeseg":
        if c != 4:
            raise DtsbenchError(f"class weights 'squeezeseg' are for 4 classes, the data has {c}")
        return np.asarray(SQUEEZESEG_WEIGHTS)
    if spec not in ("inverse-sqrt", "median-freq"):
        try:
            w = np.asarray([float(x) for x in spec.split(",")])
        except ValueError:
            raise DtsbenchError(f"unknown class weights {spec!r}; use inverse-sqrt, median-freq, squeezeseg, "
                                "none or a,b,c,d") from None
        if len(w) != c:
            raise DtsbenchError(f"class weights {spec!r} give {len(w)} values, the data has {c} classes")
        return w
    present = freq > 0
    if not present.any():
        return np.ones(c)
    w = np.zeros(c)
    if spec == "inverse-sqrt":
        ref = freq[0] if freq[0] > 0 else freq[present].max()
        w[present] = np.sqrt(ref / freq[present])
    else:
        w[present] = np.median(freq[present]) / freq[present]
        w /= w[0] if w[0] > 0 else 1.0
    w[~present] = w[present].max()
    return w


def conv_weight_l2(model) -> "torch.Tensor":
    """sum(w^2) / 2 over the convolution weights (not biases, not BatchNorm)."""
    import torch
    from torch import nn
    convs = (m for m in model.modules() if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)))
    return sum((m.weight.pow(2).sum() / 2 for m in convs), torch.zeros((), device=next(model.parameters()).device))


def weighted_ce(logits, target, weights):
    """(per-pixel softmax cross-entropy, per-pixel class weight, 0 where unscored)."""
    import torch.nn.functional as F
    t = target.clamp_min(0)
    return F.cross_entropy(logits, t, reduction="none"), weights[t] * (target >= 0)


def weighted_loss(logits, target, weights):
    """Weighted softmax cross-entropy, mean over the weight of the scored pixels (0 if none)."""
    if not bool((target >= 0).any()):
        return logits.sum() * 0.0
    ce, w = weighted_ce(logits, target, weights)
    return (ce * w).sum() / w.sum().clamp_min(1e-12)


def distill_loss(logits, anchor_logits, mask):
    """Mean over the ``mask``ed pixels of KL(softmax(anchor) || softmax(student)) (0 if none)."""
    import torch.nn.functional as F
    if not bool(mask.any()):
        return logits.sum() * 0.0
    kl = F.kl_div(F.log_softmax(logits, 1), F.log_softmax(anchor_logits, 1), reduction="none", log_target=True).sum(1)
    return (kl * mask).sum() / mask.sum()
