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
"""
from __future__ import annotations

import json
import os
import sys
import time
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterable, Mapping, Protocol, Sequence

import numpy as np

from dtsbench.agent import Agent, AgentStep, build_agent
from dtsbench.datasets.base import Dataset, Frame
from dtsbench.errors import DataError, DtsbenchError
from dtsbench.labels import ClassSet
from dtsbench.metrics.confusion import ConfusionMatrix, scored_classes

RESULTS_VERSION = 1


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


# -- resolving what to run ----------------------------------------------------------------------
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


def open_for(data: Any, seg_classes: ClassSet | None, classes: str | None, format: str | None = None) -> Dataset:
    """Open ``data`` on the class set the segmenter predicts (or ``classes``), or refuse clearly."""
    if isinstance(data, Dataset):
        ds = data
    else:
        from dtsbench.datasets.base import open_dataset

        want = classes or (seg_classes.name if seg_classes is not None else None)
        try:
            ds = open_dataset(data, format=format, classes=want)
        except DataError:
            if want is None:
                raise
            # A reader with one class set may refuse any ``classes`` argument: open it plainly
            # and check below that its class set is the one asked for.
            ds = open_dataset(data, format=format)
    want = classes or (seg_classes.name if seg_classes is not None else None)
    where = getattr(ds, "root", data)
    if want is not None and ds.classes.name != want:
        raise DtsbenchError(
            f"{where}: the data is scored on class set {ds.classes.name!r} "
            f"({', '.join(ds.classes.names)}) and offers no {want!r} reduction; "
            "pass --classes with a class set it offers, or a segmenter trained for it"
        )
    if seg_classes is not None and tuple(seg_classes.names) != tuple(ds.classes.names):
        raise DtsbenchError(
            f"{where}: the segmenter predicts {seg_classes.name!r} ({', '.join(seg_classes.names)}) "
            f"but the data is scored on {ds.classes.name!r} ({', '.join(ds.classes.names)})"
        )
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
               format: str | None = None, progress: bool = False) -> tuple[Agent, Dataset, Any]:
    """The agent and the data set it runs on, as (agent, dataset, source path or Dataset).

    ``weights`` goes to the segmenter as its ``weights`` option; a segmenter without a class set
    of its own (the oracle) takes the data's.
    """
    agent = build_agent(segmenter, fusers, with_weights(segmenter_opts, weights), fuser_opts)
    seg = agent.segmenter
    source = resolve_data(data, benchmark, split, progress=progress)
    dataset = open_for(source, getattr(seg, "classes", None), classes, format)
    if getattr(seg, "classes", None) is None:
        seg.classes = dataset.classes  # a segmenter that follows the data (the oracle)
    if hasattr(seg, "scored_field"):
        seg.scored_field = getattr(dataset, "scored_field", "full")   # DBLiDARNet's coverage="auto"
    return agent, dataset, source


def versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": sys.version.split()[0]}
    for pkg in ("dtsbench", "numpy", "torch", "gymnasium", "open3d-cpu"):
        try:
            out[pkg] = version(pkg)
        except PackageNotFoundError:
            pass
    return out


def _jsonable(value: Any) -> Any:
    """Options as JSON (paths and numpy scalars as plain values)."""
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, (np.generic,)):
        return value.item()
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    return repr(value)


# -- records ------------------------------------------------------------------------------------
def _iou_dict(cm: ConfusionMatrix, classes: ClassSet) -> dict[str, float | None]:
    iou = cm.compute()
    return {n: (None if np.isnan(v) else float(v)) for n, v in zip(classes.names, iou)}


def _miou(cm: ConfusionMatrix, scored: tuple[int, ...]) -> float | None:
    m = cm.miou(scored)
    return None if np.isnan(m) else m


OFFICIAL_MIOU_CLASS_SETS = ("semantic-kitti-19",)
"""Class sets whose records also carry ``miou_official``: the benchmark's own mean over all its
classes, an absent class counting 0 (dtsbench's ``miou`` averages the classes present)."""


def _stage_stats(times_ms: dict[str, list[float]], fuser: str) -> tuple[dict, dict]:
    stages = {
        "read": times_ms.get("read", []),
        "segment": times_ms.get("segment", []),
        "fuse": times_ms.get(f"fuse:{fuser}", []),
        "score": times_ms.get(f"score:{fuser}", []),
    }
    n = min((len(v) for v in stages.values()), default=0)
    if n:
        e2e = sum(np.asarray(v[:n], dtype=np.float64) for v in stages.values())
        stages["end_to_end"] = e2e.tolist()
    med = {k: (float(np.median(v)) if len(v) else None) for k, v in stages.items()}
    mean = {k: (float(np.mean(v)) if len(v) else None) for k, v in stages.items()}
    return med, mean


def make_record(
    sequence: str, seg_name: str, fuser: str, diagnostic: bool, classes: ClassSet,
    cm: ConfusionMatrix, scans: int, scored_scans: int, times_ms: dict[str, list[float]],
) -> dict[str, Any]:
    scored = scored_classes(classes)
    med, mean = _stage_stats(times_ms, fuser)
    e2e = mean.get("end_to_end")
    return {
        "sequence": sequence,
        "segmenter": seg_name,
        "fuser": fuser,
        "diagnostic": bool(diagnostic),
        "classes": classes.name,
        "scored_classes": [classes.names[i] for i in scored],
        "iou": _iou_dict(cm, classes),
        "miou": _miou(cm, scored),
        **({"miou_official": cm.miou_absent_zero(scored)} if classes.name in OFFICIAL_MIOU_CLASS_SETS else {}),
        "scans": int(scans),
        "scored_scans": int(scored_scans),
        "scored_points": cm.total,
        "timings_ms": med,
        "timings_mean_ms": mean,
        "scans_per_s": (1000.0 / e2e) if e2e else None,
        "confusion": cm.tolist(),
    }


def total_records(records: list[dict], scan_timings: dict[str, dict], classes: ClassSet,
                  scorers: Iterable[Any] = ()) -> list[dict]:
    """One ``sequence: "total"`` record per fuser: matrices summed over sequences, then divided."""
    per = [r for r in records if r["sequence"] != "total"]
    fusers = list(dict.fromkeys(r["fuser"] for r in per))
    out = []
    for f in fusers:
        rs = [r for r in per if r["fuser"] == f]
        cm = ConfusionMatrix(classes.num_classes)
        for r in rs:
            cm.merge(ConfusionMatrix.fromlist(r["confusion"]))
        times: dict[str, list[float]] = {}
        for r in rs:
            for k, v in scan_timings.get(r["sequence"], {}).items():
                times.setdefault(k, []).extend(v)
        rec = make_record("total", rs[0]["segmenter"], f, rs[0]["diagnostic"], classes, cm,
                          sum(r["scans"] for r in rs), sum(r["scored_scans"] for r in rs), times)
        rec["sequences"] = [r["sequence"] for r in rs]
        out.append(rec)
    for s in scorers:
        total = getattr(s, "total", None)
        if total is None:
            continue
        per_seq: list[dict] = []
        for seq in dict.fromkeys(r["sequence"] for r in per):
            per_seq.append({r["fuser"]: r.get(s.name, {}) for r in per if r["sequence"] == seq})
        res = total(per_seq)
        for rec in out:
            if rec["fuser"] in res:
                rec[s.name] = _jsonable(res[rec["fuser"]])
    return out


# -- predictions on disk ------------------------------------------------------------------------
def _frame_stem(scan, index: int) -> str:
    if scan.source:
        stem = Path(scan.source).stem
        if stem.isdigit():
            return stem
    return f"{index:06d}"


def prediction_writer(dataset: Dataset, root: Path, fuser: str | None) -> "PredictionWriter":
    return PredictionWriter(dataset, root if fuser is None else root / fuser)


class PredictionWriter:
    """Writes each scan's labels as one little-endian uint32 per point, in the data's own ids.

    SemanticKITTI: ``sequences/NN/predictions/FFFFFF.label`` with the original SemanticKITTI ids
    (the layout its benchmark accepts): the 19-class task through the label map's inverse
    (``semantic-kitti.yaml``); the objects reduction through the inverse of the shipped API
    config ``dtsbench/data/semantic-kitti-objects-api.yaml``: background 40, car 10, pedestrian 30
    (person), cyclist 31 (bicyclist), which ``evaluate_semantics.py --datacfg`` that file scores.
    Every other format (KITTI tracking, the simulator, SqueezeSeg, folders):
    ``SSSS/FFFFFF.label`` in the class set's ids (the simulator's exact-label format, no instance).
    """

    def __init__(self, dataset: Dataset, root: Path):
        self.root = Path(root)
        self.semantic_kitti = getattr(dataset, "format", "") == "semantic_kitti"
        self.inverse = None
        if self.semantic_kitti:
            self.inverse = self._inverse_map(dataset)

    @classmethod
    def _inverse_map(cls, dataset: Dataset) -> np.ndarray:
        cs = dataset.classes
        inv = getattr(dataset, "inverse_label_map", None)
        if inv is not None:
            return np.asarray(inv() if callable(inv) else inv, dtype=np.uint32)
        from dtsbench.labels import load_yaml

        if tuple(cs.names) == ("background", "car", "pedestrian", "cyclist"):
            # the API config's learning ids are the OBJECTS ids + 1 (0 is its unlabeled)
            api = {int(k): int(v) for k, v in load_yaml("semantic-kitti-objects-api")["learning_map_inv"].items()}
            return np.asarray([api[i + 1] for i in range(cs.num_classes)], dtype=np.uint32)
        cfg = load_yaml("semantic-kitti")
        inv_map = {int(k): int(v) for k, v in cfg["learning_map_inv"].items()}
        # learning_map_inv numbers the 19 classes 1..19 (0 is unlabeled); ours are 0..18.
        offset = 1 if len(inv_map) == cs.num_classes + 1 else 0
        return np.asarray([inv_map[i + offset] for i in range(cs.num_classes)], dtype=np.uint32)

    def path(self, scan, index: int) -> Path:
        stem = _frame_stem(scan, index)
        if self.semantic_kitti:
            return self.root / "sequences" / scan.sequence / "predictions" / f"{stem}.label"
        return self.root / scan.sequence / f"{stem}.label"

    @property
    def dropped_id(self) -> int:
        """The id written for a point the reader dropped (non-finite coordinates): SemanticKITTI's
        0 (unlabeled); 0xFFFF (the ignore id of dtsbench's .label files) in the other formats."""
        return 0 if self.semantic_kitti else 0xFFFF

    def write(self, scan, index: int, labels: np.ndarray, kept: np.ndarray | None = None) -> Path:
        """Write ``labels`` (N,) of ``scan``; ``kept`` (the Frame's mask over the source file's
        points) spreads them back over every point of the file, a dropped point getting
        ``dropped_id``: a prediction file has exactly as many entries as its ``.bin`` has points."""
        from dtsbench.atomic import atomic_write_bytes

        ids = labels.astype(np.uint32)
        if self.inverse is not None:
            ids = self.inverse[labels]
        if kept is not None:
            full = np.full(len(kept), self.dropped_id, dtype=np.uint32)
            full[kept] = ids
            ids = full
        p = self.path(scan, index)
        atomic_write_bytes(p, ids.astype("<u4").tobytes())
        return p


# -- the loop -----------------------------------------------------------------------------------
def _progress_enabled(progress: bool | None) -> bool:
    """Progress on unless ``progress`` is False: bars on a terminal, plain lines elsewhere
    (``dtsbench.progress``: a CI log shows the run is alive)."""
    if progress is None:
        return True
    return bool(progress)


def _pipelined(agent: Agent, seq, n: int):
    """(frame, read seconds, AgentStep) of scans 0..n-1, the segmenter running on scan t+1 in a
    second thread while the fusers run on scan t (``run_sequence(pipeline=True)``)."""
    from concurrent.futures import ThreadPoolExecutor

    from dtsbench.agent import _where

    def read_and_segment(i: int):
        t0 = time.perf_counter()
        frame = seq.frame(i)
        t_read = time.perf_counter() - t0
        agent.observe_ground_truth(frame.labels)
        return frame, t_read, agent.segment(frame.scan)

    with ThreadPoolExecutor(1, thread_name_prefix="dtsbench-segment") as pool:
        ahead = pool.submit(read_and_segment, 0) if n else None
        for i in range(n):
            frame, t_read, (probs, seg_s) = ahead.result()
            if i + 1 < n:
                ahead = pool.submit(read_and_segment, i + 1)
            agent._scan_where = _where(frame.scan)  # for the scorers' and writers' messages
            yield frame, t_read, agent.fuse(frame.scan, probs, seg_s)


def run_sequence(agent: Agent, seq, classes: ClassSet, *, max_frames: int | None = None,
                 scorers: Iterable[Any] = (), writers: Mapping[str, PredictionWriter] | None = None,
                 bar=None, pipeline: bool = False) -> tuple[dict[str, ConfusionMatrix], int, int, dict[str, list[float]], dict]:
    """Stream one sequence through the agent; return matrices, counts, per-scan ms and scorer results.

    ``pipeline``: read and segment scan t+1 in a second thread while the fusers, scorers and
    writers run on scan t (the same results; the segmenter and the fusers each use one core)."""
    scorers = list(scorers)
    n = len(seq) if max_frames is None else min(len(seq), int(max_frames))
    c = classes.num_classes
    cms = {f: ConfusionMatrix(c) for f in agent.fuser_names}
    times_ms: dict[str, list[float]] = {}
    agent.reset()
    for s in scorers:
        s.reset(seq.id, classes, agent.fuser_names)
    scored_scans = 0
    ahead = _pipelined(agent, seq, n) if pipeline else None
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


def file_hash(path: "str | os.PathLike[str]") -> str:
    """sha256 of a file's content (hex), read in 1 MiB blocks."""
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def fingerprints(agent: Agent, options: Iterable[Any] = ()) -> dict[str, str]:
    """What a resume must find unchanged besides the settings: {what: content hash}.

    The dtsbench version; the source file of every plugin class (the segmenter and each fuser,
    a ``file.py:Class`` plugin's file included); the checkpoint the segmenter loaded (its
    ``path`` attribute) and every option value that names an existing file (``--weights``, a
    fuser's file option). The settings hold only paths, so without these an edited
    ``my_fuser.py`` or a checkpoint replaced at the same path would mix old and new sequences.
    """
    import inspect

    out = {"dtsbench version": versions().get("dtsbench", "?")}
    plugins = [("segmenter", agent.segmenter)] + [(f"fuser {n}", f) for n, f in agent.fusers.items()]
    for what, obj in plugins:
        try:
            src = inspect.getsourcefile(type(obj))
        except TypeError:  # a class defined in C or in no file
            src = None
        if src and os.path.isfile(src):
            out[f"{what} source {os.path.abspath(src)}"] = file_hash(src)

    def walk(value: Any) -> Iterable[str]:
        if isinstance(value, Mapping):
            for v in value.values():
                yield from walk(v)
        elif isinstance(value, (list, tuple)):
            for v in value:
                yield from walk(v)
        elif isinstance(value, (str, os.PathLike)) and str(value) and os.path.isfile(value):
            yield os.path.abspath(value)

    files = list(walk([getattr(agent.segmenter, "path", None), *options]))
    for f in dict.fromkeys(files):
        out[f"file {f}"] = file_hash(f)
    return out


def _load_previous(out: Path, config: dict) -> dict | None:
    path = out / "results.json"
    if not path.exists():
        return None
    try:
        prev = json.loads(path.read_text())
    except UnicodeDecodeError:
        raise DataError(path, "cannot resume from it: not a text file") from None
    except (OSError, ValueError) as exc:
        raise DataError(path, f"cannot resume from it: {exc}") from exc
    if not isinstance(prev, dict) or not isinstance(prev.get("config"), dict) \
            or not isinstance(prev.get("records", []), list):
        raise DataError(path, "cannot resume from it: not a dtsbench results file (expected a JSON object with "
                              "config and records); give a new --out or delete it")
    old = prev["config"]
    if old != config:
        diff = sorted(k for k in set(config) | set(old) if config.get(k) != old.get(k))
        if diff == ["fingerprints"]:
            was, now = old.get("fingerprints") or {}, config["fingerprints"]
            changed = [k for k in now if k in was and was[k] != now[k]]
            if changed:
                raise DtsbenchError(
                    f"{path}: {changed[0]} changed since these results were computed (content hash or version "
                    "differs): resuming would mix results of the old and the new; give a new --out or delete it")
        raise DtsbenchError(
            f"{path}: holds an evaluation with other settings ({', '.join(diff)} differ); "
            "give a new --out or delete it"
        )
    return prev


def _holding_out(fn):
    """Run ``fn`` holding its ``out`` folder (``dtsbench.atomic.folder_lock``): a second run into
    the same folder is refused in one line while this one writes there, instead of both writing
    and one printing the other's results."""
    import functools
    import inspect

    sig = inspect.signature(fn)

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        out = sig.bind(*args, **kwargs).arguments.get("out")
        if out is None:
            return fn(*args, **kwargs)
        from dtsbench.atomic import folder_lock

        with folder_lock(out):
            return fn(*args, **kwargs)

    return wrapper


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
    pipeline: bool = False,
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
    workers     sequences run at once as Ray tasks (``dtsbench.parallel``); 1 (default): this
                process, no Ray; None: every usable core (or the cluster's CPUs). The records
                are the same, in the same order, whatever the count (timings aside)
    ray_address join this Ray cluster ("auto", "HOST:PORT") instead of starting a local one
    pipeline    in this process: segment scan t+1 in a second thread while the fusers run on
                scan t (``run_sequence``); the same records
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

    finished = serial()
    if (workers != 1 or ray_address is not None) and todo:  # Ray tasks, one per sequence
        from dtsbench.parallel import recipe_for, run_sequences

        finished = run_sequences(recipe_for(
            segmenter=segmenter, fusers=fusers, segmenter_opts=segmenter_opts, fuser_opts=fuser_opts,
            weights=weights, source=source, classes=classes, format=format, max_frames=max_frames,
            scorers=scorers, writers=writers), todo, workers=workers, address=ray_address, bar=overall)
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


# -- dtsbench bench -----------------------------------------------------------------------------
def bench(
    data: Any = None,
    benchmark: str | None = None,
    sequence: str | None = None,
    segmenter: Any = "dblidarnet",
    fusers: Any = ("none",),
    segmenter_opts: Mapping[str, Any] | None = None,
    fuser_opts: Mapping[str, Mapping[str, Any]] | None = None,
    classes: str | None = None,
    frames: int = 50,
    warmup: int = 2,
    weights: str | os.PathLike[str] | None = None,
    split: str = "test",
    sensor_hz: float = 10.0,
    format: str | None = None,
    backends: bool = False,
    backend_sizes: Sequence[tuple[int, int]] = ((64, 512),),
    backend_repeats: int = 7,
) -> dict[str, Any]:
    """Median ms and scans/s of each stage on one sequence, end to end, and the real-time factor.

    ``backends``: for a segmenter with a DBLiDARNet ``model`` (CPU), also time its inference
    backends side by side on random inputs of its own view's size and ``backend_sizes``
    (``dtsbench.segmenters.dblidarnet_speed.compare_backends``), as ``result["backends"]``.

    Stages per scan: read (the reader's frame(i): points, pose, labels), project (the range
    projection for the segmenter's ``view`` if it has one, else the full 360-degree view;
    measured apart: a segmenter projects inside ``predict``), segment (``predict``), fuse (each
    fuser's ``update`` + arg-max), score (the confusion-matrix update). End to end = read +
    segment + fuse + score of the first fuser. Real-time factor = sensor period / end to end
    (above 1: faster than the sensor). The first ``warmup`` scans are run but not counted.
    """
    agent, dataset, _ = open_agent(segmenter, fusers, segmenter_opts, fuser_opts, weights=weights, data=data,
                                   benchmark=benchmark, split=split, classes=classes, format=format)
    seg = agent.segmenter
    seq_id = str(sequence) if sequence is not None else dataset.sequences[0]
    if seq_id not in dataset.sequences:
        raise DataError(getattr(dataset, "root", None), f"no sequence {seq_id!r}")
    seq = dataset.sequence(seq_id)
    view, view_name = _bench_view(seg)
    project = None
    if view is not None:
        from dtsbench.projection import project as project
    n_total = min(len(seq), int(frames) + int(warmup))
    if n_total < 1:
        raise DataError(getattr(dataset, "root", None), f"sequence {seq_id!r} has no scans")
    warm = min(int(warmup), max(n_total - 1, 0))
    cm = {f: ConfusionMatrix(dataset.classes.num_classes) for f in agent.fuser_names}
    times: dict[str, list[float]] = {}
    points = []
    agent.reset()
    for i in range(n_total):
        t0 = time.perf_counter()
        frame = seq.frame(i)
        t_read = time.perf_counter() - t0
        t_proj = None
        if project is not None:
            t0 = time.perf_counter()
            project(frame.scan.points, view)
            t_proj = time.perf_counter() - t0
        agent.observe_ground_truth(frame.labels)
        step = agent.step(frame.scan)
        row = {"read": t_read, "segment": step.timings["segment"]}
        if t_proj is not None:
            row["project"] = t_proj
        for f in agent.fuser_names:
            row[f"fuse:{f}"] = step.timings[f"fuse:{f}"]
            t0 = time.perf_counter()
            if frame.labels is not None:
                cm[f].update(frame.labels, step.labels[f])
            row[f"score:{f}"] = time.perf_counter() - t0
        first = agent.fuser_names[0]
        row["end_to_end"] = row["read"] + row["segment"] + row[f"fuse:{first}"] + row[f"score:{first}"]
        if i >= warm:
            points.append(len(frame.scan))
            for k, v in row.items():
                times.setdefault(k, []).append(v)
    stages = {}
    for k, v in times.items():
        med = float(np.median(v))
        stages[k] = {"median_ms": med * 1000.0, "scans_per_s": (1.0 / med) if med > 0 else None}
    e2e = float(np.median(times["end_to_end"]))
    backend_rows = None
    if backends:
        backend_rows = _time_backends(seg, view, backend_sizes, backend_repeats)
    return {
        "data": os.fspath(getattr(dataset, "root", "")),
        "sequence": seq_id,
        "segmenter": agent.seg_name,
        "diagnostic": bool(getattr(seg, "diagnostic", False) or getattr(seg, "needs_ground_truth", False)),
        "fusers": agent.fuser_names,
        "view": view_name,
        "scans": len(points),
        "points_median": int(np.median(points)) if points else 0,
        "stages": stages,
        "sensor_hz": sensor_hz,
        "real_time_factor": (1.0 / sensor_hz) / e2e if e2e > 0 else None,
        **({"backends": backend_rows} if backend_rows is not None else {}),
        "versions": versions(),
    }


def _time_backends(seg: Any, view: Any, sizes: Sequence[tuple[int, int]], repeats: int) -> list[dict]:
    model = getattr(seg, "model", None)
    device = getattr(getattr(seg, "device", None), "type", "cpu")
    if model is None or not hasattr(model, "conv_0") or device != "cpu":
        raise DtsbenchError("--backends: the segmenter has no DBLiDARNet network on the CPU to time")
    from dtsbench.segmenters.dblidarnet_speed import compare_backends

    own = (view.height, view.width) if view is not None else None
    todo = list(dict.fromkeys([*([own] if own else []), *[tuple(map(int, s)) for s in sizes]]))
    return compare_backends(model, todo, repeats=repeats)


def _bench_view(seg: Any):
    """The segmenter's projection view (a View, or a name in projection.VIEWS), else "full"."""
    try:
        from dtsbench import projection
    except ImportError:
        return None, None
    view = getattr(seg, "view", None)
    if isinstance(view, str) and view in projection.VIEWS:
        return projection.VIEWS[view], view
    if view is None or isinstance(view, str) or not hasattr(view, "height"):
        return projection.VIEWS["full"], "full"
    return view, getattr(view, "name", "custom")
