"""Benchmark data association (+ the Bayes update) on real consecutive KITTI scans, side by side.

For each consecutive pair of the SemanticKITTI folder in ../shared/data (real scans, real poses)
it times, in one run and interleaved:
  kdtree      scipy cKDTree built on the previous scan (moved into the current frame) + query,
              the exact reference;
  projection  ``associate(..., method="projection")`` for each (window, layers) setting;
  bayes update  a full ``BayesFuser.update`` (association + filter update), with ego-motion
              only and with per-object motion compensation (the default);
and reports how the fast matches compare with the exact nearest neighbour within the gate:
  index agree   same previous point (or both unmatched);
  dist agree    a match as close as the exact one to 1 cm (ties and near-ties count), or both
                unmatched;
  label agree   on labelled pairs, the matched previous point has the exact match's label
                (SemanticKITTI's 19 classes) — what a fuser carries over.

    python scripts/bench_association.py [--repeat 7] [--gate 0.5] [--json out.json]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from dtsbench.datasets.base import open_dataset
from dtsbench.fusers.association import DEFAULT_GATE, associate, relative_pose, transform
from dtsbench.fusers.bayes import BayesFuser

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "semantickitti"
CONFIGS = [((3, 5), 2), ((3, 5), 1), ((3, 3), 1), ((3, 7), 1), ((3, 7), 2), ((5, 9), 2)]


def _time(fn, repeat):
    out, ts = None, []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return out, ts


def kdtree_query(prev, cur, gate):
    from scipy.spatial import cKDTree

    px, py, pz = transform(prev.xyz, relative_pose(prev, cur))
    tree = cKDTree(np.stack([px, py, pz], 1))
    d, i = tree.query(cur.xyz, distance_upper_bound=gate)
    ok = np.isfinite(d)
    return np.where(ok, i, -1), np.where(ok, d, np.inf)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=DATA)
    ap.add_argument("--repeat", type=int, default=7, help="timed runs per pair and method")
    ap.add_argument("--gate", type=float, default=DEFAULT_GATE)
    ap.add_argument("--json", type=Path, default=None, help="also write the figures here")
    args = ap.parse_args(argv)
    if not args.data.is_dir():
        print(f"bench_association: {args.data}: not found", file=sys.stderr)
        return 2
    seq = open_dataset(args.data, classes="semantic-kitti-19").sequence("00")
    frames = [seq.frame(i) for i in range(len(seq))]
    times: dict[str, list[float]] = {"kdtree": []}
    stats: dict[str, dict[str, list[float]]] = {}
    n_points = []
    for a, b in zip(frames, frames[1:]):
        prev, cur = a.scan, b.scan
        n_points.append(len(cur))
        (ref, refd), ts = _time(lambda: kdtree_query(prev, cur, args.gate), args.repeat)
        times["kdtree"] += ts
        for window, layers in CONFIGS:
            key = f"projection {window[0]}x{window[1]} x{layers}"
            (m, d2), ts = _time(lambda: associate(prev, cur, gate=args.gate, window=window, layers=layers,
                                                  return_distance=True), args.repeat)
            times.setdefault(key, []).extend(ts)
            st = stats.setdefault(key, {"index agree": [], "dist agree": [], "label agree": [], "matched": []})
            st["index agree"].append(float(np.mean(m == ref)))
            close = (m >= 0) & (ref >= 0) & (np.sqrt(d2) <= refd + 0.01)
            st["dist agree"].append(float(np.mean((m == ref) | close)))
            st["matched"].append(float(np.mean(m >= 0)))
            if a.labels is not None:
                both = (m >= 0) & (ref >= 0)
                st["label agree"].append(float(np.mean(a.labels[m[both]] == a.labels[ref[both]])))
        stats.setdefault("kdtree", {"matched": []})["matched"].append(float(np.mean(ref >= 0)))
        probs = np.random.default_rng(0).dirichlet(np.ones(4), len(cur)).astype(np.float32)
        for key, motion in (("bayes update, motion=ego", "ego"), ("bayes update, motion=object", "object")):
            fuser = BayesFuser(motion=motion)
            fuser.update(prev, np.random.default_rng(1).dirichlet(np.ones(4), len(prev)).astype(np.float32))
            state = (fuser.logodds, fuser.associator._prev)

            def one_update():
                fuser.logodds, fuser.associator._prev = state
                return fuser.update(cur, probs)

            _, ts = _time(one_update, args.repeat)
            times.setdefault(key, []).extend(ts)
    kd = float(np.median(times["kdtree"]))
    print(f"{len(frames) - 1} consecutive pairs of real KITTI scans (sequence 00), "
          f"{int(np.mean(n_points))} points per scan on average, gate {args.gate} m, "
          f"{args.repeat} runs each, interleaved\n")
    print(f"{'method':28s} {'median ms':>9s} {'speed-up':>8s} {'index agree':>11s} {'dist agree':>10s} "
          f"{'label agree':>11s} {'matched':>8s}")
    rows = {}
    for key, ts in times.items():
        med = float(np.median(ts)) * 1e3
        st = stats.get(key, {})
        cells = [f"{100 * np.mean(st[k]):.2f}%" if st.get(k) else "-"
                 for k in ("index agree", "dist agree", "label agree", "matched")]
        print(f"{key:28s} {med:9.1f} {kd * 1e3 / med:7.1f}x {cells[0]:>11s} {cells[1]:>10s} {cells[2]:>11s} {cells[3]:>8s}")
        rows[key] = {"median_ms": med, "speedup_vs_kdtree": kd * 1e3 / med,
                     **{k: float(np.mean(v)) for k, v in st.items() if v}}
    if args.json:
        tmp = args.json.with_suffix(args.json.suffix + ".tmp")
        tmp.write_text(json.dumps({"gate": args.gate, "pairs": len(frames) - 1, "rows": rows}, indent=2))
        tmp.replace(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
