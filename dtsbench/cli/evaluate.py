"""``dtsbench evaluate`` (scores a segmenter and its fusers) and ``dtsbench bench`` (times each stage)."""
from __future__ import annotations

import inspect
import json
import sys
from datetime import datetime
from pathlib import Path
from typing import Any, Optional

import typer

from dtsbench.cli import app
from dtsbench.errors import DtsbenchError

DATA_HELP = "Data set folder (KITTI tracking, SemanticKITTI, SqueezeSeg .npy set or a folder of scans); the layout is detected."
BENCH_HELP = "An embedded simulated benchmark by name (with neither --data nor --benchmark: the default one, see dtsbench.sim.benchmark.DEFAULT_BENCHMARK, test split)."


def parse_value(text: str) -> Any:
    """An option value as a YAML scalar: 0.3 -> float, 3 -> int, true -> bool, null -> None."""
    import yaml

    try:
        return yaml.safe_load(text) if text != "" else ""
    except yaml.YAMLError:
        return text


def parse_opts(items: list[str] | None, what: str) -> dict[str, Any]:
    opts: dict[str, Any] = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise DtsbenchError(f"{what} {item!r}: write it as key=value")
        opts[key.strip()] = parse_value(value.strip())
    return opts


def _accepts(cls: type, key: str) -> bool:
    try:
        params = inspect.signature(cls).parameters
    except (TypeError, ValueError):
        return True
    return key in params or any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())


def parse_fuser_opts(items: list[str] | None, fusers: list[str]) -> dict[str, dict[str, Any]]:
    """``fuser:key=value`` goes to that fuser; a plain ``key=value`` to every fuser that takes it."""
    from dtsbench import plugins
    from dtsbench.agent import _short_name

    names = {_short_name(f): f for f in fusers}
    out: dict[str, dict[str, Any]] = {n: {} for n in names}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise DtsbenchError(f"--fuser-opt {item!r}: write it as [fuser:]key=value")
        target, colon, k = key.strip().rpartition(":")
        val = parse_value(value.strip())
        if colon:
            if target not in names:
                raise DtsbenchError(f"--fuser-opt {item!r}: no fuser {target!r} in this run ({', '.join(names)})")
            out[target][k] = val
            continue
        takers = [n for n, spec in names.items() if _accepts(plugins.load("fusers", spec), k)]
        if not takers:
            raise DtsbenchError(f"--fuser-opt {item!r}: no fuser of this run ({', '.join(names)}) takes {k!r}")
        for n in takers:
            out[n][k] = val
    return {n: o for n, o in out.items() if o}


def split_list(values: list[str] | None) -> list[str] | None:
    if not values:
        return None
    return [v.strip() for item in values for v in item.split(",") if v.strip()]


def _table_width(table) -> int:
    """Characters a rich table needs so that no header or cell is cut."""
    width = 1
    for col in table.columns:
        cells = [str(col.header)] + [str(c) for c in col._cells]
        longest = max(len(line) for text in cells for line in (text.replace("[bold]", "").replace("[/bold]", "").split("\n") or [""]))
        width += max(longest, 3) + 3
    return width


def _console(min_width: int = 80):
    from rich.console import Console

    c = Console()
    if c.width < min_width:
        c = Console(width=min_width)
    return c


