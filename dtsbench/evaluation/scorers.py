"""The scorers of an evaluation, one sequence scored (the scan loop's outputs into them), and the records.

A scorer holds, per fuser, a result that adds up with ``+`` across sequences: ``reset(sequence, classes, fusers)``,
``update(out)`` (every scan, in order), ``state() -> {fuser: result}``, ``fields(result, classes) -> {key: JSON}``
(what a record holds), ``restore(record) -> result`` and optionally ``config``. A total is the fields of the sum of
the results restored from its records, so a resumed run totals as an uninterrupted one. An object with only
``reset`` and ``update`` is a sink: it sees every scan and adds no fields (a file writer, a Rerun recording).
A record holds one fuser's fields on one sequence, the scan counts and the median and mean per-stage times.
"""
from __future__ import annotations

import contextlib
import functools
import json
import operator
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from dtsbench.errors import DataError, DtsbenchError
from dtsbench.evaluation.streaming_clock import (SENSOR_PERIOD, MeasuredLatency, SimulatedLatency, StreamingScorer,
                                                  parse_stage_ms)
from dtsbench.labels import ClassSet
from dtsbench.metrics.bootstrap import ScanCounts, attach_intervals
from dtsbench.metrics.confusion import ConfusionMatrix, scored_classes
from dtsbench.metrics.consistency import Associate, ConsistencyScorer, default_associate
from dtsbench.metrics.streaming import StreamingResult
from dtsbench.scan import Scan

OFFICIAL_MIOU_CLASS_SETS = ("semantic-kitti-19",)
"""Class sets whose records also carry ``miou_official``: the benchmark's own mean over all its
classes, an absent class counting 0 (dtsbench's ``miou`` averages the classes present)."""


def _nan_none(v: float) -> float | None:
    return None if np.isnan(v) else float(v)


class IoUScorer:
    """Class IoU per fuser: each fuser's confusion matrix over the labelled scans of a sequence.

    It also times itself: ``out.timings["score:<fuser>"]`` is the seconds its update took."""

    name = "iou"

    def reset(self, sequence: str, classes: ClassSet, fusers: Sequence[str]) -> None:
        self._cms = {f: ConfusionMatrix(classes.num_classes) for f in fusers}

    def update(self, out) -> None:
        labels = out.frame.labels
        for f, cm in self._cms.items():
            t0 = time.perf_counter()
            if labels is not None:
                cm.update(labels, out.step.labels[f])
            out.timings[f"score:{f}"] = time.perf_counter() - t0

    def state(self) -> dict[str, ConfusionMatrix]:
        return dict(self._cms)

    @staticmethod
    def fields(cm: ConfusionMatrix, classes: ClassSet) -> dict[str, Any]:
        scored = scored_classes(classes)
        out: dict[str, Any] = {"iou": {n: _nan_none(v) for n, v in zip(classes.names, cm.compute())},
                               "miou": _nan_none(cm.miou(scored)), "scored_points": cm.total, "confusion": cm.tolist()}
        if classes.name in OFFICIAL_MIOU_CLASS_SETS:
            out["miou_official"] = cm.miou_absent_zero(scored)
        return out

    @staticmethod
    def restore(record: Mapping[str, Any]) -> ConfusionMatrix:
        return ConfusionMatrix.fromlist(record["confusion"])


# -- streaming IoU: the fusers replayed on the streaming clock ----------------------------------
def _shared(associate: Associate) -> Associate:
    """``associate`` with a cache per current scan: fusers carrying from the same scan share it."""
    memo: dict[str, Any] = {"cur": None, "cache": {}}

    def call(prev: Scan, cur: Scan) -> np.ndarray:
        if cur is not memo["cur"]:
            memo["cur"], memo["cache"] = cur, {}
        if id(prev) not in memo["cache"]:
            memo["cache"][id(prev)] = associate(prev, cur)
        return memo["cache"][id(prev)]
    return call


def fuser_factory(specs: Sequence[str], fuser_opts: Mapping[str, Mapping] | None = None):
    """``() -> {name: fresh fuser}`` for fuser plugin specs, named as the evaluation names them."""
    from dtsbench.agent import build_agent
    return lambda: dict(build_agent(None, list(specs), None, fuser_opts).fusers)


