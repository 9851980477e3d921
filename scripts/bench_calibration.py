"""One class's sweep of ``fit_offsets``, the full arg-max per trial against the fixed best rival,
side by side, quiet and beside a competing CPU-bound process.

    python3 scripts/bench_calibration.py [--pixels 2500000] [--repeat 3] [--out docs/data/bench_calibration.json]

Both ways score the same 60 trial offsets of one class on the same synthetic logits (P x 4,
float32; about as many pixels as the 400 frames of the sim-v2 val split): "argmax" is
``calibration.iou_at`` per trial (what ``fit_offsets`` did before 2026-12-18), "rival" is
``calibration._iou_trying`` after one ``_rival`` per class (what it does now). The IoU of every
trial is checked equal. Each is timed ``--repeat`` times, interleaved, quiet and then with a
competitor of two busy processes (pure-Python spin loops), and the median is kept. Writes the
date, the machine and its load averages with the times. Run it on an otherwise quiet machine.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from dtsbench.runtime.machine import machine

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_contention import _spin  # noqa: E402  (the same competitor as the other speed figures)


def sweeps(logits, labels, k: int, grid):
    from dtsbench.training.calibration import _iou_trying, _rival, iou_at

    b = np.zeros(logits.shape[1])

    def argmax_way():
        out = []
        for g in grid:
            trial = b.copy()
            trial[k] = g
            out.append(iou_at(logits, labels, trial))
        return out

    def rival_way():
        other, top = _rival(logits, b, k)
        return [_iou_trying(logits, labels, k, g, other, top) for g in grid]

    return argmax_way, rival_way


def timed(fn) -> float:
    t = time.perf_counter()
    fn()
    return time.perf_counter() - t


def main(argv=None) -> int:
    from dtsbench.runtime.atomic import atomic_write_text

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pixels", type=int, default=2_500_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    labels = rng.choice(4, args.pixels, p=[0.8, 0.17, 0.02, 0.01])
    logits = rng.normal(0, 1.5, (args.pixels, 4)).astype(np.float32)
    logits[np.arange(args.pixels), labels] += 2.0
    grid = [g for g in np.round(np.arange(-30, 31) * 0.1, 6) if g != 0.0]
    argmax_way, rival_way = sweeps(logits, labels, 2, grid)
    for a, b in zip(argmax_way(), rival_way()):        # the same IoU for every trial
        np.testing.assert_array_equal(a, b)
    load_before = os.getloadavg()
    res = {}
    for mode in ("quiet", "loaded"):
        procs = []
        if mode == "loaded":
            stop = time.time() + 3600
            procs = [mp.Process(target=_spin, args=(stop,), daemon=True) for _ in range(2)]
            for p in procs:
                p.start()
            time.sleep(1.0)
        try:
            ta, tr = [], []
            for _ in range(args.repeat):
                ta.append(timed(argmax_way))
                tr.append(timed(rival_way))
        finally:
            for p in procs:
                p.terminate()
        res[mode] = {"argmax_s": round(float(np.median(ta)), 3), "rival_s": round(float(np.median(tr)), 3),
                     "ratio": round(float(np.median(ta) / np.median(tr)), 2)}
        print(f"{mode}: full arg-max {res[mode]['argmax_s']:.2f} s, fixed rival {res[mode]['rival_s']:.2f} s "
              f"per sweep of {len(grid)} trials over {args.pixels:,} pixels: {res[mode]['ratio']:.2f}x")
    record = {"date": datetime.now(timezone.utc).isoformat(timespec="seconds"), "machine": machine(),
              "load_before": [round(x, 2) for x in load_before], "pixels": args.pixels,
              "trials": len(grid), "repeat": args.repeat, "competitor": "2 busy processes", **res}
    if args.out is not None:
        atomic_write_text(args.out, json.dumps(record, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT))
    sys.exit(main())
