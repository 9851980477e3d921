"""Streaming IoU: score every scan against the output the agent actually had ready in time.

After Li, Wang and Ramanan, "Towards Streaming Perception" (ECCV 2020), for a 10 Hz LiDAR:

* **The clock.** Scan j arrives at its timestamp a_j; the sensor period is T (0.1 s at 10 Hz).
  The agent is one worker: when it is free it takes the *latest* scan that has arrived (scans
  that arrived while it was busy and were overtaken are skipped, never queued), and its output
  for scan k is ready at finish_k = start_k + latency_k.
* **The deadline.** Scan j is scored at its deadline d_j = a_j + T, the moment the next scan
  arrives: against the latest output ready by then (finish_k <= d_j, k <= j). An agent faster
  than the sensor (latency < T) therefore always has the scan's own output in time and scores
  exactly its offline IoU; a slower one is scored on stale outputs. (Li et al. score a frame at
  its own arrival, which puts every agent with non-zero latency one frame behind; ``grace``
  sets the deadline to a_j + grace instead, ``grace=0`` being their strict rule.)
* **Carrying.** A stale output of scan k < j is brought into scan j by the fusers' data
  association (``associate(scan_k, scan_j)``: ego-motion compensated nearest neighbour within
  a gate); a point of scan j with no match gets no label and counts as wrong (a false negative
  of its true class, a false positive of no class). Before the first output is ready, every
  scan is all missed.
* **Latency.** Measured (the wall-clock time the agent took on the scan), or simulated from
  fixed per-stage times (e.g. the medians ``dtsbench bench`` measured) divided by a speed
  factor, so that a result does not depend on how loaded the machine was and reruns exactly.

``schedule`` is the clock as a pure function of arrival times and latencies; ``StreamingScorer``
runs the same clock online, scan by scan, so an evaluation loop can feed a stateful agent only
the scans it would really have processed (``wants`` -> ``submit`` -> ``score``).
"""
from __future__ import annotations

import functools
import math
import operator
from collections import deque
from dataclasses import dataclass, field
from typing import Callable, Iterable, Mapping, Sequence

import numpy as np

from dtsbench.labels import IGNORE
from dtsbench.metrics.confusion import ConfusionMatrix
from dtsbench.metrics.consistency import Associate, counts_by_fuser, default_associate
from dtsbench.scan import Scan

MISSING = -2
"""The label of a point that no output covered in time: matches no class (never IGNORE)."""

SENSOR_PERIOD = 0.1
"""Seconds between scans of the 10 Hz sensors of KITTI."""


# -- latency ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SimulatedLatency:
    """A deterministic latency: the sum of fixed per-stage times, divided by ``speed``.

    ``stage_ms`` e.g. ``{"segment": 630.0, "fuse": 6.0}`` (milliseconds per scan);
    ``speed`` 10 asks what a 10x faster machine would get.
    """

    stage_ms: Mapping[str, float]
    speed: float = 1.0

    def __post_init__(self) -> None:
        if not self.speed > 0:
            raise ValueError(f"speed must be > 0, got {self.speed}")
        for k, v in self.stage_ms.items():
            if not (math.isfinite(float(v)) and float(v) >= 0):
                raise ValueError(f"stage time {k}={v} ms must be a finite number >= 0")

    @property
    def seconds(self) -> float:
        return sum(float(v) for v in self.stage_ms.values()) / 1000.0 / self.speed

    def __call__(self, measured_s: float | None = None) -> float:
        return self.seconds

    def describe(self) -> dict:
        return {"mode": "simulated", "stage_ms": dict(self.stage_ms), "speed": self.speed,
                "latency_ms": round(self.seconds * 1000.0, 6)}


@dataclass(frozen=True)
class MeasuredLatency:
    """The agent's measured wall-clock time on each scan, divided by ``speed``."""

    speed: float = 1.0

    def __call__(self, measured_s: float | None = None) -> float:
        if measured_s is None:
            raise ValueError("measured latency needs the measured time of the scan")
        return float(measured_s) / self.speed

    def describe(self) -> dict:
        return {"mode": "measured", "speed": self.speed}


