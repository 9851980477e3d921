"""Fit per-class logit offsets of a DBLiDARNet checkpoint on a benchmark's validation frames.

    python scripts/calibrate_offsets.py IN.pt --out OUT.pt [--benchmark sim-v2] [--split val|train]
                                        [--class-mix observed|trained] [--json fit.json]

The offsets (``dtsbench.calibration``) are chosen on the embedded benchmark's validation frames,
all of them by default: its ``val`` split where it has one (sim-v2: 400 frames on 8 streets of
their own), else, or with ``--split train``, the validation tail of its TRAIN split (120 frames of
sim-v2); never the test split, never labelled real frames. They are added to the classifier's
bias, so OUT is an ordinary checkpoint.
``--class-mix trained`` reweights the validation pixels to the class mix of the checkpoint's own
training pixels (its ``meta["class_frequencies"]``; ``calibration.mix_weights``), so that the
offsets do not follow the validation streets' chance share of pedestrians; the default,
``observed``, takes the pixels as they are.
The fit (offsets, per-class IoU before and after) is recorded in OUT's ``meta["calibrations"]``
and, with ``--json``, written there too.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path


def main(argv=None) -> int:
    import numpy as np
    import torch

    from dtsbench.runtime.atomic import atomic_write_text
    from dtsbench.calibration import fit_offsets, mix_weights, scored_pixels, with_offsets
    from dtsbench.errors import DtsbenchError
    from dtsbench.projection import get_view
    from dtsbench.segmenters.dblidarnet import checkpoint as ckpt
    from dtsbench.train_data import VALIDATION_LABELS, benchmark_val_examples, validation_split_name

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("weights", type=Path, help="checkpoint to calibrate")
    ap.add_argument("--out", type=Path, required=True, help="calibrated checkpoint to write")
    ap.add_argument("--benchmark", default="sim-v2", help="embedded benchmark whose validation frames are fitted")
    ap.add_argument("--split", choices=("val", "train"), default=None,
                    help="val: the benchmark's val split (the default where it has one); train: its train split's tail")
    ap.add_argument("--max-val-frames", type=int, default=None, help="at most this many validation frames (default: all)")
    ap.add_argument("--class-mix", choices=("observed", "trained"), default="observed",
                    help="observed: the validation pixels as they are; trained: reweighted to the class mix "
                         "of the checkpoint's training pixels")
    ap.add_argument("--json", type=Path, default=None, help="also write the fit here")
    args = ap.parse_args(argv)
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    try:
        obj = ckpt.load(args.weights)
        weights, mix = None, "observed"
        if args.class_mix == "trained":
            mix = obj.get("meta", {}).get("class_frequencies")
            if mix is None or len(mix) != len(obj["classes"]["names"]):
                raise DtsbenchError(f"{args.weights}: no class_frequencies of its training pixels in its "
                                    "meta, so --class-mix trained has no mix to reweight to")
        view = get_view(obj["view"]["name"])
        split = args.split or validation_split_name(args.benchmark)
        ex = benchmark_val_examples(args.benchmark, view, args.max_val_frames, split=split)
        model = ckpt.build_model(obj, args.weights).float()
        logits, labels = scored_pixels(model, ex, obj["norm"], torch.device("cpu"))
        if args.class_mix == "trained":
            weights = mix_weights(labels, np.asarray(mix))
    except DtsbenchError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    fit = fit_offsets(logits, labels, weights=weights)
    names = list(obj["classes"]["names"])

    def per_class(iou):
        return {n: (None if np.isnan(v) else round(100 * float(v), 2)) for n, v in zip(names, iou)}

    record = {"input": {"path": str(args.weights), "sha256": ckpt.sha256(args.weights)},
              "benchmark": args.benchmark, "split": VALIDATION_LABELS[split],
              "frames": len(ex), "pixels": int(len(labels)), "rounds": fit.rounds,
              "class_mix": mix if args.class_mix == "observed" else {"trained": [round(float(x), 6) for x in mix]},
              "val_miou_before": round(100 * fit.miou_before, 2),
              "val_miou_after": round(100 * fit.miou_after, 2),
              "val_iou_before": per_class(fit.iou_before), "val_iou_after": per_class(fit.iou_after)}
    out = with_offsets(obj, fit.offsets, record)
    ckpt.save_obj(args.out, out)
    offsets = ", ".join(f"{n} {b:+.1f}" for n, b in zip(names, fit.offsets))
    print(f"wrote {args.out}: offsets {offsets}; {args.benchmark} validation mIoU "
          f"{record['val_miou_before']:.2f} -> {record['val_miou_after']:.2f} ({len(ex)} frames)")
    if args.json is not None:
        atomic_write_text(args.json, json.dumps({**record, "offsets": out["meta"]["calibrations"][-1]["offsets"],
                                                 "output": str(args.out),
                                                 "output_sha256": ckpt.sha256(args.out)}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
