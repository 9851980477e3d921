"""``dtsbench render``: run the agent over a few scans and draw them (range-image strip and bird's-eye view).

The same functions make the figures of ``dtsbench evaluate --figures``: ``render_window`` runs a
segmenter and its fusers over frames A:B of one sequence (after a few warm-up scans, so that the
fusers have a history), ``draw_window`` writes ``strip.png`` (the paper's Figure 1: ground truth,
segmenter, fused, as range images, wrong points red) and ``bev.png`` (the window's last scan from
above, ground truth beside the fused prediction).
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping, Optional, Sequence

import typer

from dtsbench.cli import app
from dtsbench.cli.options import Benchmark, Classes, Format, FuserOpts, Fusers, Segmenter, SegmenterOpts, Split, Weights
from dtsbench.cli.options import FixedFrame, Rerun, Topic, bag_options
from dtsbench.errors import DtsbenchError

MAX_STRIP = 12
"""At most this many scans in one strip (each is a panel as wide as the range image)."""


def parse_frames(text: str) -> tuple[int, int]:
    """``"A:B"`` -> (A, B): frames A..B-1 (a Python slice); ``"A"`` -> (A, A + 1)."""
    a, sep, b = text.partition(":")
    try:
        start = int(a) if a.strip() else 0
        stop = int(b) if sep else start + 1
    except ValueError:
        raise DtsbenchError(f"--frames {text!r}: write it as A:B (frames A to B-1), e.g. 10:16") from None
    if start < 0 or stop <= start:
        raise DtsbenchError(f"--frames {text!r}: need 0 <= A < B")
    return start, stop


@dataclass
class Window:
    """What the agent did on frames A..B-1 of one sequence."""

    sequence: str
    frames: list[int] = field(default_factory=list)
    points: list = field(default_factory=list)        # (N, 4) per scan
    ground_truth: list = field(default_factory=list)  # (N,) or None per scan
    segmenter: list = field(default_factory=list)     # (N,) arg-max of the segmenter per scan
    fused: dict = field(default_factory=dict)         # fuser -> [(N,) per scan]
    segmenter_name: str = ""
    diagnostic: bool = False
    classes: Any = None
    view: Any = "kitti-tracking"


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


def draw_window(w: Window, out: str | os.PathLike[str], *, prefix: str = "") -> list[Path]:
    """Write ``<prefix>strip.png`` and ``<prefix>bev.png`` for a rendered window into ``out``."""
    from dtsbench import plots

    out = Path(out)
    seg = w.segmenter_name + (" (diagnostic)" if w.diagnostic else "")
    rows = {f"segmenter\n{seg}": w.segmenter}
    fusers = [f for f in w.fused if f != "none"]
    for f in fusers:
        rows[f"fused\n{f}"] = w.fused[f]
    span = f"{w.frames[0]}-{w.frames[-1]}" if len(w.frames) > 1 else f"{w.frames[0]}"
    title = (f"sequence {w.sequence}, frames {span}: {seg}"
             + (f" + {', '.join(fusers)}" if fusers else "") + " (red = wrong)")
    strip = plots.figure_strip(w.points, w.ground_truth, rows, out / f"{prefix}strip.png",
                               classes=w.classes, view=w.view, frames=w.frames, title=title)
    last = len(w.frames) - 1
    name = fusers[0] if fusers else None
    pred = w.fused[name][last] if name else w.segmenter[last]
    bev = plots.figure_bev(w.points[last], w.ground_truth[last], pred, out / f"{prefix}bev.png",
                           classes=w.classes,
                           title=f"sequence {w.sequence}, frame {w.frames[last]}: "
                                 f"{seg}" + (f" + {name}" if name else ""))
    return [strip, bev]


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
    from dtsbench.evaluate import open_agent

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
    return paths + draw_window(window, out)


@app.command()
def render(
    ctx: typer.Context,
    path: Optional[Path] = typer.Argument(None, help="Data set folder (any layout dtsbench reads); "
                                                     "left out: the embedded benchmark."),
    sequence: Optional[str] = typer.Option(None, "--sequence", "-s",
                                           help="Sequence id (default: the first)."),
    frames: str = typer.Option("10:16", "--frames",
                               help=f"Frames A:B to draw (A to B-1, at most {MAX_STRIP} scans)."),
    segmenter: Segmenter = "dblidarnet",
    segmenter_opt: SegmenterOpts = None,
    weights: Weights = None,
    fuser: Fusers = "bayes",
    fuser_opt: FuserOpts = None,
    warmup: int = typer.Option(10, "--warmup", min=0,
                               help="Scans before A run through the agent (not drawn), so the fusers have a history."),
    benchmark: Benchmark = None,
    split: Split = "test",
    data_format: Format = None,
    classes: Classes = None,
    view: Optional[str] = typer.Option(None, "--view",
                                       help="Range-image view of the strip: kitti-tracking (64x324, front 90 deg; the default), "
                                            "squeezeseg (64x512) or full (64x2048, 360 deg: very wide)."),
    out: Path = typer.Option(Path("."), "--out", help="Folder for strip.png and bev.png."),
    topic: Topic = None,
    fixed_frame: FixedFrame = None,
    rerun: Rerun = None,
) -> None:
    """Draw what the agent does on a few consecutive scans: the paper's Figure 1 and a bird's-eye view.

    strip.png: one column per scan, rows ground truth / segmenter / each fuser as range images;
    in the prediction rows correct points keep their class colour (car green, pedestrian orange,
    cyclist blue) and wrong ones are red. bev.png: the last scan from above, ground truth beside
    the first fuser's labels and its errors.

    With --rerun FILE.rrd also a Rerun recording of frames A..B-1 (any number of them; the PNGs
    are drawn only when the window fits a strip), see dtsbench.recording.
    """
    from dtsbench.cli.options import parse_fuser_opts, parse_fusers, parse_opts
    from dtsbench.evaluate import open_agent

    start, stop = parse_frames(frames)
    if stop - start > MAX_STRIP and rerun is None:
        raise DtsbenchError(f"--frames {frames}: at most {MAX_STRIP} scans fit a strip")
    bag_options(ctx, topic, fixed_frame)
    recorder = on_step = None
    if rerun is not None:
        from dtsbench.recording import RerunRecorder

        recorder = RerunRecorder(rerun)
        ctx.call_on_close(recorder.close)
        on_step = recorder.window_step
    if view is not None:
        from dtsbench.projection import VIEWS

        if view not in VIEWS:
            raise DtsbenchError(f"--view {view!r}: known views are {', '.join(VIEWS)}")
    fusers = parse_fusers(fuser)
    agent, dataset, _ = open_agent(segmenter, fusers, parse_opts(segmenter_opt, "--segmenter-opt"),
                                   parse_fuser_opts(fuser_opt, fusers), weights=weights, data=path,
                                   benchmark=benchmark, split=split, classes=classes, format=data_format)
    seq_id = sequence if sequence is not None else dataset.sequences[0]
    if recorder is not None:
        recorder.reset(str(seq_id), dataset.classes, agent.fuser_names)
    window = render_window(agent, dataset, str(seq_id), start, stop, warmup=warmup, view=view, on_step=on_step)
    if recorder is not None:
        recorder.close()
        typer.echo(str(rerun))
        if len(window.frames) > MAX_STRIP:
            return
    for p in draw_window(window, out):
        typer.echo(str(p))
