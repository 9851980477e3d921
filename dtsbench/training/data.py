"""The frames a training run learns from, as range-image examples (``Examples``), and how a model reads them.

A pixel's label is its owning point's; empty pixels and IGNORE owners are not scored. Validation
frames are a contiguous tail of each sequence, or an embedded benchmark's own val split.
"""
from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable, Iterable, Sequence

import numpy as np

from dtsbench.errors import DtsbenchError
from dtsbench.labels import IGNORE

if TYPE_CHECKING:
    from dtsbench.training.config import TrainConfig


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
    """Train / validation frame lists: validation = the tail of each sequence (at least one frame
    of a sequence of two or more, never all), each list thinned evenly to its maximum."""
    train, val = [], []
    for seq, n in lengths.items():
        n_val = 0 if n < 2 or val_fraction <= 0 else min(max(1, round(n * val_fraction)), n - 1)
        train += [(seq, i) for i in range(n - n_val)]
        val += [(seq, i) for i in range(n - n_val, n)]
    return thin_evenly(train, max_frames), thin_evenly(val, max_val_frames)


def thin_evenly(items: list, k: int | None) -> list:
    """At most ``k`` of ``items``, evenly spaced (all of them when ``k`` is None)."""
    if k is None or len(items) <= k:
        return items
    idx = np.unique(np.linspace(0, len(items) - 1, k).round().astype(int))
    return [items[i] for i in idx]


def _labelled(dataset) -> tuple[dict, dict[str, int]]:
    """(sequence id -> Sequence, id -> length of the labelled non-empty ones)."""
    seqs = {s: dataset.sequence(s) for s in dataset.sequences}
    return seqs, {s: len(q) for s, q in seqs.items() if q.has_labels and len(q) > 0}


def _read(seqs: dict, ids, desc: str | None = None, progress: bool = False):
    """(points, labels, origin) of the frames ``ids`` of ``seqs`` that have labels."""
    from tqdm import tqdm
    for seq, i in tqdm(ids, desc=desc, disable=not progress, leave=False):
        fr = seqs[seq].frame(i)
        if fr.labels is not None:
            yield fr.scan.points, fr.labels, (seq, i)


def load_dataset_examples(dataset, view, cfg: TrainConfig, progress: bool = False):
    """Project a Dataset's frames: (train Examples, val Examples, frame-count record)."""
    seqs, lengths = _labelled(dataset)
    if not lengths:
        raise DtsbenchError(f"{dataset.root}: no labelled frames to train on")
    train_ids, val_ids = split_frames(lengths, cfg.val_fraction, cfg.max_frames, cfg.max_val_frames)
    train, val = (project_frames(_read(seqs, ids, f"projecting {what} frames", progress), view)
                  for ids, what in ((train_ids, "training"), (val_ids, "validation")))
    return train, val, {"sequences": sorted(lengths), "frames_available": int(sum(lengths.values())),
                        "train_frames": len(train), "val_frames": len(val)}


VALIDATION_LABELS = {"val": "val", "train": "train (validation tail)"}
"""What a data record calls each kind of validation frames, by split name."""


def validation_split_name(benchmark: str) -> str:
    """``"val"`` where an embedded benchmark has a val split, else ``"train"`` (its validation tail)."""
    from dtsbench.sim.benchmark import get_benchmark
    return "val" if "val" in get_benchmark(benchmark).splits else "train"


def validation_split(benchmark: str) -> str:
    """Where a benchmark's validation frames come from, as data records say it (``VALIDATION_LABELS``)."""
    return VALIDATION_LABELS[validation_split_name(benchmark)]


def benchmark_val_examples(benchmark: str, view, max_val_frames: int | None = None,
                           split: str | None = None) -> Examples:
    """An embedded benchmark's validation frames in ``view`` (at most ``max_val_frames``, evenly
    spaced): its whole ``split`` "val" (the default where it has one), or with "train" the
    validation tail of its train split (the frames ``dtsbench train --benchmark`` validates on).
    Never its test split."""
    from dtsbench.datasets.base import open_dataset
    from dtsbench.sim.benchmark import benchmark_path
    split = split or validation_split_name(benchmark)
    if split not in VALIDATION_LABELS:
        raise DtsbenchError(f"validation frames come from a val or train split, not {split!r}")
    seqs, lengths = _labelled(open_dataset(benchmark_path(benchmark, split=split)))
    if split == "val":   # the whole split is validation
        val_ids = thin_evenly([(s, i) for s in sorted(lengths) for i in range(lengths[s])], max_val_frames)
    else:
        _, val_ids = split_frames(lengths, 0.1, None, max_val_frames)
    return project_frames(_read(seqs, val_ids), view)


