"""The first stage of the shipped weights: the sim-only run (baselines/weights/), resumable across sessions.

    nohup python scripts/train_shipped.py [--minutes 125] [--resume] > train.log 2>&1 &

Trains DBLiDARNet on the embedded benchmark's TRAIN split (sim-v2; never its test split) in the
64x324 KITTI-tracking front view on the CPU, with the recipe
``baselines/weights/recipes/sim-v2-only.yaml`` (TrainConfig fields; the options below override
it). It validates on the held-out tail of the train split's sequences, as the recorded run did
(``dtsbench train --benchmark sim-v2`` validates on the val split instead). The budget (2 shared
CPU cores, one torch thread) forces deviations from the paper's recipe, all recorded in the
checkpoint's meta (one entry per run in ``meta["runs"]``) and the model card: Adam 1e-3 (paper
1e-4) dropped to 1e-4 for the last 20 % of the run, random 96-column crops (three in four
centred on an object pixel), left-right mirroring. Everything else is the paper's: weighted
softmax CE (inverse-sqrt frequency weights from the training pixels), L2 5e-4 on the conv
weights, batch 2, 4x max-pool down-sampling, depth-separable db_4 / db_5.

Writes ``baselines/weights/dblidarnet-sim-v2-kitti-tracking.resume.pt`` (float32 + Adam state,
every 100 steps and at each validation) and the half-precision
``dblidarnet-sim-v2-kitti-tracking.pt`` (rewritten whenever validation mIoU improves).
``--resume`` continues from the working file (or, without it, from the weights file with a fresh
Adam).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
WEIGHTS = REPO / "baselines" / "weights"
RECIPE = WEIGHTS / "recipes" / "sim-v2-only.yaml"
SHIPPED = WEIGHTS / "dblidarnet-sim-v2-kitti-tracking.pt"
WORKING = WEIGHTS / "dblidarnet-sim-v2-kitti-tracking.resume.pt"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=None, help="wall-time budget of this run (recipe: 125)")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--max-frames", type=int, default=None)
    ap.add_argument("--lr", type=float, default=None)
    ap.add_argument("--crop-width", type=int, default=None)
    ap.add_argument("--object-crop-prob", type=float, default=None)
    args = ap.parse_args()

    from dtsbench.sim.benchmark import benchmark_path
    from dtsbench.training.config import check, from_values, read_config_file
    from dtsbench.training.trainer import train_on_dataset

    values = [(k, v, str(RECIPE)) for k, v in read_config_file(RECIPE).items()]
    given = {"max_minutes": args.minutes, "threads": args.threads, "max_frames": args.max_frames,
             "lr": args.lr, "crop_width": args.crop_width, "object_crop_prob": args.object_crop_prob}
    values += [(k, v, f"--{k.replace('_', '-')}") for k, v in given.items() if v is not None]
    cfg, where = from_values(values)
    check(cfg, where)
    data = benchmark_path("sim-v2", split="train")
    resume = None
    if args.resume:
        resume = WORKING if WORKING.exists() else SHIPPED
    WEIGHTS.mkdir(parents=True, exist_ok=True)
    meta = train_on_dataset(
        data, cfg, WORKING, best_out=SHIPPED, resume=resume, progress=False,
        log=lambda m: print(m, flush=True),
        record={"benchmark": "sim-v2", "split": "train", "command": " ".join(sys.argv)},
    )
    print("done:", meta.get("stop_reason", ""), "best val mIoU", meta["best_val_miou"], flush=True)


if __name__ == "__main__":
    main()
