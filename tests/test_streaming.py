"""The streaming clock and streaming IoU, with hand-checked schedules and known answers."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Iterable, Sequence

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dtsbench.datasets.base import Frame
from dtsbench.labels import IGNORE
from dtsbench.evaluation.streaming_clock import (
    SENSOR_PERIOD,
    MeasuredLatency,
    SimulatedLatency,
    StreamingScorer,
    parse_stage_ms,
)
from dtsbench.metrics.confusion import ConfusionMatrix
from dtsbench.metrics.streaming import MISSING, StreamingResult, carry_labels
from dtsbench.scan import Scan


# -- reference models: the clock as a pure function, and one sequence replayed through it --------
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


C = 4


def identity(prev: Scan, cur: Scan) -> np.ndarray:
    return np.arange(len(cur), dtype=np.int64)


def moving_frames(scans: int = 30, n: int = 400, seed: int = 0) -> list[Frame]:
    """A sequence whose labels change from scan to scan (objects come and go), same point set."""
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(n, 4)).astype(np.float32)
    frames = []
    gt = rng.integers(0, C, size=n)
    for t in range(scans):
        flip = rng.random(n) < 0.2
        gt = np.where(flip, rng.integers(0, C, size=n), gt)
        g = gt.copy()
        g[:10] = IGNORE
        frames.append(Frame(Scan(pts, timestamp=round(0.1 * t, 10), sequence="s", frame=t), g))
    return frames


class Oracle:
    """An agent whose answer for a scan is its ground truth (looked up by frame index)."""

    def __init__(self, frames):
        self.by_frame = {f.scan.frame: np.where(f.labels == IGNORE, 0, f.labels) for f in frames}
        self.seen: list[int] = []

    def __call__(self, scan: Scan) -> np.ndarray:
        self.seen.append(scan.frame)
        return self.by_frame[scan.frame]


def offline_iou(frames, act) -> np.ndarray:
    cm = ConfusionMatrix(C)
    for f in frames:
        cm.update(f.labels, act(f.scan))
    return cm.compute()


def test_schedule_by_hand():
    arrivals = 0.1 * np.arange(10)
    s = schedule(arrivals, 0.23)
    # 0 [0, .23], 2 [.23, .46], 4 [.46, .69], 6 [.69, .92]; 8 has a rival by .92: 9 [.92, 1.15]
    assert np.flatnonzero(s.processed).tolist() == [0, 2, 4, 6, 9]
    np.testing.assert_allclose(s.finish[[0, 2, 4, 6, 9]], [0.23, 0.46, 0.69, 0.92, 1.15])
    assert s.source.tolist() == [-1, -1, 0, 0, 2, 2, 4, 4, 4, 6]
    fast = schedule(arrivals, 0.05)
    assert fast.processed.all() and fast.source.tolist() == list(range(10))
    # Li et al.'s strict rule (deadline = arrival): one scan behind even when fast
    strict = schedule(arrivals, 0.05, grace=0.0)
    assert strict.source.tolist() == [-1] + list(range(9))


@settings(max_examples=80, deadline=None)
@given(
    st.lists(st.floats(0.001, 0.5), min_size=1, max_size=40),
    st.lists(st.floats(0.0, 0.6), min_size=40, max_size=40),
)
def test_online_scorer_follows_the_pure_schedule(gaps, lats):
    arrivals = np.cumsum(gaps)
    lat = np.asarray(lats[: len(arrivals)])
    s = schedule(arrivals, lat)
    sc = StreamingScorer(C, associate=identity)
    pts = np.zeros((1, 4), np.float32)
    for j, a in enumerate(arrivals):
        scan = Scan(pts, timestamp=float(a), sequence="x", frame=j)
        took = sc.wants(scan)
        assert took == s.processed[j]
        if took:
            sc.submit(scan, np.array([j % C]), lat[j])
        sc.current(scan)
        assert sc._last_source == s.source[j]
        sc.score(Frame(scan, None))
    # properties of the clock: outputs come from the past, the worker never overlaps itself
    assert np.all(s.source <= np.arange(len(arrivals)))
    st_, fi = s.start[s.processed], s.finish[s.processed]
    assert np.all(st_[1:] >= fi[:-1]) and np.all(st_ >= arrivals[s.processed])


def test_fast_agent_scores_exactly_offline_iou():
    frames = moving_frames()
    offline = offline_iou(frames, Oracle(frames))
    for ms in (0.0, 40.0, 99.0):
        agent = Oracle(frames)
        r = stream(frames, agent, SimulatedLatency({"segment": ms * 0.8, "fuse": ms * 0.2}), C,
                   associate=identity)
        np.testing.assert_array_equal(r.iou, offline)
        assert agent.seen == list(range(len(frames))) and r.missing == 0
        assert r.staleness == 0


def test_slow_agent_scores_lower_and_reproducibly():
    frames = moving_frames()
    offline = offline_iou(frames, Oracle(frames))
    results = []
    for _ in range(2):
        agent = Oracle(frames)
        results.append(stream(frames, agent, SimulatedLatency({"segment": 250.0}), C,
                              associate=identity))
        # the worker's runs: 0 [0, .25], 2 [.25, .5], 5 [.5, .75], 7 [.75, 1], 10 [1, 1.25]
        assert agent.seen[:5] == [0, 2, 5, 7, 10]
    a, b = results
    assert np.array_equal(a.confusion, b.confusion) and a.processed == b.processed
    assert np.all(a.iou < offline)
    assert a.miou() < np.nanmean(offline) - 0.1
    assert a.staleness > 1.0
    # scans 0 and 1 are scored before any output is ready: all missed
    n_scored = sum(int((f.labels != IGNORE).sum()) for f in frames[:2])
    assert a.missing >= n_scored


def test_speed_factor_turns_a_slow_agent_into_a_fast_one():
    frames = moving_frames(12)
    offline = offline_iou(frames, Oracle(frames))
    r = stream(frames, Oracle(frames), SimulatedLatency({"segment": 630.0, "fuse": 5.0}, speed=10), C,
               associate=identity)
    np.testing.assert_array_equal(r.iou, offline)
    slow = stream(frames, Oracle(frames), SimulatedLatency({"segment": 630.0, "fuse": 5.0}), C,
                  associate=identity)
    assert slow.miou() < r.miou()
    assert r.latency["latency_ms"] == pytest.approx(63.5)


def test_stateful_agent_sees_only_the_scans_it_processes():
    frames = moving_frames(10)
    seen = []

    def act(scan):
        seen.append(scan.frame)
        return np.zeros(len(scan), dtype=np.int64)

    stream(frames, act, 0.23, C, associate=identity)
    assert seen == [0, 2, 4, 6, 9]


def test_unmatched_points_count_as_wrong():
    pts = np.zeros((4, 4), np.float32)
    gt = np.array([1, 1, 2, 0])
    half = lambda prev, cur: np.array([0, 1, -1, -1])  # noqa: E731
    sc = StreamingScorer(C, associate=half)
    s0 = Scan(pts, timestamp=0.0, sequence="a", frame=0)
    s1 = Scan(pts, timestamp=0.1, sequence="a", frame=1)
    assert sc.wants(s0)
    sc.submit(s0, gt, 0.15)  # ready at 0.15: too late for scan 0 (0.1), in time for scan 1 (0.2)
    assert sc.score(Frame(s0, gt)).tolist() == [MISSING] * 4
    assert sc.wants(s1)  # free at 0.15: it could take scan 1; here it does not submit it
    assert sc.score(Frame(s1, gt)).tolist() == [1, 1, MISSING, MISSING]
    r = sc.compute()
    # car: 2 TP, 2 FN (scan 0); pedestrian: 0 TP, 2 FN; background 0 TP, 2 FN, no FP
    np.testing.assert_allclose(r.iou, [0.0, 0.5, 0.0, np.nan])
    assert r.missing == 6 and r.points == 8 and r.scans == 2 and r.processed == 1


def test_carry_labels():
    assert carry_labels(np.array([3, 4]), np.array([1, -1, 0])).tolist() == [4, MISSING, 3]
    assert carry_labels(np.array([], dtype=np.int64), np.array([-1, -1])).tolist() == [MISSING] * 2


def test_merge_equals_one_scorer_over_both_sequences():
    fa, fb = moving_frames(8, seed=1), moving_frames(8, seed=2)
    fb = [Frame(Scan(f.scan.points, timestamp=f.scan.timestamp, sequence="t", frame=f.scan.frame),
                f.labels) for f in fb]
    whole = StreamingScorer(C, associate=identity)
    parts = []
    for frames in (fa, fb):
        part = StreamingScorer(C, associate=identity)
        agent = Oracle(frames)
        for sc in (whole, part):
            for f in frames:
                if sc.wants(f.scan):
                    sc.submit(f.scan, agent(f.scan), 0.23)
                sc.score(f)
        parts.append(part)
    total = parts[0].merge(parts[1])
    assert np.array_equal(total.compute().confusion, whole.compute().confusion)


def test_measured_latency_and_options():
    assert MeasuredLatency(speed=2)(0.3) == pytest.approx(0.15)
    with pytest.raises(ValueError):
        MeasuredLatency()(None)
    assert parse_stage_ms("segment=630, fuse=6.5") == {"segment": 630.0, "fuse": 6.5}
    with pytest.raises(ValueError, match="STAGE=MILLISECONDS"):
        parse_stage_ms("segment:630")
    with pytest.raises(ValueError, match="speed"):
        SimulatedLatency({"a": 1.0}, speed=0)
    with pytest.raises(ValueError, match="increase"):
        schedule([0.0, 0.0], 0.1)


def test_record_is_json_ready():
    import json

    frames = moving_frames(5)
    r = stream(frames, Oracle(frames), 0.25, C, associate=identity)
    rec = r.as_record(("background", "car", "pedestrian", "cyclist"), scored=(1, 2, 3))
    json.dumps(rec)
    assert rec["stream_scans_scored"] == 5 and rec["stream_scans_processed"] == 2
    assert 0 < rec["stream_missing_fraction"] < 1


def test_with_the_real_association():
    association = pytest.importorskip("dtsbench.fusers.association")
    rng = np.random.default_rng(4)
    world = np.c_[rng.uniform(5, 40, 4000), rng.uniform(-10, 10, 4000), rng.uniform(-1.5, 1, 4000)]
    gt = (world[:, 1] > 0).astype(np.int64) + (world[:, 0] > 20)
    frames = []
    for t in range(12):
        pose = np.eye(4)
        pose[0, 3] = 0.8 * t
        pts = np.c_[world - pose[:3, 3], np.zeros(len(world))].astype(np.float32)
        frames.append(Frame(Scan(pts, pose=pose, timestamp=round(0.1 * t, 10), sequence="r", frame=t), gt))
    act = Oracle(frames)
    fast = stream(frames, act, 0.05, C, gate=association.DEFAULT_GATE)
    np.testing.assert_array_equal(fast.iou, offline_iou(frames, Oracle(frames)))
    slow = stream(frames, Oracle(frames), 0.25, C, gate=association.DEFAULT_GATE)
    assert slow.miou() < fast.miou()
    # a static world carried by ego-motion: after the first output, almost nothing is missed
    assert slow.missing / slow.points < 0.35


# -- the evaluate scorers, driven by hand ---------------------------------------------------------
class _Step:
    def __init__(self, probs, labels, fuse_s):
        self.probs = probs
        self.labels = labels
        self.timings = {"segment": 0.01, **{f"fuse:{f}": fuse_s for f in labels}}


class _Scored:
    def __init__(self, frame, step):
        self.frame = frame
        self.step = step
        self.timings = dict(step.timings)

    @property
    def scan(self):
        return self.frame.scan


class _Copy:
    """A fuser that passes the segmenter's probabilities on (and counts its updates)."""

    def __init__(self):
        self.updates = 0

    def reset(self):
        self.updates = 0

    def update(self, scan, probs):
        self.updates += 1
        return probs