def normalisation(images: np.ndarray) -> dict:
    """Per-channel mean / std over the filled pixels (range > 0) of (M, H, W, 5) images."""
    vals = images[images[..., 4] > 0].astype(np.float64)   # the filled pixels
    if vals.shape[0] < 2:
        return {"mean": [0.0] * images.shape[-1], "std": [1.0] * images.shape[-1]}
    mean, std = vals.mean(axis=0), vals.std(axis=0)
    return {"mean": mean.tolist(), "std": np.where(std > 1e-6, std, 1.0).tolist()}


def class_frequencies(labels: np.ndarray, num_classes: int) -> np.ndarray:
    """Each class's share of the scored pixels."""
    lab = labels[labels >= 0].astype(np.int64)
    counts = np.bincount(lab, minlength=num_classes)[:num_classes].astype(np.float64)
    return counts / max(counts.sum(), 1.0)


def concat_examples(parts: Sequence[Examples]) -> Examples:
    """Several Examples (same view) as one, in order."""
    parts = [e for e in parts if len(e)]
    if not parts:
        raise DtsbenchError("no frames")
    if len(parts) == 1:
        return parts[0]
    return Examples(np.concatenate([e.images for e in parts]), np.concatenate([e.labels for e in parts]),
                    [o for e in parts for o in e.origin])


def held_out_yaws(view) -> list[float]:
    """Yaws (degrees) of a held-out real scan: where DBLiDARNet's ``coverage="full"`` turns a scan to."""
    if view.full_turn:
        return [0.0]
    n = 2 * int(np.ceil(360.0 / view.hfov_deg - 1e-9))
    return [i * 360.0 / n for i in range(n)]


def load_pseudo_examples(unlabelled: Sequence, view, cfg: TrainConfig, progress: bool = False,
                         log: Callable[[str], None] = print):
    """Teacher-labelled (``cfg.teacher``) Examples of the unlabelled data sets: (train, held-out, record).
    The last scan of each sequence is held out, at ``held_out_yaws``; the others at ``cfg.yaw_views`` yaws."""
    from dtsbench.training.pseudo_labels import teacher_frames, yaw_views
    seg, _, fuser = (cfg.teacher or "projection+bayes").partition("+")
    train_fr, val_fr = [], []
    for data in unlabelled:
        got = list(teacher_frames(data, teacher=seg, fuser=fuser or "none", progress=progress))
        if not got:
            raise DtsbenchError(f"{data}: no unlabelled scans to pseudo-label (frames with ground "
                                f"truth are never fitted)")
        for _, seq in itertools.groupby(got, key=lambda fr: fr.origin[0]):   # one sequence after the other
            seq = list(seq)
            train_fr += seq[:-1] if len(seq) > 1 else seq
            val_fr += seq[-1:] if len(seq) > 1 else []   # held out with the teacher's own labels
    yaws = [i * 360.0 / max(cfg.yaw_views, 1) for i in range(max(cfg.yaw_views, 1))]
    train_ex = project_frames(yaw_views(train_fr, yaws), view)
    val_ex = project_frames(yaw_views(val_fr, held_out_yaws(view)), view)
    labelled = train_ex.labels[train_ex.labels >= 0]
    record = {"paths": [str(u) for u in unlabelled], "teacher": cfg.teacher,
              "scans": len(train_fr), "held_out_scans": len(val_fr), "yaw_views": len(yaws),
              "held_out_yaw_views": len(held_out_yaws(view)), "images": len(train_ex),
              "pixel_share_by_class": (np.bincount(labelled.astype(np.int64), minlength=4)
                                       / max(labelled.size, 1)).round(4).tolist()}
    log(f"{len(train_fr)} pseudo-labelled scans x {len(yaws)} yaw views, {len(val_fr)} held out, teacher {cfg.teacher}")
    return train_ex, val_ex, record


