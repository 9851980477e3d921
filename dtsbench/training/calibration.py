"""Per-class logit offsets for a trained DBLiDARNet, fitted on validation frames (class-prior calibration).

``fit_offsets`` chooses offsets ``b`` (background's 0) maximising the mean IoU of ``argmax(z + b)``
by coordinate ascent; ``with_offsets`` adds them to the bias of the last 1x1 convolution, so a
calibrated checkpoint is an ordinary one (docs/training.md).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dtsbench.errors import DtsbenchError

BIAS_KEY = "conv_2.bias"
"""The state-dict entry of the classifier's bias (DBLiDARNet's last 1x1 convolution)."""
GRID = np.round(np.arange(-30, 31) * 0.1, 6)
"""The offsets ``fit_offsets`` tries for each class (in logits)."""


@dataclass
class Fit:
    """What ``fit_offsets`` found: the offsets, the mean IoU before and after, the per-class IoU."""

    offsets: np.ndarray
    miou_before: float
    miou_after: float
    iou_before: np.ndarray
    iou_after: np.ndarray
    rounds: int


def scored_pixels(model, ex, norm: dict, device) -> tuple[np.ndarray, np.ndarray]:
    """(logits (P, C) float32, labels (P,) int64) of every scored pixel of the examples."""
    from dtsbench.training.data import example_logits
    zs, ys = [], []
    for logits, lab in example_logits(model, ex, norm, device):
        ok = lab >= 0
        zs.append(np.moveaxis(logits, 1, -1)[ok])
        ys.append(lab[ok])
    if not zs or sum(len(y) for y in ys) == 0:
        raise DtsbenchError("no scored pixels in the validation frames")
    return np.concatenate(zs).astype(np.float32), np.concatenate(ys)


def iou_at(logits: np.ndarray, labels: np.ndarray, offsets: np.ndarray,
           weights: np.ndarray | None = None) -> np.ndarray:
    """Per-class IoU (NaN where a class is neither true nor predicted) of argmax(logits + offsets);
    with ``weights``, each pixel counts its weight (``mix_weights``)."""
    return _iou(labels, (logits + np.asarray(offsets, np.float32)).argmax(1), logits.shape[1], weights)


def _iou(labels: np.ndarray, pred: np.ndarray, c: int, weights: np.ndarray | None) -> np.ndarray:
    """Per-class IoU of ``pred``, each pixel counting its ``weights`` if given; ignored pixels (label < 0) nothing."""
    from dtsbench.metrics.confusion import ConfusionMatrix, iou_of
    if weights is None:
        return ConfusionMatrix(c).update(labels, pred).compute()
    if labels.min() < 0:
        ok = labels >= 0
        labels, pred, weights = labels[ok], pred[ok], weights[ok]
    return iou_of(np.bincount(labels * c + pred, weights=weights, minlength=c * c)[: c * c].reshape(c, c))


def mix_weights(labels: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Per-pixel weights that give the scored pixels the class mix ``target`` (shares per class):
    a pixel of class c weighs target[c] / observed[c] (a label-shift correction); ignored pixels
    (label < 0) weigh 0."""
    labels, target = np.asarray(labels, np.int64), np.asarray(target, np.float64)
    ok = labels >= 0
    if not ok.any():
        raise DtsbenchError("no scored pixels to reweight")
    if labels.max() >= len(target):
        raise DtsbenchError(f"a class mix of {len(target)} classes for labels up to {labels.max()}")
    observed = np.bincount(labels[ok], minlength=len(target)).astype(np.float64)
    observed /= observed.sum()
    per_class = np.divide(target / target.sum(), observed, out=np.zeros_like(target), where=observed > 0)
    return np.where(ok, per_class[np.clip(labels, 0, None)], 0.0)


