"""Threads by measurement (dtsbench.threads) and the worker plan of ``--workers auto``
(dtsbench.parallel.plan_workers): a run takes the free cores, one thread under ``--workers 1``."""
from __future__ import annotations

import multiprocessing as mp
import os
import time

import pytest
from hypothesis import given
from hypothesis import strategies as st

from dtsbench import threads
from dtsbench.parallel import AUTO_MIN_SCANS, plan_workers


@given(cores=st.integers(1, 256), others=st.integers(0, 1000), limit=st.integers(1, 256))
def test_fair_threads_are_the_free_cores_within_one_and_the_limit(cores, others, limit):
    n = threads.fair_threads(cores, others, limit)
    assert 1 <= n <= limit
    assert n == max(1, min(limit, cores - others))
    if others == 0:
        assert n == min(cores, limit)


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
    before = (threads._cap, threads._fixed)
    cores = threads.usable_cores()
    procs = [mp.get_context("spawn").Process(target=_spin, args=(time.time() + 20,), daemon=True)
             for _ in range(2)]
    for p in procs:
        p.start()
    try:
        time.sleep(1.5)
        threads.set_cap(cores)
        got = []
        for _ in range(5):
            got.append(threads.adapt())
            time.sleep(0.05)
        # the two spinners are runnable the whole time: they are never counted as free cores
        assert max(got) <= max(1, cores - 2), got
        threads.set_cap(1, fixed=True)
        assert threads.adapt() == 1
    finally:
        for p in procs:
            p.terminate()
        threads.set_cap(*before) if before[0] is not None else threads.set_cap(None, fixed=before[1])


def test_plan_workers_auto_uses_ray_only_where_it_pays():
    from importlib.util import find_spec

    cores = threads.usable_cores()
    assert plan_workers(3, None, {"a": 5}) == 3          # asked: as asked
    assert plan_workers(1, None, {"a": 500, "b": 500}) == 1
    assert plan_workers(None, "auto", {"a": 1}) is None  # a cluster: its CPUs
    assert plan_workers(None, None, {"a": 10_000}) == 1  # one sequence: this process
    assert plan_workers(None, None, {"a": 10, "b": 10}) == 1  # too few scans for Ray's start
    big = {"a": AUTO_MIN_SCANS, "b": AUTO_MIN_SCANS, "c": AUTO_MIN_SCANS}
    want = min(cores, 3) if find_spec("ray") is not None else 1
    assert plan_workers(None, None, big) == (want if want >= 2 else 1)


def test_workers_1_runs_on_one_thread_and_gives_the_cores_back(tmp_path, monkeypatch):
    """``evaluate(workers=1)``: every segmenter call on one thread; afterwards the cap is back."""
    from dtsbench.evaluate import evaluate
    from dtsbench.sim.writer import simulate

    root = simulate(tmp_path / "sim", sequences=1, frames=2, seed=3)
    seen = []
    real = threads.adapt

    def spy():
        seen.append(real())
        return seen[-1]

    monkeypatch.setattr(threads, "adapt", spy)
    before = (threads._cap, threads._fixed)
    evaluate(data=root, segmenter="oracle", fusers="none", workers=1, progress=False, figure=False)
    assert seen and set(seen) == {1}
    assert (threads._cap, threads._fixed) == before
    seen.clear()
    evaluate(data=root, segmenter="oracle", fusers="none", workers=0, progress=False, figure=False)
    assert seen and max(seen) <= threads.cap()
