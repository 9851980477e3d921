"""Per-class IoU and time per scan of the projection baseline on real (and simulated) scans.

    python scripts/eval_projection_baseline.py              # the real SemanticKITTI frames
    python scripts/eval_projection_baseline.py --sim 40     # + 40 frames of the benchmark's test split
    python scripts/eval_projection_baseline.py --option softness=0.2

IoU sums intersections and unions over all labelled frames before dividing (as the paper's
evaluation does); ignored points (label -1) are not scored. Timing is the median wall time of
``predict`` over ``--repeat`` passes over the frames, one scan at a time, after one warm-up call;
the process's CPU time per scan is printed beside it (on a busy shared machine it is the
steadier figure: the work is single-threaded numpy).
"""
from __future__ import annotations

import argparse
import ast
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from dtsbench import open_dataset
from dtsbench.errors import DtsbenchError
from dtsbench.labels import OBJECTS
from dtsbench.segmenters.projection.baseline import ProjectionSegmenter

DEFAULT_DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "semantickitti"


def labelled_frames(path: Path, limit: int | None = None, fmt: str | None = None):
    """(scan, labels) of the labelled frames of a data set, in order.

    With ``limit``, at most that many, spread evenly over all the frames of all sequences.
    """
    ds = open_dataset(path, format=fmt, classes="objects")
    if ds.classes.names != OBJECTS.names:
        raise SystemExit(f"{path}: class set {ds.classes.name} is not the objects set")
    seqs = [ds.sequence(sid) for sid in ds.sequences]
    index = [(q, i) for q in seqs for i in range(len(q))]
    if limit is not None and limit < len(index):
        picks = np.linspace(0, len(index) - 1, limit).round().astype(int)
        index = [index[k] for k in picks]
    out = []
    for seq, i in index:
        fr = seq.frame(i)
        if fr.labels is not None:
            out.append((fr.scan, fr.labels))
    return out


def confusion(frames, seg: ProjectionSegmenter) -> tuple[np.ndarray, list[float], list[float]]:
    """Confusion matrix (rows truth, columns prediction), per-scan wall and CPU times in ms."""
    c = len(OBJECTS)
    cm = np.zeros((c, c), np.int64)
    times, cpu = [], []
    seg.predict(frames[0][0])  # warm-up
    for scan, labels in frames:
        t0, c0 = time.perf_counter(), time.process_time()
        probs = seg.predict(scan)
        times.append((time.perf_counter() - t0) * 1e3)
        cpu.append((time.process_time() - c0) * 1e3)
        pred = probs.argmax(1)
        ok = labels >= 0
        cm += np.bincount(labels[ok] * c + pred[ok], minlength=c * c).reshape(c, c)
    return cm, times, cpu


def iou(cm: np.ndarray) -> np.ndarray:
    inter = np.diag(cm).astype(np.float64)
    union = cm.sum(0) + cm.sum(1) - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(union > 0, inter / union, np.nan)


def report(title: str, frames, seg: ProjectionSegmenter, repeat: int) -> None:
    cm, times, cpu = confusion(frames, seg)
    for _ in range(repeat - 1):
        _, more, more_cpu = confusion(frames, seg)
        times += more
        cpu += more_cpu
    scores = iou(cm)
    npts = [len(s) for s, _ in frames]
    print(f"== {title}: {len(frames)} labelled scans, {int(np.median(npts)):,} points median")
    for k, name in enumerate(OBJECTS.names):
        present = int(cm[k].sum())
        predicted = int(cm[:, k].sum())
        txt = "   n/a" if np.isnan(scores[k]) else f"{scores[k]:6.3f}"
        print(f"  IoU {name:<11s} {txt}   ({present:,} labelled, {predicted:,} predicted points)")
    present = cm.sum(1)[1:] > 0
    if present.any():
        print(f"  mIoU over the object classes with labelled points: {scores[1:][present].mean():.3f}")
    print(f"  time per scan: median {statistics.median(times):.1f} ms wall "
          f"(min {min(times):.1f}, max {max(times):.1f}) over {len(times)} calls; "
          f"median CPU time {statistics.median(cpu):.1f} ms; load average {os.getloadavg()[0]:.1f}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=DEFAULT_DATA, help="SemanticKITTI-layout folder")
    ap.add_argument("--repeat", type=int, default=5, help="timing passes over the frames")
    ap.add_argument("--sim", type=int, default=0, metavar="N",
                    help="also N frames of the embedded benchmark's test split, spread over its sequences")
    ap.add_argument("--option", action="append", default=[], metavar="KEY=VALUE",
                    help="segmenter option (a Python literal), repeatable")
    args = ap.parse_args(argv)
    opts = {}
    for item in args.option:
        key, eq, val = item.partition("=")
        if not eq or not key:
            ap.error(f"--option {item!r}: give KEY=VALUE")
        try:
            opts[key.strip()] = ast.literal_eval(val.strip())
        except (ValueError, SyntaxError):
            opts[key.strip()] = val.strip()  # a bare word: a string such as view=full
    try:
        seg = ProjectionSegmenter(**opts)
    except TypeError as exc:
        ap.error(f"bad segmenter option: {exc}")
    except DtsbenchError as exc:
        ap.error(str(exc))
    if args.data.is_dir():
        frames = labelled_frames(args.data, fmt="semantic_kitti")
        report(f"real SemanticKITTI {args.data}", frames, seg, args.repeat)
    else:
        print(f"{args.data}: not found, skipping the real scans", file=sys.stderr)
    if args.sim:
        from dtsbench.sim.benchmark import DEFAULT_BENCHMARK, benchmark_path

        root = benchmark_path(DEFAULT_BENCHMARK, split="test")
        frames = labelled_frames(root, limit=args.sim)
        report(f"simulator {DEFAULT_BENCHMARK} test split {root}", frames, seg, max(1, args.repeat // 2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
