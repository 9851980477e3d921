#!/usr/bin/env python
"""Time the readers and the projection on a real ~120k-point scan (not a test; prints medians).

    python scripts/bench_readers.py [--reps 50]

Wall time and the thread's CPU time (the latter is steadier on a shared machine).
Side by side in one loop (interleaved in a shuffled order, file cache warm): a bare ``numpy.fromfile`` of the .bin,
the SemanticKITTI reader's frame (scan + labels + label map + Scan record), the KITTI tracking
reader's frame with labels from the real boxes of label_02 sequence 0000 frame 0 (same scan,
written into a temporary tracking folder), and ``project`` into each view.
"""
from __future__ import annotations

import argparse
import random
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

import dtsbench
from dtsbench.projection import VIEWS, project
from dtsbench.sim.kitti_format import oxts_records, oxts_text

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
SEMKITTI = DATA / "semantickitti"
TRACKING = DATA / "kitti-tracking-labels" / "training"


def tracking_copy(tmp: Path, scan: Path) -> Path:
    split = tmp / "training"
    for sub in ("calib", "label_02", "oxts"):
        (split / sub).mkdir(parents=True)
    shutil.copy(TRACKING / "calib" / "0000.txt", split / "calib" / "0000.txt")
    shutil.copy(TRACKING / "label_02" / "0000.txt", split / "label_02" / "0000.txt")
    (split / "oxts" / "0000.txt").write_text(oxts_text(oxts_records(np.eye(4)[None])))
    (split / "velodyne" / "0000").mkdir(parents=True)
    shutil.copy(scan, split / "velodyne" / "0000" / "000000.bin")
    return tmp


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=50)
    args = ap.parse_args()
    scan = SEMKITTI / "sequences" / "00" / "velodyne" / "000000.bin"
    label = SEMKITTI / "sequences" / "00" / "labels" / "000000.label"
    if not scan.exists():
        raise SystemExit(f"{scan}: not found (the shared real data)")
    sk = dtsbench.open_dataset(SEMKITTI).sequence("00")
    with tempfile.TemporaryDirectory() as tmp:
        kt = dtsbench.open_dataset(tracking_copy(Path(tmp), scan)).sequence("0000")
        pts = np.fromfile(scan, dtype=np.float32).reshape(-1, 4)
        jobs = {
            "np.fromfile(.bin)": lambda: np.fromfile(scan, dtype=np.float32).reshape(-1, 4),
            "np.fromfile(.bin)+np.fromfile(.label)": lambda: (np.fromfile(scan, dtype=np.float32), np.fromfile(label, dtype=np.uint32)),
            "semantic_kitti frame (read+labels)": lambda: sk.frame(0),
            "kitti_tracking frame (read+box labels)": lambda: kt.frame(0),
            **{f"project {name} {v.height}x{v.width}": (lambda v=v: project(pts, v)) for name, v in VIEWS.items()},
            "semantic_kitti frame + project full": lambda: project(sk.frame(0).scan.points, "full"),
        }
        times = {k: [] for k in jobs}
        cpu = {k: [] for k in jobs}
        for job in jobs.values():  # warm up
            job()
        order = list(jobs)
        rng = random.Random(0)
        for _ in range(args.reps):
            rng.shuffle(order)  # no job always runs right after the same other one
            for k in order:
                job = jobs[k]
                t0, c0 = time.perf_counter(), time.thread_time()
                job()
                times[k].append(time.perf_counter() - t0)
                cpu[k].append(time.thread_time() - c0)
        f = kt.frame(0)
        labelled = {n: int((f.labels == i).sum()) for i, n in enumerate(dtsbench.OBJECTS.names)}
    base = statistics.median(times["np.fromfile(.bin)"])
    cbase = statistics.median(cpu["np.fromfile(.bin)"])
    print(f"scan {scan.name}: {len(pts):,} points; {args.reps} reps interleaved, medians")
    print(f"  {'':42s} {'wall':>9s} {'ratio':>7s}   {'thread CPU':>10s} {'ratio':>7s}")
    for k in times:
        med, cmed = statistics.median(times[k]), statistics.median(cpu[k])
        print(f"  {k:42s} {med * 1e3:6.3f} ms {med / base:6.2f}x   {cmed * 1e3:7.3f} ms {cmed / cbase:6.2f}x")
    print(f"  (tracking labels of that frame: {labelled}, ignore {int((f.labels < 0).sum()):,})")


if __name__ == "__main__":
    main()
