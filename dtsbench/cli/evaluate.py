"""``dtsbench evaluate`` (scores a segmenter and its fusers) and ``dtsbench bench`` (times each stage)."""
from __future__ import annotations

import json
import sys
import time
from datetime import datetime
from pathlib import Path
from typing import Optional

import typer

from dtsbench.cli import app
from dtsbench.cli.options import (OUTPUT, STREAM, Benchmark, Classes, Data, FixedFrame, Format, FuserOpts, Fusers, MaxFrames,
                                  Progress, RayAddress, Rerun, Segmenter, SegmenterOpts, Sequences, Split, Topic, Weights,
                                  Workers, bag_opts, opt, parse_fuser_opts, parse_fusers, parse_opts, split_list)


def _table_width(table) -> int:
    """Characters a rich table needs so that no header or cell is cut."""
    def lines(col):
        return [ln for c in [col.header, *col._cells] for ln in str(c).replace("[bold]", "").replace("[/bold]", "").split("\n")]
    return 1 + sum(max(max(map(len, lines(col))), 3) + 3 for col in table.columns)


def _console(min_width: int = 80):
    from rich.console import Console
    c = Console()
    return c if c.width >= min_width else Console(width=min_width)


@app.command()
def evaluate(
    ctx: typer.Context,
    data: Data = None,
    benchmark: Benchmark = None,
    split: Split = "test",
    data_format: Format = None,
    sequences: Sequences = None,
    max_frames: MaxFrames = None,
    classes: Classes = None,
    topic: Topic = None,
    fixed_frame: FixedFrame = None,
    segmenter: Segmenter = "dblidarnet",
    segmenter_opt: SegmenterOpts = None,
    weights: Weights = None,
    fuser: Fusers = "none",
    fuser_opt: FuserOpts = None,
    out: Optional[Path] = opt(None, "--out", panel=OUTPUT, metavar="DIR",
                              help="Results folder (default runs/eval-<time>); rerun with the same one to resume."),
    save_predictions: Optional[Path] = opt(None, "--save-predictions", panel=OUTPUT, metavar="DIR",
                                           help="Write each scan's labels here (.label files, the data's format)."),
    save_probabilities: Optional[Path] = opt(None, "--save-probabilities", panel=OUTPUT, metavar="DIR", help="Write "
        "each scan's segmenter probabilities here (.npz); `--segmenter predictions --segmenter-opt path=DIR` replays them."),
    as_json: bool = opt(False, "--json", panel=OUTPUT, help="Print the records as JSON instead of tables."),
    figures: bool = opt(False, "--figures", panel=OUTPUT, help="Also write strip.png (the paper's Figure 1), bev.png "
                        "and consistency.png."),
    rerun: Rerun = None,
    progress: Progress = None,
    clock: str = opt("offline", "--clock", panel=STREAM, metavar="MODE", help="offline: score each scan against the "
                     "output for it; stream: also replay the sensor at 10 Hz and score the latest output ready in time "
                     "(streaming IoU, Li et al. 2020)."),
    latency: str = opt("simulated", "--latency", panel=STREAM, metavar="MODE",
                       help="With --clock stream: simulated (fixed stage times, reproducible) or measured."),
    speed: float = opt(1.0, "--speed", panel=STREAM, metavar="X",
                       help="With --clock stream: divide every latency by X (a machine X times faster)."),
    stage_ms: Optional[str] = opt(None, "--stage-ms", panel=STREAM, metavar="MS", help="With --latency simulated: "
                                  "segment=630,fuse=6 (fuse:NAME=MS for one fuser) or a `dtsbench bench --json` file; "
                                  "default those in --out, else a short bench run."),
    vc_n: int = opt(5, "--vc-n", panel=STREAM, min=2, metavar="N", help="Window of the VC_n consistency score "
                    "(share of points whose label stays over n scans while their truth does)."),
    workers: Workers = "auto",
    ray_address: RayAddress = None,
) -> None:
    """Score a segmenter and its fusers: class IoU per sequence (the paper's Table IV), totals, flip rates.

    IoU sums intersections and unions over a sequence's scans before dividing; "-": the class is in neither truth nor prediction. Scans without ground truth stream through but are not scored (a run with none prints what it did). Writes results.json, results.csv and iou.png into --out after every sequence.
    """
    from dtsbench.evaluation.evaluate import evaluate as run_evaluate
    from dtsbench.evaluation.plan import parse_workers
    from dtsbench.evaluation.scorers import evaluation_scorers
    from dtsbench.outputs.tables import extra_tables, iou_table, temporal_table, totals_table
    from dtsbench.runtime.atomic import folder_lock
    from dtsbench.runtime.kernels import announce, watch
    fusers = parse_fusers(fuser)
    log = lambda m: typer.echo(m, err=True)  # noqa: E731
    ctx.with_resource(watch(log, announce(log), quiet=None))  # a line now, one per kernel compiled
    if out is None:
        out = Path("runs") / datetime.now().strftime("eval-%Y%m%d-%H%M%S")
    # --out is held from its first read (stage times to resume) to the tables printed from it
    ctx.with_resource(folder_lock(out))
    command = " ".join(["dtsbench", *sys.argv[1:]]) if Path(sys.argv[0]).name in ("dtsbench", "__main__.py") \
        else " ".join(sys.argv)
    seg_opts = parse_opts(segmenter_opt, "--segmenter-opt")
    fuser_opts = parse_fuser_opts(fuser_opt, fusers)
    scorers = evaluation_scorers(fusers, fuser_opts, clock=clock, latency=latency, speed=speed, stage_ms=stage_ms,
                                 vc_n=vc_n)
    if rerun is not None:  # the recording follows the scans like a scorer (dtsbench.outputs.recording)
        from dtsbench.outputs.recording import RerunRecorder
        recorder = RerunRecorder(rerun)
        ctx.call_on_close(recorder.discard)   # a run that fails leaves an older recording as it was
        scorers = [*scorers, recorder]
    t0 = time.perf_counter()
    results = run_evaluate(
        data=data, benchmark=benchmark, split=split, sequences=split_list(sequences), segmenter=segmenter,
        segmenter_opts=seg_opts, weights=weights, fusers=fusers, fuser_opts=fuser_opts, classes=classes, out=out,
        save_predictions=save_predictions, save_probabilities=save_probabilities, max_frames=max_frames,
        progress=progress, command=command, format=data_format, data_opts=bag_opts(topic, fixed_frame),
        scorers=scorers, workers=parse_workers(workers), ray_address=ray_address, figures=figures, log=log)
    if rerun is not None:
        recorder.close()
        if recorder.keep_old:
            typer.echo(f"dtsbench: {rerun}: kept as it was (every sequence had finished before)", err=True)
    if as_json:
        typer.echo(json.dumps(results, indent=1))
        return
    if not any(t.get("scored_scans") for t in results.totals):   # predict-only: no ground truth to score
        return _summary(results.totals, time.perf_counter() - t0, [out / "results.json", out / "results.csv",
                        save_predictions, save_probabilities, rerun])
    tables = [iou_table(results.records, results.totals), totals_table(results.totals, results.class_names)]
    console = _console(max(_table_width(t) for t in tables))
    temporal = temporal_table(results.records, results.totals)
    tables += [] if temporal is None else [temporal]   # which has the consistency and streaming totals
    for t in [*tables, *extra_tables(results.totals, exclude=() if temporal is None else ("consistency", "streaming"))]:
        console.print(t)
    console.print(f"results: {out / 'results.json'}, {out / 'results.csv'}, {out / 'iou.png'}"
                  + (f", {out / 'strip.png'}, {out / 'bev.png'}, {out / 'consistency.png'}" if figures else "")
                  + (f", {rerun} (open it with: rerun {rerun})" if rerun is not None else ""))


