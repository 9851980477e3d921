"""``evaluate``: a segmenter and its fusers over a data set's sequences, scored, resumable.

Every chosen sequence goes through the scan loop into the scorers (``scorers.score_sequence``),
here or as Ray tasks as the plan says. With ``out``, results.json and results.csv are rewritten
after EACH finished sequence, and a rerun with the same settings skips those (``resume``).
``render_window`` runs a window of scans through the agent for the figures of ``evaluate --figures`` and ``render``.
"""
from __future__ import annotations

import json
import os
import sys
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping

import numpy as np

from dtsbench.datasets.base import Dataset
from dtsbench.errors import DataError, DtsbenchError
from dtsbench.evaluation.loop import open_agent, run, scan_parallel, with_weights
from dtsbench.evaluation.plan import Plan, plan as make_plan
from dtsbench.evaluation.resume import fingerprints, holding_out, load_previous
from dtsbench.evaluation.scorers import (RESULTS_VERSION, SequenceResult, format_stage_ms, jsonable, make_record,
                                         score_sequence, total_records, versions)
from dtsbench.outputs.plots import Window
from dtsbench.runtime.machine import machine


class Results(list):
    """What an evaluation gave: the records (one per sequence and fuser) followed by the totals
    (one per fuser), as a list; ``records``, ``totals``, ``class_names`` apart, and the whole
    results.json content as ``data``."""

    def __init__(self, data: dict[str, Any]):
        super().__init__([*data["records"], *data.get("totals", [])])
        self.data = data
        self.records: list[dict[str, Any]] = data["records"]
        self.totals: list[dict[str, Any]] = data.get("totals", [])
        self.class_names: list[str] = data["class_names"]


def _log(message: str) -> None:
    print(message, file=sys.stderr, flush=True)


