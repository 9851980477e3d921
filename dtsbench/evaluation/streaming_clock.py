"""The streaming clock: which scans a single worker takes, and which output each scan is scored with.

After Li, Wang and Ramanan (ECCV 2020; the rules are in ``docs/metrics.md``). Latency is measured,
or simulated from fixed stage times.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from dtsbench.metrics.consistency import Associate, default_associate
from dtsbench.metrics.streaming import MISSING, StreamingCounts, carry_labels
from dtsbench.scan import Scan

SENSOR_PERIOD = 0.1
"""Seconds between scans of the 10 Hz sensors of KITTI."""


# -- latency ------------------------------------------------------------------------------------
@dataclass(frozen=True)
class SimulatedLatency:
    """A deterministic latency: the sum of fixed per-stage times ``stage_ms`` (e.g. ``{"segment":
    630.0, "fuse": 6.0}``, ms per scan) over ``speed`` (10: what a 10x faster machine would get)."""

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


# -- the clock online, feeding the streaming counts ---------------------------------------------
@dataclass
class _Output:
    index: int
    scan: Scan
    labels: np.ndarray
    finish: float


class StreamingScorer(StreamingCounts):
    """The streaming clock run online over one sequence, with its confusion counts.

    Per scan, in order: ``if wants(scan): submit(scan, labels, latency_s)``, then ``score(frame)``. A new
    sequence id restarts the clock; counts accumulate across sequences. ``grace``: the deadline a_j + grace
    instead of a_j + ``period`` (s); ``associate`` / ``gate`` carry an output to later scans.
    """

    def __init__(self, num_classes: int, *, period: float = SENSOR_PERIOD, grace: float | None = None,
                 associate: Associate | None = None, gate: float | None = None, latency: dict | None = None) -> None:
        if not period > 0:
            raise ValueError(f"the sensor period must be > 0 s, got {period}")
        self.period, self.grace, self._associate, self._gate = float(period), grace, associate, gate
        super().__init__(num_classes, latency=latency)

    def reset(self) -> None:
        super().reset()
        self.reset_sequence()

    def reset_sequence(self) -> None:
        self._sequence: str | None = None
        self._free = -math.inf
        self._index = 0  # position of the next scan in the sequence
        self._outputs: deque[_Output] = deque()
        self._last_source = -1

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
        self._free = finish = max(self._free, float(scan.timestamp)) + latency_s   # started when free and arrived
        self._outputs.append(_Output(self._index, scan, labels, finish))
        self.add_output(latency_s)
        return finish

    def current(self, scan: Scan) -> np.ndarray:
        """The labels the agent had for this scan by its deadline (``MISSING`` where none)."""
        d = float(scan.timestamp) + (self.period if self.grace is None else float(self.grace))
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
        if self._associate is None:
            self._associate = default_associate(self._gate)
        match = np.asarray(self._associate(out.scan, scan), dtype=np.int64)
        if match.shape != (len(scan),):
            raise ValueError(f"associate returned {match.shape}, expected ({len(scan)},)")
        return carry_labels(out.labels, match)

    def score(self, frame) -> np.ndarray:
        """Score one scan (a ``Frame``) against what was ready in time; returns those labels."""
        scan = frame.scan
        self._arrive(scan)
        labels = self.current(scan)
        if frame.labels is not None:
            self.add_scan(frame.labels, labels,
                          self._index - self._last_source if self._last_source >= 0 else None)
        self._index += 1
        return labels


__all__ = ["SENSOR_PERIOD", "MeasuredLatency", "SimulatedLatency", "StreamingScorer", "parse_stage_ms"]
