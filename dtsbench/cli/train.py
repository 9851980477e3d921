"""``dtsbench train``: train DBLiDARNet on a data set folder or an embedded benchmark's train split."""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer

from dtsbench.cli import app
from dtsbench.cli.options import Format, Progress


@app.command()
def train(
    data: Optional[list[Path]] = typer.Option(
        None, "--data", help="Data set root in any format the readers read (KITTI tracking, "
        "SemanticKITTI, SqueezeSeg .npy, a folder of scans). Repeatable: the frames are pooled."),
    benchmark: Optional[list[str]] = typer.Option(
        None, "--benchmark", help="Train on an embedded benchmark's TRAIN split (e.g. sim-v2); "
        "generated into the cache on first use. Never its test split. Repeatable (e.g. "
        "--benchmark sim-v2 --benchmark sim-v4): the splits are mixed."),
    fmt: Format = None,
    classes: Optional[str] = typer.Option(None, "--classes", help="Class set, where a format offers several."),
    out: Path = typer.Option(Path("dblidarnet.pt"), "--out", help="Working checkpoint (float32 + "
                             "optimiser state), rewritten every --checkpoint-every steps and each epoch."),
    best_out: Optional[Path] = typer.Option(
        None, "--best-out", help="Also keep a half-precision copy of the best-validating model here "
        "(the file to ship / pass to --weights)."),
    resume: Optional[Path] = typer.Option(None, "--resume", help="Continue from this checkpoint "
                                          "(a working checkpoint, or any DBLiDARNet checkpoint: "
                                          "then Adam starts afresh)."),
    view: str = typer.Option("kitti-tracking", "--view", help="Range-image view: squeezeseg (64x512), "
                             "kitti-tracking (64x324), full (64x2048)."),
    preset: str = typer.Option("dblidarnet", "--preset", help="Architecture: dblidarnet, or a Table III "
                               "ablation (td-block, downsample-8x, downsample-width-4x, "
                               "db3-depth-separable, db3-db2-depth-separable, no-depth-separable)."),
    epochs: int = typer.Option(10, "--epochs", min=1, help="Passes over the training frames."),
    steps: Optional[int] = typer.Option(None, "--steps", min=1, help="Stop after this many optimiser steps."),
    max_minutes: Optional[float] = typer.Option(None, "--max-minutes", help="Stop after this much wall time."),
    batch_size: int = typer.Option(2, "--batch-size", min=1, help="Batch size (paper: 2)."),
    lr: float = typer.Option(1e-4, "--lr", help="Adam learning rate (paper: 1e-4)."),
    l2: float = typer.Option(5e-4, "--l2", help="L2 factor on sum(w^2)/2 of the conv weights (paper: 5e-4)."),
    class_weights: str = typer.Option(
        "inverse-sqrt", "--class-weights", help="inverse-sqrt | median-freq (from the training "
        "pixels) | squeezeseg (1,4,10,20) | none | explicit 'a,b,c,d'."),
    crop_width: Optional[int] = typer.Option(None, "--crop-width", min=8, help="Train on random "
                                             "horizontal crops this wide (cheaper steps)."),
    object_crop_prob: float = typer.Option(0.5, "--object-crop-prob", help="Chance a crop is "
                                           "centred on an object pixel."),
    no_flip: bool = typer.Option(False, "--no-flip", help="No random left-right mirroring."),
    dropout: float = typer.Option(0.2, "--dropout", help="Dropout after each dense layer."),
    max_frames: Optional[int] = typer.Option(None, "--max-frames", min=1, help="Use at most this many "
                                             "training frames, evenly spaced."),
    val_fraction: float = typer.Option(0.1, "--val-fraction", help="Tail of each sequence held out "
                                       "for validation."),
    max_val_frames: int = typer.Option(64, "--max-val-frames", min=1, help="Validation frames at most."),
    seed: int = typer.Option(0, "--seed", help="Seed for initialisation, order, crops."),
    checkpoint_every: int = typer.Option(200, "--checkpoint-every", min=1, help="Steps between checkpoints."),
    val_every: Optional[int] = typer.Option(None, "--val-every", min=1, help="Also validate (and "
                                            "checkpoint) every this many steps, not only each epoch."),
    lr_drop_at: Optional[float] = typer.Option(None, "--lr-drop-at", help="After this fraction of the "
                                               "run (of --steps/--epochs, or of --max-minutes), "
                                               "multiply the learning rate by --lr-drop-factor."),
    lr_drop_factor: float = typer.Option(0.1, "--lr-drop-factor", help="See --lr-drop-at."),
    threads: Optional[int] = typer.Option(None, "--threads", min=1, help="torch CPU threads."),
    device: Optional[str] = typer.Option(None, "--device", help="cpu or cuda (default: cuda if present)."),
    augment: bool = typer.Option(True, "--augment/--no-augment", help="Sensor randomisation of every "
                                 "training image: ring and point drop-out, range noise, intensity gain / "
                                 "gamma / noise, height shift (see dtsbench.train.augment)."),
    unlabelled: Optional[list[Path]] = typer.Option(None, "--unlabelled", help="Unlabelled scans of the "
                                                    "target sensor (any readable data set; repeatable): the "
                                                    "teacher labels them and they are mixed into training."),
    teacher: str = typer.Option("projection+bayes", "--teacher", help="SEGMENTER+FUSER that pseudo-labels "
                                "--unlabelled scans (training-free projection baseline, Bayes filter over time)."),
    teacher_agree: Optional[Path] = typer.Option(
        None, "--teacher-agree", help="A DBLiDARNet checkpoint that labels the --unlabelled scans beside the "
        "teacher (same fuser, whole turn): pseudo-labels are fitted only where the two agree, IGNORE "
        "elsewhere (the held-out scans keep the teacher's labels). Off by default."),
    distill: Optional[Path] = typer.Option(
        None, "--distill", help="A DBLiDARNet checkpoint (e.g. the sim-only weights) whose outputs on the "
        "simulated training items the student is also fitted to (KL term, --distill-weight): what it "
        "learnt on the simulator is not forgotten while real scans pull the network (Learning without "
        "Forgetting). Off by default."),
    distill_weight: float = typer.Option(1.0, "--distill-weight", help="Weight of the --distill term beside "
                                         "the cross-entropy."),
    real_share: float = typer.Option(0.3, "--real-share", help="Share of training items drawn from the "
                                     "pseudo-labelled scans."),
    yaw_views: int = typer.Option(8, "--yaw-views", min=1, help="Projections of each pseudo-labelled scan, "
                                  "turned 360/N degrees apart (the front view of a turned scan is another "
                                  "real view)."),
    real_masks: float = typer.Option(0.0, "--real-masks", min=0.0, max=1.0,
                                     help="Chance that a simulated training image takes the empty pixels of a "
                                          "random --unlabelled real projection (the real sensor's pattern of "
                                          "missing returns, which the simulator lacks; dtsbench.train_data."
                                          "real_mask). 0: off."),
    weight_ema: float = typer.Option(0.0, "--weight-ema", min=0.0, max=0.9999,
                                     help="Decay of an exponential moving average of the weights "
                                          "(e.g. 0.998: the last ~500 steps), BatchNorm statistics "
                                          "included: it is validated and kept by --best-out instead of "
                                          "the noisy weights of one step. 0: off."),
    progress: Progress = None,
) -> None:
    """Train DBLiDARNet with the paper's recipe (weighted softmax CE, L2 5e-4, Adam 1e-4, batch 2).

    Frames are projected to the view; each pixel takes its nearest point's label; empty and
    ignored pixels are not scored. The last --val-fraction of every sequence is held out and its
    pixel IoU per class reported after each epoch; an embedded benchmark with a val split of its
    own (sim-v2) validates on that split instead, on streets training never sees.
    """
    from dtsbench.errors import DtsbenchError
    from dtsbench.train import TrainConfig, train_on_dataset

    if teacher_agree is not None and not unlabelled:
        raise DtsbenchError("--teacher-agree checks the teacher's labels of --unlabelled scans: give them")
    if teacher_agree is not None and not teacher_agree.is_file():
        raise DtsbenchError(f"--teacher-agree {teacher_agree}: no such checkpoint file")
    if distill is not None and not distill.is_file():
        raise DtsbenchError(f"--distill {distill}: no such checkpoint file")
    if real_masks > 0 and not unlabelled:
        raise DtsbenchError("--real-masks takes the empty pixels of real scans: give them with --unlabelled")
    if bool(data) == bool(benchmark):
        raise DtsbenchError("give --data PATH or --benchmark NAME (either repeatable), not both")
    records: list[dict] = [{} for _ in data or []]
    if benchmark:
        from dtsbench.sim.benchmark import benchmark_path

        from dtsbench.train_data import validation_split

        data = [benchmark_path(b, split="train") for b in benchmark]
        records = [{"benchmark": b, "split": "train", "validation": validation_split(b)} for b in benchmark]
    cfg = TrainConfig(
        view=view, preset=preset, epochs=epochs, steps=steps, max_minutes=max_minutes,
        batch_size=batch_size, lr=lr, l2=l2, class_weights=class_weights, crop_width=crop_width,
        object_crop_prob=object_crop_prob, flip=not no_flip, dropout=dropout, max_frames=max_frames,
        val_fraction=val_fraction, max_val_frames=max_val_frames, seed=seed,
        checkpoint_every=checkpoint_every, val_every=val_every, lr_drop_at=lr_drop_at,
        lr_drop_factor=lr_drop_factor, threads=threads, device=device, augment=augment,
        real_share=real_share, yaw_views=yaw_views, teacher=teacher if unlabelled else None,
        real_masks=real_masks, weight_ema=weight_ema,
        teacher_agree=str(teacher_agree) if teacher_agree else None,
        distill=str(distill) if distill else None, distill_weight=distill_weight,
    )
    from dtsbench.projection import VIEWS
    from dtsbench.segmenters.dblidarnet.net import PRESETS

    if view not in VIEWS:
        raise DtsbenchError(f"unknown view {view!r}; known: {', '.join(VIEWS)}")
    if preset not in PRESETS:
        raise DtsbenchError(f"unknown preset {preset!r}; known: {', '.join(PRESETS)}")
    show = sys.stderr.isatty() if progress is None else progress
    meta = train_on_dataset(data, cfg, out, format=fmt, classes=classes, best_out=best_out,
                            resume=resume, progress=show,
                            log=lambda m: typer.echo(m, err=True), record=records,
                            unlabelled=list(unlabelled or []))
    last = meta["history"][-1] if meta["history"] else {}
    import os

    if os.environ.get("RANK", "0") != "0":  # under torchrun: rank 0 reports
        return
    typer.echo(f"wrote {out} (step {meta['step']}, best validation mIoU {meta['best_val_miou']:.3f}; "
               f"last {last.get('val_iou')})")
