#!/usr/bin/env python3
"""Does reading a ROS bag keep memory flat? Peak RSS of the rosbag reader against the bag's size.

Writes bags of growing size (default 64 MiB, 256 MiB and 1 GiB; ROS 2 MCAP, and ROS 1 at the
largest size) from the real SemanticKITTI 00 scans in ../shared/data, repeated with their poses
advancing as /tf, then reads each one back message by message through ``dtsbench.open_dataset``
in a fresh Python process and records that process's resident memory after its imports and the
highest one sampled after each scan. A streamed reader's stays flat as the bag grows; one that
loads the bag would grow with it (the control run, which holds the bag's bytes first, shows it).

    python3 scripts/bench_rosbag.py                       # -> runs/bench_rosbag.json
    python3 scripts/bench_rosbag.py --sizes-mb 32,128 --out /tmp/b.json --keep /tmp/bags

The bags go to a temporary folder (removed afterwards unless --keep). Needs the ``ros`` group.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SEMKITTI = ROOT.parent / "shared" / "data" / "semantickitti"

CHILD = r"""
import json, resource, sys, time
from pathlib import Path
import numpy as np
import dtsbench
from dtsbench.datasets import rosbag  # noqa: F401 (imports counted in the baseline)
import rosbags.highlevel  # noqa: F401


def rss_mib():
    for line in open("/proc/self/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


base_peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
base = rss_mib()
hold = None
if sys.argv[2] == "control":  # what a reader that loads the bag would cost: its bytes in memory
    p = Path(sys.argv[1])
    hold = [f.read_bytes() for f in ([p] if p.is_file() else sorted(p.rglob("*"))) if f.is_file()]
t = time.perf_counter()
ds = dtsbench.open_dataset(sys.argv[1])
n = pts = 0
check = 0.0
high = rss_mib()
for seq_id in ds.sequences:
    seq = ds.sequence(seq_id)
    for i in range(len(seq)):
        f = seq.frame(i)
        n += 1
        pts += len(f.scan)
        check += float(f.scan.points[:, 0].sum()) + float(f.scan.pose[0, 3])
        high = max(high, rss_mib())
print(json.dumps({"scans": n, "points": pts, "seconds": time.perf_counter() - t,
                  "rss_after_imports_mib": base, "max_rss_while_reading_mib": high,
                  "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "peak_rss_after_imports_mib": base_peak, "checksum": check}))
"""


def scans_for(size_bytes: int):
    """Real SemanticKITTI 00 scans, repeated (poses driving on) until about ``size_bytes`` of points."""
    import dtsbench
    from dtsbench.scan import Scan

    seq = dtsbench.open_dataset(SEMKITTI).sequence("00")
    frames = [seq.frame(i) for i in range(len(seq))]
    step = frames[-1].scan.pose @ np.linalg.inv(frames[0].scan.pose)  # one lap of the 10 scans
    written, k = 0, 0
    while written < size_bytes:
        f = frames[k % len(frames)]
        lap = np.linalg.matrix_power(step, k // len(frames))
        yield Scan(f.scan.points, lap @ f.scan.pose, 0.1 * k, "00", k)
        written += f.scan.points.nbytes
        k += 1


def bag_size(path: Path) -> int:
    if path.is_file():
        return path.stat().st_size
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def measure(path: Path, mode: str = "stream") -> dict:
    out = subprocess.run([sys.executable, "-c", CHILD, str(path), mode], capture_output=True, text=True, cwd=ROOT)
    if out.returncode != 0:
        raise SystemExit(f"reading {path} failed:\n{out.stderr}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes-mb", default="64,256,1024", help="bag sizes in MiB of points, comma-separated")
    ap.add_argument("--ros1-at-largest", action=argparse.BooleanOptionalAction, default=True,
                    help="also a ROS 1 .bag at the largest size")
    ap.add_argument("--control", action=argparse.BooleanOptionalAction, default=True,
                    help="also a control run at the largest size that holds the bag's bytes in memory first "
                         "(shows what the measurement sees when a reader does not stream)")
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "bench_rosbag.json")
    ap.add_argument("--keep", type=Path, default=None, help="write the bags here and keep them")
    args = ap.parse_args()
    from dtsbench.datasets.rosbag import write_bag

    sizes = [int(s) for s in args.sizes_mb.split(",") if s.strip()]
    todo = [("mcap", s, "stream") for s in sizes] + ([("ros1", max(sizes), "stream")] if args.ros1_at_largest else [])
    if args.control:
        todo.append(("mcap", max(sizes), "control"))
    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench_rosbag_"))
    work.mkdir(parents=True, exist_ok=True)
    rows = []
    try:
        for storage, mib, mode in todo:
            path = work / (f"drive_{mib}mib.bag" if storage == "ros1" else f"drive_{mib}mib_{storage}")
            if path.exists():
                shutil.rmtree(path) if path.is_dir() else path.unlink()
            t = time.perf_counter()
            write_bag(path, scans_for(mib * 2**20), storage=storage)
            t_write = time.perf_counter() - t
            r = measure(path, mode)
            row = {"storage": storage, "mode": mode, "bag_bytes": bag_size(path), "bag_mib": round(bag_size(path) / 2**20, 1),
                   "write_seconds": round(t_write, 2), **{k: (round(v, 2) if isinstance(v, float) else v)
                                                          for k, v in r.items() if k != "checksum"}}
            row["read_mib_per_s"] = round(row["bag_mib"] / r["seconds"], 1)
            row["reading_adds_mib"] = round(r["max_rss_while_reading_mib"] - r["rss_after_imports_mib"], 1)
            rows.append(row)
            print(json.dumps(row), flush=True)
            if not args.keep:
                shutil.rmtree(path) if path.is_dir() else path.unlink()
    finally:
        if not args.keep:
            shutil.rmtree(work, ignore_errors=True)
    mcap = [r for r in rows if r["storage"] == "mcap" and r["mode"] == "stream"]
    result = {
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "machine": {"node": platform.node(), "platform": platform.platform(), "python": platform.python_version(),
                    "cpus": os.cpu_count(), "processor": platform.processor() or platform.machine()},
        "what": "a fresh process reads every scan of the bag through dtsbench.open_dataset; resident memory "
                "(VmRSS) after its imports and the highest VmRSS sampled after each scan, and the process's "
                "peak (ru_maxrss); reading_adds_mib = highest while reading - after imports. mode control: the "
                "bag's bytes are held in memory first (what a reader that loads the bag would cost)",
        "rows": rows,
        "growth_mib_per_gib": (round((mcap[-1]["max_rss_while_reading_mib"] - mcap[0]["max_rss_while_reading_mib"])
                                     / ((mcap[-1]["bag_bytes"] - mcap[0]["bag_bytes"]) / 2**30), 1)
                               if len(mcap) > 1 and mcap[-1]["bag_bytes"] > mcap[0]["bag_bytes"] else None),
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
