"""Training DBLiDARNet on range images of any data set the readers read (the paper's recipe).

The recipe (paper, section "Training", and the authors' release; see FACTS.md):
weighted softmax cross-entropy, L2 regularisation ``5e-4 * sum(w^2) / 2`` over the convolution
weights only (not biases, not BatchNorm), Adam with learning rate 1e-4, batch size 2.

How a frame becomes a training example: the scan is projected to the view
(``dtsbench.projection.project``); a pixel's label is the label of the point that owns it (the
nearest); empty pixels and pixels whose owner is IGNORE get weight 0 in the loss. The input is
normalised per channel with the mean / std of the filled pixels of the training frames, computed
once and stored in the checkpoint with the view (empty pixels are normalised like the rest, so a
raw 0 stays recognisable: e.g. range (0 - mean) / std, far below any real return).

Validation: the last ``val_fraction`` of each sequence's frames (a contiguous tail, so its frames
are not near-copies of training frames) is held out; pixel IoU per class over the held-out frames,
summing intersections and unions over all of them before dividing, after every epoch. Never give
this a test split.

Options for a CPU budget: ``crop_width`` trains on random horizontal crops (the network is fully
convolutional; a crop is centred on a random object pixel with probability ``object_crop_prob``,
so that small classes are seen often), ``max_frames`` subsamples the training frames evenly,
``steps`` / ``max_minutes`` stop early; random left-right mirroring (column flip, y negated) is on
by default. Everything used is recorded in the checkpoint's ``meta``.
"""
from __future__ import annotations

import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Sequence

import numpy as np

from dtsbench.errors import DtsbenchError
from dtsbench.labels import IGNORE, OBJECTS, ClassSet

SQUEEZESEG_WEIGHTS = (1.0, 4.0, 10.0, 20.0)
"""The authors' class weights on the SqueezeSeg data (background, car, pedestrian, cyclist)."""


@dataclass
class TrainConfig:
    """Everything a training run uses; stored in the checkpoint's meta."""

    view: str = "kitti-tracking"
    preset: str = "dblidarnet"
    epochs: int = 10
    steps: int | None = None            # stop after this many optimiser steps in total
    max_minutes: float | None = None    # stop (after a checkpoint) after this much wall time
    batch_size: int = 2
    lr: float = 1e-4
    l2: float = 5e-4
    class_weights: str = "inverse-sqrt"  # inverse-sqrt | median-freq | squeezeseg | none | "1,4,10,20"
    crop_width: int | None = None
    object_crop_prob: float = 0.5
    flip: bool = True
    dropout: float = 0.2
    max_frames: int | None = None
    val_fraction: float = 0.1
    max_val_frames: int | None = 64
    seed: int = 0
    checkpoint_every: int = 200         # steps
    val_every: int | None = None        # steps between extra validations (besides each epoch end)
    lr_drop_at: float | None = None     # fraction of the run (steps, or max_minutes) after which
    lr_drop_factor: float = 0.1         # the learning rate is multiplied by lr_drop_factor
    threads: int | None = None
    device: str | None = None
    augment: bool = False               # sensor augmentation of every training image (``augment``)
    real_share: float = 0.3             # share of batch items drawn from pseudo-labelled scans
    yaw_views: int = 8                  # projections per pseudo-labelled scan, 360/yaw_views apart
    teacher: str | None = None          # pseudo-label teacher "segmenter+fuser" (record only)


@dataclass
class Examples:
    """Projected frames: images (M, H, W, 5) float32, labels (M, H, W) int8 (IGNORE where unscored
    or empty), with where each came from."""

    images: np.ndarray
    labels: np.ndarray
    origin: list[tuple[str, int]] = field(default_factory=list)

    def __len__(self) -> int:
        return int(self.images.shape[0])


def pixel_labels(proj, labels: np.ndarray) -> np.ndarray:
    """(H, W) int8: the label of each pixel's owning point, IGNORE where empty."""
    out = np.full(proj.owner.shape, IGNORE, dtype=np.int8)
    filled = proj.owner >= 0
    out[filled] = np.asarray(labels)[proj.owner[filled]]
    return out


