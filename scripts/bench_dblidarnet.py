"""Plain vs fast DBLiDARNet CPU inference, side by side in one run (median ms, max abs diff).

    python scripts/bench_dblidarnet.py [--repeats 7] [--threads 2] [--weights PATH]

Random weights with BatchNorm statistics perturbed away from identity (or a checkpoint's), random
normalised inputs, batch 1, float32. Runs the plain module and the fast runners alternately so
all see the same machine load, and reports medians, minima and the median of the per-repeat
ratios (on a machine shared with other jobs, one thread is both faster and steadier than two:
with two, every parallel op can wait a scheduler slice for its second thread).
"""
from __future__ import annotations

import argparse
import statistics
import time

import torch

from dtsbench.segmenters.dblidarnet_fast import FastDBLiDARNet
from dtsbench.segmenters.dblidarnet_net import build


def randomise_bn(model: torch.nn.Module, seed: int = 0) -> None:
    g = torch.Generator().manual_seed(seed)
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            n = m.num_features
            m.running_mean.copy_(torch.randn(n, generator=g) * 0.1)
            m.running_var.copy_(torch.rand(n, generator=g) + 0.5)
            m.weight.data.copy_(torch.rand(n, generator=g) + 0.5)
            m.bias.data.copy_(torch.randn(n, generator=g) * 0.1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=11)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--weights", default=None)
    ap.add_argument("--sizes", default="64x512,64x324")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    if args.weights:
        from dtsbench.segmenters import checkpoint

        model = checkpoint.build_model(checkpoint.load(args.weights), args.weights)
    else:
        torch.manual_seed(0)
        model = build()
        randomise_bn(model)
    model.eval()
    variants = {"fast": FastDBLiDARNet(model), "fast-all-folded": FastDBLiDARNet(model, fold_depthwise=True),
                "fast-bf16 (opt-in, not float32-exact)": FastDBLiDARNet(model, precision="bfloat16")}
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, batch 1, float32")
    for size in args.sizes.split(","):
        h, w = (int(v) for v in size.split("x"))
        x = torch.randn(1, 5, h, w)
        with torch.inference_mode():
            ref = model(x)
            outs = {k: f(x) for k, f in variants.items()}
            diffs = {k: float((o - ref).abs().max()) for k, o in outs.items()}
            agree = {k: float((o.argmax(1) == ref.argmax(1)).float().mean()) for k, o in outs.items()}
            times = {"plain": [], **{k: [] for k in variants}}
            for _ in range(args.repeats):
                t = time.perf_counter(); model(x); times["plain"].append(time.perf_counter() - t)
                for k, f in variants.items():
                    t = time.perf_counter(); f(x); times[k].append(time.perf_counter() - t)
        med = {k: statistics.median(v) * 1000 for k, v in times.items()}
        best = {k: min(v) * 1000 for k, v in times.items()}
        line = f"{h}x{w}: plain median {med['plain']:.0f} ms (min {best['plain']:.0f})"
        for k in variants:
            pair = statistics.median(p / f for p, f in zip(times["plain"], times[k]))
            line += (f" | {k} median {med[k]:.0f} ms (min {best[k]:.0f}): {med['plain'] / med[k]:.2f}x "
                     f"by medians, {pair:.2f}x median of paired runs, max|diff| {diffs[k]:.1e}, "
                     f"argmax agreement {100 * agree[k]:.2f} %")
        print(line + f" | max|logit| {float(ref.abs().max()):.2f}", flush=True)


if __name__ == "__main__":
    main()
