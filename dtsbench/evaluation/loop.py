"""The evaluation loop: reader -> Scan -> agent (segmenter once, every fuser) -> scorers -> results.

``evaluate(...)`` streams every chosen sequence scan by scan, accumulates one confusion matrix
per fuser and sequence, and returns one record per (sequence, segmenter, fuser) followed by one
``"sequence": "total"`` record per fuser (matrices summed over the sequences before dividing).
With ``out`` it writes ``results.json`` and ``results.csv`` there atomically after EACH finished
sequence; a rerun with the same ``out`` and the same settings skips the finished sequences
(resume), so a crash or an interrupt loses nothing that had finished.

Scans without ground truth still go through the agent (a fuser needs every scan) but are not
scored. The diagnostic oracle (``needs_ground_truth``) is the only component handed ground truth.

Extra per-fuser scores plug in as ``scorers``: objects with

    name: str                                    the key their results get in each record
    reset(sequence, classes, fusers) -> None     a sequence starts (fusers: the fuser names)
    update(scan: ScoredScan) -> None             once per scan, in order, labelled or not
    result() -> {fuser: {key: JSON value}}       at the sequence's end; lands in record[name]
    total(per_sequence: [{fuser: {...}}]) -> {fuser: {...}}   optional: the total records' value
                                                 (per_sequence as read back from results.json)
    config -> JSON value                         optional: settings that make a rerun comparable

``ScoredScan`` gives each scorer the frame (scan + ground truth), the agent's output for every
fuser (probabilities and labels) and the scan's measured stage times in seconds.

What each job lives in: ``resolve`` (the data and the agent), ``records`` (records and totals),
``resume`` (what a rerun must find unchanged), ``predictions`` (``--save-predictions``),
``scorers`` (consistency and streaming IoU, the fusers replayed on ``streaming_clock``).
"""
from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterable, Mapping, Protocol

from dtsbench.agent import Agent, AgentStep
from dtsbench.datasets.base import Dataset, Frame
from dtsbench.errors import DataError, DtsbenchError
from dtsbench.evaluation.predictions import PredictionWriter, prediction_writer
from dtsbench.evaluation.records import RESULTS_VERSION, _jsonable, make_record, total_records, versions
from dtsbench.evaluation.resolve import open_agent, with_weights
from dtsbench.evaluation.resume import _holding_out, _load_previous, fingerprints
from dtsbench.labels import ClassSet
from dtsbench.metrics.confusion import ConfusionMatrix
from dtsbench.machine import machine


@dataclass
class ScoredScan:
    """One scan as the scorers see it."""

    index: int                  # position in the sequence
    frame: Frame                # scan + ground truth (labels None when unlabelled)
    step: AgentStep             # probs, fused[fuser], labels[fuser], timings (seconds)
    timings: dict[str, float]   # read, segment, fuse:<f>, score:<f> (seconds)

    @property
    def scan(self):
        return self.frame.scan

    def latency(self, fuser: str) -> float:
        """Seconds from having the scan to having this fuser's labels: segment + fuse."""
        return self.timings["segment"] + self.timings[f"fuse:{fuser}"]


class Scorer(Protocol):
    name: str

    def reset(self, sequence: str, classes: ClassSet, fusers: list[str]) -> None: ...

    def update(self, scan: ScoredScan) -> None: ...

    def result(self) -> dict[str, dict[str, Any]]: ...



def _progress_enabled(progress: bool | None) -> bool:
    """Progress on unless ``progress`` is False: bars on a terminal, plain lines elsewhere
    (``dtsbench.progress``: a CI log shows the run is alive)."""
    if progress is None:
        return True
    return bool(progress)


def scan_parallel(segmenter: Any) -> bool:
    """Whether copies of ``segmenter`` may run on different scans at once: it says so with a true
    ``stateless`` attribute (its output for a scan depends on that scan alone; a ``clone()``
    method, if it has one, makes a copy that is safe in another thread). Others run in order on
    one thread."""
    return bool(getattr(segmenter, "stateless", False)) and not getattr(segmenter, "needs_ground_truth", False)


