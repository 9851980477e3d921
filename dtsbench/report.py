"""Reports of an evaluation: atomic results.json / results.csv and the IoU figure.

IoU is shown in percent with one decimal, as the paper does; a class absent from a sequence's
ground truth and predictions shows "-" (``null`` in JSON, an empty cell in CSV). The diagnostic
oracle is always named "oracle (diagnostic)". The terminal tables are in ``dtsbench.tables``
(re-exported here).
"""
from __future__ import annotations

import csv
import io
import json
import math
import os
from pathlib import Path
from typing import Any, Iterable

from dtsbench.atomic import atomic_write_bytes, atomic_write_text  # noqa: F401
from dtsbench.tables import (  # noqa: F401  (re-exported: the tables read what this module writes)
    MIOU_NOTE,
    OFFICIAL_NOTE,
    TABLE_WIDTH,
    backends_table,
    bench_table,
    extra_tables,
    gain,
    iou_table,
    pct,
    seg_title,
    temporal_table,
    totals_table,
)


# Atomic writes live in dtsbench.atomic (re-exported here for the report writers).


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
    from dtsbench.atomic import atomic_path, fsync_folder

    out = Path(out)
    json_text = json.dumps(_clean(results), indent=1, allow_nan=False) + "\n"
    records = list(results.get("records", [])) + list(results.get("totals", []))
    rows = csv_rows(records, results.get("class_names", []))
    fields: list[str] = []
    for row in rows:
        for k in row:
            if k not in fields:
                fields.append(k)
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


def load_results(out: str | os.PathLike[str]) -> dict[str, Any]:
    return json.loads((Path(out) / "results.json").read_text())


# -- figure -------------------------------------------------------------------------------------
def write_iou_figure(path: str | os.PathLike[str], results: dict[str, Any]) -> Path:
    """Per-sequence IoU bars per fuser, one panel per scored class (PNG, Agg backend)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from dtsbench.labels import OBJECT_COLORS

    records = results["records"] + results.get("totals", [])
    fusers = list(dict.fromkeys(r["fuser"] for r in records))
    seqs = list(dict.fromkeys(r["sequence"] for r in records))
    scored = records[0]["scored_classes"]
    by = {(r["sequence"], r["fuser"]): r for r in records}
    ncls = len(scored)
    panel_w = max(3.5, 0.22 * len(seqs) * len(fusers) + 1.5)
    cols = min(ncls, 3) if panel_w <= 8.0 else 1  # many bars: one wide panel a row
    rows = int(math.ceil(ncls / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(panel_w * cols, 3.0 * rows + 0.4), squeeze=False)
    width = 0.8 / max(len(fusers), 1)
    x = np.arange(len(seqs))
    hatches = ["", "//", "..", "xx", "\\\\", "oo"]
    for k, cls in enumerate(scored):
        ax = axes[k // cols][k % cols]
        color = OBJECT_COLORS.get(cls)
        if color is None:
            color = plt.get_cmap("tab20")(k % 20)
        for j, f in enumerate(fusers):
            vals = [by.get((s, f), {}).get("iou", {}).get(cls) for s in seqs]
            h = [100 * v if v is not None else 0.0 for v in vals]
            bars = ax.bar(x + (j - (len(fusers) - 1) / 2) * width, h, width, color=color,
                          alpha=1.0 - 0.5 * j / max(len(fusers), 1), hatch=hatches[j % len(hatches)],
                          edgecolor="black", linewidth=0.4, label=f)
            for b, v in zip(bars, vals):
                if v is None:
                    ax.text(b.get_x() + b.get_width() / 2, 1, "-", ha="center", va="bottom", fontsize=7)
        ax.set_title(cls)
        ax.set_xticks(x)
        ax.set_xticklabels(seqs, rotation=45 if len(seqs) > 6 else 0, fontsize=8)
        ax.set_ylim(0, 105)
        ax.set_xlabel("sequence", fontsize=9)
        ax.set_ylabel(f"{cls} IoU (%)", fontsize=9)
        ax.grid(axis="y", alpha=0.3)
    for k in range(ncls, rows * cols):
        axes[k // cols][k % cols].axis("off")
    from matplotlib.patches import Patch

    handles = [Patch(facecolor=(0.6, 0.6, 0.6), alpha=1.0 - 0.5 * j / max(len(fusers), 1),
                     hatch=hatches[j % len(hatches)], edgecolor="black", linewidth=0.4) for j in range(len(fusers))]
    # the title, then the legend (as many lines as it needs), right above the panels: no empty band
    ncol = min(len(fusers), 6)
    legend_lines = int(math.ceil(len(fusers) / ncol))
    fig_w, fig_h = fig.get_size_inches()
    head_in = 0.3 + 0.22 * legend_lines
    fig.set_size_inches(fig_w, fig_h + head_in - 0.4)
    fig_h = fig.get_size_inches()[1]
    fig.tight_layout(rect=(0, 0, 1, 1 - head_in / fig_h))
    fig.suptitle(f"IoU per sequence: {seg_title(records)} on {records[0]['classes']}", fontsize=10, x=0.01,
                 y=1 - 0.05 / fig_h, ha="left", va="top")
    fig.legend(handles, [f"fuser {f}" for f in fusers], loc="upper left", ncol=ncol, fontsize=8,
               frameon=False, bbox_to_anchor=(0.0, 1 - 0.27 / fig_h), borderaxespad=0.2, columnspacing=1.2)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    return atomic_write_bytes(path, buf.getvalue())
