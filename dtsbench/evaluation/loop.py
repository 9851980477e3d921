"""The scan loop: one sequence, scan by scan, through the agent; every consumer iterates it.

``stream(sequence)`` reads the frames in order, checked; ``run(agent, sequence)`` yields one
``ScanOutput`` per scan, in order, whatever the plan; ``open_agent`` builds the agent and opens the
data it runs on (a path, a Dataset or an embedded benchmark).
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass
from typing import Any, Iterator, Mapping

import numpy as np

from dtsbench.agent import Agent, AgentStep, build_agent
from dtsbench.datasets.base import Dataset, Frame, open_dataset
from dtsbench.datasets.io import MAX_COORD
from dtsbench.errors import DataError, DtsbenchError
from dtsbench.evaluation.plan import SERIAL, Plan
from dtsbench.labels import ClassSet
from dtsbench.runtime import threads


@dataclass
class ScanOutput:
    """One scan through the agent."""

    index: int                  # position in the sequence
    frame: Frame                # scan + ground truth (labels None when unlabelled)
    step: AgentStep             # probs, fused[fuser], labels[fuser], timings (seconds)
    timings: dict[str, float]   # seconds: read, segment, fuse:<f> (and score:<f>, added by the IoU scorer)

    @property
    def scan(self):
        return self.frame.scan

    def latency(self, fuser: str) -> float:
        """Seconds from having the scan to having this fuser's labels: segment + fuse."""
        return self.timings["segment"] + self.timings[f"fuse:{fuser}"]


def stream(sequence, start: int = 0, stop: int | None = None) -> Iterator[tuple[int, Frame, float]]:
    """(index, frame, read seconds) of frames ``start..stop-1`` of ``sequence``, read in order; a frame whose
    labels, coordinates (beyond ``MAX_COORD``) or timestamp (not after the last) are wrong is refused."""
    stop = len(sequence) if stop is None else min(len(sequence), int(stop))
    last = None
    for i in range(max(0, int(start)), stop):
        t0 = time.perf_counter()
        frame = sequence.frame(i)
        read_s = time.perf_counter() - t0
        if frame.labels is not None and len(frame.labels) != len(frame.scan):
            raise DataError(frame.scan.source, f"{len(frame.labels)} labels for {len(frame.scan)} points")
        if len(frame.scan) and not float(np.abs(frame.scan.xyz).max()) <= MAX_COORD:
            raise DataError(frame.scan.source, f"holds coordinates that are not finite or beyond {MAX_COORD:g} m: "
                                               "no LiDAR return comes from there (a wrong byte order?)")
        if last is not None and not frame.scan.timestamp > last:
            raise DataError(frame.scan.source, f"timestamp {frame.scan.timestamp:g} s is not after the previous "
                                               f"scan's {last:g} s; the scans of a sequence must come in time order")
        last = frame.scan.timestamp
        yield i, frame, read_s


def scan_parallel(segmenter: Any) -> bool:
    """Whether copies of ``segmenter`` may run on different scans at once: a true ``stateless``
    attribute (a ``clone()`` method, if any, makes a thread's copy) and no ground truth taken."""
    return bool(getattr(segmenter, "stateless", False)) and not getattr(segmenter, "needs_ground_truth", False)


def run(agent: Agent, sequence, *, start: int = 0, stop: int | None = None,
        plan: Plan = SERIAL) -> Iterator[ScanOutput]:
    """The agent over frames ``start..stop-1`` of ``sequence``, from a reset, as the plan says
    (``plan.threads`` 1: torch and numba pinned to one thread while it runs; None: the free cores)."""
    agent.reset()
    frames = stream(sequence, start, stop)
    ahead = plan.mode == "threads" and (plan.workers or 1) > 1 and scan_parallel(agent.segmenter)
    if plan.threads is None:
        yield from _in_order(agent, frames, adapt=True)
        return
    with threads.pinned(plan.threads):
        yield from (_ahead(agent, frames, plan.workers) if ahead else _in_order(agent, frames, adapt=False))


def _in_order(agent: Agent, frames, adapt: bool) -> Iterator[ScanOutput]:
    for i, frame, read_s in frames:
        if adapt:
            threads.adapt()
        agent.observe_ground_truth(frame.labels)
        step = agent.step(frame.scan)
        yield ScanOutput(i, frame, step, {"read": read_s, **step.timings})