def _drive(scorer, sequences):
    """Each sequence through the scorer; per sequence {fuser: the record fields of its result}."""
    from dtsbench.labels import OBJECTS

    results = []
    for frames in sequences:
        scorer.reset(frames[0].scan.sequence, OBJECTS, ["copy"])
        for f in frames:
            probs = np.eye(C, dtype=np.float32)[np.where(f.labels < 0, 0, f.labels)]
            scorer.update(_Scored(f, _Step(probs, {"copy": probs.argmax(1)}, 0.001)))
        results.append({fuser: scorer.fields(r, OBJECTS) for fuser, r in scorer.state().items()})
    return results


def _total(scorer, per_seq, fuser):
    """The fields of the sum of the results restored from each sequence's record (as the totals)."""
    import functools
    import operator

    from dtsbench.labels import OBJECTS

    return scorer.fields(functools.reduce(operator.add, [scorer.restore(s[fuser]) for s in per_seq]), OBJECTS)


def test_evaluate_scorers_merge_sequences_into_totals():
    import json

    from dtsbench.metrics.consistency import ConsistencyScorer
    from dtsbench.evaluation.scorers import StreamingIoUScorer

    fa = moving_frames(10, seed=1)
    fb = [Frame(Scan(f.scan.points, timestamp=f.scan.timestamp, sequence="t", frame=f.scan.frame), f.labels)
          for f in moving_frames(10, seed=2)]
    made = []

    def make():
        made.append(_Copy())
        return {"copy": made[-1]}

    stream = StreamingIoUScorer(make, stage_ms={"segment": 230.0}, associate=identity)
    per_seq = json.loads(json.dumps(_drive(stream, [fa, fb])))  # as read back from results.json
    assert [m.updates for m in made] == [5, 5]  # the replayed fuser saw only the scans taken
    total = _total(stream, per_seq, "copy")["streaming"]
    whole = StreamingScorer(C, associate=identity)
    for frames in (fa, fb):
        for f in frames:
            if whole.wants(f.scan):
                whole.submit(f.scan, np.where(f.labels < 0, 0, f.labels), 0.23)
            whole.score(f)
    assert total["counts"]["confusion"] == whole.compute().confusion.tolist()
    assert total["stream_latency_ms"] == 230.0 and total["stream_scans_processed"] == 10

    cons = ConsistencyScorer(n=3, associate=identity)
    per_seq = json.loads(json.dumps(_drive(cons, [fa, fb])))
    tot = _total(cons, per_seq, "copy")["consistency"]
    assert tot["flip_rate"] == 0.0 and tot["vc3"] == 1.0  # the oracle's labels never flip
    pairs = sum(np.asarray(s["copy"]["consistency"]["counts"]["windows"])[0].sum() for s in per_seq)
    assert np.asarray(tot["counts"]["windows"])[0].sum() == pairs > 0