def parse_stage_ms(text: str) -> dict[str, float]:
    """``"segment=630,fuse=6"`` -> {"segment": 630.0, "fuse": 6.0} (milliseconds)."""
    out: dict[str, float] = {}
    for part in filter(None, (p.strip() for p in text.split(","))):
        key, sep, val = part.partition("=")
        try:
            if not sep:
                raise ValueError
            out[key.strip()] = float(val)
        except ValueError:
            raise ValueError(f"stage time {part!r} is not STAGE=MILLISECONDS") from None
    if not out:
        raise ValueError("no stage times given (expected e.g. segment=630,fuse=6)")
    return out


# -- the clock as a pure function ---------------------------------------------------------------
@dataclass(frozen=True)
class Schedule:
    """What the single worker did with each of M scans.

    processed (M,) bool   the worker ran the agent on this scan
    start, finish (M,)    when it started and when its output was ready (NaN if skipped)
    deadline (M,)         when the scan is scored
    source (M,) int64     the scan whose output is scored on this scan (-1: none ready yet)
    """

    arrivals: np.ndarray
    processed: np.ndarray
    start: np.ndarray
    finish: np.ndarray
    deadline: np.ndarray
    source: np.ndarray

    @property
    def staleness(self) -> np.ndarray:
        """(M,) scans between each scan and the output it is scored with (-1 where none)."""
        idx = np.arange(len(self.source))
        return np.where(self.source >= 0, idx - self.source, -1)


def _deadlines(arrivals: np.ndarray, period: float, grace: float | None) -> np.ndarray:
    return arrivals + (period if grace is None else float(grace))


def schedule(
    arrivals: Sequence[float] | np.ndarray,
    latencies: Sequence[float] | np.ndarray | float,
    *,
    period: float = SENSOR_PERIOD,
    grace: float | None = None,
) -> Schedule:
    """The streaming clock for scans arriving at ``arrivals`` (s), each taking ``latencies`` (s).

    ``latencies[k]`` is what processing scan k would take (only the processed ones are read).
    The worker takes scan j when it becomes free before the next scan arrives (free < a_j + T);
    scans are scored at a_j + T, or a_j + ``grace`` when given.
    """
    a = np.asarray(arrivals, dtype=np.float64).reshape(-1)
    m = a.size
    lat = np.broadcast_to(np.asarray(latencies, dtype=np.float64), (m,))
    if np.any(np.diff(a) <= 0):
        raise ValueError("scan arrival times must increase strictly")
    if np.any(~np.isfinite(lat)) or np.any(lat < 0):
        raise ValueError("latencies must be finite and >= 0")
    processed = np.zeros(m, dtype=bool)
    start = np.full(m, np.nan)
    finish = np.full(m, np.nan)
    # The worker's choices depend on its own previous finish time: a recurrence over scans
    # (not over points), so a loop over the M scans is the natural form.
    free = -math.inf
    for j in range(m):
        if free < a[j] + period:
            processed[j] = True
            start[j] = max(free, a[j])
            finish[j] = start[j] + lat[j]
            free = finish[j]
    deadline = _deadlines(a, period, grace)
    done = np.flatnonzero(processed)
    fin = finish[done]  # increasing: one worker, in order
    # Latest processed k <= j with finish_k <= d_j.
    pos = np.searchsorted(fin, deadline, side="right") - 1
    pos = np.minimum(pos, np.cumsum(processed) - 1)  # only outputs of scans k <= j
    src = np.where(pos >= 0, done[np.maximum(pos, 0)], -1)
    return Schedule(a, processed, start, finish, deadline, src.astype(np.int64))


def carry_labels(labels_prev: np.ndarray, match: np.ndarray) -> np.ndarray:
    """Labels of a previous scan carried onto the current one: ``MISSING`` where unmatched."""
    labels_prev = np.asarray(labels_prev, dtype=np.int64)
    match = np.asarray(match, dtype=np.int64)
    if labels_prev.size == 0:
        return np.full(match.shape, MISSING, dtype=np.int64)
    return np.where(match >= 0, labels_prev[np.maximum(match, 0)], MISSING)


