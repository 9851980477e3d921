"""``dtsbench calibrate``: fit per-class logit offsets of a DBLiDARNet checkpoint on a benchmark's validation frames."""
from __future__ import annotations

import json
import os
from enum import Enum
from pathlib import Path
from typing import Optional

import typer

from dtsbench.cli import app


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
    record = {"input": {"path": str(weights), "sha256": ckpt.sha256(weights)},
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
                                                "output": str(out), "output_sha256": ckpt.sha256(out)}, indent=1) + "\n")
