"""``dtsbench inspect`` (what a data set holds, and lacks for scoring, fusion and training) and
``dtsbench simulate`` (simulated HDL-64E sequences in the KITTI tracking layout)."""
from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Optional

import typer

from dtsbench.cli import app
from dtsbench.cli.options import Classes, Format, MaxFrames, Progress, Sequences, split_list


def summarise(ds, limit: int | None = None, sequences: list[str] | None = None, progress: bool = False) -> dict:
    """A JSON-ready summary of a data set, reading its scans one at a time."""
    import numpy as np
    from tqdm import tqdm
    from dtsbench.errors import DataError
    names = list(ds.classes.names)

    def by_class(hist):
        return {**{n: int(h) for n, h in zip(names, hist)}, "ignore": int(hist[-1])}
    seq_ids = ds.sequences
    if sequences:
        unknown = [s for s in sequences if s not in seq_ids]
        if unknown:
            raise DataError(ds.root, f"no sequence {unknown[0]!r}; sequences: {', '.join(seq_ids)}")
        seq_ids = [s for s in seq_ids if s in sequences]
    out_seqs = []
    total_hist = np.zeros(len(names) + 1, dtype=np.int64)  # last bin: ignore
    for sid in seq_ids:
        seq = ds.sequence(sid)
        n = len(seq) if limit is None else min(limit, len(seq))
        counts, labelled, posed = [], 0, False
        hist = np.zeros(len(names) + 1, dtype=np.int64)
        for i in tqdm(range(n), desc=f"sequence {sid}", unit="scan", disable=not progress, file=sys.stderr,
                      leave=False):
            fr = seq.frame(i)
            counts.append(len(fr.scan))
            posed = posed or not np.allclose(fr.scan.pose, np.eye(4))
            if fr.labels is not None:
                labelled += 1
                hist += np.bincount(np.where(fr.labels < 0, len(names), fr.labels), minlength=len(names) + 1)
        total_hist += hist
        c = np.asarray(counts, dtype=np.int64)
        points = ({"min": int(c.min()), "median": float(np.median(c)), "max": int(c.max()), "total": int(c.sum())}
                  if c.size else {"min": 0, "median": 0.0, "max": 0, "total": 0})
        out_seqs.append({"id": sid, "scans": len(seq), "scans_read": n, "labelled_scans": labelled, "posed": posed,
                         "points": points, "labels": by_class(hist)})
    out = {"path": str(ds.root), "format": ds.format, "split": getattr(ds, "split", None),
           "class_set": ds.classes.name, "classes": names, "sequences": out_seqs, "labels": by_class(total_hist)}
    return {**out, "uses": uses(out)}


LABELS = "KITTI tracking: label_02/ or point_labels/; SemanticKITTI: labels/; SqueezeSeg: the .npy's 6th channel"


def uses(summary: dict) -> dict[str, str]:
    """For scoring, fusion and training: "ready (...)" or what the data set lacks, from a summary."""
    n = sum(s["labelled_scans"] for s in summary["sequences"])
    return {"scoring": f"ready ({n} labelled scans)" if n else f"lacks ground truth ({LABELS}): nothing is scored",
            "fusion": "ready (the scans have poses)" if any(s["posed"] for s in summary["sequences"]) else
            "lacks poses (KITTI tracking: oxts/ and calib/; SemanticKITTI: poses.txt and calib.txt; ROS bags: /tf): "
            "the fusers estimate the motion by ICP instead (slower, less exact)",
            "training": f"ready ({n} labelled scans)" if n else f"lacks labelled scans ({LABELS})"}


def _print_tables(summary: dict) -> None:
    from rich.console import Console
    from rich.table import Table
    console = Console()
    console.print(f"[bold]{summary['path']}[/bold]: format [cyan]{summary['format']}[/cyan]"
                  + (f" ({summary['split']} split)" if summary.get("split") else "")
                  + f", class set [cyan]{summary['class_set']}[/cyan], {len(summary['sequences'])} sequence(s)")
    for use, verdict in summary["uses"].items():
        console.print(f"{use}: {verdict}")
    seqs = Table(title="Sequences", show_lines=False)
    for col in ("sequence", "scans", "labelled", "points min", "points median", "points max"):
        seqs.add_column(col, justify="right" if col != "sequence" else "left")
    for s in summary["sequences"]:
        read = "" if s["scans_read"] == s["scans"] else f" ({s['scans_read']} read)"
        p = s["points"]
        seqs.add_row(s["id"], f"{s['scans']}{read}", str(s["labelled_scans"]), f"{p['min']:,}",
                     f"{p['median']:,.0f}", f"{p['max']:,}")
    console.print(seqs)
    left = summary.get("left_out") or {}
    if left.get("points") or left.get("files"):
        console.print(f"left out (see the warnings): {left.get('points', 0):,} labelled point(s) with raw ids not "
                      f"in the label map, scored as ignored; {left.get('files', 0):,} file(s) skipped")
    labels = summary["labels"]
    total = sum(labels.values())
    if total == 0:
        console.print("no labelled scans: nothing to histogram")
        return
    hist = Table(title="Labelled points per class")
    for col in ("class", "points", "share"):
        hist.add_column(col, justify="left" if col == "class" else "right")
    for name, count in labels.items():
        hist.add_row(name, f"{count:,}", f"{100.0 * count / total:.2f} %")
    console.print(hist)
    if summary["format"] == "kitti_tracking" and labels.get("ignore"):
        console.print("ignore: points outside the left camera's image (KITTI labels nothing there), and points "
                      "in boxes of unscored types (Van, Truck, Tram, Misc, ...) or DontCare regions")


@app.command()
def inspect(
    path: Optional[Path] = typer.Argument(None, show_default=False, help="Data set folder or ROS bag (any layout "
                                          "dtsbench reads); default the embedded benchmark's test split."),
    json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON on stdout instead of tables."),
    classes: Classes = None,
    format: Format = None,
    sequence: Sequences = None,
    limit: MaxFrames = None,
    progress: Progress = None,
) -> None:
    """Show what a data set holds: the format detected, its sequences, scans per sequence, points per scan (min / median / max), the labelled points per class, and what it lacks for scoring (labels), fusion (poses) and training (labels). Scans are read one at a time."""
    from dtsbench.cli import one_line_warnings
    from dtsbench.datasets.base import open_dataset
    from dtsbench.errors import DtsbenchError
    if path is None:
        try:
            from dtsbench.sim.benchmark import DEFAULT_BENCHMARK, benchmark_path
        except ImportError as exc:
            raise DtsbenchError(f"the embedded benchmark is not available ({exc}); give a data set folder: "
                                "dtsbench inspect PATH") from None
        typer.echo(f"inspecting the embedded benchmark {DEFAULT_BENCHMARK!r} (test split)", err=True)
        path = Path(benchmark_path(DEFAULT_BENCHMARK, split="test", progress=True))  # plain lines off a terminal
    show = sys.stderr.isatty() if progress is None else progress
    ignored = {"points": 0, "files": 0}
    with one_line_warnings(ignored):
        ds = open_dataset(path, format=format, classes=classes)
        summary = summarise(ds, limit=limit, sequences=split_list(sequence), progress=show)
    summary["left_out"] = ignored   # what the readers left out, each named in a warning above
    if json_out:
        typer.echo(json.dumps(summary, indent=2))
    else:
        _print_tables(summary)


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