# -- the clock online, with the score -----------------------------------------------------------
@dataclass(frozen=True)
class StreamingResult:
    """Streaming IoU and how stale the scored outputs were.

    confusion   (C, C+1) counts: ground truth by prediction, last column = missing
    iou         (C,) streaming IoU, NaN where a class is absent (as offline)
    scans       scans scored; processed: scans the agent ran on
    missing     scored points that no output covered in time
    points      scored points (ground truth not IGNORE)
    staleness   mean number of scans between a scored scan and its output (None if none)
    latency     what the latency model was (for the record)
    """

    confusion: np.ndarray
    scans: int
    processed: int
    missing: int
    points: int
    staleness_sum: int
    staleness_count: int
    latency: dict = field(default_factory=dict)
    latency_sum: float = 0.0

    COUNTS = ("scans", "processed", "missing", "points", "staleness_sum", "staleness_count",
              "latency_sum")

    @property
    def mean_latency_s(self) -> float | None:
        return self.latency_sum / self.processed if self.processed else None

    def counts(self) -> dict:
        """The raw counts as JSON (what ``from_counts`` and totals read back)."""
        out = {k: getattr(self, k) for k in self.COUNTS}
        out["confusion"] = self.confusion.tolist()
        return out

    @classmethod
    def from_counts(cls, counts: dict, latency: dict | None = None) -> "StreamingResult":
        return cls(confusion=np.asarray(counts["confusion"], dtype=np.int64),
                   latency=dict(latency or {}), **{k: counts[k] for k in cls.COUNTS})

    def __add__(self, other: "StreamingResult") -> "StreamingResult":
        return StreamingResult(confusion=self.confusion + other.confusion, latency=dict(self.latency),
                               **{k: getattr(self, k) + getattr(other, k) for k in self.COUNTS})

    @property
    def num_classes(self) -> int:
        return int(self.confusion.shape[0])

    @property
    def iou(self) -> np.ndarray:
        return ConfusionMatrix(self.num_classes + 1, self._square()).compute()[: self.num_classes]

    def miou(self, classes: Iterable[int] | None = None) -> float:
        iou = self.iou if classes is None else self.iou[list(classes)]
        iou = iou[~np.isnan(iou)]
        return float(iou.mean()) if iou.size else float("nan")

    @property
    def staleness(self) -> float | None:
        return self.staleness_sum / self.staleness_count if self.staleness_count else None

    def _square(self) -> np.ndarray:
        c = self.num_classes
        sq = np.zeros((c + 1, c + 1), dtype=np.int64)
        sq[:c, :] = self.confusion
        return sq

    def as_record(self, names: Sequence[str], scored: Iterable[int] | None = None) -> dict:
        def clean(x: float) -> float | None:
            return None if np.isnan(x) else round(float(x), 6)

        return {
            "stream_iou": {n: clean(v) for n, v in zip(names, self.iou)},
            "stream_miou": clean(self.miou(scored)),
            "stream_scans_processed": self.processed,
            "stream_scans_scored": self.scans,
            "stream_missing_fraction": clean(self.missing / self.points) if self.points else None,
            "stream_staleness_scans": None if self.staleness is None else round(self.staleness, 6),
            "stream_latency_ms": None if self.mean_latency_s is None else round(self.mean_latency_s * 1000, 4),
        }


@dataclass
class _Output:
    index: int
    scan: Scan
    labels: np.ndarray
    finish: float