@holding_out
def evaluate(data: Any = None, benchmark: str | None = None, sequences: Iterable[str] | None = None,
             segmenter: Any = "dblidarnet", fusers: Any = ("none",), segmenter_opts: Mapping[str, Any] | None = None,
             fuser_opts: Mapping[str, Mapping[str, Any]] | None = None, classes: str | None = None,
             out: str | os.PathLike[str] | None = None, save_predictions: str | os.PathLike[str] | None = None,
             progress: bool | None = None, *, weights: str | os.PathLike[str] | None = None,
             max_frames: int | None = None, split: str = "test", format: str | None = None,
             data_opts: Mapping[str, Any] | None = None, scorers: Iterable[Any] = (), figure: bool = True,
             figures: bool = False, save_probabilities: str | os.PathLike[str] | None = None,
             command: str | None = None, workers: int | None = 1, ray_address: str | None = None, log=_log) -> Results:
    """Evaluate a segmenter with one or more fusers; returns the ``Results`` (see the module doc).

    data        a data set folder or a Dataset; None: the embedded ``benchmark``, split ``split``
    sequences   ids to run (default all)
    segmenter   plugin name or object, ``segmenter_opts`` its options, ``weights`` its checkpoint
    fusers      "a,b", a list of names/objects or {name: object}; ``fuser_opts`` {fuser: {option: value}}
    classes     the class set to score on (default: the segmenter's); ``data_opts`` the reader's options
    out         folder for results.json / results.csv / iou.png (None: write nothing)
    save_predictions / save_probabilities  folders for per-scan .label / .npz (float16) files
    scorers     scorers beside IoU, and sinks (``dtsbench.evaluation.scorers``)
    figure      write iou.png into ``out``; ``figures``: also strip.png, bev.png, consistency.png
    workers     1 (default): this process; N > 1: N Ray workers; None: auto; ``ray_address`` a Ray cluster to join
    log         where one-line notes go (stage times measured, a plan's fallback)
    """
    from dtsbench.outputs.charts import figure_iou
    from dtsbench.outputs.predictions import LabelFiles, ProbabilityFiles
    from dtsbench.outputs.results import write_results
    from dtsbench.runtime.progress import progress_bar
    show = progress is not False
    sequences = None if sequences is None else [str(s) for s in sequences]
    scorers = list(scorers)
    agent, dataset, source = open_agent(segmenter, fusers, segmenter_opts, fuser_opts, weights=weights,
                                        data=data, benchmark=benchmark, split=split, classes=classes,
                                        format=format, data_opts=data_opts, progress=show)
    seg = agent.segmenter
    diagnostic = bool(getattr(seg, "diagnostic", False) or getattr(seg, "needs_ground_truth", False))
    cs = dataset.classes
    available = list(dataset.sequences)
    missing = [s for s in (sequences or []) if s not in available]
    if missing:
        raise DataError(getattr(dataset, "root", None),
                        f"no sequence {', '.join(missing)}; it holds {', '.join(available) or 'none'}")
    chosen = available if sequences is None else sequences
    out_dir = None if out is None else Path(out)
    _fill_stage_ms(scorers, agent, dataset, chosen, out_dir, log)
    config = json.loads(json.dumps({
        "data": os.fspath(getattr(dataset, "root", "")) if isinstance(source, Dataset) else os.path.abspath(source),
        "format": getattr(dataset, "format", None),
        "benchmark": None if data is not None else (benchmark or "default") + f":{split}", "classes": cs.name,
        "segmenter": segmenter if isinstance(segmenter, str) else agent.seg_name,
        "segmenter_opts": jsonable(with_weights(segmenter_opts, weights)), "fusers": agent.fuser_names,
        "fuser_opts": jsonable(dict(fuser_opts or {})), "sequences": chosen, "max_frames": max_frames,
        "scorers": [jsonable(getattr(s, "config", s.name)) for s in scorers if hasattr(s, "state")],
        "fingerprints": fingerprints(agent, [with_weights(segmenter_opts, weights), fuser_opts]),
        **({"data_opts": opts} if (opts := {k: v for k, v in (data_opts or {}).items() if v is not None}) else {}),
    }))  # as a results.json read back has it
    results: dict[str, Any] = {
        "version": RESULTS_VERSION,
        "command": command if command is not None else " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
        "versions": versions(), "machine": machine(),   # CPU, cores and load when this run started
        "started": datetime.now(timezone.utc).isoformat(timespec="seconds"), "finished": None, "complete": False,
        "config": config, "class_names": list(cs.names), "records": [], "scan_timings_ms": {}}
    done = _resume(results, None if out_dir is None else load_previous(out_dir, config), chosen, agent.fuser_names)
    sinks = [LabelFiles(dataset, Path(save_predictions), agent.fuser_names)] if save_predictions is not None else []
    sinks += [ProbabilityFiles(Path(save_probabilities))] if save_probabilities is not None else []
    todo = [s for s in chosen if s not in done]
    if done:   # sinks that cannot write what finished before say so (or keep what is there)
        for s in [*scorers, *sinks]:
            if callable(getattr(s, "resume", None)):
                s.resume([q for q in chosen if q in done], todo)
    seqs = {s: dataset.sequence(s) for s in todo}
    lengths = {s: (len(q) if max_frames is None else min(len(q), int(max_frames))) for s, q in seqs.items()}
    the_plan = make_plan(workers, ray_address, scans=lengths, stateless=scan_parallel(seg),
                         needs_latency=any(getattr(s, "needs_latency", False) for s in scorers),
                         in_process=any(getattr(s, "in_process", False) for s in scorers))
    overall = progress_bar(total=sum(lengths.values()), desc="all sequences", unit="scan", disable=not show,
                           position=0, file=sys.stderr, dynamic_ncols=True)
    here = _here(agent, seqs, lengths, cs, [*scorers, *sinks], max_frames, the_plan, overall, show)
    finished: Iterator = here
    if the_plan.mode == "ray" and todo:
        recipe = {"agent": dict(segmenter=segmenter, fusers=fusers, segmenter_opts=dict(segmenter_opts or {}),
                                fuser_opts=dict(fuser_opts or {}), weights=weights, data=source, classes=classes,
                                format=format, data_opts=dict(data_opts or {})),
                  "max_frames": max_frames, "scorers": [*scorers, *sinks]}   # each task gets fresh copies
        from dtsbench.evaluation.cluster import ray_else, run_sequences
        on_ray = (res for _, res in run_sequences(recipe, todo, workers=the_plan.workers, address=the_plan.address,
                                                  bar=overall))
        # an auto plan runs in this process where a local Ray instance does not start
        finished = ray_else(on_ray, here, log) if workers is None and ray_address is None else on_ray

    def save() -> None:
        results["totals"] = total_records(results["records"], results["scan_timings_ms"], cs, scorers)
        if out_dir is not None:
            write_results(out_dir, results)
            if figure and results["records"]:
                figure_iou(results, out_dir / "iou.png")
    try:
        for res in finished:
            for f in agent.fuser_names:
                results["records"].append(make_record(res.sequence, agent.seg_name, f, diagnostic, cs, res.scans,
                                                      res.scored_scans, res.times_ms, res.fields[f]))
            results["scan_timings_ms"][res.sequence] = res.times_ms
            save()
    finally:
        finished.close()  # a stopped run: the Ray tasks still running are cancelled
        overall.close()
    order = {s: i for i, s in enumerate(chosen)}
    results["records"].sort(key=lambda r: (order[r["sequence"]], agent.fuser_names.index(r["fuser"])))
    results["scan_timings_ms"] = {s: results["scan_timings_ms"][s] for s in chosen if s in results["scan_timings_ms"]}
    results.update(complete=True, finished=datetime.now(timezone.utc).isoformat(timespec="seconds"))
    save()
    if figures and out_dir is not None and results["records"]:
        evaluation_figures(out_dir, results, agent, dataset)
    return Results(results)