def auto_segment_workers(segmenter: Any, scorers: Iterable[Any] = ()) -> int:
    """Scans to segment at once by default in this process: one per usable core for a
    ``scan_parallel`` segmenter on 2 cores or more, else 0 (the stages in turn on the free
    cores). 0 too when a scorer uses the measured latency (``needs_latency``): a scan-parallel
    thread's latency is not the one-worker latency the streaming clock models.

    Why: on 2 cores, 2 single-threaded scans at once beat 1 scan on 2 threads quiet *and* with a
    competing job (no barriers between threads; docs/scaling.md, docs/data/contention.json)."""
    from dtsbench.threads import usable_cores

    cores = usable_cores()
    if cores < 2 or not scan_parallel(segmenter) or any(getattr(s, "needs_latency", False) for s in scorers):
        return 0
    return cores


def _pipelined(agent: Agent, seq, n: int, workers: int = 1):
    """(frame, read seconds, AgentStep) of scans 0..n-1 in order, segmented ahead in ``workers``
    threads while the fusers run on scan t in this one (``run_sequence(pipeline=)``). The scans
    are read here, in order (a reader need not be thread-safe or allow random access).

    With several workers each thread has its own copy of the segmenter (its ``clone()``, else
    ``copy.deepcopy``) and
    scans t+1..t+workers are segmented at once, each on one thread: no barriers between threads,
    so a busy machine slows each worker by its share only. A segmenter that is not
    ``scan_parallel`` gets one worker."""
    import copy
    import threading
    from collections import deque
    from concurrent.futures import ThreadPoolExecutor

    from dtsbench.agent import _where

    workers = max(1, int(workers)) if scan_parallel(agent.segmenter) else 1
    local = threading.local()
    seg = agent.segmenter
    twin = getattr(seg, "clone", None) or (lambda: copy.deepcopy(seg))
    copies = [seg] + [twin() for _ in range(workers - 1)]
    lock = threading.Lock()

    def segment(frame):
        seg = getattr(local, "seg", None)
        if seg is None:
            with lock:
                seg = local.seg = copies.pop()
        return agent.segment(frame.scan, seg)

    def submit(pool, i: int):
        # read in order on this thread (a reader may be a sequential stream, a ROS bag), then
        # hand the scan over: only the segmenting runs ahead
        t0 = time.perf_counter()
        frame = seq.frame(i)
        t_read = time.perf_counter() - t0
        agent.observe_ground_truth(frame.labels)
        return frame, t_read, pool.submit(segment, frame)

    with ThreadPoolExecutor(workers, thread_name_prefix="dtsbench-segment") as pool:
        ahead = deque(submit(pool, i) for i in range(min(n, workers)))
        try:
            for i in range(n):
                frame, t_read, job = ahead.popleft()
                probs, seg_s = job.result()
                if i + workers < n:
                    ahead.append(submit(pool, i + workers))
                agent._scan_where = _where(frame.scan)  # for the scorers' and writers' messages
                yield frame, t_read, agent.fuse(frame.scan, probs, seg_s)
        finally:
            for _, _, job in ahead:
                job.cancel()


