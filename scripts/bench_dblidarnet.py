"""Plain vs fast DBLiDARNet CPU inference, side by side in one run (median ms, max abs diff).

    python scripts/bench_dblidarnet.py [--repeats 11] [--threads 1] [--weights PATH] [--bf16] [--onnx]

Random weights with BatchNorm statistics perturbed away from identity (or a checkpoint's), random
normalised inputs, batch 1, float32. Runs the plain module and the fast runners alternately so
all see the same machine load, and reports medians, minima and the median of the per-repeat
ratios. "fast" is the default runner (torch ops), "fast-numba" the one with numba kernels;
``--onnx`` adds ONNX Runtime on the exported plain graph, ``--bf16`` the opt-in bfloat16 runner.
On a machine shared with other jobs, one thread is both faster and steadier than two: with two,
every parallel op can wait a scheduler slice for its second thread.

Page faults: with glibc's default malloc, the plain module's large activations (up to 48 MB at
64x512) are fresh mmaps on every call, about 480,000 minor page faults (2 GB first-touched) a
call, a large share of its time; the fast runners keep their buffers and fault nothing. The
script prints the faults a call of each runner. The plain module without that cost (malloc never
mmaps or trims: ``GLIBC_TUNABLES=glibc.malloc.mmap_max=0:glibc.malloc.trim_threshold=4000000000``)
is the stricter baseline. The ``--onnx`` export also changes the heap so that the plain module
faults less afterwards: with ``--onnx`` its plain figure lies between the two.
"""
from __future__ import annotations

import argparse

import torch

from dtsbench.segmenters.dblidarnet.fast import FastDBLiDARNet
from dtsbench.segmenters.dblidarnet.net import build
from dtsbench.segmenters.dblidarnet.speed import compare_backends, default_runners


def randomise_bn(model: torch.nn.Module, seed: int = 0) -> None:
    g = torch.Generator().manual_seed(seed)
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            n = m.num_features
            m.running_mean.copy_(torch.randn(n, generator=g) * 0.1)
            m.running_var.copy_(torch.rand(n, generator=g) + 0.5)
            m.weight.data.copy_(torch.rand(n, generator=g) + 0.5)
            m.bias.data.copy_(torch.randn(n, generator=g) * 0.1)


def onnx_variant(model: torch.nn.Module, sizes: list[str], threads: int) -> dict:
    """{"onnxruntime (plain graph)": run(x)}: the plain module exported per input size and run by
    ONNX Runtime's CPU provider with all graph optimisations, ``threads`` intra-op threads."""
    import os
    import tempfile

    import onnxruntime as ort

    opts = ort.SessionOptions()
    opts.intra_op_num_threads = threads
    opts.inter_op_num_threads = 1
    opts.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    sessions = {}
    with tempfile.TemporaryDirectory() as tmp:
        for size in sizes:
            h, w = (int(v) for v in size.split("x"))
            path = os.path.join(tmp, f"{h}x{w}.onnx")
            torch.onnx.export(model, (torch.randn(1, 5, h, w),), path, input_names=["x"],
                              output_names=["logits"], opset_version=17, dynamo=False)
            sessions[(h, w)] = ort.InferenceSession(path, opts, providers=["CPUExecutionProvider"])

    def run(x: torch.Tensor) -> torch.Tensor:
        sess = sessions[tuple(x.shape[-2:])]
        return torch.from_numpy(sess.run(None, {"x": x.numpy()})[0])

    return {"onnxruntime (plain graph)": run}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeats", type=int, default=11)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--weights", default=None)
    ap.add_argument("--sizes", default="64x512,64x324")
    ap.add_argument("--bf16", action="store_true", help="also time the opt-in bfloat16 runner")
    ap.add_argument("--onnx", action="store_true",
                    help="also time ONNX Runtime on the exported plain graph (needs onnxruntime, onnx)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    if args.weights:
        from dtsbench.segmenters.dblidarnet import checkpoint

        model = checkpoint.build_model(checkpoint.load(args.weights), args.weights)
    else:
        torch.manual_seed(0)
        model = build()
        randomise_bn(model)
    model.eval()
    variants = default_runners(model)
    if args.bf16:
        variants["fast-bf16 (opt-in, not float32-exact)"] = FastDBLiDARNet(model, precision="bfloat16")
    if args.onnx:
        variants.update(onnx_variant(model, args.sizes.split(","), args.threads))
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, batch 1, float32")
    sizes = [tuple(int(v) for v in size.split("x")) for size in args.sizes.split(",")]
    for row in compare_backends(model, sizes, repeats=args.repeats, runners=variants):
        if row["runner"] == "plain":
            print(f"{row['size']}: plain median {row['median_ms']:.0f} ms (min {row['min_ms']:.0f}), "
                  f"{row['page_faults']} page faults a call, max|logit| {row['max_abs_logit']:.2f}")
            continue
        print(f"  {row['runner']}: median {row['median_ms']:.0f} ms (min {row['min_ms']:.0f}): "
              f"{row['ratio_vs_plain']:.2f}x median of paired runs, max|diff| {row['max_abs_diff']:.1e}, "
              f"argmax agreement {100 * row['argmax_agreement']:.2f} %, {row['page_faults']} page faults a call",
              flush=True)


if __name__ == "__main__":
    main()