@app.command()
def evaluate(
    data: Optional[Path] = typer.Option(None, "--data", help=DATA_HELP),
    benchmark: Optional[str] = typer.Option(None, "--benchmark", help=BENCH_HELP),
    split: str = typer.Option("test", "--split", help="Split of the embedded benchmark: test or train."),
    data_format: Optional[str] = typer.Option(None, "--format",
                                              help="Reader to use (kitti_tracking, semantic_kitti, squeezeseg, folder) instead of detecting the layout."),
    sequences: Optional[list[str]] = typer.Option(None, "--sequences", "-s",
                                                  help="Sequence ids to run (repeat or comma-separate; default all)."),
    segmenter: str = typer.Option("dblidarnet", "--segmenter",
                                  help="Segmenter plugin name (dblidarnet, projection, oracle, ...) or file.py:Class."),
    segmenter_opt: Optional[list[str]] = typer.Option(None, "--segmenter-opt",
                                                      help="Segmenter option key=value (YAML scalar); repeatable."),
    weights: Optional[Path] = typer.Option(None, "--weights", help="Segmenter checkpoint (its 'weights' option)."),
    fuser: str = typer.Option("none", "--fuser",
                              help="Fuser(s), comma-separated (none, bayes, vote, ema, file.py:Class); all run on the same segmenter output."),
    fuser_opt: Optional[list[str]] = typer.Option(None, "--fuser-opt",
                                                  help="Fuser option [fuser:]key=value; without 'fuser:' it goes to every fuser that takes the key."),
    classes: Optional[str] = typer.Option(None, "--classes",
                                          help="Class set to score on (objects, semantic-kitti-19); default the segmenter's."),
    out: Optional[Path] = typer.Option(None, "--out",
                                       help="Results folder (results.json, results.csv, iou.png); default runs/eval-<time>. "
                                            "Rerun with the same folder to resume."),
    save_predictions: Optional[Path] = typer.Option(None, "--save-predictions",
                                                    help="Write each scan's labels as .label files in the data's own format here."),
    max_frames: Optional[int] = typer.Option(None, "--max-frames", min=1, help="At most N scans per sequence."),
    progress: Optional[bool] = typer.Option(None, "--progress/--no-progress",
                                            help="Progress bars on stderr (default: when stderr is a terminal)."),
    as_json: bool = typer.Option(False, "--json", help="Print the records as JSON instead of tables."),
    clock: str = typer.Option("offline", "--clock",
                              help="offline: each scan is scored against the agent's own output for it. stream: also "
                                   "replay the sensor at its real rate (10 Hz, from the timestamps) and score every scan "
                                   "against the latest output ready before the next scan arrives, carried into it by "
                                   "the data association (streaming IoU beside offline IoU, after Li et al. 2020)."),
    latency: str = typer.Option("simulated", "--latency",
                                help="With --clock stream: simulated (fixed per-stage times divided by --speed: "
                                     "reproducible on a loaded machine) or measured (each scan's own time / --speed)."),
    speed: float = typer.Option(1.0, "--speed",
                                help="With --clock stream: divide every latency by this factor (10 = what a 10x "
                                     "faster machine would get)."),
    stage_ms: Optional[str] = typer.Option(None, "--stage-ms",
                                           help="With --latency simulated: per-stage median ms as segment=630,fuse=6 "
                                                "(fuse:NAME=MS for one fuser) or a 'dtsbench bench --json' file. Default: "
                                                "those of the results being resumed in --out, else measured by a short "
                                                "bench run first (printed, so a rerun can pass them)."),
    vc_n: int = typer.Option(5, "--vc-n", min=2,
                             help="Window of the VC_n consistency score: the share of points whose label stays "
                                  "constant over n scans while their ground truth does."),
    figures: bool = typer.Option(False, "--figures",
                                 help="Also write strip.png (range images: ground truth / segmenter / fused, wrong "
                                      "points red; the paper's Figure 1), bev.png and consistency.png into --out."),
) -> None:
    """Score a segmenter and its temporal fusers: class IoU per sequence (Table IV of the paper) and totals.

    The segmenter runs once per scan and every fuser gets the same probabilities. IoU sums intersections and unions over all scans of a sequence (and over all sequences for the totals) before dividing; a class absent from a sequence shows "-". Scans without ground truth still stream through the agent but are not scored. The oracle segmenter (the ground truth as one-hot probabilities) is a diagnostic and is marked as such.

    Writes results.json, results.csv and iou.png into --out after every finished sequence; rerun with the same --out to resume. With neither --data nor --benchmark it runs the default embedded benchmark's test split (generated into the cache on first use).
    """
    from dtsbench.evaluate import evaluate as run_evaluate
    from dtsbench.report import extra_tables, iou_table, load_results, totals_table

    fusers = [f.strip() for f in fuser.split(",") if f.strip()]
    if not fusers:
        raise DtsbenchError("--fuser: give at least one fuser (none for no fusion)")
    if out is None:
        out = Path("runs") / datetime.now().strftime("eval-%Y%m%d-%H%M%S")
    command = " ".join(["dtsbench", *sys.argv[1:]]) if Path(sys.argv[0]).name in ("dtsbench", "__main__.py") \
        else " ".join(sys.argv)
    # Temporal consistency (always) and streaming IoU (--clock stream): dtsbench.metrics scorers.
    from dtsbench.metrics.streaming import evaluation_scorers

    seg_opts_parsed = parse_opts(segmenter_opt, "--segmenter-opt")
    fuser_opts_parsed = parse_fuser_opts(fuser_opt, fusers)
    scorers = evaluation_scorers(
        fusers, fuser_opts_parsed, clock=clock, latency=latency, speed=speed, stage_ms=stage_ms, vc_n=vc_n,
        out=out, log=lambda m: typer.echo(m, err=True),
        bench_options=dict(data=data, benchmark=benchmark, split=split, format=data_format, classes=classes,
                           segmenter=segmenter, segmenter_opts=seg_opts_parsed, weights=weights,
                           sequence=(split_list(sequences) or [None])[0]))
    run_evaluate(
        data=data, benchmark=benchmark, split=split, sequences=split_list(sequences),
        segmenter=segmenter, segmenter_opts=parse_opts(segmenter_opt, "--segmenter-opt"), weights=weights,
        fusers=fusers, fuser_opts=parse_fuser_opts(fuser_opt, fusers), classes=classes, out=out,
        save_predictions=save_predictions, max_frames=max_frames, progress=progress, command=command,
        format=data_format, scorers=scorers,
    )
    results = load_results(out)
    if figures:
        from dtsbench.cli.render import evaluation_figures

        evaluation_figures(out, results, data=data, benchmark=benchmark, split=split, format=data_format,
                           classes=classes, segmenter=segmenter, segmenter_opts=seg_opts_parsed, weights=weights,
                           fusers=fusers, fuser_opts=fuser_opts_parsed)
    if as_json:
        typer.echo(json.dumps(results["records"] + results["totals"], indent=1))
        return
    tables = [iou_table(results["records"], results["totals"]),
              totals_table(results["totals"], results["class_names"])]
    console = _console(max(_table_width(t) for t in tables))
    for t in tables:
        console.print(t)
    from dtsbench.report import temporal_table

    temporal = temporal_table(results["records"], results["totals"])
    if temporal is not None:
        console.print(temporal)
    shown = ("consistency", "streaming") if temporal is not None else ()
    for t in extra_tables(results["totals"], exclude=shown):
        console.print(t)
    console.print(f"results: {out / 'results.json'}, {out / 'results.csv'}, {out / 'iou.png'}"
                  + (f", {out / 'strip.png'}, {out / 'bev.png'}, {out / 'consistency.png'}" if figures else ""))