def run_sequence(agent: Agent, seq, classes: ClassSet, *, max_frames: int | None = None,
                 scorers: Iterable[Any] = (), writers: Mapping[str, PredictionWriter] | None = None,
                 bar=None, pipeline: "bool | int" = False) -> tuple[dict[str, ConfusionMatrix], int, int, dict[str, list[float]], dict]:
    """Stream one sequence through the agent; return matrices, counts, per-scan ms and scorer results.

    ``pipeline``: read and segment scans ahead in ``int(pipeline)`` threads (True: one, scan
    t+1) while the fusers, scorers and writers run on scan t (``_pipelined``; the same results)."""
    scorers = list(scorers)
    n = len(seq) if max_frames is None else min(len(seq), int(max_frames))
    c = classes.num_classes
    cms = {f: ConfusionMatrix(c) for f in agent.fuser_names}
    times_ms: dict[str, list[float]] = {}
    agent.reset()
    for s in scorers:
        s.reset(seq.id, classes, agent.fuser_names)
    scored_scans = 0
    ahead = _pipelined(agent, seq, n, int(pipeline)) if pipeline else None
    for i in range(n):
        if ahead is not None:
            frame, t_read, step = next(ahead)
        else:
            t0 = time.perf_counter()
            frame = seq.frame(i)
            t_read = time.perf_counter() - t0
            agent.observe_ground_truth(frame.labels)
            step = agent.step(frame.scan)
        timings = {"read": t_read, **step.timings}
        if frame.labels is not None:
            if len(frame.labels) != len(frame.scan):
                raise DataError(frame.scan.source, f"{len(frame.labels)} labels for {len(frame.scan)} points")
            scored_scans += 1
            for f in agent.fuser_names:
                t0 = time.perf_counter()
                cms[f].update(frame.labels, step.labels[f])
                timings[f"score:{f}"] = time.perf_counter() - t0
        else:
            for f in agent.fuser_names:
                timings[f"score:{f}"] = 0.0
        if scorers:
            scored = ScoredScan(i, frame, step, timings)
            for s in scorers:
                s.update(scored)
        if writers:
            for f, w in writers.items():
                w.write(frame.scan, i, step.labels[f], kept=frame.kept)
        for k, v in timings.items():
            times_ms.setdefault(k, []).append(round(v * 1000.0, 4))
        if bar is not None:
            bar.update(1)
    extra = {s.name: s.result() for s in scorers}
    return cms, n, scored_scans, times_ms, extra



