"""What per-object motion compensation buys the data association, on simulated data.

On the embedded benchmark (exact per-point instance ids), for consecutive scans it matches every
current point to the previous scan with ego-motion only (``motion="ego"``) and with per-object
motion compensation (``motion="object"``), and reports, for points on MOVING objects (instances
whose world-frame centroid moved more than --moving metres between the two scans), the share
whose match lands on the same instance (an unmatched point counts as a miss), and for points on
static objects and the background the share that keep their instance / stay background (to show
that the compensation does not disturb what does not move).

    python scripts/measure_object_motion.py [--frames 30] [--sequences 0000,0001] [--gate 0.5]
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from dtsbench.datasets.base import open_dataset
from dtsbench.fusers.association import DEFAULT_GATE, Associator
from dtsbench.sim.benchmark import DEFAULT_BENCHMARK


def moving_instances(prev, cur, inst_p, inst_c, threshold):
    """Instance ids present in both scans whose world-frame centroid moved > threshold metres."""
    ids = np.intersect1d(np.unique(inst_p[inst_p > 0]), np.unique(inst_c[inst_c > 0]))
    if ids.size == 0:
        return ids
    wp = prev.xyz.astype(np.float64) @ prev.pose[:3, :3].T + prev.pose[:3, 3]
    wc = cur.xyz.astype(np.float64) @ cur.pose[:3, :3].T + cur.pose[:3, 3]

    def centroids(w, inst):
        sel = np.isin(inst, ids)
        key = np.searchsorted(ids, inst[sel])
        cnt = np.bincount(key, minlength=ids.size)[:, None]
        return np.stack([np.bincount(key, w[sel, k], ids.size) for k in range(3)], 1) / np.maximum(cnt, 1)

    shift = np.linalg.norm(centroids(wp, inst_p) - centroids(wc, inst_c), axis=1)
    return ids[shift > threshold]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--benchmark", default=DEFAULT_BENCHMARK)
    ap.add_argument("--split", default="test")
    ap.add_argument("--sequences", default=None, help="comma-separated ids (default all)")
    ap.add_argument("--frames", type=int, default=30, help="scans per sequence")
    ap.add_argument("--gate", type=float, default=DEFAULT_GATE)
    ap.add_argument("--method", default="projection", choices=["projection", "kdtree"])
    ap.add_argument("--moving", type=float, default=0.3, help="metres between scans that count as moving")
    args = ap.parse_args(argv)
    from dtsbench.sim.benchmark import benchmark_path

    ds = open_dataset(benchmark_path(args.benchmark, args.split))
    seqs = args.sequences.split(",") if args.sequences else ds.sequences
    modes = ("ego", "object")
    tally = {m: {"moving": [0, 0], "static obj": [0, 0], "background": [0, 0]} for m in modes}
    secs = {m: [] for m in modes}
    moved_clusters, n_pairs = [], 0
    for sid in seqs:
        seq = ds.sequence(sid)
        frames = [seq.frame(i) for i in range(min(len(seq), args.frames))]
        if frames and frames[0].instances is None:
            print(f"sequence {sid}: no instance ids; skipped", file=sys.stderr)
            continue
        assoc = {m: Associator(gate=args.gate, motion=m, pose="data", method=args.method) for m in modes}
        for m in modes:
            assoc[m].step(frames[0].scan)
        for a, b in zip(frames, frames[1:]):
            n_pairs += 1
            mov = moving_instances(a.scan, b.scan, a.instances, b.instances, args.moving)
            on_moving = np.isin(b.instances, mov)
            on_static = (b.instances > 0) & ~on_moving
            bg = (b.instances == 0) & (b.labels == 0)
            for m in modes:
                t0 = time.perf_counter()
                match = assoc[m].step(b.scan)
                secs[m].append(time.perf_counter() - t0)
                got = np.where(match >= 0, a.instances[np.maximum(match, 0)], -1)
                same = got == b.instances
                for key, sel in (("moving", on_moving), ("static obj", on_static), ("background", bg)):
                    tally[m][key][0] += int(np.sum(same & sel))
                    tally[m][key][1] += int(np.sum(sel))
                if m == "object" and assoc[m].last_objects is not None:
                    moved_clusters.append(len(assoc[m].last_objects.moved))
    print(f"{args.benchmark}/{args.split}: {len(seqs)} sequences, {n_pairs} consecutive pairs, gate {args.gate} m, "
          f"{args.method} search; moving = centroid shift > {args.moving} m between scans\n")
    print(f"{'motion':8s} {'moving: same instance':>22s} {'static objects':>15s} {'background':>11s} {'median ms':>10s}")
    for m in modes:
        cells = []
        for key in ("moving", "static obj", "background"):
            hit, n = tally[m][key]
            cells.append(f"{100 * hit / max(n, 1):.1f}% of {n}")
        print(f"{m:8s} {cells[0]:>22s} {cells[1]:>15s} {cells[2]:>11s} {1e3 * np.median(secs[m]):10.1f}")
    if moved_clusters:
        print(f"\nobject mode moved {np.mean(moved_clusters):.1f} clusters per scan on average")
    return 0


if __name__ == "__main__":
    sys.exit(main())
