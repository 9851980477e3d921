"""The extra per-fuser scorers of ``dtsbench evaluate``: temporal consistency and streaming IoU.

``evaluation_scorers`` builds them from the command's options. Temporal consistency
(``dtsbench.metrics.consistency.ConsistencyScorer``) scores the labels the loop hands it.
Streaming IoU (``StreamingIoUScorer``) replays the fusers on the streaming clock
(``dtsbench.evaluation.streaming_clock``): for each fuser a second, fresh instance is fed only
the scans the clock lets the worker take, with the segmenter probabilities the loop already
computed for them, and ``dtsbench.metrics.streaming`` scores what was ready in time. Both
follow the loop's ``Scorer`` protocol (``dtsbench.evaluation.loop``).
"""
from __future__ import annotations

import functools
import operator
from typing import Mapping, Sequence

import numpy as np

from dtsbench.evaluation.streaming_clock import (
    SENSOR_PERIOD,
    MeasuredLatency,
    SimulatedLatency,
    StreamingScorer,
    parse_stage_ms,
)
from dtsbench.metrics.consistency import Associate, counts_by_fuser, default_associate
from dtsbench.metrics.streaming import StreamingResult
from dtsbench.scan import Scan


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
        self.needs_latency = latency == "measured"   # measured latencies: no scan-parallel run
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


# -- the stage times of a simulated latency -----------------------------------------------------
def measure_stage_ms(**bench_options) -> dict[str, float]:
    """Median ms per stage ("segment", "fuse:<name>") measured by ``dtsbench.evaluate.bench``."""
    from dtsbench.evaluation.bench import bench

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
    "StreamingIoUScorer",
    "evaluation_scorers",
    "fuser_factory",
    "load_stage_ms",
    "measure_stage_ms",
    "previous_stage_ms",
]
