"""``dtsbench bench``: the median time of each stage on one sequence, end to end, and the real-time factor;
``bench --workers 1,2``: the same evaluation at each worker count, side by side in one run.

The scans go through the scan loop as ``dtsbench evaluate`` runs them in one process.
"""
from __future__ import annotations

import contextlib
import os
import time
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from dtsbench.errors import DataError, DtsbenchError
from dtsbench.evaluation.cluster import RaySession
from dtsbench.evaluation.evaluate import evaluate
from dtsbench.evaluation.loop import open_agent, run, scan_parallel
from dtsbench.evaluation.plan import Plan, plan as make_plan
from dtsbench.evaluation.scorers import IoUScorer, versions
from dtsbench.runtime.machine import machine
from dtsbench.runtime.threads import one_thread_process


def bench(data: Any = None, benchmark: str | None = None, sequence: str | None = None, segmenter: Any = "dblidarnet",
          fusers: Any = ("none",), segmenter_opts: Mapping[str, Any] | None = None,
          fuser_opts: Mapping[str, Mapping[str, Any]] | None = None, classes: str | None = None, frames: int = 50,
          warmup: int = 2, weights: str | os.PathLike[str] | None = None, split: str = "test",
          sensor_hz: float = 10.0, format: str | None = None, data_opts: Mapping[str, Any] | None = None,
          backends: bool = False, backend_sizes: Sequence[tuple[int, int]] = ((64, 512),), backend_repeats: int = 7,
          plan: Plan | None = None) -> dict[str, Any]:
    """Median ms and scans/s of each stage on one sequence, end to end, and the real-time factor.

    Stages per scan: read, project (timed apart, serial plan only), segment, fuse:<f>, score:<f>; end to end =
    read + segment + fuse + score of the first fuser, after ``warmup`` uncounted scans. ``plan``: default what
    ``dtsbench evaluate`` does in one process. ``backends``: also time a CPU DBLiDARNet's inference backends."""
    before = machine()   # the load the timings were taken under
    agent, dataset, _ = open_agent(segmenter, fusers, segmenter_opts, fuser_opts, weights=weights, data=data,
                                   benchmark=benchmark, split=split, classes=classes, format=format,
                                   data_opts=data_opts)
    seg = agent.segmenter
    seq_id = str(sequence) if sequence is not None else dataset.sequences[0]
    if seq_id not in dataset.sequences:
        raise DataError(getattr(dataset, "root", None), f"no sequence {seq_id!r}")
    seq = dataset.sequence(seq_id)
    n_total = min(len(seq), int(frames) + int(warmup))
    if n_total < 1:
        raise DataError(getattr(dataset, "root", None), f"sequence {seq_id!r} has no scans")
    warm = min(int(warmup), max(n_total - 1, 0))
    if plan is None:
        plan = make_plan(None, scans={seq_id: n_total}, stateless=scan_parallel(seg))
    from dtsbench import projection
    view = getattr(seg, "view", None)   # the segmenter's (a View, or a name in projection.VIEWS), else "full"
    view = projection.VIEWS.get(view) if isinstance(view, str) else view
    view = view if hasattr(view, "height") else projection.VIEWS["full"]
    view_name = getattr(view, "name", "custom")
    project = projection.project if plan.mode == "serial" else None
    iou = IoUScorer()   # times itself: score:<fuser>
    iou.reset(seq_id, dataset.classes, agent.fuser_names)
    times: dict[str, list[float]] = {}
    points = []
    ends = [time.perf_counter()]   # when each scan was done (ends[0]: the start), less the bench's own work
    apart = 0.0                    # seconds spent on timing the projection, which the loop does not do
    first = agent.fuser_names[0]
    for out in run(agent, seq, stop=n_total, plan=plan):
        iou.update(out)
        row = dict(out.timings)
        row["end_to_end"] = row["read"] + row["segment"] + row[f"fuse:{first}"] + row[f"score:{first}"]
        if project is not None:
            t0 = time.perf_counter()
            project(out.scan.points, view)
            row["project"] = time.perf_counter() - t0
            apart += row["project"]
        ends.append(time.perf_counter() - apart)
        if out.index >= warm:
            points.append(len(out.scan))
            for k, v in row.items():
                times.setdefault(k, []).append(v)
    counted = len(ends) - 1 - warm
    wall = (ends[-1] - ends[warm]) / counted if counted > 0 else None
    meds = {k: float(np.median(v)) for k, v in times.items()}
    stages = {k: {"median_ms": m * 1000.0, "scans_per_s": (1.0 / m) if m > 0 else None} for k, m in meds.items()}
    e2e = meds["end_to_end"]
    backend_rows = _time_backends(seg, view, backend_sizes, backend_repeats) if backends else None
    return {"data": os.fspath(getattr(dataset, "root", "")), "sequence": seq_id, "segmenter": agent.seg_name,
            "diagnostic": bool(getattr(seg, "diagnostic", False) or getattr(seg, "needs_ground_truth", False)),
            "fusers": agent.fuser_names, "view": view_name, "scans": len(points),
            "points_median": int(np.median(points)) if points else 0, "stages": stages, "sensor_hz": sensor_hz,
            "real_time_factor": (1.0 / sensor_hz) / e2e if e2e > 0 else None, "plan": plan.describe(),
            "wall_per_scan_ms": None if wall is None else wall * 1000.0,
            "wall_scans_per_s": (1.0 / wall) if wall else None,
            **({"backends": backend_rows} if backend_rows is not None else {}),
            "versions": versions(), "machine": before}