def _ahead(agent: Agent, frames, workers: int) -> Iterator[ScanOutput]:
    """The outputs in order, the next ``workers`` scans segmented at once in threads (a copy of the
    segmenter each: its ``clone()``, else a deepcopy) while the fusers run here; reads stay in order."""
    import copy
    import threading
    from collections import deque
    from concurrent.futures import ThreadPoolExecutor
    seg = agent.segmenter
    twin = getattr(seg, "clone", None) or (lambda: copy.deepcopy(seg))
    copies = [seg] + [twin() for _ in range(workers - 1)]
    local = threading.local()
    lock = threading.Lock()

    def segment(scan):
        mine = getattr(local, "seg", None)
        if mine is None:
            with lock:
                mine = local.seg = copies.pop()
        return agent.segment(scan, mine)

    with ThreadPoolExecutor(workers, thread_name_prefix="dtsbench-segment") as pool:
        queue: deque = deque()

        def submit() -> bool:
            item = next(frames, None)
            if item is None:
                return False
            queue.append((*item, pool.submit(segment, item[1].scan)))
            return True

        while len(queue) < workers and submit():
            pass
        try:
            while queue:
                i, frame, read_s, job = queue.popleft()
                probs, segment_s = job.result()
                submit()
                step = agent.fuse(frame.scan, probs, segment_s)
                yield ScanOutput(i, frame, step, {"read": read_s, **step.timings})
        finally:
            for *_, job in queue:
                job.cancel()


# -- what a run runs: the data set and the agent on it --------------------------------------------
def resolve_data(data: Any = None, benchmark: str | None = None, split: str = "test", progress: bool = False):
    """A path (or Dataset) to evaluate: ``data``, else the named (or default) embedded benchmark."""
    if data is not None and benchmark is not None:
        raise DtsbenchError("give either a data path or a benchmark name, not both")
    if data is not None:
        return data
    try:
        from dtsbench.sim.benchmark import DEFAULT_BENCHMARK, benchmark_path
    except ImportError as exc:
        raise DtsbenchError(f"the embedded benchmark is not available ({exc}); give --data PATH") from exc
    return benchmark_path(benchmark or DEFAULT_BENCHMARK, split, progress=progress)


def open_for(data: Any, seg_classes: ClassSet | None, classes: str | None, format: str | None = None,
             data_opts: Mapping[str, Any] | None = None) -> Dataset:
    """Open ``data`` on the class set the segmenter predicts (or ``classes``), or refuse clearly;
    ``data_opts``: the reader's own options (``open_dataset``'s ``options``)."""
    want = classes or (seg_classes.name if seg_classes is not None else None)
    if isinstance(data, Dataset):
        ds = data
    else:
        try:
            ds = open_dataset(data, format=format, classes=want, options=data_opts)
        except DataError:
            if want is None:
                raise
            # A reader with one class set may refuse any ``classes`` argument: open it plainly
            # and check below that its class set is the one asked for.
            ds = open_dataset(data, format=format, options=data_opts)
    where = getattr(ds, "root", data)
    if want is not None and ds.classes.name != want:
        raise DtsbenchError(f"{where}: the data is scored on class set {ds.classes.name!r} "
                            f"({', '.join(ds.classes.names)}) and offers no {want!r} reduction; "
                            "pass --classes with a class set it offers, or a segmenter trained for it")
    if seg_classes is not None and tuple(seg_classes.names) != tuple(ds.classes.names):
        raise DtsbenchError(f"{where}: the segmenter predicts {seg_classes.name!r} ({', '.join(seg_classes.names)}) "
                            f"but the data is scored on {ds.classes.name!r} ({', '.join(ds.classes.names)})")
    return ds


def with_weights(segmenter_opts: Mapping[str, Any] | None, weights: str | os.PathLike[str] | None) -> dict:
    """The segmenter's options with the checkpoint ``weights`` (when given) as its ``weights`` option."""
    opts = dict(segmenter_opts or {})
    if weights is not None:
        opts["weights"] = os.fspath(weights)
    return opts


def open_agent(segmenter: Any, fusers: Any, segmenter_opts: Mapping[str, Any] | None = None,
               fuser_opts: Mapping[str, Mapping[str, Any]] | None = None, *,
               weights: str | os.PathLike[str] | None = None, data: Any = None,
               benchmark: str | None = None, split: str = "test", classes: str | None = None,
               format: str | None = None, data_opts: Mapping[str, Any] | None = None,
               progress: bool = False) -> tuple[Agent, Dataset, Any]:
    """(agent, dataset, source path or Dataset); ``weights`` goes to the segmenter as its
    ``weights`` option; a segmenter without a class set of its own (the oracle) takes the data's."""
    agent = build_agent(segmenter, fusers, with_weights(segmenter_opts, weights), fuser_opts)
    seg = agent.segmenter
    source = resolve_data(data, benchmark, split, progress=progress)
    dataset = open_for(source, getattr(seg, "classes", None), classes, format, data_opts)
    if getattr(seg, "classes", None) is None:
        seg.classes = dataset.classes  # a segmenter that follows the data (the oracle)
    if hasattr(seg, "scored_field"):
        seg.scored_field = getattr(dataset, "scored_field", "full")   # DBLiDARNet's coverage="auto"
    return agent, dataset, source
