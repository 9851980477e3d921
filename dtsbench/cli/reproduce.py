"""``dtsbench reproduce table4|table2|table3``: one of the paper's experiments, next to its numbers."""
from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer

from dtsbench.cli import app
from dtsbench.cli.options import Progress


@app.command()
def reproduce(
    table: str = typer.Argument(..., help="table4 (KITTI tracking, two folds, DBLiDARNet and the Bayes "
                                "filter, 64x324), table2 (SqueezeSeg train/val lists, 64x512) or table3 "
                                "(Table II's protocol for each ablation preset)."),
    data: Optional[Path] = typer.Option(
        None, "--data", help="table4: the KITTI tracking root (training/velodyne, label_02, calib, oxts); "
        "table2/3: the SqueezeSeg data folder (lidar_2d/, ImageSet/train.txt, val.txt). Default: the embedded "
        "simulated benchmark (not the paper's data)."),
    out: Path = typer.Option(Path("reproduce"), "--out", help="Folder for results.json / results.csv, each "
                             "unit's checkpoint and evaluation; a rerun goes on where it stopped."),
    steps: Optional[int] = typer.Option(None, "--steps", min=1, help="Optimiser steps per unit (default: "
                                        "the full run, TrainConfig epochs)."),
    max_frames: Optional[int] = typer.Option(None, "--max-frames", min=1, help="At most N frames per "
                                             "sequence, in training and in testing."),
    device: Optional[str] = typer.Option(None, "--device", help="cpu or cuda (default: cuda if present). "
                                         "Several GPUs: torchrun --nproc-per-node N -m dtsbench.cli reproduce ..."),
    sequence: Optional[list[str]] = typer.Option(None, "--sequence", help="table4: only these sequences "
                                                 "(repeatable); both folds must keep one."),
    progress: Progress = None,
) -> None:
    """Run the paper's protocol for a table and print ours beside the paper's numbers (with differences)."""
    import os
    from dtsbench.training.reproduce import render, reproduce as run
    result = run(table, out, data=data, steps=steps, max_frames=max_frames, device=device, sequences=sequence,
                 progress=sys.stderr.isatty() if progress is None else progress,
                 log=lambda m: typer.echo(m, err=True), command=" ".join(["dtsbench", *sys.argv[1:]]))
    if os.environ.get("RANK", "0") == "0":
        typer.echo(render(result))
        typer.echo(f"wrote {out / 'results.json'} and {out / 'results.csv'}", err=True)