def _rival(logits: np.ndarray, b: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Per pixel, the best class but ``k`` under offsets ``b`` and its score: what ``k`` must beat."""
    z = logits + b.astype(np.float32)
    z[:, k] = -np.inf
    other = z.argmax(1)
    return other, z[np.arange(len(z)), other]


def _iou_trying(logits, labels, k: int, g: float, other: np.ndarray, top: np.ndarray,
                weights: np.ndarray | None = None) -> np.ndarray:
    """``iou_at`` with class ``k``'s offset at ``g`` and the others' as in ``_rival``: the same
    arg-max (ties go to the lower class id, as ``argmax`` does) without recomputing it."""
    zk = logits[:, k] + np.float32(g)
    wins = (zk > top) | ((zk == top) & (k < other))
    return _iou(labels, np.where(wins, k, other), logits.shape[1], weights)


def fit_offsets(logits: np.ndarray, labels: np.ndarray, rounds: int = 4, weights: np.ndarray | None = None, scored: "tuple[int, ...] | None" = None) -> Fit:
    """Offsets b (b[0] = 0) maximising the mean IoU over the ``scored`` classes (default all but 0)
    of argmax(logits + b); the result's mean IoU is never below the start's. Each round tries, for
    every class but 0 in turn, every value of ``GRID`` with the others held (each pixel's best rival
    fixed, ``_rival``), keeping a strictly better one; stops after ``rounds`` rounds or a round
    without a change. ``weights`` (per pixel, e.g. ``mix_weights``) makes every IoU a weighted one.
    """
    from dtsbench.metrics.confusion import mean_present
    logits, labels = np.asarray(logits, np.float32), np.asarray(labels, np.int64)
    if logits.ndim != 2 or labels.shape != (logits.shape[0],):
        raise ValueError(f"logits {logits.shape} and labels {labels.shape} do not match")
    if weights is not None:
        weights = np.asarray(weights, np.float64)
        if weights.shape != labels.shape:
            raise ValueError(f"weights {weights.shape} and labels {labels.shape} do not match")
        ok = labels >= 0
        if not ok.all():   # ignored pixels count nothing; drop them once for every trial
            logits, labels, weights = logits[ok], labels[ok], weights[ok]
    c = logits.shape[1]
    scored = tuple(range(1, c)) if scored is None else tuple(scored)
    b = np.zeros(c)
    iou0 = iou_at(logits, labels, b, weights)
    start = best = mean_present(iou0, scored)
    done = 0
    for done in range(1, rounds + 1):
        changed = False
        for k in range(1, c):
            keep = b[k]
            other, top = _rival(logits, b, k)
            for g in GRID:
                if g == keep:
                    continue
                s = mean_present(_iou_trying(logits, labels, k, g, other, top, weights), scored)
                if s > best + 1e-12:
                    best, b[k], changed = s, g, True
        if not changed:
            break
    return Fit(b, start, best, iou0, iou_at(logits, labels, b, weights), done)


def with_offsets(obj: dict, offsets: np.ndarray, record: dict | None = None) -> dict:
    """A copy of a checkpoint dict whose classifier bias has ``offsets`` added (in its dtype),
    with the calibration recorded in ``meta["calibrations"]`` (earlier ones kept, in order)."""
    import torch
    sd = dict(obj["state_dict"])
    if BIAS_KEY not in sd:
        raise DtsbenchError(f"checkpoint has no {BIAS_KEY}: not a DBLiDARNet classifier")
    bias = sd[BIAS_KEY]
    off = torch.as_tensor(np.asarray(offsets, np.float64))
    if off.shape != bias.shape:
        raise DtsbenchError(f"{len(off)} offsets for a classifier of {bias.shape[0]} classes")
    sd[BIAS_KEY] = (bias.double() + off).to(bias.dtype)
    meta = dict(obj.get("meta", {}))
    meta["calibrations"] = [*meta.get("calibrations", []), {"offsets": [float(x) for x in offsets], **(record or {})}]
    from dtsbench.segmenters.dblidarnet.checkpoint import weights_only
    return {**weights_only(obj), "state_dict": sd, "meta": meta}