class StreamingScorer:
    """The streaming clock run online over one sequence, with its confusion counts.

    Per scan, in order::

        if scorer.wants(scan):                 # is the worker free before the next scan?
            labels = agent.act(scan)           # only the scans it would really process
            scorer.submit(scan, labels, latency_s)
        scorer.score(frame)                    # against the latest output ready in time

    ``reset_sequence()`` (or a new sequence id) restarts the clock; counts accumulate and
    ``merge`` across sequences. Options: ``period`` (s, 0.1 = 10 Hz), ``grace`` (deadline
    a_j + grace instead of a_j + period), ``associate`` / ``gate`` for carrying outputs.
    """

    def __init__(
        self,
        num_classes: int,
        *,
        period: float = SENSOR_PERIOD,
        grace: float | None = None,
        associate: Associate | None = None,
        gate: float | None = None,
        latency: dict | None = None,
    ) -> None:
        if not period > 0:
            raise ValueError(f"the sensor period must be > 0 s, got {period}")
        self.num_classes = int(num_classes)
        self.period = float(period)
        self.grace = grace
        self._associate = associate
        self._gate = gate
        self.latency = dict(latency or {})
        self.reset()

    def reset(self) -> None:
        c = self.num_classes
        self.confusion = np.zeros((c, c + 1), dtype=np.int64)
        self.scans = self.processed = self.missing = self.points = 0
        self.staleness_sum = self.staleness_count = 0
        self.latency_sum = 0.0
        self.reset_sequence()

    def reset_sequence(self) -> None:
        self._sequence: str | None = None
        self._free = -math.inf
        self._index = 0  # position of the next scan in the sequence
        self._outputs: deque[_Output] = deque()
        self._last_source = -1

    def merge(self, other: "StreamingScorer") -> "StreamingScorer":
        if other.num_classes != self.num_classes:
            raise ValueError("cannot merge streaming scores of different class sets")
        self.confusion += other.confusion
        for k in ("scans", "processed", "missing", "points", "staleness_sum", "staleness_count",
                  "latency_sum"):
            setattr(self, k, getattr(self, k) + getattr(other, k))
        return self

    def associator(self) -> Associate:
        if self._associate is None:
            self._associate = default_associate(self._gate)
        return self._associate

    # -- the clock ------------------------------------------------------------------------
    def _arrive(self, scan: Scan) -> None:
        if self._sequence is not None and scan.sequence != self._sequence:
            self.reset_sequence()
        if self._sequence is None:
            self._sequence = scan.sequence

    def wants(self, scan: Scan) -> bool:
        """Whether the worker takes this scan (call once per scan, before ``score``)."""
        self._arrive(scan)
        return self._free < float(scan.timestamp) + self.period

    def submit(self, scan: Scan, labels: np.ndarray, latency_s: float) -> float:
        """Record the agent's output for a scan it took; returns when that output is ready."""
        self._arrive(scan)
        labels = np.asarray(labels, dtype=np.int64)
        if labels.shape != (len(scan),):
            raise ValueError(f"labels must be ({len(scan)},), got {labels.shape}")
        latency_s = float(latency_s)
        if not (math.isfinite(latency_s) and latency_s >= 0):
            raise ValueError(f"latency must be finite and >= 0 s, got {latency_s}")
        start = max(self._free, float(scan.timestamp))
        finish = start + latency_s
        self._free = finish
        self._outputs.append(_Output(self._index, scan, labels, finish))
        self.processed += 1
        self.latency_sum += latency_s
        return finish

    def deadline(self, scan: Scan) -> float:
        return float(scan.timestamp) + (self.period if self.grace is None else float(self.grace))

    def current(self, scan: Scan) -> np.ndarray:
        """The labels the agent had for this scan by its deadline (``MISSING`` where none)."""
        d = self.deadline(scan)
        ready = [o for o in self._outputs if o.finish <= d and o.index <= self._index]
        # Outputs older than the latest ready one can never be scored again: drop them.
        while ready and self._outputs[0] is not ready[-1]:
            self._outputs.popleft()
        if not ready:
            self._last_source = -1
            return np.full(len(scan), MISSING, dtype=np.int64)
        out = ready[-1]
        self._last_source = out.index
        if out.index == self._index:
            return out.labels
        match = np.asarray(self.associator()(out.scan, scan), dtype=np.int64)
        if match.shape != (len(scan),):
            raise ValueError(f"associate returned {match.shape}, expected ({len(scan)},)")
        return carry_labels(out.labels, match)

    def score(self, frame) -> np.ndarray:
        """Score one scan (a ``Frame``) against what was ready in time; returns those labels."""
        scan = frame.scan
        self._arrive(scan)
        labels = self.current(scan)
        gt = frame.labels
        if gt is not None:
            gt = np.asarray(gt, dtype=np.int64)
            if gt.shape != (len(scan),):
                raise ValueError(f"ground truth must be ({len(scan)},), got {gt.shape}")
            keep = gt != IGNORE
            g, p = gt[keep], labels[keep]
            c = self.num_classes
            col = np.where(p == MISSING, c, p)
            if g.size and (g.min() < 0 or g.max() >= c or col.min() < 0 or col.max() > c):
                raise ValueError(f"class ids must be in 0..{c - 1}")
            self.confusion += np.bincount(g * (c + 1) + col, minlength=c * (c + 1)).reshape(c, c + 1)
            self.scans += 1
            self.points += int(g.size)
            self.missing += int(np.count_nonzero(p == MISSING))
            if self._last_source >= 0:
                self.staleness_sum += self._index - self._last_source
                self.staleness_count += 1
        self._index += 1
        return labels

    def compute(self) -> StreamingResult:
        return StreamingResult(
            confusion=self.confusion.copy(),
            scans=self.scans,
            processed=self.processed,
            missing=self.missing,
            points=self.points,
            staleness_sum=self.staleness_sum,
            staleness_count=self.staleness_count,
            latency=dict(self.latency),
            latency_sum=self.latency_sum,
        )


