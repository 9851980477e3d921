"""``dtsbench bench --workers 1,2``: the same evaluation at each worker count, side by side in one
run (scans/s, scaling, Ray's start-up apart, whether the records agree)."""
from __future__ import annotations

import contextlib
import os
import time
from typing import Any, Iterable

from dtsbench.errors import DtsbenchError
from dtsbench.evaluation.cluster import RaySession
from dtsbench.evaluation.evaluate import evaluate
from dtsbench.evaluation.records import versions
from dtsbench.runtime.machine import machine
from dtsbench.runtime.threads import one_thread_process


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
    # untimed: one scan in this process first, so that no count pays for the first read of the
    # data, a generated benchmark or compiling kernels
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
