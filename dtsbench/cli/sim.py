"""``dtsbench simulate``: write simulated HDL-64E sequences in the KITTI tracking layout."""
from __future__ import annotations

import sys
from pathlib import Path

import typer

from dtsbench.cli import app
from dtsbench.cli.options import Progress


@app.command()
def simulate(
    out: Path = typer.Argument(..., help="Folder to write into (a KITTI tracking root: OUT/training/...)."),
    sequences: int = typer.Option(1, "--sequences", "-n", min=1, help="How many sequences (0000, 0001, ...)."),
    frames: int = typer.Option(100, "--frames", "-f", min=1, help="Scans per sequence (10 Hz)."),
    seed: int = typer.Option(0, "--seed", "-s", help="Seed of the whole run; the same seed gives the same bytes."),
    sim_version: int = typer.Option(
        2, "--sim-version", help="Simulator version: 2 (sim-v2, the default benchmark's) or 3 (adds a rolling "
        "shutter and per-laser range offsets and intensity gains, as sim-v3)."
    ),
    progress: Progress = None,
) -> None:
    """Simulate a Velodyne HDL-64E driving procedural streets and write KITTI tracking files.

    Each sequence is a new street (road, kerbs, sidewalks, side streets, facades, trees, poles, parked cars) with moving cars, pedestrians and cyclists, seen at 10 Hz.

    Written per sequence SSSS under OUT/training/: velodyne/SSSS/FFFFFF.bin, label_02/SSSS.txt, calib/SSSS.txt, oxts/SSSS.txt, and the exact per-point labels point_labels/SSSS/FFFFFF.label (one uint32 per point: class id | instance id << 16, class 0xFFFF outside the camera image), which the KITTI tracking reader prefers to the boxes.

    Read it back with: dtsbench inspect OUT
    """
    from dtsbench.errors import DtsbenchError
    from dtsbench.sim.writer import simulate as run
    if out.exists() and not out.is_dir():
        raise DtsbenchError(f"{out}: exists and is not a folder")
    show = sys.stderr.isatty() if progress is None else progress
    try:
        run(out, sequences=sequences, frames=frames, seed=seed, progress=show, sim_version=sim_version)
    except OSError as exc:
        raise DtsbenchError(f"{exc.filename or out}: cannot write ({exc.strerror})") from None
    typer.echo(f"wrote {sequences} sequence(s) x {frames} scans to {out}", err=True)
