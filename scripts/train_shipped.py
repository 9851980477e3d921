"""The training run behind the shipped weights (baselines/weights/), resumable across sessions.

    nohup python scripts/train_shipped.py [--minutes 90] [--resume] > /work/train.log 2>&1 &

Trains DBLiDARNet on the embedded benchmark's TRAIN split (sim-v2; never its test split) in the
64x324 KITTI-tracking front view on the CPU. The budget (2 shared CPU cores, about 1.5 hours)
forces deviations from the paper's recipe, all recorded in the checkpoint's meta (one entry per
run in ``meta["runs"]``) and the model card: Adam 1e-3 (paper 1e-4) dropped to 1e-4 for the last
20 % of the run, random 96-column crops (three in four centred on an object pixel; the first
300 steps of the shipped run used 128 columns and one in two), left-right mirroring, one torch
thread (on the shared 2-core machine two threads were four times slower per step). Everything else is the paper's:
weighted softmax CE (inverse-sqrt frequency weights from the training pixels), L2 5e-4 on the conv
weights, batch 2, 4x max-pool down-sampling, depth-separable db_4 / db_5.

Writes ``baselines/weights/dblidarnet-sim-v2-kitti-tracking.resume.pt`` (float32 + Adam state,
every 100 steps and at each validation) and the shipped half-precision
``dblidarnet-sim-v2-kitti-tracking.pt`` (rewritten whenever validation mIoU improves).
``--resume`` continues from the working file (or, without it, from the shipped file with a fresh
Adam).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
WEIGHTS = REPO / "baselines" / "weights"
SHIPPED = WEIGHTS / "dblidarnet-sim-v2-kitti-tracking.pt"
WORKING = WEIGHTS / "dblidarnet-sim-v2-kitti-tracking.resume.pt"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--minutes", type=float, default=85.0, help="wall-time budget of this run")
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--max-frames", type=int, default=None)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--crop-width", type=int, default=96)
    ap.add_argument("--object-crop-prob", type=float, default=0.75)
    args = ap.parse_args()

    from dtsbench.sim.benchmark import benchmark_path
    from dtsbench.train import TrainConfig, train_on_dataset

    data = benchmark_path("sim-v2", split="train")
    cfg = TrainConfig(
        view="kitti-tracking", preset="dblidarnet", epochs=1000, max_minutes=args.minutes,
        batch_size=2, lr=args.lr, l2=5e-4, class_weights="inverse-sqrt",
        crop_width=args.crop_width, object_crop_prob=args.object_crop_prob, flip=True, dropout=0.2,
        max_frames=args.max_frames, val_fraction=0.1, max_val_frames=24, seed=0,
        checkpoint_every=100, val_every=250, lr_drop_at=0.8, lr_drop_factor=0.1,
        threads=args.threads, device="cpu",
    )
    resume = None
    if args.resume:
        resume = WORKING if WORKING.exists() else SHIPPED
    WEIGHTS.mkdir(parents=True, exist_ok=True)
    meta = train_on_dataset(
        data, cfg, WORKING, best_out=SHIPPED, resume=resume, progress=False,
        log=lambda m: print(m, flush=True),
        record={"benchmark": "sim-v2", "split": "train", "command": " ".join(sys.argv)},
    )
    print("done:", meta["stop_reason"] if "stop_reason" in meta else "", "best val mIoU",
          meta["best_val_miou"], flush=True)


if __name__ == "__main__":
    main()
