"""The results files of an evaluation: results.json (everything) and results.csv, written atomically.

A class absent from a sequence's ground truth and predictions is ``null`` in JSON and an empty
cell in CSV; the diagnostic oracle is named "oracle (diagnostic)" in the CSV.
"""
from __future__ import annotations

import csv
import io
import json
import math
import os
from pathlib import Path
from typing import Any, Iterable

from dtsbench.outputs.tables import seg_title
from dtsbench.runtime.atomic import atomic_path, fsync_folder, write_file


def _clean(value: Any) -> Any:
    """NaN / inf as null so the JSON is strict."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    return [_clean(v) for v in value] if isinstance(value, (list, tuple)) else value


def _flat(prefix: str, value: Any, out: dict[str, Any]) -> None:
    if isinstance(value, dict):
        for k, v in value.items():
            _flat(f"{prefix}.{k}" if prefix else str(k), v, out)
    elif not isinstance(value, (list, tuple)):  # matrices and lists stay in the JSON
        out[prefix] = value


CSV_SKIP = {"confusion", "scored_classes", "sequences", "iou", "timings_ms", "timings_mean_ms"}


def csv_rows(records: Iterable[dict[str, Any]], class_names: list[str]) -> list[dict[str, Any]]:
    rows = []
    for r in records:
        row: dict[str, Any] = {"sequence": r["sequence"], "segmenter": seg_title([r]), "fuser": r["fuser"],
                               "classes": r["classes"], "miou": r["miou"]}
        if "miou_official" in r:
            row["miou_official"] = r["miou_official"]
        row.update({f"iou_{n}": r["iou"].get(n) for n in class_names})
        row.update({k: r.get(k) for k in ("scans", "scored_scans", "scored_points", "scans_per_s")})
        row.update({f"ms_{k}": v for k, v in (r.get("timings_ms") or {}).items()})
        for k, v in r.items():
            if isinstance(v, dict) and k not in CSV_SKIP and k not in row and k not in ("segmenter", "diagnostic"):
                _flat(k, v, row)
        rows.append(row)
    return rows


def write_results(out: str | os.PathLike[str], results: dict[str, Any]) -> None:
    """results.json (everything) and results.csv (one row per record, totals last), atomically.

    Both are fsynced before either replaces its old version, the JSON (what a resume reads) last: a
    crash leaves the old pair, or for a moment a new CSV beside the old JSON."""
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
        write_file(tmp_json, json_text.encode("utf-8"), fsync=True)
        with atomic_path(out / "results.csv") as tmp_csv:
            write_file(tmp_csv, buf.getvalue().encode("utf-8"), fsync=True)
        # the CSV has replaced its old version here; the JSON does as this block ends
    fsync_folder(out)
