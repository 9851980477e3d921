"""``dtsbench train``, ``reproduce`` and ``calibrate``: train DBLiDARNet, rerun the paper's tables, calibrate weights.

``train``'s options are those a run is usually changed by; every ``TrainConfig`` field is reachable through
``--config FILE.yaml`` and ``--set KEY=VALUE`` (the precedence is in ``docs/training.md``).
"""
from __future__ import annotations

import json
import os
import sys
from enum import Enum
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


@app.command()
def reproduce(
    table: str = typer.Argument(..., help="table4 (KITTI tracking, two folds, DBLiDARNet and the Bayes "
                                "filter, 64x324), table2 (SqueezeSeg train/val lists, 64x512) or table3 "
                                "(Table II's protocol for each ablation preset)."),
    data: Optional[Path] = typer.Option(
        None, "--data", help="table4: the KITTI tracking root (training/velodyne, label_02, calib, oxts); "
        "table2/3: the SqueezeSeg data folder (lidar_2d/, ImageSet/train.txt, val.txt). Default: the embedded "
        "simulated benchmark (not the paper's data)."),
    out: Path = typer.Option(Path("reproduce"), "--out", help="Folder for results.json / results.csv, each "
                             "unit's checkpoint and evaluation; a rerun goes on where it stopped."),
    steps: Optional[int] = typer.Option(None, "--steps", min=1, help="Optimiser steps per unit (default: "
                                        "the full run, TrainConfig epochs)."),
    max_frames: Optional[int] = typer.Option(None, "--max-frames", min=1, help="At most N frames per "
                                             "sequence, in training and in testing."),
    device: Optional[str] = typer.Option(None, "--device", help="cpu or cuda (default: cuda if present). "
                                         "Several GPUs: torchrun --nproc-per-node N -m dtsbench.cli reproduce ..."),
    sequence: Optional[list[str]] = typer.Option(None, "--sequence", help="table4: only these sequences "
                                                 "(repeatable); both folds must keep one."),
    progress: Progress = None,
) -> None:
    """Run the paper's protocol for a table and print ours beside the paper's numbers (with differences)."""
    from dtsbench.training.reproduce import render, reproduce as run
    result = run(table, out, data=data, steps=steps, max_frames=max_frames, device=device, sequences=sequence,
                 progress=sys.stderr.isatty() if progress is None else progress,
                 log=lambda m: typer.echo(m, err=True), command=" ".join(["dtsbench", *sys.argv[1:]]))
    if os.environ.get("RANK", "0") == "0":
        typer.echo(render(result))
        typer.echo(f"wrote {out / 'results.json'} and {out / 'results.csv'}", err=True)


Split = Enum("Split", {"val": "val", "train": "train"}, type=str)
ClassMix = Enum("ClassMix", {"observed": "observed", "trained": "trained"}, type=str)


@app.command()
def calibrate(
    weights: Path = typer.Argument(..., help="The DBLiDARNet checkpoint to calibrate."),
    out: Path = typer.Option(..., "--out", help="The calibrated checkpoint to write (an ordinary checkpoint)."),
    benchmark: str = typer.Option("sim-v2", "--benchmark", help="Embedded benchmark whose validation frames "
                                  "are fitted."),
    split: Optional[Split] = typer.Option(None, "--split", help="val: the benchmark's val split (the default "
                                          "where it has one); train: the validation tail of its train split."),
    max_val_frames: Optional[int] = typer.Option(None, "--max-val-frames", min=1, help="At most this many "
                                                 "validation frames, evenly spaced (default: all)."),
    class_mix: ClassMix = typer.Option(ClassMix.observed, "--class-mix", help="observed: the validation pixels "
                                       "as they are; trained: reweighted to the class mix of the checkpoint's "
                                       "training pixels (its meta's class_frequencies)."),
    json_out: Optional[Path] = typer.Option(None, "--json", help="Also write the fit (offsets, per-class IoU "
                                            "before and after, input and output sha256) here."),
) -> None:
    """Fit one logit offset per class on validation frames and fold it into the classifier's bias.

    Class-weighted training moves every decision boundary towards the rare classes; the offsets
    (coordinate ascent on a 0.1 grid, maximising the mean IoU over the scored classes;
    background's stays 0) move them back. They are fitted on the embedded benchmark's validation
    frames, never its test split or labelled real frames, and added to the bias of the network's
    last 1x1 convolution, so OUT is an ordinary checkpoint and any fuser over its probabilities
    follows. The fit is recorded in OUT's meta["calibrations"]. torch threads: OMP_NUM_THREADS,
    else 1.
    """
    import numpy as np
    import torch
    from dtsbench.errors import DtsbenchError
    from dtsbench.runtime.atomic import atomic_write_text
    from dtsbench.labels import ClassSet
    from dtsbench.metrics.confusion import scored_classes
    from dtsbench.projection import get_view
    from dtsbench.runtime.atomic import sha256
    from dtsbench.segmenters.dblidarnet import checkpoint as ckpt
    from dtsbench.training.calibration import fit_offsets, mix_weights, scored_pixels, with_offsets
    from dtsbench.training.data import VALIDATION_LABELS, benchmark_val_examples, validation_split_name
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    obj = ckpt.load(weights)
    names = list(obj["classes"]["names"])
    trained = class_mix is ClassMix.trained
    mix = obj.get("meta", {}).get("class_frequencies") if trained else "observed"
    if trained and (mix is None or len(mix) != len(names)):
        raise DtsbenchError(f"{weights}: no class_frequencies of its training pixels in its "
                            "meta, so --class-mix trained has no mix to reweight to")
    view = get_view(obj["view"]["name"])
    where = split.value if split is not None else validation_split_name(benchmark)
    ex = benchmark_val_examples(benchmark, view, max_val_frames, split=where)
    logits, labels = scored_pixels(ckpt.build_model(obj, weights).float(), ex, obj["norm"], torch.device("cpu"))
    scored = scored_classes(ClassSet(obj["classes"].get("name", "checkpoint"), tuple(names), ()))
    fit = fit_offsets(logits, labels, weights=mix_weights(labels, np.asarray(mix)) if trained else None, scored=scored)

    def per_class(iou):
        return {n: (None if np.isnan(v) else round(100 * float(v), 2)) for n, v in zip(names, iou)}
    record = {"input": {"path": str(weights), "sha256": sha256(weights)},
              "benchmark": benchmark, "split": VALIDATION_LABELS[where],
              "frames": len(ex), "pixels": int(len(labels)), "rounds": fit.rounds,
              "class_mix": {"trained": [round(float(x), 6) for x in mix]} if trained else mix,
              "val_miou_before": round(100 * fit.miou_before, 2), "val_miou_after": round(100 * fit.miou_after, 2),
              "val_iou_before": per_class(fit.iou_before), "val_iou_after": per_class(fit.iou_after)}
    calibrated = with_offsets(obj, fit.offsets, record)
    ckpt.save_obj(out, calibrated)
    offsets = ", ".join(f"{n} {b:+.1f}" for n, b in zip(names, fit.offsets))
    typer.echo(f"wrote {out}: offsets {offsets}; {benchmark} validation mIoU "
               f"{record['val_miou_before']:.2f} -> {record['val_miou_after']:.2f} ({len(ex)} frames)")
    if json_out is not None:
        atomic_write_text(json_out, json.dumps({**record, "offsets": calibrated["meta"]["calibrations"][-1]["offsets"],
                                                "output": str(out), "output_sha256": sha256(out)}, indent=1) + "\n")
