"""Weight-space interpolation of two DBLiDARNet checkpoints of one lineage (WiSE-FT).

    python scripts/interpolate_weights.py A.pt B.pt --alpha 0.8 --out C.pt
    python scripts/interpolate_weights.py A.pt B.pt --budget 3 --out C.pt [--json rule.json]

A is the source-domain model (e.g. the shipped sim-v2 weights), B a fine-tuning of it towards the
target domain (real scans). Every float tensor of C is (1 - alpha) * A + alpha * B, BatchNorm
statistics included (Wortsman et al., "Robust fine-tuning of zero-shot models", CVPR 2022: the
interpolation keeps much of A on A's domain and of B on B's).

With ``--budget P`` alpha is chosen by a rule that never looks at labelled real data: the largest
alpha on the grid 1.00, 0.95, ... whose validation mIoU on the embedded benchmark's validation
frames (its val split where it has one, else its TRAIN split's held-out tail; never the test
split) is at most P points below A's. The trials are written to ``--json``.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Callable

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def interpolate(a: dict, b: dict, alpha: float) -> dict:
    """The state dict (1 - alpha) * a + alpha * b (float tensors; others from b), in b's dtypes."""
    if set(a) != set(b):
        raise ValueError(f"the checkpoints hold different tensors ({len(set(a) ^ set(b))} differ)")
    out = {}
    for k, vb in b.items():
        va = a[k]
        if va.shape != vb.shape:
            raise ValueError(f"tensor {k}: shapes {tuple(va.shape)} and {tuple(vb.shape)} differ")
        if vb.is_floating_point():
            out[k] = ((1.0 - alpha) * va.double() + alpha * vb.double()).to(vb.dtype)
        else:
            out[k] = vb.clone()
    return out


def check_pair(oa: dict, ob: dict, pa, pb) -> None:
    """Refuse two checkpoints that interpolation cannot mix (other network, classes, view, input
    normalisation), in one line naming both files."""
    for field in ("config", "classes", "view", "norm"):
        if oa.get(field) != ob.get(field):
            raise ValueError(f"{pa} and {pb}: their {field} differ; only fine-tunings of one "
                             "checkpoint can be interpolated")


def choose_alpha(score: Callable[[float], float], budget: float, step: float = 0.05) -> tuple[float, list]:
    """The largest alpha on the grid 1, 1 - step, ..., 0 whose score is at least score(0) - budget
    (scores in points); alpha 0 (A itself) always qualifies. Returns (alpha, trials)."""
    base = score(0.0)
    trials = [{"alpha": 0.0, "score": base}]
    n = int(round(1.0 / step))
    for i in range(n, 0, -1):
        alpha = round(i * step, 6)
        s = score(alpha)
        trials.append({"alpha": alpha, "score": s})
        if s >= base - budget:
            return alpha, trials
    return 0.0, trials


def sim_validation_miou(obj: dict, benchmark: str = "sim-v2", max_val_frames: int | None = 64) -> float:
    """Validation mIoU (%) over the object classes on the benchmark's validation frames (its val
    split where it has one, else its train split's tail; at most 64, evenly spaced)."""
    import torch

    from dtsbench.projection import get_view
    from dtsbench.segmenters.dblidarnet import checkpoint as ckpt
    from dtsbench.train import evaluate_examples, iou_from_confusion, object_miou
    from dtsbench.train_data import benchmark_val_examples

    key = (benchmark, obj["view"]["name"], max_val_frames)
    if key not in _VAL:
        _VAL[key] = benchmark_val_examples(benchmark, get_view(obj["view"]["name"]), max_val_frames)
    model = ckpt.build_model(obj).float().eval()
    conf = evaluate_examples(model, _VAL[key], obj["norm"], len(obj["classes"]["names"]), torch.device("cpu"))
    return float(100 * object_miou(iou_from_confusion(conf)))


_VAL: dict = {}


def main(argv=None) -> int:
    import torch

    from dtsbench.segmenters.dblidarnet import checkpoint as ckpt
    from dtsbench.train_data import validation_split

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("a", type=Path, help="source-domain checkpoint (alpha 0)")
    ap.add_argument("b", type=Path, help="its fine-tuning (alpha 1)")
    ap.add_argument("--out", type=Path, required=True)
    group = ap.add_mutually_exclusive_group(required=True)
    group.add_argument("--alpha", type=float, help="weight of B")
    group.add_argument("--budget", type=float, help="points of sim validation mIoU A may lose (chooses alpha)")
    ap.add_argument("--benchmark", default="sim-v2")
    ap.add_argument("--json", type=Path, default=None, help="write the rule's trials here")
    args = ap.parse_args(argv)
    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    oa, ob = ckpt.load(args.a), ckpt.load(args.b)
    try:
        check_pair(oa, ob, args.a, args.b)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2

    def mixed(alpha: float) -> dict:
        return {**ob, "state_dict": interpolate(oa["state_dict"], ob["state_dict"], alpha)}

    trials = None
    if args.alpha is not None:
        if not 0.0 <= args.alpha <= 1.0:
            print("error: --alpha must be in [0, 1]", file=sys.stderr)
            return 2
        alpha = args.alpha
    else:
        def score(alpha: float) -> float:
            s = sim_validation_miou(mixed(alpha), args.benchmark)
            print(f"alpha {alpha:.2f}: {args.benchmark} validation mIoU {s:.2f}", file=sys.stderr, flush=True)
            return s

        alpha, trials = choose_alpha(score, args.budget)
    obj = mixed(alpha)
    meta = dict(ob.get("meta", {}))
    meta["interpolated"] = {"a": {"path": str(args.a), "sha256": ckpt.sha256(args.a)},
                            "b": {"path": str(args.b), "sha256": ckpt.sha256(args.b)},
                            "alpha": alpha, "rule": None if trials is None else
                            {"budget_points": args.budget, "benchmark": args.benchmark,
                             "split": validation_split(args.benchmark), "trials": trials}}
    # a new model: B's training state would resume the wrong weights
    ckpt.save_obj(args.out, {**ckpt.weights_only(obj), "meta": meta})
    print(f"wrote {args.out} (alpha {alpha:.2f})")
    if args.json is not None and trials is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.json.with_suffix(".tmp")
        tmp.write_text(json.dumps(meta["interpolated"], indent=1))
        os.replace(tmp, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
