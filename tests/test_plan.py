"""The execution plan (``dtsbench.evaluation.plan``) and how the scan loop carries it out: one
function picks serial / scans in threads / Ray from ``--workers`` and the machine; every plan
gives the serial records; threads follow the plan (one, or the free cores)."""
from __future__ import annotations

import multiprocessing as mp
import os
import threading
import time

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from dtsbench.errors import DtsbenchError, PluginError
from dtsbench.evaluation.evaluate import evaluate
from dtsbench.evaluation.plan import AUTO_MIN_SCANS, SERIAL, Plan, plan
from dtsbench.runtime import threads

from toydata_benchmark import RandomFuser, ToyDataset, write_semantic_kitti


def _strip(records):
    drop = {"timings_ms", "timings_mean_ms", "scans_per_s"}
    return [{k: v for k, v in r.items() if k not in drop} for r in records]


# -- the plan as a value ------------------------------------------------------------------------
BIG = {"a": AUTO_MIN_SCANS, "b": AUTO_MIN_SCANS}


@pytest.mark.parametrize("asked, address, scans, stateless, cores, ray, want", [
    (1, None, BIG, True, 8, True, SERIAL),                                      # --workers 1: one thread here
    (3, None, {"a": 5}, False, 2, True, Plan("ray", 3, 1)),                     # N: N Ray workers, as asked
    (None, "auto", {"a": 1}, True, 2, True, Plan("ray", None, 1, "auto")),      # a cluster: its CPUs
    (None, None, BIG, True, 2, True, Plan("ray", 2, 1)),                        # auto, enough to pay for Ray
    (None, None, {**BIG, "c": 5}, True, 2, True, Plan("ray", 2, 1)),            # at most one per core
    (None, None, BIG, True, 2, False, Plan("threads", 2, 1)),                   # no Ray installed
    (None, None, {"a": 10_000}, True, 2, True, Plan("threads", 2, 1)),          # one sequence: this process
    (None, None, {"a": 10, "b": 10}, True, 2, True, Plan("threads", 2, 1)),     # too few scans for Ray's start
    (None, None, {"a": 10, "b": 10}, False, 2, True, Plan("serial", 1, None)),  # stateful: the free cores
    (None, None, BIG, True, 1, True, Plan("serial", 1, None)),                  # one core
])
def test_the_plan_of_each_request(asked, address, scans, stateless, cores, ray, want):
    assert plan(asked, address, scans=scans, stateless=stateless, cores=cores, have_ray=ray) == want


def test_measured_latency_and_a_recording_keep_the_run_in_order_here():
    assert plan(None, scans={"a": 9}, stateless=True, needs_latency=True, cores=2, have_ray=True) == Plan("serial", 1, None)
    assert plan(None, scans=BIG, stateless=True, in_process=True, cores=2, have_ray=True).mode == "threads"
    with pytest.raises(DtsbenchError, match="--rerun"):
        plan(2, scans=BIG, stateless=True, in_process=True, cores=2, have_ray=True)


@given(cores=st.integers(1, 256), others=st.integers(0, 1000))
def test_fair_threads_are_the_free_cores_and_at_least_one(cores, others):
    n = threads.fair_threads(cores, others)
    assert n == max(1, cores - others) and 1 <= n <= cores


def test_other_runnable_reads_the_kernels_count_less_the_reader():
    assert threads.other_runnable("0.52 1.66 2.30 3/124 6316") == 2
    assert threads.other_runnable("0.00 0.00 0.00 1/80 1") == 0
    assert threads.other_runnable("garbage") == 0
    assert threads.other_runnable() >= 0


def test_importing_dtsbench_stops_openmp_threads_spinning():
    import dtsbench  # noqa: F401

    assert os.environ.get("OMP_WAIT_POLICY", "").upper() in ("PASSIVE", "ACTIVE")


def _spin(stop_at: float) -> None:
    x = 0
    while time.time() < stop_at:
        x = (x * 1103515245 + 12345) & 0xFFFFFFFF


@pytest.mark.skipif(not os.path.exists("/proc/loadavg"), reason="needs /proc/loadavg")
def test_a_competing_two_process_job_leaves_at_most_the_other_cores():
    cores = threads.usable_cores()
    procs = [mp.get_context("spawn").Process(target=_spin, args=(time.time() + 20,), daemon=True)
             for _ in range(2)]
    for p in procs:
        p.start()
    try:
        time.sleep(1.5)
        got = []
        for _ in range(5):
            got.append(threads.adapt())
            time.sleep(0.05)
        # the two spinners are runnable the whole time: they are never counted as free cores
        assert max(got) <= max(1, cores - 2), got
    finally:
        for p in procs:
            p.terminate()


def test_workers_1_runs_on_one_thread_and_gives_the_threads_back():
    import torch

    seen = []

    class Spy:
        name, classes = "spy", None

        def reset(self):
            pass

        def predict(self, scan):
            seen.append(torch.get_num_threads())
            return np.full((len(scan), 4), 0.25, np.float32)

    before = torch.get_num_threads()
    ds = ToyDataset(n_seqs=1, n_frames=3, n_points=20)
    evaluate(ds, segmenter=Spy(), fusers="none", workers=1, progress=False)
    assert seen and set(seen) == {1}
    assert torch.get_num_threads() == before