def _time_backends(seg: Any, view: Any, sizes: Sequence[tuple[int, int]], repeats: int) -> list[dict]:
    model = getattr(seg, "model", None)
    device = getattr(getattr(seg, "device", None), "type", "cpu")
    if model is None or not hasattr(model, "conv_0") or device != "cpu":
        raise DtsbenchError("--backends: the segmenter has no DBLiDARNet network on the CPU to time")
    from dtsbench.segmenters.dblidarnet.speed import compare_backends
    todo = list(dict.fromkeys([(view.height, view.width), *[tuple(map(int, s)) for s in sizes]]))
    return compare_backends(model, todo, repeats=repeats)


# -- bench --workers: the evaluation at each worker count ---------------------------------------
def _warm_worker(hold_s: float) -> int:
    one_thread_process()
    import dtsbench.evaluation.evaluate  # noqa: F401  (and torch, numpy, the plugins' registry)
    time.sleep(hold_s)  # held a while, so that each warm-up task lands on a worker of its own
    return os.getpid()


def bench_workers(counts: Iterable[int], *, progress: bool = False, **evaluate_kwargs) -> dict[str, Any]:
    """Scans/s of ``evaluate(..., workers=n)`` for each count n (Ray's start-up reported apart), after one
    untimed warm-up scan here; ``scaling``: over the first count's; ``identical``: the same records."""
    from datetime import datetime, timezone
    counts = [int(c) for c in counts]
    if not counts or min(counts) < 1:
        raise DtsbenchError("--workers: give worker counts >= 1, e.g. 1,2")
    drop = {"timings_ms", "timings_mean_ms", "scans_per_s"}
    rows, first, identical = [], None, True
    before = machine()
    import torch  # noqa: F401  (imported before the clock, as the workers have it)
    # untimed: one scan here first, so that no count pays for the first read, a generated benchmark or kernels
    evaluate(workers=1, progress=False, figure=False, **{**evaluate_kwargs, "max_frames": 1})
    for n in counts:
        t0 = time.perf_counter()
        with RaySession(num_cpus=n) if n > 1 else contextlib.nullcontext() as ray:
            if n > 1:   # every worker process started and has imported torch and dtsbench, as this one has
                ray.get([ray.remote(num_cpus=1)(_warm_worker).remote(0.5) for _ in range(n)])
            start_s = time.perf_counter() - t0 if n > 1 else None
            t0 = time.perf_counter()
            records = evaluate(workers=n, progress=progress, figure=False, **evaluate_kwargs)
            wall = time.perf_counter() - t0
        totals = [r for r in records if r["sequence"] == "total"]
        scans = int(totals[0]["scans"]) if totals else 0
        stripped = [{k: v for k, v in r.items() if k not in drop} for r in records]
        first = stripped if first is None else first
        identical = identical and stripped == first
        rows.append({"workers": n, "scans": scans, "wall_s": round(wall, 3),
                     "scans_per_s": scans / wall if wall > 0 else None,
                     "ray_start_s": None if start_s is None else round(start_s, 3),
                     "miou": {r["fuser"]: r["miou"] for r in totals}})
    base = rows[0]["scans_per_s"]
    for r in rows:
        r["scaling"] = (r["scans_per_s"] / base) if base and r["scans_per_s"] else None
    return {"date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "machine_before": before, "machine_after": machine(), "workers": rows,
            "identical": identical, "versions": versions("ray")}


def workers_table(result: dict[str, Any]):
    """``bench_workers``' rows as a rich table: scans/s per worker count and the scaling factor."""
    from rich.table import Table
    t = Table(title="dtsbench bench --workers: the same evaluation with each worker count")
    for col in ("workers", "scans", "wall s", "scans/s", "scaling", "Ray start s"):
        t.add_column(col, justify="right")
    for r in result["workers"]:
        t.add_row(str(r["workers"]), str(r["scans"]), f"{r['wall_s']:.1f}",
                  "-" if r["scans_per_s"] is None else f"{r['scans_per_s']:.2f}",
                  "-" if r["scaling"] is None else f"{r['scaling']:.2f}x",
                  "-" if r["ray_start_s"] is None else f"{r['ray_start_s']:.1f}")
    load = (result.get("machine_before") or {}).get("load_1_5_15")
    t.caption = (("identical records (IoUs) for every count" if result["identical"]
                  else "RECORDS DIFFER between worker counts")
                 + f"; load before {load}; {result['date']}")
    return t
