"""``dtsbench render``: run the agent over a few scans and draw them (range-image strip and bird's-eye view)."""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from dtsbench.cli import app
from dtsbench.cli.options import (Benchmark, Classes, FixedFrame, Format, FuserOpts, Fusers, Rerun, Segmenter,
                                  SegmenterOpts, Split, Topic, Weights, bag_opts, parse_fuser_opts, parse_fusers,
                                  parse_opts)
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


@app.command()
def render(
    ctx: typer.Context,
    path: Optional[Path] = typer.Argument(None, help="Data set folder (any layout); default the embedded benchmark."),
    sequence: Optional[str] = typer.Option(None, "--sequence", "-s", help="Sequence id (default: the first)."),
    frames: str = typer.Option("10:16", "--frames", help=f"Frames A:B to draw (A to B-1, at most {MAX_STRIP} scans)."),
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
    view: Optional[str] = typer.Option(None, "--view", help="Strip view: kitti-tracking (64x324, front 90 deg; the "
                                       "default), squeezeseg (64x512) or full (64x2048, 360 deg: very wide)."),
    out: Path = typer.Option(Path("."), "--out", help="Folder for strip.png and bev.png."),
    topic: Topic = None,
    fixed_frame: FixedFrame = None,
    rerun: Rerun = None,
) -> None:
    """Draw what the agent does on a few consecutive scans: the paper's Figure 1 and a bird's-eye view.

    strip.png: one row per scan; columns ground truth, segmenter, each fuser (range images; in the prediction columns correct points keep their class colour, wrong ones are red). bev.png: the last scan from above, ground truth beside the labels of the first fuser other than none (the segmenter's with none alone) and their errors.

    The fusers see --warmup scans before A (fewer when A is smaller: the command says so). With --rerun FILE.rrd also a Rerun recording of frames A..B-1 (any number; the PNGs only when they fit a strip).
    """
    from dtsbench.evaluation.evaluate import render_window
    from dtsbench.evaluation.loop import open_agent
    from dtsbench.outputs.plots import draw_window
    start, stop = parse_frames(frames)
    if stop - start > MAX_STRIP and rerun is None:
        raise DtsbenchError(f"--frames {frames}: at most {MAX_STRIP} scans fit a strip")
    recorder = None
    if rerun is not None:
        from dtsbench.outputs.recording import RerunRecorder
        recorder = RerunRecorder(rerun)
        ctx.call_on_close(recorder.discard)   # a run that fails leaves an older recording as it was
    if view is not None:
        from dtsbench.projection import VIEWS
        if view not in VIEWS:
            raise DtsbenchError(f"--view {view!r}: known views are {', '.join(VIEWS)}")
    fusers = parse_fusers(fuser)
    agent, dataset, _ = open_agent(segmenter, fusers, parse_opts(segmenter_opt, "--segmenter-opt"),
                                   parse_fuser_opts(fuser_opt, fusers), weights=weights, data=path,
                                   benchmark=benchmark, split=split, classes=classes, format=data_format,
                                   data_opts=bag_opts(topic, fixed_frame))
    seq_id = sequence if sequence is not None else dataset.sequences[0]
    if recorder is not None:
        recorder.reset(str(seq_id), dataset.classes, agent.fuser_names)
    if warmup > start:
        typer.echo(f"dtsbench: the fusers see {start} scans before frame {start}, not --warmup {warmup}", err=True)
    window = render_window(agent, dataset, str(seq_id), start, stop, warmup=warmup, view=view,
                           on_scan=None if recorder is None else recorder.window_scan)
    if recorder is not None:
        recorder.close()
        typer.echo(str(rerun))
        if len(window.frames) > MAX_STRIP:
            return
    for p in draw_window(window, out):
        typer.echo(str(p))