# -- every plan gives the serial records --------------------------------------------------------
class ThreadLog:
    """A fuser recording the thread it runs on (the main one) and the order of the scans."""

    def __init__(self):
        self.seen = []

    def reset(self):
        pass

    def update(self, scan, probs):
        self.seen.append((threading.current_thread().name, scan.sequence, scan.frame))
        return probs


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


@pytest.fixture
def three_cores_no_ray(monkeypatch):
    monkeypatch.setattr("dtsbench.evaluation.plan.usable_cores", lambda: 3)
    monkeypatch.setattr("dtsbench.evaluation.plan.ray_installed", lambda: False)


def test_scans_in_threads_give_the_serial_records_and_run_copies_side_by_side(three_cores_no_ray):
    ds = ToyDataset(n_seqs=2, n_frames=8, n_points=80)
    serial = evaluate(ds, segmenter=SlowStateless(), fusers="none,bayes", progress=False, workers=1)
    seg = SlowStateless()
    log = ThreadLog()
    from dtsbench import plugins

    none, bayes = plugins.load("fusers", "none")(), plugins.load("fusers", "bayes")()
    par = evaluate(ds, segmenter=seg, fusers={"none": none, "bayes": bayes, "log": log}, progress=False,
                   workers=None)
    assert _strip([r for r in par if r["fuser"] != "log"]) == _strip(serial)
    assert seg.shared["most"] >= 2, "the copies never ran at the same time"
    assert len(seg.shared["threads"]) == 3 and seg.shared["clones"] == 2 * 2  # 2 copies a sequence
    # the fusers still see every scan once, in order, on the main thread
    assert [s[1:] for s in log.seen] == [(q, f) for q in ("0000", "0001") for f in range(8)]
    assert {s[0] for s in log.seen} == {threading.main_thread().name}


def test_a_segmenter_that_keeps_state_runs_on_one_thread_in_order(three_cores_no_ray):
    ds = ToyDataset(n_seqs=1, n_frames=6, n_points=50)
    seg = Stateful()
    evaluate(ds, segmenter=seg, fusers="none", progress=False, workers=None)
    assert seg.shared["most"] == 1 and seg.shared["clones"] == 0 and len(seg.shared["threads"]) == 1


def test_the_plans_agree_on_real_fusers(tmp_path, three_cores_no_ray):
    root = write_semantic_kitti(tmp_path / "sk", n_seqs=2, n_frames=4, n_points=300, seed=4)
    one = evaluate(root, segmenter="oracle", fusers="none,bayes,vote", progress=False, workers=1)
    auto = evaluate(root, segmenter="oracle", fusers="none,bayes,vote", progress=False, workers=None)
    assert _strip(auto) == _strip(one)
    ds = ToyDataset(n_seqs=2, n_frames=3, n_points=100)
    a = evaluate(ds, segmenter="oracle", fusers=[RandomFuser(3)], progress=False)
    b = evaluate(ds, segmenter="oracle", fusers={"random": RandomFuser(3), "log": ThreadLog()}, progress=False,
                 workers=None)
    assert _strip(a) == _strip([r for r in b if r["fuser"] == "random"])


class BadSegmenter(SlowStateless):
    """Fails on the third scan of a sequence (in a segmenting thread under a threads plan)."""

    def predict(self, scan):
        if scan.frame == 2:
            raise ValueError("broken on purpose")
        return np.full((len(scan), 4), 0.25, np.float32)


def test_a_fault_in_a_segmenting_thread_names_its_scan(three_cores_no_ray):
    ds = ToyDataset(n_seqs=1, n_frames=4, n_points=50)
    with pytest.raises(PluginError) as serial:
        evaluate(ds, segmenter=BadSegmenter(), fusers="none", progress=False, workers=1)
    with pytest.raises(PluginError) as threaded:
        evaluate(ds, segmenter=BadSegmenter(), fusers="none", progress=False, workers=None)
    assert str(threaded.value) == str(serial.value) and "/2" in str(serial.value)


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


def test_scans_in_threads_are_read_on_one_thread_in_order(three_cores_no_ray):
    ds = ToyDataset(n_seqs=1, n_frames=9, n_points=40)
    inner = ds.sequence
    ds.sequence = lambda s: OneReaderSequence(inner(s))
    evaluate(ds, segmenter=SlowStateless(), fusers="none", progress=False, workers=None)


def test_bench_reports_the_wall_clock_per_scan_of_both_plans():
    from dtsbench.evaluation.bench import bench

    ds = ToyDataset(n_seqs=1, n_frames=8, n_points=60)
    serial = bench(data=ds, segmenter=SlowStateless(), fusers="none", frames=6, warmup=2, plan=SERIAL)
    par = bench(data=ds, segmenter=SlowStateless(), fusers="none", frames=6, warmup=2, plan=Plan("threads", 2, 1))
    assert serial["wall_per_scan_ms"] >= 40 and serial["scans"] == par["scans"] == 6
    assert "2 scans segmented at once" in par["plan"]
    # two 40 ms scans at once: clearly under the serial wall clock
    assert par["wall_per_scan_ms"] < 0.8 * serial["wall_per_scan_ms"]
