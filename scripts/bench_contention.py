"""Per-scan times with and without a competing CPU-bound process, measured side by side.

    python3 scripts/bench_contention.py [--frames 30] [--threads 2] [--modes 0,2]
        [--out docs/data/contention.json]
        [-- extra dtsbench bench options, e.g. --fuser none,bayes --segmenter-opt backend=fast]

Runs ``dtsbench bench --json`` for every ``--segment-workers`` value of ``--modes`` (0: the stages
one after another on the free cores; 2: two scans segmented at once, one thread each), each three
times in one go and interleaved: quiet, with a competing process of ``--threads`` busy threads
(pure-Python spin loops in separate processes, one per thread, as a CPU-bound job from someone
else), and quiet again (a check that the machine stayed comparable). Prints and writes the
median ms of every stage, the wall clock per scan, and the loaded / quiet ratio of each (issue
15: per-scan times may grow by at most 2.5x with a 2-thread competitor on 2 cores). The top-level
``stages`` are the first mode's. Writes the date, the machine and its load averages. Run it on
an otherwise quiet machine: the "quiet" runs are only quiet if nothing else runs.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import subprocess
import sys
import time
from datetime import datetime, timezone
from pathlib import Path


def _spin(stop_at: float) -> None:
    x = 0
    while time.time() < stop_at:
        x = (x * 1103515245 + 12345) & 0xFFFFFFFF


def bench(frames: int, extra: list[str]) -> dict:
    p = subprocess.run([sys.executable, "-m", "dtsbench.cli", "bench", "--frames", str(frames), "--json", *extra],
                       capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"bench failed: {p.stderr.strip().splitlines()[-1] if p.stderr.strip() else p.returncode}")
    return json.loads(p.stdout)


def _rows(quiet: dict, loaded: dict, quiet2: dict) -> dict:
    """Stage -> quiet ms (before, after), loaded ms, ratio; plus the wall clock per scan."""
    def stages(r):
        out = {k: v["median_ms"] for k, v in r["stages"].items()}
        if r.get("wall_per_scan_ms") is not None:
            out["wall_per_scan"] = r["wall_per_scan_ms"]
        return out

    a, ld, b = stages(quiet), stages(loaded), stages(quiet2)
    rows = {}
    for k in a:
        q = [a[k], b[k]]
        rows[k] = {"quiet_ms": q, "loaded_ms": ld[k], "ratio": ld[k] / min(q) if min(q) > 0 else None}
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--threads", type=int, default=2, help="busy threads of the competing job")
    ap.add_argument("--modes", default="0,2", help="--segment-workers values to compare (comma list)")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("extra", nargs="*", help="options passed to dtsbench bench (after --)")
    args = ap.parse_args()
    from dtsbench.runtime.machine import machine

    modes = [int(m) for m in args.modes.split(",") if m.strip()]
    opts = {m: [*args.extra, "--segment-workers", str(m)] for m in modes}
    before = machine()
    bench(2, opts[modes[0]])  # warm: caches, the embedded benchmark, numba kernels
    quiet = {m: bench(args.frames, opts[m]) for m in modes}
    procs = [mp.Process(target=_spin, args=(time.time() + 3600,), daemon=True) for _ in range(args.threads)]
    for p in procs:
        p.start()
    try:
        time.sleep(1.0)
        loaded = {m: bench(args.frames, opts[m]) for m in modes}
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            p.join()
    quiet2 = {m: bench(args.frames, opts[m]) for m in modes}
    per_mode = {str(m): _rows(quiet[m], loaded[m], quiet2[m]) for m in modes}
    first = per_mode[str(modes[0])]
    result = {"date": datetime.now(timezone.utc).isoformat(timespec="seconds"), "machine_before": before,
              "machine_after": machine(), "competitor_threads": args.threads, "frames": args.frames,
              "bench_options": args.extra, "stages": first, "limit": 2.5,
              "end_to_end_ratio": first["end_to_end"]["ratio"],
              "modes": {m: {"segment_workers": int(m), "stages": rows,
                            "end_to_end_ratio": rows["end_to_end"]["ratio"],
                            "wall_ratio": rows.get("wall_per_scan", {}).get("ratio")}
                        for m, rows in per_mode.items()}}
    for m, rows in per_mode.items():
        print(f"--segment-workers {m}")
        for k, r in rows.items():
            print(f"  {k:16s} quiet {r['quiet_ms'][0]:9.2f} / {r['quiet_ms'][1]:9.2f} ms   loaded {r['loaded_ms']:9.2f} ms"
                  f"   x{r['ratio']:.2f}" if r["ratio"] else f"  {k:16s} -")
    print(f"load before {before['load_1_5_15']}, after {result['machine_after']['load_1_5_15']}")
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(result, indent=1) + "\n")
        print(f"wrote {args.out}")


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    main()
