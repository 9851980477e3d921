"""The figures of ``dtsbench evaluate --figures`` and ``dtsbench render``: a window of scans through the agent, drawn."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from dtsbench.errors import DataError
from dtsbench.evaluation.loop import run
from dtsbench.outputs.plots import Window


def render_window(agent, dataset, sequence: str, start: int, stop: int, *, warmup: int = 10,
                  view: Any = None, on_scan: Any = None) -> Window:
    """Run ``agent`` from frame max(0, start - warmup) to stop - 1; keep frames start..stop-1.

    ``on_scan(out, drawn)``, when given, sees every scan run (a Rerun recording; ``drawn``: the
    scan is one of the window's, not a warm-up one)."""
    if sequence not in dataset.sequences:
        raise DataError(getattr(dataset, "root", None),
                        f"no sequence {sequence!r}; it holds {', '.join(dataset.sequences) or 'none'}")
    seq = dataset.sequence(sequence)
    if start >= len(seq):
        raise DataError(getattr(dataset, "root", None),
                        f"sequence {sequence} has {len(seq)} scans; --frames starts at {start}")
    seg = agent.segmenter
    w = Window(sequence, segmenter_name=agent.seg_name, classes=dataset.classes,
               diagnostic=bool(getattr(seg, "diagnostic", False) or getattr(seg, "needs_ground_truth", False)),
               fused={f: [] for f in agent.fuser_names}, view=view or "kitti-tracking")
    for out in run(agent, seq, start=max(0, start - int(warmup)), stop=stop):
        if on_scan is not None:
            on_scan(out, out.index >= start)
        if out.index < start:
            continue
        w.frames.append(int(out.scan.frame))
        w.points.append(out.scan.points)
        w.ground_truth.append(out.frame.labels)
        w.segmenter.append(np.argmax(out.step.probs, axis=1) if len(out.scan) else np.zeros(0, np.int64))
        for f in agent.fuser_names:
            w.fused[f].append(out.step.labels[f])
    return w


def evaluation_figures(out: str | os.PathLike[str], results: Mapping[str, Any], agent, dataset) -> list[Path]:
    """strip.png, bev.png (6 scans of the first sequence through ``agent``) and consistency.png
    (mIoU and flip rate per sequence, from ``results``) into ``out``."""
    from dtsbench.outputs import charts, plots
    from dtsbench.outputs.tables import seg_title
    out = Path(out)
    records = list(results["records"]) + list(results.get("totals", []))
    paths = [charts.figure_bars(charts.bar_records(records), out / "consistency.png",
                               stream_key="stream_miou",
                               title=f"mIoU and flip rate per sequence: {seg_title(records)}")]
    seq_id = str(records[0]["sequence"])
    n = len(dataset.sequence(seq_id))
    start = max(0, min(10, n - 6))   # 6 scans after 10 of history
    return paths + plots.draw_window(render_window(agent, dataset, seq_id, start, min(n, start + 6)), out)