def stream(
    frames: Iterable,
    act: Callable[[Scan], np.ndarray],
    latency: Callable[[float | None], float] | float,
    num_classes: int,
    **options,
) -> StreamingResult:
    """Replay one sequence through ``act`` on the streaming clock and score it.

    ``act(scan) -> (N,) labels`` is called only on the scans the worker takes (a stateful
    agent sees exactly those, in order). ``latency`` is seconds, or a model called with the
    measured seconds of that call (``SimulatedLatency``, ``MeasuredLatency``).
    """
    import time

    model = latency if callable(latency) else SimulatedLatency({"agent": float(latency) * 1000.0})
    describe = getattr(model, "describe", None)
    scorer = StreamingScorer(num_classes, latency=describe() if describe else None, **options)
    for frame in frames:
        if scorer.wants(frame.scan):
            t0 = time.perf_counter()
            labels = act(frame.scan)
            took = time.perf_counter() - t0
            scorer.submit(frame.scan, labels, model(took))
        scorer.score(frame)
    return scorer.compute()



# -- the per-fuser scorer of ``dtsbench.evaluate`` ------------------------------------------------
class _Replay:
    """A segmenter that hands on the probabilities the evaluation already computed for a scan."""

    name = "replay"

    def __init__(self, classes) -> None:
        self.classes = classes
        self.probs: np.ndarray | None = None

    def reset(self) -> None:
        self.probs = None

    def predict(self, scan: Scan) -> np.ndarray:
        return self.probs


class _SharedAssociation:
    """``associate`` with a cache per current scan: fusers carrying from the same scan share it."""

    def __init__(self, associate: Associate) -> None:
        self._associate = associate
        self._cur: Scan | None = None
        self._cache: dict[int, np.ndarray] = {}

    def __call__(self, prev: Scan, cur: Scan) -> np.ndarray:
        if cur is not self._cur:
            self._cur, self._cache = cur, {}
        key = id(prev)
        if key not in self._cache:
            self._cache[key] = self._associate(prev, cur)
        return self._cache[key]


def fuser_factory(specs: Sequence[str], fuser_opts: Mapping[str, Mapping] | None = None):
    """``() -> {name: fresh fuser}`` for fuser plugin specs, named as ``dtsbench.evaluate`` names them."""
    from dtsbench.agent import build_agent

    def make() -> dict:
        return dict(build_agent(_Replay(None), list(specs), None, fuser_opts).fusers)

    return make


