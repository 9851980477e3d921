"""``dtsbench train``: train DBLiDARNet on a data set folder or an embedded benchmark's train split.

The options are the ones a run is usually changed by; every ``TrainConfig`` field is reachable through
``--config FILE.yaml`` and ``--set KEY=VALUE``. Precedence, lowest first: the defaults, the file, ``--set``, the options.
"""
from __future__ import annotations

import os
import sys
from pathlib import Path
from typing import Optional

import typer

from dtsbench.cli import app
from dtsbench.cli.options import Format, Progress
from dtsbench.training.config import FIELDS, TrainConfig

_D = TrainConfig()


def _default(name: str) -> str:
    value = getattr(_D, name)
    return "none" if value is None else str(value)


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
    unlabelled: Optional[list[Path]] = typer.Option(
        None, "--unlabelled", help="Unlabelled scans of the target sensor (any readable data set; "
        "repeatable): the teacher (TrainConfig teacher, default projection+bayes) labels them and "
        "they are mixed into training (real_share, yaw_views, real_masks)."),
    out: Path = typer.Option(Path("dblidarnet.pt"), "--out", help="Working checkpoint (float32 + "
                             "optimiser state), rewritten every checkpoint_every steps and each epoch."),
    best_out: Optional[Path] = typer.Option(
        None, "--best-out", help="Also keep a half-precision copy of the best-validating model here "
        "(the file to ship / pass to --weights)."),
    resume: Optional[Path] = typer.Option(None, "--resume", help="Continue from this checkpoint "
                                          "(a working checkpoint, or any DBLiDARNet checkpoint: "
                                          "then Adam starts afresh)."),
    config: Optional[Path] = typer.Option(
        None, "--config", help="A YAML file of TrainConfig fields (key: value), e.g. a recipe of "
        "baselines/weights/recipes/. Known keys: " + ", ".join(FIELDS) + "."),
    settings: Optional[list[str]] = typer.Option(
        None, "--set", help="KEY=VALUE: one TrainConfig field (a YAML scalar), over --config; "
        "repeatable. E.g. --set weight_ema=0.996 --set augment=false."),
    view: Optional[str] = typer.Option(None, "--view", help="Range-image view: squeezeseg (64x512), "
                                       f"kitti-tracking (64x324), full (64x2048). Default {_default('view')}."),
    preset: Optional[str] = typer.Option(None, "--preset", help="Architecture: dblidarnet, or a Table III "
                                         "ablation (td-block, downsample-8x, downsample-width-4x, "
                                         "db3-depth-separable, db3-db2-depth-separable, no-depth-separable)."),
    epochs: Optional[int] = typer.Option(None, "--epochs", help="Passes over the training frames. "
                                         f"Default {_default('epochs')}."),
    steps: Optional[int] = typer.Option(None, "--steps", help="Stop after this many optimiser steps."),
    max_minutes: Optional[float] = typer.Option(None, "--max-minutes", help="Stop after this much wall time."),
    batch_size: Optional[int] = typer.Option(None, "--batch-size", help="Batch size (paper: 2). "
                                             f"Default {_default('batch_size')}."),
    lr: Optional[float] = typer.Option(None, "--lr", help=f"Adam learning rate. Default {_default('lr')} (paper)."),
    class_weights: Optional[str] = typer.Option(
        None, "--class-weights", help="inverse-sqrt | median-freq (from the training pixels) | "
        f"squeezeseg (1,4,10,20) | none | explicit 'a,b,c,d'. Default {_default('class_weights')}."),
    crop_width: Optional[int] = typer.Option(None, "--crop-width", help="Train on random horizontal "
                                             "crops this wide (cheaper steps)."),
    seed: Optional[int] = typer.Option(None, "--seed", help="Seed for initialisation, order, crops. "
                                       f"Default {_default('seed')}."),
    threads: Optional[int] = typer.Option(None, "--threads", help="torch CPU threads."),
    device: Optional[str] = typer.Option(None, "--device", help="cpu or cuda (default: cuda if present)."),
    progress: Progress = None,
) -> None:
    """Train DBLiDARNet with the paper's recipe (weighted softmax CE, L2 5e-4, Adam 1e-4, batch 2).

    Frames are projected to the view; each pixel takes its nearest point's label; empty and
    ignored pixels are not scored. The last val_fraction of every sequence is held out and its
    pixel IoU per class reported after each epoch; an embedded benchmark with a val split of its
    own (sim-v2) validates on that split instead, on streets training never sees.

    Several GPUs or processes: torchrun --nproc-per-node N -m dtsbench.cli train ARGS
    (the same ARGS; --batch-size is the global batch; rank 0 writes the checkpoints).
    """
    from dtsbench.errors import DtsbenchError
    from dtsbench.runtime.atomic import replaceable
    from dtsbench.training.config import check, from_values, parse_settings, read_config_file
    from dtsbench.training.trainer import train_on_dataset
    values = [(k, v, str(config)) for k, v in read_config_file(config).items()] if config is not None else []
    values += parse_settings(settings)
    flags = {"view": view, "preset": preset, "epochs": epochs, "steps": steps, "max_minutes": max_minutes,
             "batch_size": batch_size, "lr": lr, "class_weights": class_weights, "crop_width": crop_width,
             "seed": seed, "threads": threads, "device": device}
    values += [(k, v, f"--{k.replace('_', '-')}") for k, v in flags.items() if v is not None]
    cfg, where = from_values(values)
    cfg.teacher = (cfg.teacher or "projection+bayes") if unlabelled else None
    check(cfg, where)
    if cfg.distill is not None and not Path(cfg.distill).is_file():
        raise DtsbenchError(f"{where['distill']}: distill {cfg.distill}: no such checkpoint file")
    if cfg.real_masks > 0 and not unlabelled:
        raise DtsbenchError(f"{where['real_masks']}: real_masks takes the empty pixels of real scans: "
                            "give them with --unlabelled")
    if bool(data) == bool(benchmark):
        raise DtsbenchError("give --data PATH or --benchmark NAME (either repeatable), not both")
    for path in [p for p in (out, best_out) if p is not None]:   # a folder, a link, a device: refused now
        replaceable(path)
    records: list[dict] = [{} for _ in data or []]
    if benchmark:
        from dtsbench.sim.benchmark import benchmark_path
        from dtsbench.training.data import validation_split
        data = [benchmark_path(b, split="train") for b in benchmark]
        records = [{"benchmark": b, "split": "train", "validation": validation_split(b)} for b in benchmark]
    meta = train_on_dataset(data, cfg, out, format=fmt, classes=classes, best_out=best_out, resume=resume,
                            progress=sys.stderr.isatty() if progress is None else progress,
                            log=lambda m: typer.echo(m, err=True), record=records, unlabelled=list(unlabelled or []))
    if os.environ.get("RANK", "0") != "0":  # under torchrun: rank 0 reports
        return
    best, last = meta["best_val_miou"], meta["history"][-1] if meta["history"] else {}
    said = "no validation" if best is None else f"best validation mIoU {best:.3f}; last {last.get('val_iou')}"
    typer.echo(f"wrote {out} (step {meta['step']}, {said})")