@app.command()
def bench(
    data: Optional[Path] = typer.Option(None, "--data", help=DATA_HELP),
    benchmark: Optional[str] = typer.Option(None, "--benchmark", help=BENCH_HELP),
    split: str = typer.Option("test", "--split", help="Split of the embedded benchmark: test or train."),
    data_format: Optional[str] = typer.Option(None, "--format", help="Reader to use instead of detecting the layout."),
    sequence: Optional[str] = typer.Option(None, "--sequence", "-s", help="Sequence to time (default the first)."),
    segmenter: str = typer.Option("dblidarnet", "--segmenter", help="Segmenter plugin name or file.py:Class."),
    segmenter_opt: Optional[list[str]] = typer.Option(None, "--segmenter-opt", help="Segmenter option key=value; repeatable."),
    weights: Optional[Path] = typer.Option(None, "--weights", help="Segmenter checkpoint."),
    fuser: str = typer.Option("none", "--fuser", help="Fuser(s), comma-separated."),
    fuser_opt: Optional[list[str]] = typer.Option(None, "--fuser-opt", help="Fuser option [fuser:]key=value; repeatable."),
    classes: Optional[str] = typer.Option(None, "--classes", help="Class set to score on."),
    frames: int = typer.Option(50, "--frames", "-n", min=1, help="Scans to time (after 2 warm-up scans)."),
    sensor_hz: float = typer.Option(10.0, "--sensor-hz", help="Sensor rate for the real-time factor."),
    as_json: bool = typer.Option(False, "--json", help="Print the timings as JSON."),
    backends: bool = typer.Option(False, "--backends", help="Also time DBLiDARNet's CPU inference backends (plain module, fast, fast-numba) side by side on its view's size and 64x512, batch 1, float32: median ms, ratio to plain, largest logit difference."),
) -> None:
    """Time each stage per scan (read, project, segment, fuse, score) and end to end.

    Prints the median ms and scans/s of every stage and the real-time factor against the sensor (10 Hz: a factor of 1 keeps up exactly). The projection is timed apart, for the segmenter's own view (else the full 360-degree view); a segmenter projects inside its predict, so it is not added to the end-to-end time.
    """
    from dtsbench.evaluate import bench as run_bench
    from dtsbench.report import bench_table

    fusers = [f.strip() for f in fuser.split(",") if f.strip()]
    result = run_bench(
        data=data, benchmark=benchmark, split=split, sequence=sequence, segmenter=segmenter,
        segmenter_opts=parse_opts(segmenter_opt, "--segmenter-opt"), weights=weights, fusers=fusers,
        fuser_opts=parse_fuser_opts(fuser_opt, fusers), classes=classes, frames=frames, sensor_hz=sensor_hz,
        format=data_format, backends=backends,
    )
    if as_json:
        typer.echo(json.dumps(result, indent=1))
    else:
        _console(100).print(bench_table(result))
        if "backends" in result:
            from dtsbench.report import backends_table

            _console(100).print(backends_table(result["backends"]))
