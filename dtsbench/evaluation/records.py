"""The records of an evaluation: one per (sequence, segmenter, fuser) and the ``"total"`` ones.

A record holds the class IoU and mIoU from the sequence's confusion matrix, the scan counts,
the median and mean per-stage times and the matrix itself (``make_record``); a total sums the
matrices of its fuser over the sequences before dividing (``total_records``), and takes each
extra scorer's ``total`` of its per-sequence results.
"""
from __future__ import annotations

import os
import sys
from typing import Any, Iterable, Mapping

import numpy as np

from dtsbench.labels import ClassSet
from dtsbench.metrics.confusion import ConfusionMatrix, scored_classes

RESULTS_VERSION = 1


def versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": sys.version.split()[0]}
    for pkg in ("dtsbench", "numpy", "torch", "gymnasium", "open3d-cpu"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            pass
    return out


def _jsonable(value: Any) -> Any:
    """Options as JSON (paths and numpy scalars as plain values)."""
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (np.generic,)):
        return value.item()
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return repr(value)


# -- records ------------------------------------------------------------------------------------
def _iou_dict(cm: ConfusionMatrix, classes: ClassSet) -> dict[str, float | None]:
    iou = cm.compute()
    return {n: (None if np.isnan(v) else float(v)) for n, v in zip(classes.names, iou)}


def _miou(cm: ConfusionMatrix, scored: tuple[int, ...]) -> float | None:
    m = cm.miou(scored)
    return None if np.isnan(m) else m


OFFICIAL_MIOU_CLASS_SETS = ("semantic-kitti-19",)
"""Class sets whose records also carry ``miou_official``: the benchmark's own mean over all its
classes, an absent class counting 0 (dtsbench's ``miou`` averages the classes present)."""


def _stage_stats(times_ms: dict[str, list[float]], fuser: str) -> tuple[dict, dict]:
    stages = {
        "read": times_ms.get("read", []),
        "segment": times_ms.get("segment", []),
        "fuse": times_ms.get(f"fuse:{fuser}", []),
        "score": times_ms.get(f"score:{fuser}", []),
    }
    n = min((len(v) for v in stages.values()), default=0)
    if n:
        e2e = sum(np.asarray(v[:n], dtype=np.float64) for v in stages.values())
        stages["end_to_end"] = e2e.tolist()
    med = {k: (float(np.median(v)) if len(v) else None) for k, v in stages.items()}
    mean = {k: (float(np.mean(v)) if len(v) else None) for k, v in stages.items()}
    return med, mean


def make_record(
    sequence: str, seg_name: str, fuser: str, diagnostic: bool, classes: ClassSet,
    cm: ConfusionMatrix, scans: int, scored_scans: int, times_ms: dict[str, list[float]],
) -> dict[str, Any]:
    scored = scored_classes(classes)
    med, mean = _stage_stats(times_ms, fuser)
    e2e = mean.get("end_to_end")
    return {
        "sequence": sequence,
        "segmenter": seg_name,
        "fuser": fuser,
        "diagnostic": bool(diagnostic),
        "classes": classes.name,
        "scored_classes": [classes.names[i] for i in scored],
        "iou": _iou_dict(cm, classes),
        "miou": _miou(cm, scored),
        **({"miou_official": cm.miou_absent_zero(scored)} if classes.name in OFFICIAL_MIOU_CLASS_SETS else {}),
        "scans": int(scans),
        "scored_scans": int(scored_scans),
        "scored_points": cm.total,
        "timings_ms": med,
        "timings_mean_ms": mean,
        "scans_per_s": (1000.0 / e2e) if e2e else None,
        "confusion": cm.tolist(),
    }


def total_records(records: list[dict], scan_timings: dict[str, dict], classes: ClassSet,
                  scorers: Iterable[Any] = ()) -> list[dict]:
    """One ``sequence: "total"`` record per fuser: matrices summed over sequences, then divided."""
    per = [r for r in records if r["sequence"] != "total"]
    fusers = list(dict.fromkeys(r["fuser"] for r in per))
    out = []
    for f in fusers:
        rs = [r for r in per if r["fuser"] == f]
        cm = ConfusionMatrix(classes.num_classes)
        for r in rs:
            cm.merge(ConfusionMatrix.fromlist(r["confusion"]))
        times: dict[str, list[float]] = {}
        for r in rs:
            for k, v in scan_timings.get(r["sequence"], {}).items():
                times.setdefault(k, []).extend(v)
        rec = make_record("total", rs[0]["segmenter"], f, rs[0]["diagnostic"], classes, cm,
                          sum(r["scans"] for r in rs), sum(r["scored_scans"] for r in rs), times)
        rec["sequences"] = [r["sequence"] for r in rs]
        out.append(rec)
    for s in scorers:
        total = getattr(s, "total", None)
        if total is None:
            continue
        per_seq: list[dict] = []
        for seq in dict.fromkeys(r["sequence"] for r in per):
            per_seq.append({r["fuser"]: r.get(s.name, {}) for r in per if r["sequence"] == seq})
        res = total(per_seq)
        for rec in out:
            if rec["fuser"] in res:
                rec[s.name] = _jsonable(res[rec["fuser"]])
    return out