@_holding_out
def evaluate(
    data: Any = None,
    benchmark: str | None = None,
    sequences: Iterable[str] | None = None,
    segmenter: Any = "dblidarnet",
    fusers: Any = ("none",),
    segmenter_opts: Mapping[str, Any] | None = None,
    fuser_opts: Mapping[str, Mapping[str, Any]] | None = None,
    classes: str | None = None,
    out: str | os.PathLike[str] | None = None,
    save_predictions: str | os.PathLike[str] | None = None,
    progress: bool | None = None,
    *,
    weights: str | os.PathLike[str] | None = None,
    max_frames: int | None = None,
    split: str = "test",
    format: str | None = None,
    scorers: Iterable[Any] = (),
    figure: bool = True,
    command: str | None = None,
    on_sequence: Any = None,
    workers: int | None = 1,
    ray_address: str | None = None,
    pipeline: "bool | int" = False,
) -> list[dict[str, Any]]:
    """Evaluate a segmenter with one or more fusers; returns the records (see the module doc).

    data        a data set folder (or a Dataset object); None: the embedded benchmark
                ``benchmark`` (default ``DEFAULT_BENCHMARK``), split ``split``
    sequences   ids to run (default all)
    segmenter   plugin name or object; ``segmenter_opts`` its keyword options, ``weights`` its
                checkpoint (passed as the ``weights`` option)
    fusers      "a,b", a list of names/objects or a mapping name -> object;
                ``fuser_opts`` = {fuser name: {option: value}}
    classes     the class set to score on (default: the segmenter's)
    out         folder for results.json / results.csv / iou.png (None: write nothing)
    save_predictions  folder for per-scan .label files (one sub-folder per fuser when several)
    max_frames  at most this many scans per sequence
    scorers     extra per-fuser scorers (see the module doc)
    on_sequence called with (sequence id, its records) after each finished sequence
    workers     sequences run at once as Ray tasks on single-threaded workers
                (``dtsbench.parallel``); 1 (default): this process alone, on one thread, no
                Ray; None ("auto"): one worker per usable core where there are several sequences
                and enough scans to pay for Ray's start (``parallel.plan_workers``), else this
                process: a scan per core at once for a scan-parallel segmenter
                (``auto_segment_workers``), else the free cores (``dtsbench.threads``); 0: this
                process on the free cores, never Ray. The records are the same, in
                the same order, whatever the count (timings aside)
    ray_address join this Ray cluster ("auto", "HOST:PORT") instead of starting a local one
    pipeline    in this process: segment the next scans in ``int(pipeline)`` threads while the
                fusers run on scan t (``run_sequence``; True: one thread, scan t+1); with 2 or
                more, each thread runs its own copy of a ``scan_parallel`` segmenter on one core
                (torch and numba single-threaded). The same records
    """
    from dtsbench.report import write_results

    sequences = None if sequences is None else [str(s) for s in sequences]
    scorers = list(scorers)
    agent, dataset, source = open_agent(segmenter, fusers, segmenter_opts, fuser_opts, weights=weights,
                                        data=data, benchmark=benchmark, split=split, classes=classes,
                                        format=format, progress=_progress_enabled(progress))
    seg = agent.segmenter
    seg_name = agent.seg_name
    diagnostic = bool(getattr(seg, "diagnostic", False) or getattr(seg, "needs_ground_truth", False))
    cs = dataset.classes
    available = list(dataset.sequences)
    if sequences is None:
        chosen = available
    else:
        missing = [s for s in sequences if s not in available]
        if missing:
            raise DataError(getattr(dataset, "root", None),
                            f"no sequence {', '.join(missing)}; it holds {', '.join(available) or 'none'}")
        chosen = sequences

    config = {
        "data": os.fspath(getattr(dataset, "root", "")) if isinstance(source, Dataset) else os.path.abspath(source),
        "format": getattr(dataset, "format", None),
        "benchmark": None if data is not None else (benchmark or "default") + f":{split}",
        "classes": cs.name,
        "segmenter": segmenter if isinstance(segmenter, str) else seg_name,
        "segmenter_opts": _jsonable(with_weights(segmenter_opts, weights)),
        "fusers": agent.fuser_names,
        "fuser_opts": _jsonable(dict(fuser_opts or {})),
        "sequences": chosen,
        "max_frames": max_frames,
        "scorers": [_jsonable(getattr(s, "config", s.name)) for s in scorers],
        "fingerprints": fingerprints(agent, [with_weights(segmenter_opts, weights), fuser_opts]),
    }
    config = json.loads(json.dumps(config))  # compared with a results.json read back
    out_dir = None if out is None else Path(out)
    prev = None
    if out_dir is not None:
        prev = _load_previous(out_dir, config)  # the folder exists: held by _holding_out
    results: dict[str, Any] = {
        "version": RESULTS_VERSION,
        "command": command if command is not None else " ".join([Path(sys.argv[0]).name, *sys.argv[1:]]),
        "versions": versions(),
        "machine": machine(),   # CPU, cores and load when this run started: timings are true only there
        "started": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "finished": None,
        "complete": False,
        "config": config,
        "class_names": list(cs.names),
        "records": [],
        "scan_timings_ms": {},
    }
    done: set[str] = set()
    if prev is not None:
        results["started"] = prev.get("started", results["started"])
        if prev.get("machine") is not None:   # the finished sequences' timings were taken there
            results["machine_resumed_from"] = prev["machine"]
        for r in prev.get("records", []):
            if r["sequence"] != "total" and r["sequence"] in chosen:
                results["records"].append(r)
        for seq_id in chosen:
            have = {r["fuser"] for r in results["records"] if r["sequence"] == seq_id}
            if have >= set(agent.fuser_names):
                done.add(seq_id)
        results["records"] = [r for r in results["records"] if r["sequence"] in done]
        results["scan_timings_ms"] = {k: v for k, v in prev.get("scan_timings_ms", {}).items() if k in done}

    writers = None
    if save_predictions is not None:
        root = Path(save_predictions)
        several = len(agent.fuser_names) > 1
        writers = {f: prediction_writer(dataset, root, f if several else None) for f in agent.fuser_names}

    todo = [s for s in chosen if s not in done]
    show = _progress_enabled(progress)
    seqs = {s: dataset.sequence(s) for s in todo}
    lengths = {s: (len(q) if max_frames is None else min(len(q), int(max_frames))) for s, q in seqs.items()}
    from dtsbench.progress import progress_bar as tqdm  # a bar on a terminal, plain lines elsewhere

    overall = tqdm(total=sum(lengths.values()), desc="all sequences", unit="scan", disable=not show,
                   position=0, file=sys.stderr, dynamic_ncols=True)
    def serial():
        for seq_id in todo:
            with tqdm(total=lengths[seq_id], desc=f"sequence {seq_id}", unit="scan", disable=not show,
                      position=1, leave=False, file=sys.stderr, dynamic_ncols=True) as bar:

                class _Both:
                    def update(self, k):
                        bar.update(k)
                        overall.update(k)

                result = run_sequence(
                    agent, seqs[seq_id], cs, max_frames=max_frames, scorers=scorers,
                    writers=writers, bar=_Both(), pipeline=pipeline)
            yield seq_id, result

    from dtsbench.parallel import plan_workers

    ahead = int(pipeline)
    if ahead > 1 and (workers not in (None, 0, 1) or ray_address is not None):
        raise DtsbenchError(f"pipeline={ahead} runs in this process; it does not combine with "
                            f"workers={workers} or a Ray address (choose one)")
    auto = workers is None
    asked = workers
    workers = 1 if workers == 0 or ahead > 1 else plan_workers(workers, ray_address, lengths)
    if auto and workers == 1 and ray_address is None and not pipeline:
        # auto in this process: a scan-parallel segmenter runs on every core, a scan per thread
        pipeline = ahead = auto_segment_workers(seg, scorers)
    # one worker, or scan-parallel threads: torch and numba on one thread each
    one_thread = asked == 1 or ahead > 1
    finished = serial()
    if one_thread:
        finished = _one_thread(finished)
    if (workers != 1 or ray_address is not None) and todo:  # Ray tasks, one per sequence
        from dtsbench.parallel import ray_else, recipe_for, run_sequences

        on_ray = run_sequences(recipe_for(
            segmenter=segmenter, fusers=fusers, segmenter_opts=segmenter_opts, fuser_opts=fuser_opts,
            weights=weights, source=source, classes=classes, format=format, max_frames=max_frames,
            scorers=scorers, writers=writers), todo, workers=workers, address=ray_address, bar=overall)
        # --workers auto chose Ray; where a local instance does not start, this process runs them
        finished = ray_else(on_ray, finished) if auto and ray_address is None else on_ray
    try:
        for seq_id, (cms, n, n_scored, times_ms, extra) in finished:
            new = []
            for f in agent.fuser_names:
                rec = make_record(seq_id, seg_name, f, diagnostic, cs, cms[f], n, n_scored, times_ms)
                for name, res in extra.items():
                    if f in res:
                        rec[name] = _jsonable(res[f])
                new.append(rec)
            results["records"].extend(new)
            results["scan_timings_ms"][seq_id] = times_ms
            results["totals"] = total_records(results["records"], results["scan_timings_ms"], cs, scorers)
            if out_dir is not None:
                write_results(out_dir, results)
                if figure:  # after every sequence, as results.json
                    from dtsbench.report import write_iou_figure

                    write_iou_figure(out_dir / "iou.png", results)
            if on_sequence is not None:
                on_sequence(seq_id, new)
    finally:
        finished.close()  # a stopped run: the Ray tasks still running are cancelled
        overall.close()
    order = {s: i for i, s in enumerate(chosen)}
    results["records"].sort(key=lambda r: (order[r["sequence"]], agent.fuser_names.index(r["fuser"])))
    results["scan_timings_ms"] = {s: results["scan_timings_ms"][s] for s in chosen if s in results["scan_timings_ms"]}
    results["totals"] = total_records(results["records"], results["scan_timings_ms"], cs, scorers)
    results["complete"] = True
    results["finished"] = datetime.now(timezone.utc).isoformat(timespec="seconds")
    if out_dir is not None:
        write_results(out_dir, results)
        if figure and results["records"]:
            from dtsbench.report import write_iou_figure

            write_iou_figure(out_dir / "iou.png", results)
    return results["records"] + results["totals"]


def _one_thread(items):
    """Iterate ``items`` with torch and numba on one thread (``--workers 1``), restored after."""
    from dtsbench import threads

    with threads.pinned(1):
        yield from items
