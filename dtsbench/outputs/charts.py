"""Charts of a run's numbers (PNG, headless): IoU per sequence (iou.png), mIoU and flip rate per
sequence (consistency.png), a sweep's settings (sweep.png). Each takes records, writes one PNG
atomically and returns its path; the class colours are those of ``dtsbench.outputs.plots``."""
from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from dtsbench.labels import OBJECT_COLORS
from dtsbench.outputs.plots import WRONG, pyplot, save_figure
from dtsbench.outputs.tables import seg_title

FUSER_COLORS = ("#8c8c8c", "#6a3d9a", "#b15928", "#e7298a", "#66a61e", "#1f78b4", "#a6761d")
"""Bars of fusers (kept apart from the class colours)."""


def _gains(ax, xs, ys, gains, up_is_good: bool) -> None:
    """Annotate each bar top (xs, ys) with its gain, green where better, red where worse."""
    for xi, yi, g in zip(xs, ys, gains):
        if not np.isnan(g):
            ax.annotate(f"{g:+.1f}", (xi, yi), xytext=(0, 2), textcoords="offset points", ha="center",
                        va="bottom", fontsize=7, color="#006d2c" if (g >= 0 if up_is_good else g <= 0) else WRONG)


def figure_bars(records: Sequence[Mapping], path: str | os.PathLike[str], *, iou_key: str = "miou",
                flip_key: str = "flip_rate", stream_key: str | None = None, title: str | None = None) -> Path:
    """Per sequence, mIoU and flip rate of each fuser as bars, the gain over the first fuser annotated.

    ``records``: mappings with ``sequence``, ``fuser``, ``iou_key`` and ``flip_key`` (fractions; None
    leaves a gap); ``stream_key``: also streaming mIoU, hatched beside each fuser's offline bar."""
    plt = pyplot()
    if not records:
        raise ValueError("figure_bars needs at least one record")
    seqs = list(dict.fromkeys(str(r["sequence"]) for r in records))
    fusers = list(dict.fromkeys(str(r["fuser"]) for r in records))
    base = fusers[0]
    table = {(str(r["sequence"]), str(r["fuser"])): r for r in records}

    def value(s, f, key):
        v = None if key is None else table.get((s, f), {}).get(key)
        return float("nan") if v is None else float(v)

    def row(f, key):
        return np.array([value(s, f, key) for s in seqs]) * 100

    has_stream = stream_key is not None and any(not np.isnan(value(s, f, stream_key)) for s in seqs for f in fusers)
    bars = 2 if has_stream else 1  # per fuser
    per = len(fusers) * bars
    fig_w = max(6.0, 1.2 + len(seqs) * (0.32 * per + 0.4))
    fig, (ax_iou, ax_flip) = plt.subplots(2, 1, figsize=(min(fig_w, 24.0), 6.4), sharex=True)
    x = np.arange(len(seqs), dtype=np.float64)
    width = 0.8 / per
    for i, f in enumerate(fusers):
        colour = FUSER_COLORS[i % len(FUSER_COLORS)]
        off = (i * bars - (per - 1) / 2) * width
        iou = row(f, iou_key)
        ax_iou.bar(x + off, iou, width, color=colour, label=f"{f}")
        if has_stream:
            ax_iou.bar(x + off + width, row(f, stream_key), width, color=colour, alpha=0.45, hatch="///",
                       edgecolor="white", label=f"{f} (streaming)")
        flips = row(f, flip_key)
        foff = off + (width / 2 if has_stream else 0.0)  # centred under the fuser's pair
        ax_flip.bar(x + foff, flips, width, color=colour)
        if f != base:
            _gains(ax_iou, x + off, iou, iou - row(base, iou_key), True)
            _gains(ax_flip, x + foff, flips, flips - row(base, flip_key), False)
    ax_iou.set_ylabel("mIoU (%)")
    top = np.nanmax([value(s, f, k) for s in seqs for f in fusers for k in (iou_key, stream_key) if k] + [0.01])
    ax_iou.set_ylim(0, min(100.0, top * 100 * 1.12 + 2))
    ax_iou.grid(axis="y", alpha=0.3)
    ax_iou.legend(fontsize=8, ncol=min(per, 8), loc="lower left", bbox_to_anchor=(0.0, 1.0),
                  frameon=False, borderaxespad=0.2)
    fig.suptitle((title or "mIoU and flip rate per sequence") + f" (gains vs {base})", fontsize=10)
    ax_flip.set_ylabel("flip rate (%)\nlower is steadier")
    ftop = np.nanmax([value(s, f, flip_key) for s in seqs for f in fusers] + [0.001])
    ax_flip.set_ylim(0, ftop * 100 * 1.25 + 0.1)
    ax_flip.grid(axis="y", alpha=0.3)
    ax_flip.set_xticks(x, seqs, fontsize=8)
    ax_flip.set_xlabel("sequence")
    fig.tight_layout()
    return save_figure(fig, path)