class StreamingIoUScorer:
    """Streaming IoU of every fuser: a fresh instance of each (``make_fusers() -> {name: fuser}``, see
    ``fuser_factory``) is fed only the scans the streaming clock lets a single worker take, with the
    segmenter's probabilities. Latency (``docs/metrics.md``): ``"simulated"`` from ``stage_ms`` (None:
    measured by the evaluation first) or ``"measured"`` on each scan, over ``speed``."""

    name = "streaming"

    def __init__(self, make_fusers, *, latency: str = "simulated", speed: float = 1.0,
                 stage_ms: Mapping[str, float] | None = None, period: float = SENSOR_PERIOD,
                 grace: float | None = None, gate: float | None = None,
                 associate: Associate | None = None) -> None:
        if latency not in ("simulated", "measured"):
            raise ValueError(f"latency must be 'simulated' or 'measured', got {latency!r}")
        if latency == "simulated" and stage_ms is not None and "segment" not in stage_ms:
            raise ValueError("a simulated latency needs the per-stage times, at least segment=MS")
        if not speed > 0:
            raise ValueError(f"speed must be > 0, got {speed}")
        self.make_fusers = make_fusers
        self.mode = latency
        self.needs_latency = latency == "measured"   # measured latencies: no scan-parallel run
        self.speed = float(speed)
        self.stage_ms = None if stage_ms is None else {k: float(v) for k, v in stage_ms.items()}
        self.period, self.grace, self.gate, self._associate = float(period), grace, gate, associate
        self._agents, self._clocks, self._models = {}, {}, {}   # per fuser, made by reset()

    @property
    def needs_stage_ms(self) -> bool:
        return self.mode == "simulated" and self.stage_ms is None

    @property
    def config(self) -> dict:
        return {"streaming": {"latency": self.mode, "speed": self.speed,
                              "stage_ms": self.stage_ms if self.mode == "simulated" else None,
                              "period": self.period, "grace": self.grace, "gate": self.gate}}

    def latency_model(self, fuser: str):
        if self.mode == "measured":
            return MeasuredLatency(self.speed)
        if self.stage_ms is None:
            raise ValueError("streaming: the stage times are not known yet")
        fuse = self.stage_ms.get(f"fuse:{fuser}", self.stage_ms.get("fuse", 0.0))
        return SimulatedLatency({"segment": self.stage_ms["segment"], "fuse": fuse}, self.speed)

    def reset(self, sequence, classes, fusers) -> None:
        from dtsbench.agent import Agent
        if self._associate is None:
            self._associate = default_associate(self.gate)
        shared = _shared(self._associate)
        built = self.make_fusers()
        missing = [f for f in fusers if f not in built]
        if missing:
            raise ValueError(f"streaming: no fresh instance of fuser(s) {', '.join(missing)}")
        self._agents, self._clocks, self._models = {}, {}, {}
        for f in fusers:
            self._agents[f] = Agent(None, {f: built[f]})
            self._agents[f].reset()
            self._models[f] = self.latency_model(f)
            self._clocks[f] = StreamingScorer(len(classes), period=self.period, grace=self.grace,
                                              associate=shared, latency=self._models[f].describe())

    def update(self, out) -> None:
        scan = out.scan
        for f, clock in self._clocks.items():
            if clock.wants(scan):
                step = self._agents[f].fuse(scan, out.step.probs)
                measured = out.timings.get("segment", 0.0) + step.timings[f"fuse:{f}"]
                clock.submit(scan, step.labels[f], self._models[f](measured))
            clock.score(out.frame)

    def state(self) -> dict[str, StreamingResult]:
        return {f: clock.compute() for f, clock in self._clocks.items()}

    @staticmethod
    def fields(r: StreamingResult, classes: ClassSet) -> dict:
        names, scored = tuple(classes.names), scored_classes(classes)
        rec = r.as_record(names, scored)
        rec["counts"] = {**r.counts(), "classes": list(names), "scored": list(scored)}
        return {"streaming": rec}

    @staticmethod
    def restore(record: Mapping[str, Any]) -> StreamingResult | None:
        counts = (record.get("streaming") or {}).get("counts")
        return None if not counts else StreamingResult.from_counts(counts)


