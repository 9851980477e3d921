"""The records of an evaluation: one per (sequence, segmenter, fuser), and the ``"total"`` ones.

A record holds the scorers' fields for that fuser on that sequence, the scan counts and the median
and mean per-stage times; a total, the scorers' results summed over the sequences and all their times.
"""
from __future__ import annotations

import functools
import operator
import os
import sys
from typing import Any, Iterable, Mapping

import numpy as np

from dtsbench.evaluation.scorers import IoUScorer, is_sink
from dtsbench.labels import ClassSet
from dtsbench.metrics.bootstrap import attach_intervals
from dtsbench.metrics.confusion import scored_classes

RESULTS_VERSION = 1

ORDER = ("sequence", "segmenter", "fuser", "diagnostic", "classes", "scored_classes", "iou", "miou",
         "miou_official", "scans", "scored_scans", "scored_points", "timings_ms", "timings_mean_ms",
         "scans_per_s", "confusion")
"""The keys of a record in the order results.json has them (the scorers' other fields follow)."""


def versions(*extra: str) -> dict[str, str]:
    """Python's and the installed packages' versions (dtsbench, numpy, torch, ..., then ``extra``)."""
    from importlib.metadata import PackageNotFoundError, version
    out = {"python": sys.version.split()[0]}
    for pkg in ("dtsbench", "numpy", "torch", "gymnasium", "open3d-cpu", *extra):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            pass
    return out


def jsonable(value: Any) -> Any:
    """Options as JSON (paths and numpy scalars as plain values)."""
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    return value if value is None or isinstance(value, (bool, int, float, str)) else repr(value)


def _stage_stats(times_ms: Mapping[str, list[float]], fuser: str) -> tuple[dict, dict]:
    keys = {"read": "read", "segment": "segment", "fuse": f"fuse:{fuser}", "score": f"score:{fuser}"}
    stages = {k: times_ms.get(key, []) for k, key in keys.items()}
    n = min((len(v) for v in stages.values()), default=0)
    if n:
        stages["end_to_end"] = sum(np.asarray(v[:n], dtype=np.float64) for v in stages.values()).tolist()
    return tuple({k: (float(stat(v)) if len(v) else None) for k, v in stages.items()} for stat in (np.median, np.mean))


def make_record(sequence: str, segmenter: str, fuser: str, diagnostic: bool, classes: ClassSet,
                scans: int, scored_scans: int, times_ms: Mapping[str, list[float]],
                fields: Mapping[str, Any]) -> dict[str, Any]:
    """One record: the scorers' ``fields`` of one fuser beside the counts and stage times."""
    med, mean = _stage_stats(times_ms, fuser)
    e2e = mean.get("end_to_end")
    rec = {"sequence": sequence, "segmenter": segmenter, "fuser": fuser, "diagnostic": bool(diagnostic),
           "classes": classes.name, "scored_classes": [classes.names[i] for i in scored_classes(classes)],
           "scans": int(scans), "scored_scans": int(scored_scans), "timings_ms": med, "timings_mean_ms": mean,
           "scans_per_s": (1000.0 / e2e) if e2e else None, **jsonable(dict(fields))}
    first = [k for k in ORDER if k in rec]
    return {k: rec[k] for k in [*first, *(k for k in rec if k not in ORDER)]}


def total_records(records: list[dict], scan_timings: Mapping[str, Mapping], classes: ClassSet,
                  scorers: Iterable[Any] = ()) -> list[dict]:
    """One ``sequence: "total"`` record per fuser: each scorer's results restored from the
    fuser's per-sequence records and summed, the scan counts summed, the stage times pooled."""
    per = [r for r in records if r["sequence"] != "total"]
    scoring = [IoUScorer(), *(s for s in scorers if not is_sink(s))]
    out = []
    for f in dict.fromkeys(r["fuser"] for r in per):
        rs = [r for r in per if r["fuser"] == f]
        fields: dict[str, Any] = {}
        for s in scoring:
            parts = [p for p in (s.restore(r) for r in rs) if p is not None]
            if parts:
                fields.update(s.fields(functools.reduce(operator.add, parts), classes))
        times: dict[str, list[float]] = {}
        for r in rs:
            for k, v in scan_timings.get(r["sequence"], {}).items():
                times.setdefault(k, []).extend(v)
        rec = make_record("total", rs[0]["segmenter"], f, rs[0]["diagnostic"], classes,
                          sum(r["scans"] for r in rs), sum(r["scored_scans"] for r in rs), times, fields)
        out.append({**{k: v for k, v in rec.items() if k in ORDER}, "sequences": [r["sequence"] for r in rs],
                    **{k: v for k, v in rec.items() if k not in ORDER and k != "sequences"}})
    for s in dict.fromkeys(r["sequence"] for r in per):
        attach_intervals([r for r in per if r["sequence"] == s], classes)
    attach_intervals(out, classes)
    return out