def _resume(results: dict, prev: dict | None, chosen: list[str], fusers: list[str]) -> set[str]:
    """Take the finished sequences of a previous run into ``results``; returns their ids."""
    if prev is None:
        return set()
    results["started"] = prev.get("started", results["started"])
    if prev.get("machine") is not None:   # the finished sequences' timings were taken there
        results["machine_resumed_from"] = prev["machine"]
    kept = [r for r in prev.get("records", []) if r["sequence"] != "total" and r["sequence"] in chosen]
    done = {s for s in chosen if {r["fuser"] for r in kept if r["sequence"] == s} >= set(fusers)}
    results["records"] = [r for r in kept if r["sequence"] in done]
    results["scan_timings_ms"] = {k: v for k, v in prev.get("scan_timings_ms", {}).items() if k in done}
    return done


def _here(agent, seqs: dict, lengths: dict, classes, scorers: list, max_frames, plan: Plan, overall,
          show: bool) -> Iterator[SequenceResult]:
    """The sequences scored in this process, one after another."""
    from types import SimpleNamespace
    from dtsbench.runtime.progress import progress_bar
    for seq_id, seq in seqs.items():
        with progress_bar(total=lengths[seq_id], desc=f"sequence {seq_id}", unit="scan", disable=not show,
                          position=1, leave=False, file=sys.stderr, dynamic_ncols=True) as bar:
            both = SimpleNamespace(update=lambda k, bar=bar: (bar.update(k), overall.update(k)))
            yield score_sequence(agent, seq, classes, scorers, max_frames=max_frames, plan=plan, bar=both)


def _fill_stage_ms(scorers: list, agent, dataset, chosen: list[str], out: Path | None, log) -> None:
    """Stage times for streaming scorers that were given none: those of the run being resumed in
    ``out``, else the medians of a short run of this agent over the first sequence (reported)."""
    wanting = [s for s in scorers if getattr(s, "needs_stage_ms", False)]
    if not wanting:
        return
    from dtsbench.evaluation.resume import previous_stage_ms
    stages = previous_stage_ms(out) if out is not None else None
    if stages:
        log(f"streaming: stage times from {out}/results.json: {format_stage_ms(stages)}")
    else:   # the median ms of each stage over 10 scans after 2 uncounted ones
        frames, warmup, seq = 10, 2, dataset.sequence(chosen[0])
        times: dict[str, list[float]] = {}
        for k, out in enumerate(run(agent, seq, stop=frames + warmup)):
            if k >= warmup or len(seq) <= warmup:
                for stage, v in out.timings.items():
                    times.setdefault(stage, []).append(v * 1000.0)
        stages = {k: round(float(np.median(v)), 3) for k, v in times.items() if k == "segment" or k.startswith("fuse:")}
        log(f"streaming: measured stage times (median ms of {frames} scans): {format_stage_ms(stages)}; "
            f"rerun with --stage-ms {format_stage_ms(stages)} to reproduce exactly")
    if "segment" not in stages:
        raise DtsbenchError("--stage-ms: give at least segment=MS")
    for s in wanting:
        s.stage_ms = dict(stages)


# -- the figures: a window of scans through the agent, drawn ------------------------------------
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


def evaluation_figures(out: str | os.PathLike[str], results: Mapping[str, Any], agent, dataset) -> list[Path]:
    """strip.png, bev.png (6 scans of the first sequence through ``agent``) and consistency.png
    (mIoU and flip rate per sequence, from ``results``) into ``out``."""
    from dtsbench.outputs import charts, plots
    from dtsbench.outputs.tables import seg_title
    out = Path(out)
    records = list(results["records"]) + list(results.get("totals", []))
    paths = [charts.figure_bars(charts.bar_records(records), out / "consistency.png",
                               stream_key="stream_miou",
                               title=f"mIoU and flip rate per sequence: {seg_title(records)}")]
    seq_id = str(records[0]["sequence"])
    n = len(dataset.sequence(seq_id))
    start = max(0, min(10, n - 6))   # 6 scans after 10 of history
    return paths + plots.draw_window(render_window(agent, dataset, seq_id, start, min(n, start + 6)), out)