def test_measured_latency_scorer_and_speed():
    from dtsbench.evaluation.scorers import StreamingIoUScorer

    frames = moving_frames(10, seed=3)
    offline = offline_iou(frames, Oracle(frames))
    # measured: 10 ms segment (from the evaluation's timings) + the replayed fuser's own time
    fast = StreamingIoUScorer(lambda: {"copy": _Copy()}, latency="measured", associate=identity)
    rec = _drive(fast, [frames])[0]["copy"]["streaming"]
    assert rec["stream_scans_processed"] == 10
    np.testing.assert_array_equal(_iou_of(rec), offline)
    # simulated 400 ms at speed 8 is 50 ms: in time for every scan
    quick = StreamingIoUScorer(lambda: {"copy": _Copy()}, stage_ms={"segment": 400.0}, speed=8,
                               associate=identity)
    rec = _drive(quick, [frames])[0]["copy"]["streaming"]
    assert rec["stream_latency_ms"] == 50.0 and rec["stream_missing_fraction"] == 0.0
    with pytest.raises(ValueError, match="segment"):
        StreamingIoUScorer(lambda: {}, stage_ms={"fuse": 3.0})


def _iou_of(rec) -> np.ndarray:
    from dtsbench.metrics.streaming import StreamingResult

    return StreamingResult.from_counts(rec["counts"]).iou
