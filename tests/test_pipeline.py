"""``evaluate(pipeline=True)`` / ``--pipeline``: the segmenter on scan t+1 in a second thread
while the fusers run on scan t gives the records of the plain loop, and a plugin's fault keeps
its one line naming the scan."""
from __future__ import annotations

import threading

import numpy as np
import pytest

from dtsbench.errors import PluginError
from dtsbench.evaluate import evaluate

from toydata_benchmark import RandomFuser, ToyDataset, write_semantic_kitti


def _strip(records):
    drop = {"timings_ms", "timings_mean_ms", "scans_per_s"}
    return [{k: v for k, v in r.items() if k not in drop} for r in records]


class ThreadLog:
    """A fuser recording the thread it runs on (the main one) and the order of the scans."""

    def __init__(self):
        self.seen = []

    def reset(self):
        pass

    def update(self, scan, probs):
        self.seen.append((threading.current_thread().name, scan.sequence, scan.frame))
        return probs


def test_pipeline_gives_the_plain_loops_records(tmp_path):
    root = write_semantic_kitti(tmp_path / "sk", n_seqs=2, n_frames=4, n_points=300, seed=4)
    plain = evaluate(root, segmenter="oracle", fusers="none,bayes,vote", progress=False)
    piped = evaluate(root, segmenter="oracle", fusers="none,bayes,vote", progress=False, pipeline=True)
    assert _strip(piped) == _strip(plain)

    ds = ToyDataset(n_seqs=2, n_frames=3, n_points=100)
    log = ThreadLog()
    a = evaluate(ds, segmenter="oracle", fusers=[RandomFuser(3)], progress=False)
    b = evaluate(ds, segmenter="oracle", fusers={"random": RandomFuser(3), "log": log}, progress=False, pipeline=True)
    assert _strip(a) == _strip([r for r in b if r["fuser"] == "random"])
    assert [s[1:] for s in log.seen] == [(q, f) for q in ("0000", "0001") for f in range(3)]
    assert {s[0] for s in log.seen} == {threading.main_thread().name}


class BadSegmenter:
    """Fails on the third scan of a sequence (in the pipeline's second thread)."""
    name = "bad"
    classes = None

    def reset(self):
        pass

    def predict(self, scan):
        if scan.frame == 2:
            raise ValueError("broken on purpose")
        return np.full((len(scan), 4), 0.25, np.float32)


def test_pipeline_fault_names_its_scan():
    ds = ToyDataset(n_seqs=1, n_frames=4, n_points=50)
    with pytest.raises(PluginError) as plain:
        evaluate(ds, segmenter=BadSegmenter(), fusers="none", progress=False)
    with pytest.raises(PluginError) as piped:
        evaluate(ds, segmenter=BadSegmenter(), fusers="none", progress=False, pipeline=True)
    assert str(piped.value) == str(plain.value) and "/2" in str(plain.value)


# ---- scan-parallel segmentation (pipeline=N, --segment-workers N) -------------------------------


class SlowStateless:
    """A stateless segmenter that takes 40 ms a scan and records how many of its copies ran at
    once and which threads ran it."""
    name = "slow"
    classes = None
    stateless = True

    def __init__(self, shared=None):
        self.shared = shared if shared is not None else {"now": 0, "most": 0, "threads": set(),
                                                         "lock": threading.Lock(), "clones": 0}

    def clone(self):
        self.shared["clones"] += 1
        return SlowStateless(self.shared)

    def reset(self):
        pass

    def predict(self, scan):
        import time

        sh = self.shared
        with sh["lock"]:
            sh["now"] += 1
            sh["most"] = max(sh["most"], sh["now"])
            sh["threads"].add(threading.current_thread().name)
        time.sleep(0.04)
        with sh["lock"]:
            sh["now"] -= 1
        rng = np.random.default_rng(scan.frame)  # the output depends on the scan alone
        p = rng.random((len(scan), 4)).astype(np.float32)
        return p / p.sum(axis=1, keepdims=True)


class Stateful(SlowStateless):
    """The same, without the promise: its copies must never run side by side."""
    stateless = False