def bar_records(records: Sequence[Mapping]) -> list[dict]:
    """Evaluation records -> the plain rows ``figure_bars`` draws (mIoU, flip rate, streaming mIoU)."""
    return [{"sequence": r["sequence"], "fuser": r["fuser"], "miou": r.get("miou"),
             "flip_rate": (r.get("consistency") or {}).get("flip_rate"),
             "stream_miou": (r.get("streaming") or {}).get("stream_miou")} for r in records]


def figure_iou(results: Mapping[str, Any], path: str | os.PathLike[str]) -> Path:
    """Per-sequence IoU bars per fuser, one panel per scored class (iou.png of a results file)."""
    from matplotlib.patches import Patch
    plt = pyplot()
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

    def style(j):  # fuser j's bars
        return {"alpha": 1.0 - 0.5 * j / max(len(fusers), 1), "hatch": hatches[j % len(hatches)],
                "edgecolor": "black", "linewidth": 0.4}

    for k, cls in enumerate(scored):
        ax = axes[k // cols][k % cols]
        color = OBJECT_COLORS.get(cls) or plt.get_cmap("tab20")(k % 20)
        for j, f in enumerate(fusers):
            vals = [by.get((s, f), {}).get("iou", {}).get(cls) for s in seqs]
            h = [100 * v if v is not None else 0.0 for v in vals]
            bars = ax.bar(x + (j - (len(fusers) - 1) / 2) * width, h, width, color=color, label=f, **style(j))
            for b, v in zip(bars, vals):
                if v is None:
                    ax.text(b.get_x() + b.get_width() / 2, 1, "-", ha="center", va="bottom", fontsize=7)
        ax.set_title(cls)
        ax.set_xticks(x, seqs, rotation=45 if len(seqs) > 6 else 0, fontsize=8)
        ax.set_ylim(0, 105)
        ax.set_xlabel("sequence", fontsize=9)
        ax.set_ylabel(f"{cls} IoU (%)", fontsize=9)
        ax.grid(axis="y", alpha=0.3)
    for k in range(ncls, rows * cols):
        axes[k // cols][k % cols].axis("off")
    handles = [Patch(facecolor=(0.6, 0.6, 0.6), **style(j)) for j in range(len(fusers))]
    # the title, then the legend (as many lines as it needs), right above the panels: no empty band
    ncol = min(len(fusers), 6)
    fig_w, fig_h = fig.get_size_inches()
    head_in = 0.3 + 0.22 * int(math.ceil(len(fusers) / ncol))   # the legend's lines
    fig.set_size_inches(fig_w, fig_h + head_in - 0.4)
    fig_h = fig.get_size_inches()[1]
    fig.tight_layout(rect=(0, 0, 1, 1 - head_in / fig_h))
    fig.suptitle(f"IoU per sequence: {seg_title(records)} on {records[0]['classes']}", fontsize=10, x=0.01,
                 y=1 - 0.05 / fig_h, ha="left", va="top")
    fig.legend(handles, [f"fuser {f}" for f in fusers], loc="upper left", ncol=ncol, fontsize=8,
               frameon=False, bbox_to_anchor=(0.0, 1 - 0.27 / fig_h), borderaxespad=0.2, columnspacing=1.2)
    return save_figure(fig, path, dpi=110)


def figure_sweep(table: Mapping[str, Any], path: str | os.PathLike[str]) -> Path:
    """Total mIoU of every setting of a ``dtsbench sweep`` beside the ``none`` baseline (sweep.png)."""
    plt = pyplot()
    labels = ["none"] + [" ".join(f"{k}={r['setting'][k]}" for k in table["grid"]) for r in table["rows"]]
    vals = [table["baseline"]["miou"] or 0.0] + [(r["total"]["miou"] or 0.0) for r in table["rows"]]
    fig, ax = plt.subplots(figsize=(max(5, 0.6 * len(labels) + 2), 3.5))
    ax.bar(range(len(vals)), [100 * v for v in vals], color=["0.6"] + ["C0"] * (len(vals) - 1))
    ax.set_xticks(range(len(vals)), labels, rotation=45, ha="right", fontsize=8)
    ax.set_ylabel("mIoU %")
    ax.set_ylim(min(100 * v for v in vals) - 2, max(100 * v for v in vals) + 1)
    ax.set_title(f"{table['fuser']} on {table['segmenter']}'s outputs", fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path, dpi=120)
