"""Benchmark data association (+ the Bayes update) on real consecutive KITTI scans, side by side.

For each consecutive pair of the SemanticKITTI folder in ../shared/data (real scans, real poses)
it times, in one run and interleaved, on the same moved previous scan:
  kdtree      scipy cKDTree built on the previous scan (moved into the current frame) + query
              with the gate: the exact reference;
  projection  ``associate(..., method="projection")``: the compiled exact grid search (the
              default), on all numba threads and on one;
  fast        ``associate(..., method="fast")``: the same search without the proofs, on all
              threads and on one;
  bayes update  a full ``BayesFuser.update`` (association + filter update + scores), with
              ego-motion only and with per-object motion compensation (the fusers' default);
and reports how each method's matches compare with the exact nearest neighbour within the gate:
  index agree   same previous point as the cKDTree, or both unmatched;
  dist agree    same index, or a match at the same distance to 1e-6 m (ties), or both unmatched;
  match agree   matched / unmatched as the cKDTree says.
Numba compiles on first use: the script warms up first (the figures exclude compilation) and
states the first-call time in a fresh process with an empty numba cache.

    python scripts/bench_association.py [--repeat 7] [--gate 0.5] [--json out.json]
"""
from __future__ import annotations

import argparse
import copy
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numba
import numpy as np

from dtsbench.datasets.base import open_dataset
from dtsbench.fusers.association import DEFAULT_GATE, associate, relative_pose, transform
from dtsbench.fusers.bayes import BayesFuser

DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "semantickitti"

_COLD = """
import time, numpy as np
t0 = time.perf_counter()
from dtsbench.fusers import nn_search
a = np.random.default_rng(0).normal(size=(1000, 3)).astype(np.float32) * 10
nn_search.nearest_within(a, a, 0.5)
nn_search.transform_points(a, np.eye(4))
print(time.perf_counter() - t0)
"""


def _time(fn, repeat):
    out, ts = None, []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        ts.append(time.perf_counter() - t0)
    return out, ts


def kdtree_query(prev, cur, gate):
    from scipy.spatial import cKDTree

    px, py, pz = transform(prev.points, relative_pose(prev, cur))
    tree = cKDTree(np.stack([px, py, pz], 1))
    d, i = tree.query(cur.xyz, distance_upper_bound=np.nextafter(gate, np.inf))
    ok = np.isfinite(d) & (d <= gate)
    return np.where(ok, i, -1), np.where(ok, d, np.inf)


def cold_compile_seconds() -> float | None:
    """Seconds of import + first calls in a fresh interpreter with an empty numba cache."""
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, NUMBA_CACHE_DIR=tmp)
        r = subprocess.run([sys.executable, "-c", _COLD], env=env, capture_output=True, text=True)
    try:
        return float(r.stdout.strip().splitlines()[-1])
    except (ValueError, IndexError):
        return None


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
    cold = cold_compile_seconds()
    seq = open_dataset(args.data, classes="semantic-kitti-19").sequence("00")
    frames = [seq.frame(i) for i in range(len(seq))]
    t0 = time.perf_counter()
    associate(frames[0].scan, frames[1].scan, gate=args.gate)  # warm-up (loads or compiles)
    warm = time.perf_counter() - t0
    times: dict[str, list[float]] = {"kdtree": []}
    stats: dict[str, dict[str, list[float]]] = {}
    n_points = []
    for a, b in zip(frames, frames[1:]):
        prev, cur = a.scan, b.scan
        n_points.append(len(cur))
        (ref, refd), ts = _time(lambda: kdtree_query(prev, cur, args.gate), args.repeat)
        times["kdtree"] += ts
        threads = numba.get_num_threads()
        for method in ("projection", "fast"):
            for nt in (threads, 1):
                key = method if nt == threads else f"{method}, 1 thread"
                numba.set_num_threads(nt)
                (m, d2), ts = _time(lambda: associate(prev, cur, gate=args.gate, method=method,
                                                      return_distance=True), args.repeat)
                numba.set_num_threads(threads)
                times.setdefault(key, []).extend(ts)
                if key != method:
                    continue
                st = stats.setdefault(method, {"index agree": [], "dist agree": [], "match agree": [],
                                               "matched": []})
                st["index agree"].append(float(np.mean(m == ref)))
                both = (m >= 0) & (ref >= 0)
                tie = np.zeros(len(m), bool)
                tie[both] = np.abs(np.sqrt(d2[both].astype(np.float64)) - refd[both]) <= 1e-6
                st["dist agree"].append(float(np.mean((m == ref) | tie)))
                st["match agree"].append(float(np.mean((m >= 0) == (ref >= 0))))
                st["matched"].append(float(np.mean(m >= 0)))
        stats.setdefault("kdtree", {"matched": []})["matched"].append(float(np.mean(ref >= 0)))
        probs = np.random.default_rng(0).dirichlet(np.ones(4), len(cur)).astype(np.float32)
        for key, motion in (("bayes update, motion=ego", "ego"), ("bayes update, motion=object", "object")):
            base = BayesFuser(motion=motion)
            base.update(prev, np.random.default_rng(1).dirichlet(np.ones(4), len(prev)).astype(np.float32))

            def one_update():  # from the same state every time (update replaces, never mutates, it)
                f = copy.copy(base)
                f.associator = copy.copy(base.associator)
                return f.update(cur, probs)

            _, ts = _time(one_update, args.repeat)
            times.setdefault(key, []).extend(ts)
    kd = float(np.median(times["kdtree"]))
    print(f"numba threads: {numba.get_num_threads()} ({numba.threading_layer()} layer); the rows "
          f"without a thread count use them all")
    print(f"{len(frames) - 1} consecutive pairs of real KITTI scans (sequence 00, real poses), "
          f"{int(np.mean(n_points))} points per scan on average, gate {args.gate} m, "
          f"{args.repeat} runs each, interleaved")
    print(f"numba first call: {cold:.1f} s in a fresh process with an empty cache (compilation), "
          f"{warm:.2f} s here (cache load or compile); excluded from the timings\n"
          if cold is not None else f"numba warm-up: {warm:.2f} s (excluded)\n")
    print(f"{'method':28s} {'median ms':>9s} {'vs kdtree':>9s} {'index agree':>11s} {'dist agree':>10s} "
          f"{'match agree':>11s} {'matched':>8s}")
    rows = {}
    for key, ts in times.items():
        med = float(np.median(ts)) * 1e3
        st = stats.get(key, {})
        cells = [f"{100 * np.mean(st[k]):.3f}%" if st.get(k) else "-"
                 for k in ("index agree", "dist agree", "match agree", "matched")]
        print(f"{key:28s} {med:9.1f} {kd * 1e3 / med:8.1f}x {cells[0]:>11s} {cells[1]:>10s} "
              f"{cells[2]:>11s} {cells[3]:>8s}")
        rows[key] = {"median_ms": med, "speedup_vs_kdtree": kd * 1e3 / med,
                     **{k: float(np.mean(v)) for k, v in st.items() if v}}
    if args.json:
        tmp = args.json.with_suffix(args.json.suffix + ".tmp")
        tmp.write_text(json.dumps({"gate": args.gate, "pairs": len(frames) - 1, "cold_compile_s": cold,
                                   "rows": rows}, indent=2))
        tmp.replace(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