def load_stage_ms(text: str) -> dict[str, float]:
    """Per-stage ms from ``STAGE=MS,...`` or from a file ``dtsbench bench --json`` wrote."""
    path = Path(text)
    if "=" not in text and (path.suffix == ".json" or path.exists()):
        try:
            out = {k: float(v["median_ms"]) for k, v in json.loads(path.read_text())["stages"].items()
                   if k == "segment" or k.startswith("fuse:")}
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise DataError(path, f"not a 'dtsbench bench --json' result ({type(exc).__name__}: {exc})") from None
        if "segment" not in out:
            raise DataError(path, "has no 'segment' stage time")
        return out
    try:
        out = parse_stage_ms(text)
    except ValueError as exc:
        raise DtsbenchError(f"--stage-ms {text!r}: {exc}") from None
    if "segment" not in out:
        raise DtsbenchError("--stage-ms: give at least segment=MS")
    return out


def evaluation_scorers(fusers: Sequence[str], fuser_opts: Mapping | None = None, *, clock: str = "offline",
                       latency: str = "simulated", speed: float = 1.0, stage_ms: str | Mapping | None = None,
                       vc_n: int = 5, gate: float | None = None) -> list:
    """The scorers of ``dtsbench evaluate`` beside IoU: temporal consistency always, streaming IoU
    with ``clock="stream"`` (its stage times, when not given, are measured by the evaluation)."""
    if clock not in ("offline", "stream"):
        raise DtsbenchError(f"--clock {clock!r}: choose offline or stream")
    if latency not in ("simulated", "measured"):
        raise DtsbenchError(f"--latency {latency!r}: choose simulated or measured")
    if not speed > 0:
        raise DtsbenchError(f"--speed {speed}: must be > 0")
    scorers: list = [ConsistencyScorer(n=vc_n, gate=gate), ScanCounts()]
    if clock == "offline":
        return scorers
    stages = None
    if latency == "simulated" and stage_ms is not None:
        stages = ({k: float(v) for k, v in stage_ms.items()} if isinstance(stage_ms, Mapping)
                  else load_stage_ms(str(stage_ms)))
    try:
        scorers.append(StreamingIoUScorer(fuser_factory(fusers, fuser_opts), latency=latency, speed=speed,
                                          stage_ms=stages, gate=gate))
    except ValueError as exc:
        raise DtsbenchError(f"streaming: {exc}") from None
    return scorers


def format_stage_ms(stages: Mapping[str, float]) -> str:
    return ",".join(f"{k}={v:g}" for k, v in stages.items())


# -- one sequence scored ------------------------------------------------------------------------
@dataclass
class SequenceResult:
    """What one sequence gave: its scans, its per-scan stage times (ms) and, per fuser, the
    fields of every scorer's result (``fields[fuser]``)."""

    sequence: str
    scans: int
    scored_scans: int
    times_ms: dict[str, list[float]]
    fields: dict[str, dict[str, Any]] = field(default_factory=dict)


def is_sink(s: Any) -> bool:
    return not callable(getattr(s, "state", None))


def score_sequence(agent, sequence, classes: ClassSet, scorers: Iterable[Any] = (), *,
                   max_frames: int | None = None, plan=None, bar=None) -> SequenceResult:
    """The scan loop over ``sequence`` into IoU, ``scorers`` (and sinks); its ``SequenceResult``."""
    from dtsbench.evaluation.loop import run
    from dtsbench.evaluation.plan import SERIAL
    all_scorers = [IoUScorer(), *scorers]
    fusers = agent.fuser_names
    for s in all_scorers:
        s.reset(sequence.id, classes, fusers)
    times: dict[str, list[float]] = {}
    scans = scored = 0
    for out in run(agent, sequence, stop=max_frames, plan=plan or SERIAL):
        for s in all_scorers:
            s.update(out)
        scans += 1
        scored += out.frame.labels is not None
        for k, v in out.timings.items():
            times.setdefault(k, []).append(round(v * 1000.0, 4))
        if bar is not None:
            bar.update(1)
    fields: dict[str, dict[str, Any]] = {f: {} for f in fusers}
    for s in (s for s in all_scorers if not is_sink(s)):
        for f, result in s.state().items():
            fields[f].update(s.fields(result, classes))
    return SequenceResult(sequence.id, scans, scored, times, fields)


# -- the records: one per (sequence, segmenter, fuser), and the "total" ones -----------------------
RESULTS_VERSION = 1