def augment(img: np.ndarray, lab: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Sensor randomisation of one raw (H, W, 5) image and its labels (copies), drawn afresh per image:
    each row empty with probability 0.04 and a random 0-20 % of the returns dropped (empty, IGNORE);
    range noise N(0, sigma), sigma in [0, 3] cm, along each ray; intensity gain [0.5, 1.5], gamma
    [0.6, 1.6] and N(0, 0.03) noise, clipped to [0, 1], or (probability 0.2) its mean over the
    image; z shifted by U(-0.1, 0.1) m."""
    img, lab = img.astype(np.float32, copy=True), lab.copy()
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


def real_mask(img: np.ndarray, lab: np.ndarray, masks: np.ndarray,
              rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A simulated (H, w, 5) image with the empty pixels of a random real projection (copies):
    ``masks`` (N, H, W) bool, where N real range images have no return; a random one, at a random
    column offset, empties those pixels (all channels 0, labels IGNORE)."""
    h, w = lab.shape
    m = masks[int(rng.integers(len(masks)))]
    if m.shape[0] != h or m.shape[1] < w:
        raise ValueError(f"real masks of {m.shape} do not fit images of {(h, w)}")
    start = int(rng.integers(0, m.shape[1] - w + 1))
    m = m[:, start:start + w]
    img = np.where(m[..., None], np.float32(0.0), img).astype(np.float32, copy=False)
    lab = np.where(m, np.int8(IGNORE), lab).astype(lab.dtype, copy=False)
    return img, lab


class Batcher:
    """Random batches of (normalised image, labels), with crops and mirroring, from one seed."""

    def __init__(self, ex: Examples, norm: dict, cfg: TrainConfig, rng: np.random.Generator,
                 pseudo: "Examples | None" = None):
        self.cfg, self.rng, self.n_true = cfg, rng, len(ex)
        self.masks = None   # ``real_mask``'s: the empty pixels of the pseudo-labelled real projections
        self.n_pseudo = 0   # pseudo-labelled items an epoch draws
        if pseudo is not None and len(pseudo):
            share = float(np.clip(cfg.real_share, 0.0, 0.95))
            self.n_pseudo = int(round(len(ex) * share / (1.0 - share)))
            ex = concat_examples([ex, pseudo])
            if cfg.real_masks > 0:
                self.masks = pseudo.images[..., 4] <= 0
        self.ex = ex
        self.mean, self.std = (np.asarray(norm[k], np.float32) for k in ("mean", "std"))
        self.object_pixels = [np.flatnonzero((lab > 0).any(axis=0)) for lab in ex.labels]

    def epoch_order(self) -> np.ndarray:
        """One epoch's example order: a permutation of the labelled examples, where pseudo-labelled
        ones are present with a share ``real_share`` of the items drawn among them (with repeats)."""
        n_true, n_all = self.n_true, len(self.ex)
        if n_all == n_true:
            return self.rng.permutation(n_true)
        extra = self.rng.integers(n_true, n_all, size=self.n_pseudo)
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
        if self.masks is not None and i < self.n_true and self.rng.random() < self.cfg.real_masks:
            img, lab = real_mask(img, lab, self.masks, self.rng)
        if self.cfg.augment:
            img, lab = augment(img, lab, self.rng)
        img = (img - self.mean) / self.std
        if self.cfg.flip and self.rng.random() < 0.5:
            img = img[:, ::-1].copy()
            img[..., 1] = -img[..., 1] - 2 * self.mean[1] / self.std[1]  # y -> -y before normalising
            lab = lab[:, ::-1]
        return np.ascontiguousarray(img), np.ascontiguousarray(lab)

    def batch(self, idx: Sequence[int]):
        images, labels = zip(*(self.item(int(i)) for i in idx))
        return np.stack(images), np.stack(labels)


def example_logits(model, ex: Examples, norm: dict, device, batch: int = 2):
    """Yield (logits (B, C, H, W) float32 numpy, labels (B, H, W) int64) over a set of examples at
    full width, the model in eval mode (restored afterwards)."""
    import torch
    mean, std = (torch.tensor(norm[k], dtype=torch.float32) for k in ("mean", "std"))
    was_training = model.training
    model.eval()
    try:
        with torch.inference_mode():
            for s in range(0, len(ex), batch):
                img = (torch.from_numpy(ex.images[s:s + batch]) - mean) / std
                x = img.permute(0, 3, 1, 2).contiguous(memory_format=torch.channels_last).to(device)
                yield model(x).float().cpu().numpy(), ex.labels[s:s + batch].astype(np.int64)
    finally:
        model.train(was_training)
