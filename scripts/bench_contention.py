"""Per-scan times of the in-process execution plans, with and without a competing CPU-bound job.

    python3 scripts/bench_contention.py [--frames 30] [--threads 2] [--plans serial,threads]
        [--segmenter dblidarnet] [--fuser none,bayes] [--segmenter-opt KEY=VALUE ...]
        [--data PATH] [--out docs/data/contention.json]

Times the bench of one sequence (``dtsbench.evaluation.bench.bench``, what ``dtsbench bench``
runs) with each plan of ``--plans``, each in a fresh process, three times in one go and
interleaved: quiet, beside a competing job of ``--threads`` busy processes (pure-Python spin
loops, as a CPU-bound job from someone else), and quiet again (a check that the machine stayed
comparable). The plans (``dtsbench.evaluation.plan``):

    serial   one scan at a time on one thread (``--workers 1``)
    free     one scan at a time on the cores nobody else is running on (``auto``'s plan for a
             segmenter that keeps state)
    threads  the next scans segmented at once, one thread each, one per usable core (``auto``'s
             plan in this process for a stateless segmenter)

Prints and writes the median ms of every stage, the wall clock per scan and the loaded / quiet
ratio of each (the docs check per-scan times grow by at most ``LIMIT`` with a 2-thread job on 2
cores), with the date, the machine and its load averages; ``scripts/docs_numbers.py`` puts them
on docs/scaling.md. Run it on an otherwise quiet machine: the "quiet" runs are only quiet if
nothing else runs.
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

LIMIT = 2.5
PLANS = ("serial", "free", "threads")


def make_plan(name: str):
    from dtsbench.evaluation.plan import SERIAL, Plan
    from dtsbench.runtime.threads import usable_cores

    return {"serial": SERIAL, "free": Plan("serial", 1, None),
            "threads": Plan("threads", usable_cores(), 1)}[name]


def child(spec: dict) -> None:
    """One bench with one plan, in this process: its result as JSON on stdout."""
    from dtsbench.cli.options import parse_fuser_opts, parse_fusers, parse_opts
    from dtsbench.evaluation.bench import bench

    fusers = parse_fusers(spec["fuser"])
    result = bench(data=spec["data"], segmenter=spec["segmenter"], fusers=fusers,
                   segmenter_opts=parse_opts(spec["segmenter_opt"], "--segmenter-opt"),
                   fuser_opts=parse_fuser_opts(None, fusers), frames=spec["frames"],
                   plan=make_plan(spec["plan"]))
    print(json.dumps(result))


def _spin(stop_at: float) -> None:
    x = 0
    while time.time() < stop_at:
        x = (x * 1103515245 + 12345) & 0xFFFFFFFF


def run(spec: dict) -> dict:
    p = subprocess.run([sys.executable, __file__, "--child", json.dumps(spec)], capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"bench ({spec['plan']}) failed: "
                 + (p.stderr.strip().splitlines()[-1] if p.stderr.strip() else str(p.returncode)))
    return json.loads(p.stdout.strip().splitlines()[-1])


def _rows(quiet: dict, loaded: dict, quiet2: dict) -> dict:
    """Stage -> quiet ms (before, after), loaded ms, ratio; plus the wall clock per scan."""
    def stages(r):
        out = {k: v["median_ms"] for k, v in r["stages"].items()}
        if r.get("wall_per_scan_ms") is not None:
            out["wall_per_scan"] = r["wall_per_scan_ms"]
        return out

    a, ld, b = stages(quiet), stages(loaded), stages(quiet2)
    return {k: {"quiet_ms": [a[k], b[k]], "loaded_ms": ld[k],
                "ratio": ld[k] / min(a[k], b[k]) if min(a[k], b[k]) > 0 else None} for k in a}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=30, help="scans timed per bench (after 2 warm-up scans)")
    ap.add_argument("--threads", type=int, default=2, help="busy processes of the competing job")
    ap.add_argument("--plans", default="serial,threads", help=f"plans to compare, comma-separated ({', '.join(PLANS)})")
    ap.add_argument("--segmenter", default="dblidarnet")
    ap.add_argument("--segmenter-opt", action="append", default=[])
    ap.add_argument("--fuser", default="none,bayes")
    ap.add_argument("--data", default=None, help="data set folder (default: the embedded benchmark's test split)")
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child is not None:
        child(json.loads(args.child))
        return
    plans = [p.strip() for p in args.plans.split(",") if p.strip()]
    unknown = [p for p in plans if p not in PLANS]
    if unknown or not plans:
        sys.exit(f"--plans: give some of {', '.join(PLANS)} (got {args.plans!r})")
    from dtsbench.runtime.machine import machine

    specs = {p: {"plan": p, "frames": args.frames, "segmenter": args.segmenter, "fuser": args.fuser,
                 "segmenter_opt": args.segmenter_opt, "data": args.data} for p in plans}
    before = machine()
    run({**specs[plans[0]], "frames": 2})   # warm: caches, the embedded benchmark, numba kernels
    quiet = {p: run(specs[p]) for p in plans}
    procs = [mp.Process(target=_spin, args=(time.time() + 3600,), daemon=True) for _ in range(args.threads)]
    for proc in procs:
        proc.start()
    try:
        time.sleep(1.0)
        loaded = {p: run(specs[p]) for p in plans}
    finally:
        for proc in procs:
            proc.terminate()
        for proc in procs:
            proc.join()
    quiet2 = {p: run(specs[p]) for p in plans}
    options = [f"--segmenter {args.segmenter}", f"--fuser {args.fuser}",
               *(f"--segmenter-opt {o}" for o in args.segmenter_opt), *([f"--data {args.data}"] if args.data else [])]
    result = {"date": datetime.now(timezone.utc).isoformat(timespec="seconds"), "machine_before": before,
              "machine_after": machine(), "competitor_threads": args.threads, "frames": args.frames,
              "bench_options": options, "limit": LIMIT, "plans": {}}
    for p in plans:
        rows = _rows(quiet[p], loaded[p], quiet2[p])
        result["plans"][p] = {"plan": quiet[p]["plan"], "scans": quiet[p]["scans"],
                              "points_median": quiet[p]["points_median"], "stages": rows,
                              "end_to_end_ratio": rows["end_to_end"]["ratio"],
                              "wall_ratio": rows.get("wall_per_scan", {}).get("ratio")}
        print(f"{p}: {quiet[p]['plan']}")
        for k, r in rows.items():
            print(f"  {k:16s} quiet {r['quiet_ms'][0]:9.2f} / {r['quiet_ms'][1]:9.2f} ms   loaded {r['loaded_ms']:9.2f} ms"
                  f"   x{r['ratio']:.2f}" if r["ratio"] else f"  {k:16s} -")
    print(f"load before {before['load_1_5_15']}, after {result['machine_after']['load_1_5_15']}")
    if args.out:
        from dtsbench.runtime.atomic import atomic_write_text

        args.out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(args.out, json.dumps(result, indent=1) + "\n")
        print(f"wrote {args.out}")


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    main()