ORDER = ("sequence", "segmenter", "fuser", "diagnostic", "classes", "scored_classes", "iou", "miou",
         "miou_official", "scans", "scored_scans", "scored_points", "timings_ms", "timings_mean_ms",
         "scans_per_s", "confusion")
"""The keys of a record in the order results.json has them (the scorers' other fields follow)."""


def versions(*extra: str) -> dict[str, str]:
    """Python's and the installed packages' versions (dtsbench, numpy, torch, ..., then ``extra``)."""
    from importlib.metadata import PackageNotFoundError, version
    out = {"python": sys.version.split()[0]}
    for pkg in ("dtsbench", "numpy", "torch", "gymnasium", "open3d-cpu", *extra):
        with contextlib.suppress(PackageNotFoundError):
            out[pkg] = version(pkg)
    return out


def jsonable(value: Any) -> Any:
    """Options as JSON (paths and numpy scalars as plain values)."""
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, os.PathLike):
        return os.fspath(value)
    return value if value is None or isinstance(value, (bool, int, float, str)) else repr(value)


def make_record(sequence: str, segmenter: str, fuser: str, diagnostic: bool, classes: ClassSet,
                scans: int, scored_scans: int, times_ms: Mapping[str, list[float]],
                fields: Mapping[str, Any]) -> dict[str, Any]:
    """One record: the scorers' ``fields`` of one fuser beside the counts and stage times."""
    keys = {"read": "read", "segment": "segment", "fuse": f"fuse:{fuser}", "score": f"score:{fuser}"}
    stages = {k: times_ms.get(key, []) for k, key in keys.items()}
    n = min((len(v) for v in stages.values()), default=0)
    if n:
        stages["end_to_end"] = sum(np.asarray(v[:n], dtype=np.float64) for v in stages.values()).tolist()
    med, mean = ({k: (float(stat(v)) if len(v) else None) for k, v in stages.items()} for stat in (np.median, np.mean))
    e2e = mean.get("end_to_end")
    rec = {"sequence": sequence, "segmenter": segmenter, "fuser": fuser, "diagnostic": bool(diagnostic),
           "classes": classes.name, "scored_classes": [classes.names[i] for i in scored_classes(classes)],
           "scans": int(scans), "scored_scans": int(scored_scans), "timings_ms": med, "timings_mean_ms": mean,
           "scans_per_s": (1000.0 / e2e) if e2e else None, **jsonable(dict(fields))}
    first = [k for k in ORDER if k in rec]
    return {k: rec[k] for k in [*first, *(k for k in rec if k not in ORDER)]}


def total_records(records: list[dict], scan_timings: Mapping[str, Mapping], classes: ClassSet,
                  scorers: Iterable[Any] = ()) -> list[dict]:
    """One ``sequence: "total"`` record per fuser: each scorer's results restored from the
    fuser's per-sequence records and summed, the scan counts summed, the stage times pooled."""
    per = [r for r in records if r["sequence"] != "total"]
    scoring = [IoUScorer(), *(s for s in scorers if not is_sink(s))]
    out = []
    for f in dict.fromkeys(r["fuser"] for r in per):
        rs = [r for r in per if r["fuser"] == f]
        fields: dict[str, Any] = {}
        for s in scoring:
            parts = [p for p in (s.restore(r) for r in rs) if p is not None]
            if parts:
                fields.update(s.fields(functools.reduce(operator.add, parts), classes))
        times: dict[str, list[float]] = {}
        for r in rs:
            for k, v in scan_timings.get(r["sequence"], {}).items():
                times.setdefault(k, []).extend(v)
        rec = make_record("total", rs[0]["segmenter"], f, rs[0]["diagnostic"], classes,
                          sum(r["scans"] for r in rs), sum(r["scored_scans"] for r in rs), times, fields)
        out.append({**{k: v for k, v in rec.items() if k in ORDER}, "sequences": [r["sequence"] for r in rs],
                    **{k: v for k, v in rec.items() if k not in ORDER and k != "sequences"}})
    for s in dict.fromkeys(r["sequence"] for r in per):
        attach_intervals([r for r in per if r["sequence"] == s], classes)
    attach_intervals(out, classes)
    return out


__all__ = ["IoUScorer", "SequenceResult", "StreamingIoUScorer", "evaluation_scorers", "fuser_factory",
           "load_stage_ms", "make_record", "score_sequence", "total_records", "versions"]
