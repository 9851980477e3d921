"""The embedded benchmark registry: cache location, generation on first use, reuse, errors."""
from __future__ import annotations

import pytest

import dtsbench
from dtsbench.errors import DtsbenchError
from dtsbench.sim import benchmark as B


@pytest.fixture
def tiny(monkeypatch, tmp_path):
    monkeypatch.setenv("DTSBENCH_CACHE", str(tmp_path / "cache"))
    spec = B.BenchmarkSpec("tiny-test", "a test benchmark", {
        "train": B.SplitSpec(seed=1, sequences=1, frames=2),
        "test": B.SplitSpec(seed=2, sequences=1, frames=2),
    }, sim_version=B.BENCHMARKS[B.DEFAULT_BENCHMARK].sim_version)
    monkeypatch.setitem(B.BENCHMARKS, "tiny-test", spec)
    return spec


def test_registry_has_the_default():
    assert B.DEFAULT_BENCHMARK in B.BENCHMARKS
    spec = B.BENCHMARKS[B.DEFAULT_BENCHMARK]
    assert {"train", "test"} <= set(spec.splits)
    assert spec.splits["train"].seed != spec.splits["test"].seed


def test_unknown_names_list_the_known_ones(tiny):
    with pytest.raises(DtsbenchError, match="known: .*" + B.DEFAULT_BENCHMARK):
        B.benchmark_path("nope")
    with pytest.raises(DtsbenchError, match="no split 'val'"):
        B.benchmark_path("tiny-test", split="val")


def test_cache_folder_from_environment(monkeypatch, tmp_path):
    monkeypatch.delenv("DTSBENCH_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert B.cache_dir() == tmp_path / "xdg" / "dtsbench"
    monkeypatch.setenv("DTSBENCH_CACHE", str(tmp_path / "mine"))
    assert B.cache_dir() == tmp_path / "mine"


def test_generated_once_then_reused_and_regenerated_when_incomplete(tiny, tmp_path):
    root = B.benchmark_path("tiny-test", split="test", progress=False)
    assert root == tmp_path / "cache" / "tiny-test" / "test"
    assert (root / B.MARKER).is_file()
    scan = root / "training" / "velodyne" / "0000" / "000001.bin"
    stamp = scan.stat().st_mtime_ns
    assert B.benchmark_path("tiny-test", split="test", progress=False) == root
    assert scan.stat().st_mtime_ns == stamp
    ds = dtsbench.open_dataset(root)
    assert ds.sequences == ["0000"] and len(ds.sequence("0000")) == 2
    # An interrupted generation (no marker) is thrown away and made again.
    (root / B.MARKER).unlink()
    scan.unlink()
    B.benchmark_path("tiny-test", split="test", progress=False)
    assert scan.is_file() and (root / B.MARKER).is_file()


def test_splits_are_disjoint(tiny):
    a = B.benchmark_path("tiny-test", split="train", progress=False)
    b = B.benchmark_path("tiny-test", split="test", progress=False)
    f = "training/velodyne/0000/000000.bin"
    assert (a / f).read_bytes() != (b / f).read_bytes()
