"""DBLiDARNet's CPU inference backends timed side by side, alternately (all see the same machine
load), on a random input of each size, batch 1 (``dtsbench bench --backends``).
"""
from __future__ import annotations

import resource
import statistics
import time
from typing import Callable, Mapping

import torch


def default_runners(model: torch.nn.Module) -> dict[str, Callable[[torch.Tensor], torch.Tensor]]:
    """The segmenter's CPU backends for ``model`` (eval mode): fast (torch ops), fast-numba."""
    from dtsbench.segmenters.dblidarnet.fast import FastDBLiDARNet
    return {"fast": FastDBLiDARNet(model), "fast-numba": FastDBLiDARNet(model, kernels="numba")}


def compare_backends(model: torch.nn.Module, sizes: list[tuple[int, int]], *, repeats: int = 11,
                     runners: Mapping[str, Callable] | None = None, seed: int = 0,
                     time_plain: bool = True) -> list[dict]:
    """One row per (size, runner), plain first: {"size", "runner", "median_ms", "min_ms",
    "ratio_vs_plain", "max_abs_diff", "argmax_agreement", "page_faults", "max_abs_logit", "repeats"}.
    ``time_plain=False``: the plain module is run once for the reference outputs but not timed
    (no plain row, ``ratio_vs_plain`` None): what ``backend=auto`` needs, in a fraction of the time."""
    model = model.eval()
    runners = dict(default_runners(model) if runners is None else runners)
    channels = model.conv_0.in_channels
    g = torch.Generator().manual_seed(seed)
    rows = []
    for h, w in sizes:
        x = torch.randn(1, channels, h, w, generator=g)
        with torch.inference_mode():
            ref = model(x)
            outs = {k: f(x) for k, f in runners.items()}
            every = {"plain": model, **runners} if time_plain else dict(runners)
            times: dict[str, list[float]] = {k: [] for k in every}
            faults = {k: 0 for k in every}
            for _ in range(max(1, int(repeats))):
                for k, f in every.items():
                    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
                    t = time.perf_counter()
                    f(x)
                    times[k].append(time.perf_counter() - t)
                    faults[k] += resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0
        for k in every:
            out = ref if k == "plain" else outs[k]
            rows.append({
                "size": f"{h}x{w}", "runner": k,
                "median_ms": statistics.median(times[k]) * 1e3, "min_ms": min(times[k]) * 1e3,
                "ratio_vs_plain": (statistics.median(p / q for p, q in zip(times["plain"], times[k]))
                                   if "plain" in times else None),
                "max_abs_diff": float((out - ref).abs().max()),
                "argmax_agreement": float((out.argmax(1) == ref.argmax(1)).float().mean()),
                "page_faults": faults[k] // len(times[k]),
                "max_abs_logit": float(ref.abs().max()),
                "repeats": len(times[k]),
            })
    return rows
