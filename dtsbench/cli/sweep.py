"""``dtsbench sweep``: a fuser's options over a grid on Ray Tune, on one recording of the segmenter's outputs."""
from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from dtsbench.cli import app
from dtsbench.cli.options import (Benchmark, Classes, Data, Format, FuserOpts, MaxFrames, Progress, RayAddress, Segmenter,
                                  SegmenterOpts, Sequences, Split, Weights, parse_opts, split_list)


@app.command()
def sweep(
    data: Data = None,
    benchmark: Benchmark = None,
    split: Split = "test",
    data_format: Format = None,
    sequences: Sequences = None,
    segmenter: Segmenter = "dblidarnet",
    segmenter_opt: SegmenterOpts = None,
    weights: Weights = None,
    fuser: str = typer.Option("bayes", "--fuser", help="The fuser whose options are swept (one)."),
    fuser_opt: FuserOpts = None,
    grid: Optional[list[str]] = typer.Option(None, "--grid",
                                             help="option=v1,v2,... (repeatable; further option=... words "
                                                  "after it count too): every combination is one setting."),
    more: Optional[list[str]] = typer.Argument(None, help="More option=v1,v2,... grid items.", show_default=False),
    classes: Classes = None,
    out: Path = typer.Option(..., "--out", help="Sweep folder (outputs/, baseline/, trials/, sweep.csv, sweep.md, "
                                                "sweep.png); rerun with it to resume."),
    max_frames: MaxFrames = None,
    workers: str = typer.Option("auto", "--workers", help="Trials at once (auto: one per usable core)."),
    ray_address: RayAddress = None,
    progress: Progress = None,
) -> None:
    """Run a fuser with every setting of a grid (as Ray Tune trials, in parallel, resumable) on the same segmenter outputs; write one table (sweep.csv, sweep.md) and one plot (sweep.png).

    The segmenter runs once (its records are the `none` baseline) and its probabilities are recorded in OUT/outputs; every setting is then an evaluation of the fuser on those recorded outputs. Needs Ray Tune: the optional dependency group tune of dtsbench.
    """
    import sys
    from dtsbench.cli.evaluate import _console
    from dtsbench.errors import DtsbenchError
    from dtsbench.evaluation.plan import parse_workers
    from dtsbench.evaluation.sweep import parse_grid, sweep as run_sweep
    if "," in fuser:
        raise DtsbenchError("--fuser: sweep one fuser at a time")
    # F:KEY=VAL and KEY=VAL alike: the one fuser swept takes them all
    opts = parse_opts([i.partition("=")[0].rpartition(":")[2] + "=" + i.partition("=")[2] if "=" in i else i
                       for i in fuser_opt or []], "--fuser-opt")
    table = run_sweep(fuser=fuser, grid=parse_grid([*(grid or []), *(more or [])]), out=out, data=data,
                      benchmark=benchmark, split=split, segmenter=segmenter,
                      segmenter_opts=parse_opts(segmenter_opt, "--segmenter-opt"), weights=weights,
                      fuser_opts=opts, classes=classes, format=data_format, sequences=split_list(sequences),
                      max_frames=max_frames, workers=parse_workers(workers), ray_address=ray_address,
                      progress=sys.stderr.isatty() if progress is None else progress,
                      log=lambda m: typer.echo(m, err=True))
    from rich.table import Table
    keys = list(table["grid"])
    t = Table(title=f"dtsbench sweep: {fuser} on {table['segmenter']}'s outputs (total mIoU %)")
    for k in [*keys, "mIoU %", "gain vs none"]:
        t.add_column(k, justify="right")
    base = table["baseline"]["miou"]
    t.add_row(*(["none"] + [""] * (len(keys) - 1)), "-" if base is None else f"{100 * base:.2f}", "")
    for r in table["rows"]:
        m = r["total"]["miou"]
        gain = "" if m is None or base is None else f"{100 * (m - base):+.2f}"
        t.add_row(*[str(r["setting"][k]) for k in keys], "-" if m is None else f"{100 * m:.2f}", gain)
    _console(80).print(t)
    typer.echo(f"results: {out / 'sweep.csv'}, {out / 'sweep.md'}, {out / 'sweep.png'}")