def test_scan_parallel_gives_the_serial_records_and_runs_copies_side_by_side():
    ds = ToyDataset(n_seqs=2, n_frames=8, n_points=80)
    serial = evaluate(ds, segmenter=SlowStateless(), fusers="none,bayes", progress=False, workers=1)
    seg = SlowStateless()
    log = ThreadLog()
    from dtsbench import plugins

    none = plugins.load("fusers", "none")()
    par = evaluate(ds, segmenter=seg, fusers={"none": none, "log": log}, progress=False, pipeline=3)
    assert _strip([r for r in par if r["fuser"] == "none"]) == _strip([r for r in serial if r["fuser"] == "none"])
    assert seg.shared["most"] >= 2, "the copies never ran at the same time"
    assert len(seg.shared["threads"]) == 3 and seg.shared["clones"] == 2 * 2  # 2 copies a sequence
    # the fusers still see every scan once, in order, on the main thread
    assert [s[1:] for s in log.seen] == [(q, f) for q in ("0000", "0001") for f in range(8)]
    assert {s[0] for s in log.seen} == {threading.main_thread().name}


def test_a_segmenter_that_keeps_state_runs_on_one_thread_in_order():
    ds = ToyDataset(n_seqs=1, n_frames=6, n_points=50)
    seg = Stateful()
    evaluate(ds, segmenter=seg, fusers="none", progress=False, pipeline=3)
    assert seg.shared["most"] == 1 and seg.shared["clones"] == 0 and len(seg.shared["threads"]) == 1


def test_scan_parallel_does_not_combine_with_ray_workers():
    from dtsbench.errors import DtsbenchError

    ds = ToyDataset(n_seqs=2, n_frames=2, n_points=20)
    with pytest.raises(DtsbenchError, match="choose one"):
        evaluate(ds, segmenter=SlowStateless(), fusers="none", progress=False, pipeline=2, workers=2)


def test_auto_segment_workers(monkeypatch):
    from dtsbench import threads
    from dtsbench.evaluation.loop import auto_segment_workers

    class MeasuredLatency:
        needs_latency = True

    monkeypatch.setattr(threads, "usable_cores", lambda: 2)
    assert auto_segment_workers(SlowStateless()) == 2
    assert auto_segment_workers(Stateful()) == 0
    assert auto_segment_workers(SlowStateless(), [MeasuredLatency()]) == 0
    monkeypatch.setattr(threads, "usable_cores", lambda: 1)
    assert auto_segment_workers(SlowStateless()) == 0


def test_auto_in_process_runs_a_stateless_segmenter_scan_parallel(monkeypatch):
    from dtsbench import threads

    monkeypatch.setattr(threads, "usable_cores", lambda: 2)
    ds = ToyDataset(n_seqs=1, n_frames=6, n_points=50)  # one sequence: no Ray
    seg = SlowStateless()
    evaluate(ds, segmenter=seg, fusers="none", progress=False, workers=None)
    assert seg.shared["most"] == 2
    one = SlowStateless()
    evaluate(ds, segmenter=one, fusers="none", progress=False, workers=1)
    assert one.shared["most"] == 1


def test_bench_reports_the_wall_clock_per_scan_for_both_designs():
    from dtsbench.evaluate import bench

    ds = ToyDataset(n_seqs=1, n_frames=8, n_points=60)
    serial = bench(data=ds, segmenter=SlowStateless(), fusers="none", frames=6, warmup=2, segment_workers=0)
    par = bench(data=ds, segmenter=SlowStateless(), fusers="none", frames=6, warmup=2, segment_workers=2)
    assert serial["segment_workers"] == 0 and par["segment_workers"] == 2
    assert serial["wall_per_scan_ms"] >= 40 and serial["scans"] == par["scans"] == 6
    # two 40 ms scans at once: clearly under the serial wall clock
    assert par["wall_per_scan_ms"] < 0.8 * serial["wall_per_scan_ms"]


class OneReaderSequence:
    """Wraps a sequence: fails unless its frames are read on one thread, in order (a ROS bag)."""

    def __init__(self, seq):
        self.inner, self.next, self.thread = seq, 0, None
        self.id = seq.id

    def __len__(self):
        return len(self.inner)

    def frame(self, i):
        me = threading.get_ident()
        assert self.thread in (None, me), "frames read on two threads"
        assert i == self.next, f"frame {i} read out of order (expected {self.next})"
        self.thread, self.next = me, i + 1
        return self.inner.frame(i)


def test_scan_parallel_reads_the_scans_on_one_thread_in_order():
    ds = ToyDataset(n_seqs=1, n_frames=9, n_points=40)
    inner = ds.sequence
    ds.sequence = lambda s: OneReaderSequence(inner(s))
    for ahead in (1, 3):
        evaluate(ds, segmenter=SlowStateless(), fusers="none", progress=False, pipeline=ahead)
