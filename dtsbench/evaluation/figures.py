"""The figures of ``dtsbench evaluate --figures`` and ``dtsbench render``: a window of scans through the agent, drawn.

``render_window`` runs the scan loop over frames A:B of one sequence (after a few warm-up scans,
so that the fusers have a history) into a ``dtsbench.outputs.plots.Window``;
``dtsbench.outputs.plots.draw_window`` writes ``strip.png`` (the paper's Figure 1: ground truth,
segmenter, fused, as range images, wrong points red) and ``bev.png`` (the window's last scan
from above, ground truth beside the fused prediction). ``evaluation_figures`` makes the three
figures of ``evaluate --figures`` with the evaluation's own agent.
"""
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


def default_window(length: int, size: int = 6, warm: int = 10) -> tuple[int, int]:
    """The frames ``evaluate --figures`` draws: ``size`` scans after ``warm`` scans of history."""
    start = max(0, min(warm, length - size))
    return start, min(length, start + size)


def evaluation_figures(out: str | os.PathLike[str], results: Mapping[str, Any], agent, dataset) -> list[Path]:
    """strip.png, bev.png (a window of the first sequence through ``agent``) and consistency.png
    (mIoU and flip rate per sequence, from ``results``) into ``out``."""
    from dtsbench.outputs import charts, plots

    out = Path(out)
    records = list(results["records"]) + list(results.get("totals", []))
    paths = [charts.figure_bars(charts.bar_records(records), out / "consistency.png",
                               stream_key="stream_miou",
                               title=f"mIoU and flip rate per sequence: {records[0]['segmenter']}"
                                     + (" (diagnostic)" if records[0].get("diagnostic") else ""))]
    seq_id = str(records[0]["sequence"])
    start, stop = default_window(len(dataset.sequence(seq_id)))
    return paths + plots.draw_window(render_window(agent, dataset, seq_id, start, stop), out)
