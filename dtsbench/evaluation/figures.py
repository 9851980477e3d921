"""The figures of ``dtsbench evaluate --figures`` and ``dtsbench render``: a window of the agent rerun, drawn by ``dtsbench.plots``.

``render_window`` runs a segmenter and its fusers over frames A:B of one sequence (after a few
warm-up scans, so that the fusers have a history) into a ``dtsbench.plots.Window``;
``dtsbench.plots.draw_window`` writes ``strip.png`` (the paper's Figure 1: ground truth,
segmenter, fused, as range images, wrong points red) and ``bev.png`` (the window's last scan
from above, ground truth beside the fused prediction). ``evaluation_figures`` makes the three
figures of ``evaluate --figures`` from a finished results.json.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping, Sequence

from dtsbench.plots import Window


def render_window(agent, dataset, sequence: str, start: int, stop: int, *, warmup: int = 10,
                  view: Any = None, on_step: Any = None) -> Window:
    """Run ``agent`` from frame max(0, start - warmup) to stop - 1; keep frames start..stop-1.

    ``on_step(frame, step, kept)``, when given, sees every scan run (kept: whether it is drawn).
    """
    import numpy as np

    from dtsbench.errors import DataError

    if sequence not in dataset.sequences:
        raise DataError(getattr(dataset, "root", None),
                        f"no sequence {sequence!r}; it holds {', '.join(dataset.sequences) or 'none'}")
    seq = dataset.sequence(sequence)
    if start >= len(seq):
        raise DataError(getattr(dataset, "root", None),
                        f"sequence {sequence} has {len(seq)} scans; --frames starts at {start}")
    stop = min(stop, len(seq))
    seg = agent.segmenter
    w = Window(sequence, segmenter_name=agent.seg_name, classes=dataset.classes,
               diagnostic=bool(getattr(seg, "diagnostic", False) or getattr(seg, "needs_ground_truth", False)),
               fused={f: [] for f in agent.fuser_names},
               view=view or "kitti-tracking")
    agent.reset()
    for i in range(max(0, start - int(warmup)), stop):
        frame = seq.frame(i)
        agent.observe_ground_truth(frame.labels)
        step = agent.step(frame.scan)
        if on_step is not None:
            on_step(frame, step, i >= start)
        if i < start:
            continue
        w.frames.append(int(frame.scan.frame))
        w.points.append(frame.scan.points)
        w.ground_truth.append(frame.labels)
        w.segmenter.append(np.argmax(step.probs, axis=1) if len(frame.scan) else np.zeros(0, np.int64))
        for f in agent.fuser_names:
            w.fused[f].append(step.labels[f])
    return w


def default_window(length: int, size: int = 6, warm: int = 10) -> tuple[int, int]:
    """The frames ``evaluate --figures`` draws: ``size`` scans after ``warm`` scans of history."""
    start = max(0, min(warm, length - size))
    return start, min(length, start + size)


def evaluation_figures(out: str | os.PathLike[str], results: Mapping[str, Any], *, data=None,
                       benchmark=None, split: str = "test", format=None, classes=None,
                       segmenter="dblidarnet", segmenter_opts=None, weights=None,
                       fusers: Sequence[str] = ("none",), fuser_opts=None,
                       sequence: str | None = None, frames: tuple[int, int] | None = None) -> list[Path]:
    """The three figures of ``dtsbench evaluate --figures``: strip.png, bev.png, consistency.png."""
    from dtsbench import plots
    from dtsbench.evaluation.resolve import open_agent

    out = Path(out)
    records = list(results["records"]) + list(results.get("totals", []))
    paths = [plots.figure_bars(plots.bar_records(records), out / "consistency.png",
                               stream_key="stream_miou",
                               title=f"mIoU and flip rate per sequence: {records[0]['segmenter']}"
                                     + (" (diagnostic)" if records[0].get("diagnostic") else ""))]
    agent, dataset, _ = open_agent(segmenter, list(fusers), segmenter_opts, fuser_opts, weights=weights,
                                   data=data, benchmark=benchmark, split=split, classes=classes, format=format)
    seq_id = sequence or str(records[0]["sequence"])
    start, stop = frames or default_window(len(dataset.sequence(seq_id)))
    window = render_window(agent, dataset, seq_id, start, stop)
    return paths + plots.draw_window(window, out)


__all__ = ["default_window", "evaluation_figures", "render_window"]