class StreamingIoUScorer:
    """Streaming IoU of every fuser, as an extra scorer of ``dtsbench.evaluate``.

    For each fuser a second, fresh instance of it is fed only the scans the streaming clock
    lets the worker take, with the segmenter probabilities the evaluation computed for them
    (the network still runs once per scan). Latency of fuser f on a scan:

    * ``latency="simulated"``: (stage_ms["segment"] + stage_ms["fuse:<f>"] (or "fuse")) / speed,
      the same on every scan, so the result reruns exactly;
    * ``latency="measured"``: (this scan's measured segment time + the replayed fuser's measured
      update time) / speed.

    ``make_fusers() -> {name: fuser}`` builds the fresh fusers (see ``fuser_factory``).
    Each record gets ``record["streaming"]``: ``stream_miou``, per-class ``stream_iou``, how many
    scans the worker took, the missing fraction, the mean staleness and the latency, and the
    raw ``counts`` the totals are summed from.
    """

    name = "streaming"

    def __init__(self, make_fusers, *, latency: str = "simulated", speed: float = 1.0,
                 stage_ms: Mapping[str, float] | None = None, period: float = SENSOR_PERIOD,
                 grace: float | None = None, gate: float | None = None,
                 associate: Associate | None = None) -> None:
        if latency not in ("simulated", "measured"):
            raise ValueError(f"latency must be 'simulated' or 'measured', got {latency!r}")
        if latency == "simulated":
            if not stage_ms or "segment" not in stage_ms:
                raise ValueError("a simulated latency needs the per-stage times, at least segment=MS")
        if not speed > 0:
            raise ValueError(f"speed must be > 0, got {speed}")
        self.make_fusers = make_fusers
        self.mode = latency
        self.speed = float(speed)
        self.stage_ms = {k: float(v) for k, v in (stage_ms or {}).items()}
        self.period = float(period)
        self.grace = grace
        self.gate = gate
        self._associate = associate
        self._agents: dict = {}
        self._scorers: dict[str, StreamingScorer] = {}
        self._models: dict = {}

    @property
    def config(self) -> dict:
        return {"streaming": {"latency": self.mode, "speed": self.speed,
                              "stage_ms": self.stage_ms if self.mode == "simulated" else None,
                              "period": self.period, "grace": self.grace, "gate": self.gate}}

    def latency_model(self, fuser: str):
        if self.mode == "measured":
            return MeasuredLatency(self.speed)
        fuse = self.stage_ms.get(f"fuse:{fuser}", self.stage_ms.get("fuse", 0.0))
        return SimulatedLatency({"segment": self.stage_ms["segment"], "fuse": fuse}, self.speed)

    def reset(self, sequence, classes, fusers) -> None:
        from dtsbench.agent import Agent
        from dtsbench.metrics.confusion import scored_classes

        if self._associate is None:
            self._associate = default_associate(self.gate)
        shared = _SharedAssociation(self._associate)
        self._names = tuple(classes.names)
        self._scored = scored_classes(classes)
        built = self.make_fusers()
        missing = [f for f in fusers if f not in built]
        if missing:
            raise ValueError(f"streaming: no fresh instance of fuser(s) {', '.join(missing)}")
        self._agents, self._scorers, self._models = {}, {}, {}
        for f in fusers:
            agent = Agent(_Replay(classes), {f: built[f]})
            agent.reset()
            self._agents[f] = agent
            model = self.latency_model(f)
            self._models[f] = model
            self._scorers[f] = StreamingScorer(len(classes), period=self.period, grace=self.grace,
                                               associate=shared, latency=model.describe())

    def update(self, scored) -> None:
        scan = scored.scan
        for f, sc in self._scorers.items():
            if sc.wants(scan):
                agent = self._agents[f]
                agent.segmenter.probs = scored.step.probs
                step = agent.step(scan)
                measured = scored.timings.get("segment", 0.0) + step.timings[f"fuse:{f}"]
                sc.submit(scan, step.labels[f], self._models[f](measured))
            sc.score(scored.frame)

    def _record(self, r: StreamingResult, names=None, scored=None) -> dict:
        names = self._names if names is None else tuple(names)
        scored = self._scored if scored is None else tuple(scored)
        rec = r.as_record(names, scored)
        rec["counts"] = {**r.counts(), "classes": list(names), "scored": list(scored)}
        return rec

    def result(self) -> dict[str, dict]:
        return {f: self._record(sc.compute()) for f, sc in self._scorers.items()}

    def total(self, per_sequence: list[dict]) -> dict[str, dict]:
        out = {}
        for f, cs in counts_by_fuser(per_sequence).items():
            r = functools.reduce(operator.add, (StreamingResult.from_counts(c) for c in cs))
            out[f] = self._record(r, cs[0]["classes"], cs[0]["scored"])
        return out


def measure_stage_ms(**bench_options) -> dict[str, float]:
    """Median ms per stage ("segment", "fuse:<name>") measured by ``dtsbench.evaluate.bench``."""
    from dtsbench.evaluate import bench

    result = bench(**bench_options)
    stages = result["stages"]
    return {k: round(float(v["median_ms"]), 3) for k, v in stages.items()
            if k == "segment" or k.startswith("fuse:")}


