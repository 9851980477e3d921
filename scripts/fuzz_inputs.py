"""Corrupted inputs made from real scans, each run through ``dtsbench evaluate``: exit 0 or one line.

    python scripts/fuzz_inputs.py [--cases 200] [--seed 0] [--json OUT.json]

Every case is a ROS bag (ROS 2 mcap or ROS 1) or a folder of ``.pcd`` files written from the real
KITTI scans in ../shared/data, then corrupted one way: bits flipped, the file cut short, the
PointCloud2's byte-order flag wrong, extreme finite coordinates, NaN fields, a garbage ASCII
``.pcd``, a header that lies about the point count. Each runs in a process of its own
(``dtsbench evaluate --segmenter projection --fuser bayes,vote``, two scans) and must end with
exit 0, or exit 2 and exactly one ``dtsbench: error:`` line, and nothing on stderr but dtsbench's
own lines (warnings and notes); never a signal (a crash), a traceback or another exit status. The cases are seeded: the same seed makes the same files.
``tests/test_fuzz.py`` runs a few of them in the test suite; this script runs the long version.
"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

SHARED = Path(__file__).resolve().parents[2] / "shared" / "data"
SOURCES = (SHARED / "kitti-raw-2011_09_26-unlabelled" / "velodyne_points" / "data",
           SHARED / "semantickitti" / "sequences" / "00" / "velodyne")
KINDS = ("bag-bits", "bag-cut", "bag-endian", "bag-extreme", "bag-nan", "pcd-bits", "pcd-cut", "pcd-garbage",
         "pcd-extreme", "pcd-header")


def real_scans(n: int = 2) -> list[np.ndarray]:
    """The first ``n`` real scans found in ../shared/data, (N, 4) float32."""
    for folder in SOURCES:
        files = sorted(folder.glob("*.bin"))[:n]
        if len(files) == n:
            return [np.fromfile(f, dtype="<f4").reshape(-1, 4) for f in files]
    raise SystemExit(f"no real KITTI scans under {SHARED}")


def write_bag(path: Path, scans: list[np.ndarray], storage: str, big_endian_flag: bool = False) -> Path:
    """Scans as PointCloud2 messages on /points (+ /tf), with the byte-order flag as given."""
    from rosbags.typesys import Stores, get_typestore, get_types_from_msg

    ros1 = storage == "ros1"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    if "tf2_msgs/msg/TFMessage" not in ts.types:
        ts.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    T = ts.types
    if ros1:
        from rosbags.rosbag1 import Writer

        writer, ser, path = Writer(path.with_suffix(".bag")), ts.serialize_ros1, path.with_suffix(".bag")
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        writer, ser = Writer(path, version=9, storage_plugin=StoragePlugin.MCAP), ts.serialize_cdr

    def header(stamp):
        t = T["builtin_interfaces/msg/Time"](sec=stamp // 10**9, nanosec=stamp % 10**9)
        return T["std_msgs/msg/Header"](**({"seq": 0} if ros1 else {}), stamp=t, frame_id="velodyne")

    with writer:
        conn = writer.add_connection("/points", "sensor_msgs/msg/PointCloud2", typestore=ts)
        for k, pts in enumerate(scans):
            pts = np.ascontiguousarray(pts, "<f4")
            stamp = (k + 1) * 10**8
            fields = [T["sensor_msgs/msg/PointField"](name=n, offset=4 * j, datatype=7, count=1)
                      for j, n in enumerate(("x", "y", "z", "intensity"))]
            msg = T["sensor_msgs/msg/PointCloud2"](
                header=header(stamp), height=1, width=len(pts), fields=fields, is_bigendian=big_endian_flag,
                point_step=16, row_step=16 * len(pts), data=pts.view(np.uint8).reshape(-1), is_dense=True)
            writer.write(conn, stamp, ser(msg, "sensor_msgs/msg/PointCloud2"))
    return path


def write_pcds(folder: Path, scans: list[np.ndarray], ascii: bool = False) -> Path:
    folder.mkdir(parents=True)
    for k, pts in enumerate(scans):
        head = ("# .PCD v0.7\nVERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
                f"WIDTH {len(pts)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(pts)}\n"
                f"DATA {'ascii' if ascii else 'binary'}\n").encode()
        body = ("\n".join(" ".join(f"{v:g}" for v in row) for row in pts) + "\n").encode() if ascii \
            else np.ascontiguousarray(pts, "<f4").tobytes()
        (folder / f"{k:06d}.pcd").write_bytes(head + body)
    return folder


def _files(root: Path) -> list[Path]:
    return sorted(p for p in ([root] if root.is_file() else root.rglob("*")) if p.is_file() and p.suffix != ".yaml")


def flip_bits(root: Path, rng: np.random.Generator, count: int) -> None:
    for f in _files(root):
        data = bytearray(f.read_bytes())
        for i in rng.integers(0, len(data), count):
            data[i] ^= 1 << int(rng.integers(0, 8))
        f.write_bytes(bytes(data))


def cut(root: Path, rng: np.random.Generator) -> None:
    f = _files(root)[int(rng.integers(0, len(_files(root))))]
    data = f.read_bytes()
    f.write_bytes(data[: int(len(data) * rng.uniform(0.05, 0.95))])


def make_case(kind: str, where: Path, rng: np.random.Generator) -> Path:
    """One corrupted input of ``kind`` under ``where``; returns the path to give ``--data``."""
    scans = [s[rng.permutation(len(s))[: int(rng.integers(2000, 20000))]] for s in real_scans()]
    storage = "ros1" if rng.random() < 0.5 else "mcap"
    if kind == "bag-extreme" or kind == "pcd-extreme":
        for s in scans:
            hit = rng.random(len(s)) < rng.choice([0.01, 0.5, 1.0])
            s[hit, int(rng.integers(0, 3))] = rng.choice([1e6, -1e30, 3e38, 1e4])
    if kind == "bag-nan":
        for s in scans:
            s[rng.random(len(s)) < rng.uniform(0.01, 1.0), int(rng.integers(0, 4))] = np.nan
    if kind.startswith("bag"):
        path = write_bag(where / "case", scans, storage, big_endian_flag=kind == "bag-endian")
        if kind == "bag-bits":
            flip_bits(path, rng, int(rng.integers(1, 200)))
        elif kind == "bag-cut":
            cut(path, rng)
        return path
    if kind == "pcd-garbage":
        folder = where / "case"
        folder.mkdir()
        for k in range(2):
            junk = rng.choice(list("0123456789 .-e+naninf\nxyz"), int(rng.integers(10, 5000)))
            (folder / f"{k:06d}.pcd").write_text(
                "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
                "WIDTH 100\nHEIGHT 1\nPOINTS 100\nDATA ascii\n" + "".join(junk))
        return folder
    folder = write_pcds(where / "case", scans, ascii=bool(rng.random() < 0.3))
    if kind == "pcd-bits":
        flip_bits(folder, rng, int(rng.integers(1, 100)))
    elif kind == "pcd-cut":
        cut(folder, rng)
    elif kind == "pcd-header":
        f = _files(folder)[0]
        text = f.read_bytes()
        f.write_bytes(text.replace(b"POINTS ", b"POINTS 9", 1).replace(b"WIDTH ", b"WIDTH 9", 1))
    return folder


def run_case(data: Path, out: Path, timeout: float = 300) -> dict:
    """``dtsbench evaluate`` on one case; what it did and whether that keeps the contract."""
    cmd = [sys.executable, "-m", "dtsbench.cli", "evaluate", "--data", str(data), "--segmenter", "projection",
           "--fuser", "bayes,vote", "--max-frames", "2", "--workers", "1", "--no-progress", "--out", str(out)]
    t0 = time.monotonic()
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("dtsbench: error: ")]
    stray = [ln for ln in lines if not ln.startswith("dtsbench: ")]   # a traceback, a library's own output
    stray += [ln for ln in p.stdout.splitlines() if "[Open3D" in ln]   # Open3D prints its warnings to stdout
    ok = not stray and ((p.returncode == 0 and not errors) or (p.returncode == 2 and len(errors) == 1))
    return {"exit": p.returncode, "ok": ok, "seconds": round(time.monotonic() - t0, 2),
            "stderr": p.stderr[-2000:] if not ok else (errors[0] if errors else "")}


def broken(rows: list[dict]) -> list[dict]:
    return [r for r in rows if not r["ok"]]


def fuzz(cases: int, seed: int = 0, log=print) -> list[dict]:
    """``cases`` seeded cases, every kind in turn; one row per case."""
    rows = []
    for i in range(cases):
        kind = KINDS[i % len(KINDS)]
        rng = np.random.default_rng([seed, i])
        with tempfile.TemporaryDirectory() as tmp:
            data = make_case(kind, Path(tmp), rng)
            row = {"case": i, "kind": kind, **run_case(data, Path(tmp) / "out")}
        rows.append(row)
        log(f"{i:4d} {kind:12s} exit {row['exit']:3d} {'ok ' if row['ok'] else 'BAD'} {row['stderr'][:110]}")
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, default=None, help="also write the rows here")
    args = ap.parse_args(argv)
    if shutil.which(sys.executable) is None:
        return 2
    rows = fuzz(args.cases, args.seed)
    bad = broken(rows)
    if args.json:
        args.json.write_text(json.dumps({"cases": len(rows), "bad": len(bad), "seed": args.seed, "rows": rows},
                                        indent=1) + "\n")
    print(f"{len(rows)} cases, {len(bad)} broke the contract (exit 0, or exit 2 with one line)")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
