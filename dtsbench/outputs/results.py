"""The results files of an evaluation: results.json (everything) and results.csv, written atomically.

A class absent from a sequence's ground truth and predictions is ``null`` in JSON and an empty
cell in CSV; the diagnostic oracle is named "oracle (diagnostic)" in the CSV. The terminal tables
are ``dtsbench.outputs.tables``, the IoU figure ``dtsbench.outputs.charts.figure_iou``.
"""
from __future__ import annotations

import csv
import io
import json
import math
import os
from pathlib import Path
from typing import Any, Iterable

from dtsbench.runtime.atomic import atomic_path, fsync_folder


def _clean(value: Any) -> Any:
    """NaN / inf as null so the JSON is strict."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    return value


def _flat(prefix: str, value: Any, out: dict[str, Any]) -> None:
    if isinstance(value, dict):
        for k, v in value.items():
            _flat(f"{prefix}.{k}" if prefix else str(k), v, out)
    elif isinstance(value, (list, tuple)):
        return  # matrices and lists stay in the JSON
    else:
        out[prefix] = value


CSV_SKIP = {"confusion", "scored_classes", "sequences", "iou", "timings_ms", "timings_mean_ms"}


def csv_rows(records: Iterable[dict[str, Any]], class_names: list[str]) -> list[dict[str, Any]]:
    rows = []
    for r in records:
        row: dict[str, Any] = {
            "sequence": r["sequence"],
            "segmenter": r["segmenter"] + (" (diagnostic)" if r.get("diagnostic") else ""),
            "fuser": r["fuser"],
            "classes": r["classes"],
            "miou": r["miou"],
        }
        if "miou_official" in r:
            row["miou_official"] = r["miou_official"]
        for n in class_names:
            row[f"iou_{n}"] = r["iou"].get(n)
        for k in ("scans", "scored_scans", "scored_points", "scans_per_s"):
            row[k] = r.get(k)
        for k, v in (r.get("timings_ms") or {}).items():
            row[f"ms_{k}"] = v
        for k, v in r.items():
            if k in CSV_SKIP or k in row or k in ("segmenter", "diagnostic"):
                continue
            if isinstance(v, dict):
                _flat(k, v, row)
        rows.append(row)
    return rows


def write_results(out: str | os.PathLike[str], results: dict[str, Any]) -> None:
    """results.json (everything) and results.csv (one row per record, totals last), atomically.

    Both are written in full and fsynced before either replaces its old version; then the CSV is
    replaced and the JSON (what a resume reads) last, and the folder is fsynced: a crash leaves
    the old pair, or a new CSV beside the old JSON for the moment between the two renames.
    """
    out = Path(out)
    json_text = json.dumps(_clean(results), indent=1, allow_nan=False) + "\n"
    records = list(results.get("records", [])) + list(results.get("totals", []))
    rows = csv_rows(records, results.get("class_names", []))
    fields = list(dict.fromkeys(k for row in rows for k in row))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields, lineterminator="\n")
    w.writeheader()
    for row in rows:
        w.writerow({k: ("" if v is None else (f"{v:.6g}" if isinstance(v, float) else v)) for k, v in row.items()})
    with atomic_path(out / "results.json") as tmp_json:
        _write_synced(tmp_json, json_text)
        with atomic_path(out / "results.csv") as tmp_csv:
            _write_synced(tmp_csv, buf.getvalue())
        # the CSV has replaced its old version here; the JSON does as this block ends
    fsync_folder(out)


def _write_synced(path: Path, text: str) -> None:
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(text)
        fh.flush()
        os.fsync(fh.fileno())
