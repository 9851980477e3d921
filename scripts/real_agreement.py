"""Agreement of DBLiDARNet checkpoints with the training-free teacher on held-out real scans.

    python scripts/real_agreement.py A.pt B.pt ... [--json docs/data/real_agreement.json]

The proxy ``dtsbench train`` validates on, for unseen real scans of the target sensor: the last
scan of each unlabelled real sequence in ../shared/data (SemanticKITTI 00 scan 9, the KITTI raw
drive's scan 4; never fitted by any run), labelled by the teacher (projection baseline + Bayes
filter over the stream), scored against each checkpoint on the whole turn (``coverage=full``):
point IoU per class, intersections and unions summed over the scans. No ground truth is read.
"""
from __future__ import annotations

import argparse
import datetime
import json
import os
import sys
from pathlib import Path

import numpy as np

from dtsbench.runtime.machine import machine

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT.parent / "shared" / "data"
NAMES = ("background", "car", "pedestrian", "cyclist")


def held_out_teacher_frames():
    from dtsbench.pseudo_labels import teacher_frames

    out = []
    for d in ("semantickitti", "kitti-raw-2011_09_26-unlabelled"):
        frames = list(teacher_frames(SHARED / d, teacher="projection", fuser="bayes"))
        out.append(frames[-1])
    return out


def agreement(weights: Path, frames) -> dict:
    from dtsbench.scan import Scan
    from dtsbench.segmenters.dblidarnet.segmenter import DBLiDARNetSegmenter

    from dtsbench.metrics.confusion import ConfusionMatrix

    seg = DBLiDARNetSegmenter(weights=weights, coverage="full")
    cm = ConfusionMatrix(len(NAMES))
    for f in frames:
        cm.update(f.labels, seg.predict(Scan(f.points)).argmax(1))
    iou = cm.compute()
    return {n: (None if np.isnan(v) else round(float(v), 4)) for n, v in zip(NAMES, iou)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("weights", nargs="+", type=Path)
    ap.add_argument("--json", type=Path, default=ROOT / "docs" / "data" / "real_agreement.json")
    args = ap.parse_args(argv)
    frames = held_out_teacher_frames()
    from dtsbench.segmenters.dblidarnet import checkpoint as ckpt

    before = machine()
    rows = []
    for w in args.weights:
        iou = agreement(w, frames)
        rows.append({"weights": str(w), "sha256": ckpt.sha256(w), "agreement_iou": iou})
        print(f"{w}: " + ", ".join(f"{k} {'-' if v is None else f'{100 * v:.1f}'}" for k, v in iou.items()))
    rec = {"date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
           "machine": before,
           "held_out": [list(f.origin) for f in frames], "teacher": "projection+bayes",
           "coverage": "full", "rows": rows}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.json.with_suffix(".tmp")
    tmp.write_text(json.dumps(rec, indent=1))
    os.replace(tmp, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