def load_stage_ms(text: str) -> dict[str, float]:
    """Per-stage ms from ``STAGE=MS,...`` or from a file ``dtsbench bench --json`` wrote."""
    import json
    from pathlib import Path

    from dtsbench.errors import DataError, DtsbenchError

    path = Path(text)
    if "=" not in text and (path.suffix == ".json" or path.exists()):
        try:
            stages = json.loads(path.read_text())["stages"]
            out = {k: float(v["median_ms"]) for k, v in stages.items()
                   if k == "segment" or k.startswith("fuse:")}
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise DataError(path, f"not a 'dtsbench bench --json' result ({type(exc).__name__}: {exc})") from None
        if "segment" not in out:
            raise DataError(path, "has no 'segment' stage time")
        return out
    try:
        return parse_stage_ms(text)
    except ValueError as exc:
        raise DtsbenchError(f"--stage-ms {text!r}: {exc}") from None


def previous_stage_ms(out) -> dict[str, float] | None:
    """The stage times a streaming evaluation in ``out`` (its results.json) ran with, if any."""
    import json
    from pathlib import Path

    path = Path(out) / "results.json"
    try:
        scorers = json.loads(path.read_text()).get("config", {}).get("scorers", [])
    except (OSError, ValueError, AttributeError):  # AttributeError: not a JSON object (the resume says so)
        return None
    for entry in scorers:
        if isinstance(entry, dict) and isinstance(entry.get("streaming"), dict):
            return entry["streaming"].get("stage_ms")
    return None


def evaluation_scorers(fusers: Sequence[str], fuser_opts: Mapping | None = None, *, clock: str = "offline",
                       latency: str = "simulated", speed: float = 1.0, stage_ms: str | Mapping | None = None,
                       vc_n: int = 5, gate: float | None = None, out=None,
                       bench_options: Mapping | None = None, log=None) -> list:
    """The extra scorers of ``dtsbench evaluate``: temporal consistency always, streaming IoU with ``clock="stream"``.

    Simulated latencies without ``stage_ms`` come from the results being resumed in ``out``, else
    from a short ``dtsbench bench`` run (``bench_options``), reported through ``log``.
    """
    from dtsbench.errors import DtsbenchError
    from dtsbench.metrics.consistency import ConsistencyScorer

    if clock not in ("offline", "stream"):
        raise DtsbenchError(f"--clock {clock!r}: choose offline or stream")
    if latency not in ("simulated", "measured"):
        raise DtsbenchError(f"--latency {latency!r}: choose simulated or measured")
    if not speed > 0:
        raise DtsbenchError(f"--speed {speed}: must be > 0")
    scorers: list = [ConsistencyScorer(n=vc_n, gate=gate)]
    if clock == "offline":
        return scorers
    stages = None
    if latency == "simulated":
        if isinstance(stage_ms, Mapping):
            stages = {k: float(v) for k, v in stage_ms.items()}
        elif stage_ms is not None:
            stages = load_stage_ms(str(stage_ms))
        elif out is not None and previous_stage_ms(out):
            stages = previous_stage_ms(out)
            if log:
                log(f"streaming: stage times from {out}/results.json: {_fmt_stages(stages)}")
        else:
            opts = dict(bench_options or {})
            opts.setdefault("frames", 10)
            stages = measure_stage_ms(fusers=list(fusers), fuser_opts=fuser_opts, **opts)
            if log:
                log(f"streaming: measured stage times (median ms, dtsbench bench, {opts['frames']} scans): "
                    f"{_fmt_stages(stages)}; rerun with --stage-ms {_fmt_stages(stages)} to reproduce exactly")
        if "segment" not in stages:
            raise DtsbenchError("--stage-ms: give at least segment=MS")
    try:
        scorers.append(StreamingIoUScorer(fuser_factory(fusers, fuser_opts), latency=latency, speed=speed,
                                          stage_ms=stages, gate=gate))
    except ValueError as exc:
        raise DtsbenchError(f"streaming: {exc}") from None
    return scorers


def _fmt_stages(stages: Mapping[str, float]) -> str:
    return ",".join(f"{k}={v:g}" for k, v in stages.items())


__all__ = [
    "MISSING",
    "SENSOR_PERIOD",
    "MeasuredLatency",
    "Schedule",
    "SimulatedLatency",
    "StreamingResult",
    "StreamingScorer",
    "StreamingIoUScorer",
    "carry_labels",
    "evaluation_scorers",
    "fuser_factory",
    "load_stage_ms",
    "measure_stage_ms",
    "previous_stage_ms",
    "parse_stage_ms",
    "schedule",
    "stream",
]