def _summary(totals: list[dict], seconds: float, paths: list[Optional[Path]]) -> None:
    """What a run without ground truth did: scans, time, files written."""
    wrote = [f"{p} ({sum(f.is_file() for f in p.rglob('*'))} files)" if p.is_dir() else str(p) for p in paths if p and p.exists()]
    typer.echo(f"no ground truth: {max(t['scans'] for t in totals)} scans through {totals[0]['segmenter']} and "
               f"{', '.join(t['fuser'] for t in totals)} in {seconds:.0f} s, nothing scored; wrote {', '.join(wrote)}")


@app.command()
def bench(
    data: Data = None,
    benchmark: Benchmark = None,
    split: Split = "test",
    data_format: Format = None,
    sequence: Optional[str] = typer.Option(None, "--sequence", "-s", help="Sequence to time (default the first)."),
    segmenter: Segmenter = "dblidarnet",
    segmenter_opt: SegmenterOpts = None,
    weights: Weights = None,
    fuser: Fusers = "none",
    fuser_opt: FuserOpts = None,
    classes: Classes = None,
    frames: int = typer.Option(50, "--max-frames", "-n", min=1, help="Scans to time (after 2 warm-up scans)."),
    sensor_hz: float = typer.Option(10.0, "--sensor-hz", help="Sensor rate for the real-time factor."),
    as_json: bool = typer.Option(False, "--json", help="Print the timings as JSON."),
    backends: bool = typer.Option(False, "--backends", help="Also time DBLiDARNet's CPU inference backends (plain module, fast, fast-numba) side by side on its view's size and 64x512, batch 1, float32: median ms, ratio to plain, largest logit difference."),
    repeats: int = typer.Option(7, "--repeats", min=1, help="With --backends: timed calls of each backend at each size, alternated (the table shows their median)."),
    topic: Topic = None,
    fixed_frame: FixedFrame = None,
    workers: Optional[str] = typer.Option(None, "--workers", help="Instead: the whole evaluation (at most --max-frames "
                                          "scans a sequence) once per worker count of this list (1,2): scans/s and scaling."),
    save: Optional[Path] = typer.Option(None, "--save", help="With --workers: also write the result to this JSON file."),
    progress: Progress = None,
) -> None:
    """Time each stage per scan (read, project, segment, fuse, score) and end to end.

    Prints the median ms and scans/s of every stage and the real-time factor against the sensor (10 Hz: a factor of 1 keeps up exactly). The projection is timed apart, for the segmenter's own view (else the full 360-degree view); a segmenter projects inside its predict, so it is not added to the end-to-end time.
    """
    from dtsbench.evaluation.bench import bench as run_bench
    from dtsbench.outputs.tables import backends_table, bench_table
    from dtsbench.runtime.kernels import announce
    fusers = parse_fusers(fuser)
    announce(lambda m: typer.echo(m, err=True))  # one line when numba kernels will compile now
    common = dict(data=data, benchmark=benchmark, split=split, format=data_format, segmenter=segmenter,
                  segmenter_opts=parse_opts(segmenter_opt, "--segmenter-opt"), weights=weights, fusers=fusers,
                  fuser_opts=parse_fuser_opts(fuser_opt, fusers), classes=classes, data_opts=bag_opts(topic, fixed_frame))
    if workers is not None:
        return _bench_workers(workers, save, as_json, progress, sequences=[sequence] if sequence else None,
                              max_frames=frames, **common)
    result = run_bench(sequence=sequence, frames=frames, sensor_hz=sensor_hz, backends=backends,
                       backend_repeats=repeats, **common)
    if as_json:
        typer.echo(json.dumps(result, indent=1))
    else:
        _console(100).print(bench_table(result))
        if "backends" in result:
            _console(100).print(backends_table(result["backends"]))


def _bench_workers(workers: str, save: Optional[Path], as_json: bool, progress: Optional[bool], **kwargs) -> None:
    """``dtsbench bench --workers 1,2``: the evaluation once per worker count, side by side."""
    from dtsbench.errors import DtsbenchError
    from dtsbench.evaluation.bench import bench_workers, workers_table
    from dtsbench.evaluation.plan import parse_workers
    from dtsbench.runtime.threads import usable_cores
    counts = [usable_cores() if (n := parse_workers(item)) is None else n for item in split_list([workers]) or []]
    if not counts:
        raise DtsbenchError("--workers: give worker counts, e.g. 1,2")
    result = bench_workers(counts, progress=sys.stderr.isatty() if progress is None else progress,
                           command="dtsbench bench --workers", **kwargs)
    if save is not None:
        from dtsbench.runtime.atomic import atomic_write_text
        atomic_write_text(save, json.dumps(result, indent=1) + "\n")
    if as_json:
        typer.echo(json.dumps(result, indent=1))
    else:
        _console(100).print(workers_table(result))
