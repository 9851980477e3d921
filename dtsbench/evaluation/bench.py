"""``dtsbench bench``: the median time of each stage on one sequence, end to end, and the real-time factor."""
from __future__ import annotations

import os
import time
from typing import Any, Mapping, Sequence

import numpy as np

from dtsbench.errors import DataError, DtsbenchError
from dtsbench.evaluation.records import versions
from dtsbench.evaluation.resolve import open_agent
from dtsbench.metrics.confusion import ConfusionMatrix


def bench(
    data: Any = None,
    benchmark: str | None = None,
    sequence: str | None = None,
    segmenter: Any = "dblidarnet",
    fusers: Any = ("none",),
    segmenter_opts: Mapping[str, Any] | None = None,
    fuser_opts: Mapping[str, Mapping[str, Any]] | None = None,
    classes: str | None = None,
    frames: int = 50,
    warmup: int = 2,
    weights: str | os.PathLike[str] | None = None,
    split: str = "test",
    sensor_hz: float = 10.0,
    format: str | None = None,
    backends: bool = False,
    backend_sizes: Sequence[tuple[int, int]] = ((64, 512),),
    backend_repeats: int = 7,
    segment_workers: int | None = None,
) -> dict[str, Any]:
    """Median ms and scans/s of each stage on one sequence, end to end, and the real-time factor.

    ``backends``: for a segmenter with a DBLiDARNet ``model`` (CPU), also time its inference
    backends side by side on random inputs of its own view's size and ``backend_sizes``
    (``dtsbench.segmenters.dblidarnet.speed.compare_backends``), as ``result["backends"]``.

    Stages per scan: read (the reader's frame(i): points, pose, labels), project (the range
    projection for the segmenter's ``view`` if it has one, else the full 360-degree view;
    measured apart: a segmenter projects inside ``predict``), segment (``predict``), fuse (each
    fuser's ``update`` + arg-max), score (the confusion-matrix update). End to end = read +
    segment + fuse + score of the first fuser. Real-time factor = sensor period / end to end
    (above 1: faster than the sensor). The first ``warmup`` scans are run but not counted.
    ``wall_per_scan_ms``: the wall-clock time from one scan's end (every fuser fused and
    scored) to the next one's, the mean over the counted scans: what keeps up with the sensor.

    ``segment_workers``: None (default): what ``dtsbench evaluate`` does in one process
    (``loop.auto_segment_workers``: a scan per core for a scan-parallel segmenter, else 0);
    0 runs the stages one after the other in this thread; N >= 1
    reads and segments the next scans ahead in N threads while the fusers run on this one
    (``dtsbench.evaluation.loop._pipelined``; with N >= 2 each thread runs its own copy of a
    scan-parallel segmenter, single-threaded). The stage times are then each thread's own
    latencies and ``wall_per_scan_ms`` the throughput; the projection is not timed apart.
    """
    from dtsbench.machine import machine

    before = machine()   # the load the timings were taken under
    agent, dataset, _ = open_agent(segmenter, fusers, segmenter_opts, fuser_opts, weights=weights, data=data,
                                   benchmark=benchmark, split=split, classes=classes, format=format)
    seg = agent.segmenter
    seq_id = str(sequence) if sequence is not None else dataset.sequences[0]
    if seq_id not in dataset.sequences:
        raise DataError(getattr(dataset, "root", None), f"no sequence {seq_id!r}")
    seq = dataset.sequence(seq_id)
    view, view_name = _bench_view(seg)
    project = None
    if view is not None:
        from dtsbench.projection import project as project
    n_total = min(len(seq), int(frames) + int(warmup))
    if n_total < 1:
        raise DataError(getattr(dataset, "root", None), f"sequence {seq_id!r} has no scans")
    warm = min(int(warmup), max(n_total - 1, 0))
    cm = {f: ConfusionMatrix(dataset.classes.num_classes) for f in agent.fuser_names}
    times: dict[str, list[float]] = {}
    points = []
    agent.reset()
    if segment_workers is None:
        from dtsbench.evaluation.loop import auto_segment_workers

        segment_workers = auto_segment_workers(seg)
    workers = int(segment_workers)

    def steps():
        """(frame, read s, project s or None, AgentStep) of every scan, in order."""
        if workers >= 1:
            from dtsbench.evaluation.loop import _one_thread, _pipelined

            run = _pipelined(agent, seq, n_total, workers)
            for frame, t_read, step in (_one_thread(run) if workers > 1 else run):
                yield frame, t_read, None, step
            return
        for i in range(n_total):
            t0 = time.perf_counter()
            frame = seq.frame(i)
            t_read = time.perf_counter() - t0
            t_proj = None
            if project is not None:
                t0 = time.perf_counter()
                project(frame.scan.points, view)
                t_proj = time.perf_counter() - t0
            agent.observe_ground_truth(frame.labels)
            yield frame, t_read, t_proj, agent.step(frame.scan)

    ends = [time.perf_counter()]   # when each scan was done (ends[0]: the start)
    for i, (frame, t_read, t_proj, step) in enumerate(steps()):
        row = {"read": t_read, "segment": step.timings["segment"]}
        if t_proj is not None:
            row["project"] = t_proj
        for f in agent.fuser_names:
            row[f"fuse:{f}"] = step.timings[f"fuse:{f}"]
            t0 = time.perf_counter()
            if frame.labels is not None:
                cm[f].update(frame.labels, step.labels[f])
            row[f"score:{f}"] = time.perf_counter() - t0
        first = agent.fuser_names[0]
        row["end_to_end"] = row["read"] + row["segment"] + row[f"fuse:{first}"] + row[f"score:{first}"]
        if i >= warm:
            points.append(len(frame.scan))
            for k, v in row.items():
                times.setdefault(k, []).append(v)
        ends.append(time.perf_counter())
    counted = len(ends) - 1 - warm
    wall = (ends[-1] - ends[warm]) / counted if counted > 0 else None
    stages = {}
    for k, v in times.items():
        med = float(np.median(v))
        stages[k] = {"median_ms": med * 1000.0, "scans_per_s": (1.0 / med) if med > 0 else None}
    e2e = float(np.median(times["end_to_end"]))
    backend_rows = None
    if backends:
        backend_rows = _time_backends(seg, view, backend_sizes, backend_repeats)
    return {
        "data": os.fspath(getattr(dataset, "root", "")),
        "sequence": seq_id,
        "segmenter": agent.seg_name,
        "diagnostic": bool(getattr(seg, "diagnostic", False) or getattr(seg, "needs_ground_truth", False)),
        "fusers": agent.fuser_names,
        "view": view_name,
        "scans": len(points),
        "points_median": int(np.median(points)) if points else 0,
        "stages": stages,
        "sensor_hz": sensor_hz,
        "real_time_factor": (1.0 / sensor_hz) / e2e if e2e > 0 else None,
        "segment_workers": workers,
        "wall_per_scan_ms": None if wall is None else wall * 1000.0,
        "wall_scans_per_s": (1.0 / wall) if wall else None,
        **({"backends": backend_rows} if backend_rows is not None else {}),
        "versions": versions(),
        "machine": before,
    }


def _time_backends(seg: Any, view: Any, sizes: Sequence[tuple[int, int]], repeats: int) -> list[dict]:
    model = getattr(seg, "model", None)
    device = getattr(getattr(seg, "device", None), "type", "cpu")
    if model is None or not hasattr(model, "conv_0") or device != "cpu":
        raise DtsbenchError("--backends: the segmenter has no DBLiDARNet network on the CPU to time")
    from dtsbench.segmenters.dblidarnet.speed import compare_backends

    own = (view.height, view.width) if view is not None else None
    todo = list(dict.fromkeys([*([own] if own else []), *[tuple(map(int, s)) for s in sizes]]))
    return compare_backends(model, todo, repeats=repeats)


def _bench_view(seg: Any):
    """The segmenter's projection view (a View, or a name in projection.VIEWS), else "full"."""
    try:
        from dtsbench import projection
    except ImportError:
        return None, None
    view = getattr(seg, "view", None)
    if isinstance(view, str) and view in projection.VIEWS:
        return projection.VIEWS[view], view
    if view is None or isinstance(view, str) or not hasattr(view, "height"):
        return projection.VIEWS["full"], "full"
    return view, getattr(view, "name", "custom")