def project_frames(frames: Iterable[tuple[np.ndarray, np.ndarray, tuple[str, int]]], view) -> Examples:
    """(points, labels, origin) triples -> Examples in ``view``."""
    from dtsbench.projection import project

    images, labels, origin = [], [], []
    for points, lab, org in frames:
        proj = project(points, view)
        images.append(proj.image.astype(np.float32))
        labels.append(pixel_labels(proj, lab))
        origin.append(org)
    if not images:
        h, w = view.height, view.width
        return Examples(np.zeros((0, h, w, 5), np.float32), np.zeros((0, h, w), np.int8), [])
    return Examples(np.stack(images), np.stack(labels), origin)


def split_frames(lengths: dict[str, int], val_fraction: float, max_frames: int | None,
                 max_val_frames: int | None) -> tuple[list[tuple[str, int]], list[tuple[str, int]]]:
    """Train / validation frame lists: validation = the tail of each sequence.

    ``max_frames`` keeps that many training frames, evenly spaced over all of them.
    """
    train, val = [], []
    for seq, n in lengths.items():
        n_val = int(round(n * val_fraction)) if val_fraction > 0 else 0
        if val_fraction > 0 and n >= 2:
            n_val = max(1, n_val)
        n_val = min(n_val, n - 1) if n > 1 else 0
        train += [(seq, i) for i in range(n - n_val)]
        val += [(seq, i) for i in range(n - n_val, n)]

    def thin(items, k):
        if k is None or len(items) <= k:
            return items
        idx = np.unique(np.linspace(0, len(items) - 1, k).round().astype(int))
        return [items[i] for i in idx]

    return thin(train, max_frames), thin(val, max_val_frames)


def load_dataset_examples(dataset, view, cfg: TrainConfig, progress: bool = False):
    """Project a Dataset's frames: (train Examples, val Examples, frame-count record)."""
    from tqdm import tqdm

    seqs = {s: dataset.sequence(s) for s in dataset.sequences}
    lengths = {s: len(q) for s, q in seqs.items() if q.has_labels and len(q) > 0}
    if not lengths:
        raise DtsbenchError(f"{dataset.root}: no labelled frames to train on")
    train_ids, val_ids = split_frames(lengths, cfg.val_fraction, cfg.max_frames, cfg.max_val_frames)

    def read(ids, what):
        for seq, i in tqdm(ids, desc=f"projecting {what} frames", disable=not progress,
                           leave=False):
            fr = seqs[seq].frame(i)
            if fr.labels is None:
                continue
            yield fr.scan.points, fr.labels, (seq, i)

    train = project_frames(read(train_ids, "training"), view)
    val = project_frames(read(val_ids, "validation"), view)
    record = {"sequences": sorted(lengths), "frames_available": int(sum(lengths.values())),
              "train_frames": len(train), "val_frames": len(val)}
    return train, val, record


def normalisation(images: np.ndarray) -> dict:
    """Per-channel mean / std over the filled pixels (range > 0) of (M, H, W, 5) images."""
    filled = images[..., 4] > 0
    vals = images[filled].astype(np.float64)
    if vals.shape[0] < 2:
        return {"mean": [0.0] * images.shape[-1], "std": [1.0] * images.shape[-1]}
    mean = vals.mean(axis=0)
    std = vals.std(axis=0)
    std = np.where(std > 1e-6, std, 1.0)
    return {"mean": mean.tolist(), "std": std.tolist()}


def class_frequencies(labels: np.ndarray, num_classes: int) -> np.ndarray:
    lab = labels[labels >= 0].astype(np.int64)
    counts = np.bincount(lab, minlength=num_classes)[:num_classes].astype(np.float64)
    return counts / max(counts.sum(), 1.0)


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
    if "," in spec or spec.replace(".", "", 1).isdigit():
        try:
            w = np.asarray([float(x) for x in spec.split(",")])
        except ValueError:
            raise DtsbenchError(f"bad class weights {spec!r}: give numbers separated by commas") from None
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
    elif spec == "median-freq":
        w[present] = np.median(freq[present]) / freq[present]
        w /= w[0] if w[0] > 0 else 1.0
    else:
        raise DtsbenchError(
            f"unknown class weights {spec!r}; use inverse-sqrt, median-freq, squeezeseg, none or a,b,c,d"
        )
    w[~present] = w[present].max()
    return w


def iou_from_confusion(conf: np.ndarray) -> np.ndarray:
    tp = np.diag(conf).astype(np.float64)
    union = conf.sum(0) + conf.sum(1) - tp
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(union > 0, tp / union, np.nan)


def augment(img: np.ndarray, lab: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Sensor randomisation of one raw (H, W, 5) image and its labels (copies; vectorised).

    What differs between the simulator and a real HDL-64E, drawn afresh for every image:
    - ring drop-out: each row empty with probability 0.04, and a random 0-20 % of the returns
      dropped (the real range image is 72-78 % filled where the simulated one is 85 %+);
    - range noise: each return moved along its ray by N(0, sigma), sigma in [0, 3] cm;
    - intensity: a gain in [0.5, 1.5], a gamma in [0.6, 1.6] and N(0, 0.03) noise, clipped to
      [0, 1] (KITTI's reflectance is calibrated per laser, the simulator's is a shading model);
      with probability 0.2 the intensity is replaced by its mean over the image;
    - height: z shifted by U(-0.1, 0.1) m (sensor mounting).
    Dropped pixels become empty (all channels 0) and unscored (IGNORE).
    """
    img = img.astype(np.float32, copy=True)
    lab = lab.copy()
    h, w = lab.shape
    filled = img[..., 4] > 0
    drop = rng.random(h) < 0.04
    keep = ~drop[:, None] & (rng.random((h, w)) >= rng.uniform(0.0, 0.2))
    gone = filled & ~keep
    img[gone] = 0.0
    lab[gone] = IGNORE
    filled &= keep
    r = img[..., 4]
    sigma = rng.uniform(0.0, 0.03)
    if sigma > 0 and filled.any():
        rn = np.where(filled, r + rng.normal(0.0, sigma, r.shape).astype(np.float32), r)
        rn = np.where(filled, np.maximum(rn, 0.05), 0.0)
        scale = np.divide(rn, r, out=np.ones_like(r), where=filled)
        img[..., :3] *= scale[..., None]
        img[..., 4] = rn
    it = img[..., 3]
    if rng.random() < 0.2 and filled.any():
        it_new = np.where(filled, it[filled].mean(), 0.0)
    else:
        gain, gamma = rng.uniform(0.5, 1.5), rng.uniform(0.6, 1.6)
        it_new = gain * np.power(np.clip(it, 0.0, 1.0), gamma) + rng.normal(0.0, 0.03, it.shape)
        it_new = np.where(filled, np.clip(it_new, 0.0, 1.0), 0.0)
    img[..., 3] = it_new
    img[..., 2] = np.where(filled, img[..., 2] + np.float32(rng.uniform(-0.1, 0.1)), 0.0)
    return img, lab


class Batcher:
    """Random batches of (normalised image, labels), with crops and mirroring, from one seed."""

    def __init__(self, ex: Examples, norm: dict, cfg: TrainConfig, rng: np.random.Generator,
                 pseudo: "Examples | None" = None):
        self.cfg, self.rng = cfg, rng
        self.n_true = len(ex)
        if pseudo is not None and len(pseudo):
            ex = Examples(np.concatenate([ex.images, pseudo.images]),
                          np.concatenate([ex.labels, pseudo.labels]), ex.origin + pseudo.origin)
        self.ex = ex
        self.mean = np.asarray(norm["mean"], np.float32)
        self.std = np.asarray(norm["std"], np.float32)
        self.object_pixels = [np.flatnonzero((lab > 0).any(axis=0)) for lab in ex.labels]

    def epoch_order(self) -> np.ndarray:
        """One epoch's example order: a permutation of the labelled examples, where pseudo-labelled
        ones are present with a share ``real_share`` of the items drawn among them (with repeats)."""
        n_true, n_all = self.n_true, len(self.ex)
        if n_all == n_true:
            return self.rng.permutation(n_true)
        share = float(np.clip(self.cfg.real_share, 0.0, 0.95))
        n_pseudo = int(round(n_true * share / (1.0 - share)))
        extra = self.rng.integers(n_true, n_all, size=n_pseudo)
        return self.rng.permutation(np.concatenate([np.arange(n_true), extra]))

    def item(self, i: int) -> tuple[np.ndarray, np.ndarray]:
        img, lab = self.ex.images[i], self.ex.labels[i]
        w = img.shape[1]
        cw = self.cfg.crop_width
        if cw is not None and cw < w:
            cols = self.object_pixels[i]
            if len(cols) and self.rng.random() < self.cfg.object_crop_prob:
                centre = int(self.rng.choice(cols)) + int(self.rng.integers(-cw // 4, cw // 4 + 1))
                start = int(np.clip(centre - cw // 2, 0, w - cw))
            else:
                start = int(self.rng.integers(0, w - cw + 1))
            img, lab = img[:, start:start + cw], lab[:, start:start + cw]
        if self.cfg.augment:
            img, lab = augment(img, lab, self.rng)
        img = (img - self.mean) / self.std
        if self.cfg.flip and self.rng.random() < 0.5:
            img = img[:, ::-1].copy()
            img[..., 1] = -img[..., 1] - 2 * self.mean[1] / self.std[1]  # y -> -y before normalising
            lab = lab[:, ::-1]
        return np.ascontiguousarray(img), np.ascontiguousarray(lab)

    def batch(self, idx: Sequence[int]):
        items = [self.item(int(i)) for i in idx]
        return np.stack([a for a, _ in items]), np.stack([b for _, b in items])


def conv_weight_l2(model) -> "torch.Tensor":
    """sum(w^2) / 2 over the convolution weights (not biases, not BatchNorm)."""
    import torch
    from torch import nn

    total = torch.zeros((), device=next(model.parameters()).device)
    for mod in model.modules():
        if isinstance(mod, (nn.Conv2d, nn.ConvTranspose2d)):
            total = total + mod.weight.pow(2).sum() / 2
    return total


def weighted_loss(logits, target, weights):
    """Weighted softmax cross-entropy, mean over the weight of the scored pixels (0 if none)."""
    import torch.nn.functional as F

    valid = target >= 0
    if not bool(valid.any()):
        return logits.sum() * 0.0
    t = target.clamp_min(0)
    ce = F.cross_entropy(logits, t, reduction="none")
    w = weights[t] * valid
    return (ce * w).sum() / w.sum().clamp_min(1e-12)


def evaluate_examples(model, ex: Examples, norm: dict, num_classes: int, device, batch: int = 2):
    """Pixel confusion matrix (C, C), rows = truth, over a set of examples at full width."""
    import torch

    conf = np.zeros((num_classes, num_classes), np.int64)
    mean = torch.tensor(norm["mean"], dtype=torch.float32)
    std = torch.tensor(norm["std"], dtype=torch.float32)
    was_training = model.training
    model.eval()
    with torch.inference_mode():
        for s in range(0, len(ex), batch):
            img = (torch.from_numpy(ex.images[s:s + batch]) - mean) / std
            x = img.permute(0, 3, 1, 2).contiguous(memory_format=torch.channels_last).to(device)
            pred = model(x).argmax(1).cpu().numpy()
            lab = ex.labels[s:s + batch].astype(np.int64)
            ok = lab >= 0
            conf += np.bincount(lab[ok] * num_classes + pred[ok],
                                minlength=num_classes ** 2).reshape(num_classes, num_classes)
    model.train(was_training)
    return conf


def _rng_state(rng: np.random.Generator) -> dict:
    st = rng.bit_generator.state
    return {"bit_generator": st["bit_generator"], "state": {k: str(v) for k, v in st["state"].items()},
            "has_uint32": int(st["has_uint32"]), "uinteger": int(st["uinteger"])}


def _set_rng_state(rng: np.random.Generator, d: dict) -> None:
    rng.bit_generator.state = {"bit_generator": d["bit_generator"],
                               "state": {k: int(v) for k, v in d["state"].items()},
                               "has_uint32": d["has_uint32"], "uinteger": d["uinteger"]}


def train(train_ex: Examples, val_ex: Examples, classes: ClassSet, cfg: TrainConfig, out: Path, *,
          best_out: Path | None = None, resume: Path | None = None, data_record: dict | None = None,
          progress: bool = False, log: Callable[[str], None] = print,
          pseudo_ex: Examples | None = None, pseudo_val: Examples | None = None) -> dict:
    """Train a DBLiDARNet; returns the final meta record.

    ``out``       the working checkpoint (float32 + optimiser state), written every
                  ``checkpoint_every`` steps and at every epoch end; ``--resume`` reads it.
    ``best_out``  a half-precision, optimiser-free copy of the best-validating model (by mean
                  IoU over the classes other than 0), rewritten whenever validation improves.
    ``pseudo_ex`` teacher-labelled examples of unlabelled scans (``dtsbench.pseudo_labels``),
                  mixed into every epoch with a share ``cfg.real_share`` of the items;
                  ``pseudo_val`` held-out ones: their agreement with the teacher is validated
                  beside ``val_ex``, and the best model is the best mean of the two mIoUs.
    """
    import torch
    from tqdm import tqdm

    from dtsbench.projection import get_view
    from dtsbench.segmenters import checkpoint as ckpt
    from dtsbench.segmenters.dblidarnet_net import PRESETS, DBLiDARNet
    from dataclasses import replace

    if len(train_ex) == 0:
        raise DtsbenchError("no training frames")
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    # under torchrun: one of WORLD_SIZE processes (dtsbench.distributed); else a plain run
    from dtsbench.distributed import DistContext

    dist_ctx = DistContext.from_env(cfg.device)
    if not dist_ctx.is_main:  # rank 0 logs and writes checkpoints
        log, progress = (lambda _m: None), False
    view = get_view(cfg.view)
    device = dist_ctx.device(torch.device(cfg.device or ("cuda" if torch.cuda.is_available() else "cpu")))
    nc = classes.num_classes
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)

    state = None
    init_from: dict | None = None
    if resume is not None:
        state = ckpt.load(resume)
        ckpt.check_compatible(state, resume, view=view, num_classes=nc)
    if state is not None and "norm" in state:
        norm = state["norm"]
    else:
        norm = normalisation(train_ex.images)
    freq = class_frequencies(train_ex.labels, nc)
    if state is not None and "class_weights" in state.get("meta", {}):
        weights = np.asarray(state["meta"]["class_weights"], np.float64)
    else:
        weights = class_weights(cfg.class_weights, freq)

    if state is not None:
        model = ckpt.build_model(state, resume).train()
    else:
        model = DBLiDARNet(5, nc, replace(PRESETS[cfg.preset], dropout=cfg.dropout))
    model = model.to(device).to(memory_format=torch.channels_last)
    net = dist_ctx.wrap(model)  # model itself, or its DDP wrapper (global BatchNorm)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    step, epoch, best = 0, 0, -1.0
    history: list[dict] = []
    if state is not None:
        if "optimizer" in state:
            opt.load_state_dict(state["optimizer"])
            for g in opt.param_groups:
                g["lr"] = cfg.lr
        prog = state.get("progress", {})
        if "optimizer" in state or cfg.teacher is None:
            step, epoch = int(prog.get("step", 0)), int(prog.get("epoch", 0))
            history = list(state.get("meta", {}).get("history", []))
            best = float(state.get("meta", {}).get("best_val_miou", -1.0))
            if "rng" in prog:
                _set_rng_state(rng, prog["rng"])
            log(f"resumed from {resume} at step {step}, epoch {epoch}"
                + ("" if "optimizer" in state else " (no optimiser state: Adam restarts)"))
        else:
            # fine-tuning finished weights on new data: a new run, scored afresh from step 0
            log(f"fine-tuning {resume} (a new run; the checkpoint is recorded as 'init_from')")
            init_from = {"path": str(resume), "sha256": ckpt.sha256(resume),
                         "best_val_miou": state.get("meta", {}).get("best_val_miou"),
                         "step": state.get("meta", {}).get("step")}
    w_t = torch.tensor(weights, dtype=torch.float32, device=device)
    batcher = Batcher(train_ex, norm, cfg, rng, pseudo=pseudo_ex)
    n_items = len(train_ex)
    if pseudo_ex is not None and len(pseudo_ex):
        share = float(np.clip(cfg.real_share, 0.0, 0.95))
        n_items += int(round(len(train_ex) * share / (1.0 - share)))
    steps_per_epoch = math.ceil(n_items / cfg.batch_size)
    t0 = time.monotonic()
    # every call of train() on this checkpoint (a resumed run may change the budget options)
    runs = list(state.get("meta", {}).get("runs", [])) if state is not None else []
    runs.append({"start_step": step, "train_config": asdict(cfg)})
    meta_base = {
        **({"init_from": init_from} if init_from else {}),
        "runs": runs,
        "train_config": asdict(cfg),
        "data": data_record or {},
        "class_names": list(classes.names),
        "class_frequencies": freq.tolist(),
        "class_weights": [float(x) for x in weights],
        "recipe": "weighted softmax CE; L2 %.1e*sum(w^2)/2 over conv weights; Adam lr %.1e; batch %d"
                  % (cfg.l2, cfg.lr, cfg.batch_size),
        "torch": str(torch.__version__),
    }

    def meta() -> dict:
        return {**meta_base, "history": history, "best_val_miou": best, "step": step, "epoch": epoch,
                "steps_per_epoch": steps_per_epoch}

    def save_working():
        if not dist_ctx.is_main:
            return
        ckpt.save(out, model, classes=classes, view=view, norm=norm, meta=meta(),
                  optimizer=opt.state_dict(),
                  progress={"step": step, "epoch": epoch, "rng": _rng_state(rng)})

    def score(ex: Examples) -> tuple[dict, float]:
        iou = iou_from_confusion(evaluate_examples(model, ex, norm, nc, device))
        per = {classes.names[c]: (None if np.isnan(iou[c]) else round(float(iou[c]), 4)) for c in range(nc)}
        scored = iou[1:] if nc > 1 else iou
        return per, (float(np.nanmean(scored)) if np.isfinite(scored).any() else 0.0)

    def validate() -> dict:
        nonlocal best
        rec: dict = {"epoch": epoch, "step": step, "minutes": round((time.monotonic() - t0) / 60, 2)}
        scores = []
        if len(val_ex):
            rec["val_iou"], miou = score(val_ex)
            rec["val_miou"] = round(miou, 4)
            scores.append(miou)
        if pseudo_val is not None and len(pseudo_val):
            rec["val_pseudo_iou"], pmiou = score(pseudo_val)
            rec["val_pseudo_miou"] = round(pmiou, 4)
            scores.append(pmiou)
        if scores:
            miou = float(np.mean(scores))
            if miou > best:
                best = miou
                rec["best"] = True
        return rec

    limit_steps = cfg.steps if cfg.steps is not None else cfg.epochs * steps_per_epoch
    dropped = [False]
    if state is not None and cfg.lr_drop_at is not None and init_from is None:
        # a resumed run keeps its drop; a fine-tuning run starts at the full learning rate
        dropped[0] = bool(state.get("meta", {}).get("lr_dropped", False))
        if dropped[0]:
            for g in opt.param_groups:
                g["lr"] = cfg.lr * cfg.lr_drop_factor

    def progress_fraction() -> float:
        f = step / max(limit_steps, 1)
        if cfg.max_minutes:
            f = max(f, (time.monotonic() - t0) / 60 / cfg.max_minutes)
        return f

    def checkpoint_and_validate(partial: bool) -> None:
        rec = validate()
        rec["train_loss"] = None if running is None else round(running, 4)
        if partial:
            rec["partial_epoch"] = True
        history.append(rec)
        meta_base["lr_dropped"] = dropped[0]
        log(f"epoch {epoch} step {step}: loss {rec['train_loss']} val IoU {rec.get('val_iou')}"
            + (f" pseudo-label agreement {rec['val_pseudo_iou']}" if "val_pseudo_iou" in rec else ""))
        save_working()
        if rec.get("best") and best_out is not None and dist_ctx.is_main:
            ckpt.save(best_out, model, classes=classes, view=view, norm=norm, meta=meta(), half=True)
    stop_reason = "epochs done"
    bar = tqdm(total=limit_steps, initial=min(step, limit_steps), desc="training", unit="step",
               disable=not progress, dynamic_ncols=True)
    model.train()
    running = None
    try:
        while epoch < cfg.epochs and step < limit_steps:
            order = batcher.epoch_order()
            # on resume mid-epoch, skip the batches this epoch already did
            start = (step - epoch * steps_per_epoch) * cfg.batch_size if step > epoch * steps_per_epoch else 0
            for b in range(start, len(order), cfg.batch_size):
                if step >= limit_steps:
                    break
                img, lab = batcher.batch(order[b:b + cfg.batch_size])
                img, lab = dist_ctx.shard(img), dist_ctx.shard(lab)  # all of it in a plain run
                x = torch.from_numpy(img).permute(0, 3, 1, 2).to(device).contiguous(
                    memory_format=torch.channels_last)
                y = torch.from_numpy(lab.astype(np.int64)).to(device)
                logits = net(x)
                loss, lv = dist_ctx.weighted_loss(logits, y, w_t)  # lv: the global batch's loss
                total = loss + cfg.l2 * conv_weight_l2(model)
                opt.zero_grad(set_to_none=True)
                total.backward()
                opt.step()
                step += 1
                running = lv if running is None else 0.95 * running + 0.05 * lv
                bar.update(1)
                bar.set_postfix(loss=f"{running:.3f}", epoch=epoch)
                if cfg.lr_drop_at is not None and not dropped[0] and progress_fraction() >= cfg.lr_drop_at:
                    for g in opt.param_groups:
                        g["lr"] = cfg.lr * cfg.lr_drop_factor
                    dropped[0] = True
                    log(f"step {step}: learning rate dropped to {cfg.lr * cfg.lr_drop_factor:g}")
                if cfg.val_every and step % cfg.val_every == 0 and step % steps_per_epoch != 0:
                    checkpoint_and_validate(partial=True)
                elif cfg.checkpoint_every and step % cfg.checkpoint_every == 0:
                    save_working()
                if cfg.max_minutes is not None and (time.monotonic() - t0) / 60 >= cfg.max_minutes:
                    stop_reason = "time limit"
                    break
            else:
                epoch += 1
                checkpoint_and_validate(partial=False)
                continue
            if stop_reason == "time limit":
                break
        if step >= limit_steps and stop_reason != "time limit":
            stop_reason = "step limit" if cfg.steps is not None else "epochs done"
    finally:
        bar.close()
    # a final validation when stopping mid-epoch, so the last weights are scored too
    if not history or history[-1]["step"] != step:
        log(f"stopped ({stop_reason}) at step {step}")
        checkpoint_and_validate(partial=True)
    meta_base["stop_reason"] = stop_reason
    meta_base["minutes"] = round((time.monotonic() - t0) / 60, 2)
    save_working()
    if best_out is not None and not Path(best_out).exists() and dist_ctx.is_main:
        ckpt.save(best_out, model, classes=classes, view=view, norm=norm, meta=meta(), half=True)
    dist_ctx.close()
    return meta()


def concat_examples(parts: Sequence[Examples]) -> Examples:
    """Several Examples (same view) as one, in order."""
    parts = [e for e in parts if len(e)]
    if not parts:
        raise DtsbenchError("no frames")
    if len(parts) == 1:
        return parts[0]
    return Examples(np.concatenate([e.images for e in parts]), np.concatenate([e.labels for e in parts]),
                    [o for e in parts for o in e.origin])


def train_on_dataset(data: "str | os.PathLike[str] | Sequence[str | os.PathLike[str]]", cfg: TrainConfig,
                     out: Path, *, format: str | None = None, classes: str | None = None,
                     best_out: Path | None = None, resume: Path | None = None,
                     progress: bool = False, log: Callable[[str], None] = print,
                     record: "dict | Sequence[dict] | None" = None, unlabelled: Sequence = ()) -> dict:
    """Open one or several data sets with ``dtsbench.open_dataset``, project their frames, and train.

    Several data sets (e.g. two simulated benchmarks' train splits) are mixed: their training and
    validation frames are pooled; they must share a class set. ``record`` is one dict per data set.
    """
    from dtsbench import open_dataset
    from dtsbench.projection import get_view

    datas = [data] if isinstance(data, (str, os.PathLike)) else list(data)
    records = ([record or {}] if record is None or isinstance(record, dict) else list(record))
    records += [{}] * (len(datas) - len(records))
    view = get_view(cfg.view)
    trains, vals, recs, class_set = [], [], [], None
    for path, extra in zip(datas, records):
        ds = open_dataset(path, format=format, classes=classes)
        if class_set is not None and ds.classes.names != class_set.names:
            raise DtsbenchError(f"{path}: class set {ds.classes.name!r} differs from "
                                f"{class_set.name!r} of {datas[0]}; mixed data sets need one class set")
        class_set = ds.classes
        tr, va, rec = load_dataset_examples(ds, view, cfg, progress=progress)
        tag = extra.get("benchmark") if len(datas) > 1 else None
        if tag:  # keep the origins of pooled data sets apart
            tr.origin = [(f"{tag}/{s}", i) for s, i in tr.origin]
            va.origin = [(f"{tag}/{s}", i) for s, i in va.origin]
        rec = {"path": str(path), "format": getattr(ds, "format", None), **extra, **rec}
        log(f"{rec['train_frames']} training and {rec['val_frames']} validation frames "
            f"from {len(rec['sequences'])} sequences of {path}")
        trains.append(tr)
        vals.append(va)
        recs.append(rec)
    rec = recs[0] if len(recs) == 1 else {
        "datasets": recs, "train_frames": sum(r["train_frames"] for r in recs),
        "val_frames": sum(r["val_frames"] for r in recs),
        "benchmark": "+".join(str(r.get("benchmark", r["path"])) for r in recs),
        "split": recs[0].get("split")}
    train_ex = concat_examples(trains)
    val_ex = concat_examples(vals) if any(len(v) for v in vals) else vals[0]
    pseudo_ex = pseudo_val = None
    if unlabelled:
        pseudo_ex, pseudo_val, rec["unlabelled"] = load_pseudo_examples(
            unlabelled, view, cfg, progress=progress, log=log)
        if class_set.names != OBJECTS.names:
            raise DtsbenchError(f"{datas[0]}: pseudo-labels are in the objects class set, the training data "
                                f"is in {class_set.name!r}")
    return train(train_ex, val_ex, class_set, cfg, out, best_out=best_out, resume=resume,
                 data_record=rec, progress=progress, log=log, pseudo_ex=pseudo_ex, pseudo_val=pseudo_val)


def load_pseudo_examples(unlabelled: Sequence, view, cfg: TrainConfig, progress: bool = False,
                         log: Callable[[str], None] = print):
    """Teacher-labelled Examples of the unlabelled data sets: (train, held-out, record).

    The teacher is ``cfg.teacher`` ("segmenter+fuser"). The last pseudo-labelled scan of each
    sequence is held out (in its unrotated front view) to validate agreement with the teacher;
    the others are projected at ``cfg.yaw_views`` yaw angles.
    """
    from dtsbench.pseudo_labels import teacher_frames, yaw_views

    seg, _, fuser = (cfg.teacher or "projection+bayes").partition("+")
    frames = []
    for data in unlabelled:
        got = list(teacher_frames(data, teacher=seg, fuser=fuser or "none", progress=progress))
        if not got:
            raise DtsbenchError(f"{data}: no unlabelled scans to pseudo-label (frames with ground "
                                f"truth are never fitted)")
        frames.append(got)
    train_fr, val_fr = [], []
    for got in frames:
        by_seq: dict[str, list] = {}
        for fr in got:
            by_seq.setdefault(fr.origin[0], []).append(fr)
        for seq in by_seq.values():
            if len(seq) > 1:
                val_fr.append(seq[-1])
                seq = seq[:-1]
            train_fr += seq
    yaws = [i * 360.0 / max(cfg.yaw_views, 1) for i in range(max(cfg.yaw_views, 1))]
    train_ex = project_frames(yaw_views(train_fr, yaws), view)
    val_ex = project_frames(yaw_views(val_fr, [0.0]), view)
    labelled = train_ex.labels[train_ex.labels >= 0]
    record = {"paths": [str(u) for u in unlabelled], "teacher": cfg.teacher,
              "scans": len(train_fr), "held_out_scans": len(val_fr), "yaw_views": len(yaws),
              "images": len(train_ex),
              "pixel_share_by_class": (np.bincount(labelled.astype(np.int64), minlength=4)
                                       / max(labelled.size, 1)).round(4).tolist()}
    log(f"{len(train_fr)} pseudo-labelled scans x {len(yaws)} yaw views, {len(val_fr)} held out, "
        f"teacher {cfg.teacher}")
    return train_ex, val_ex, record


if __name__ == "__main__":  # python -m dtsbench.train ARGS == dtsbench train ARGS (torchrun -m dtsbench.train)
    from dtsbench.cli import main as _main

    sys.exit(_main(["train", *sys.argv[1:]]))
