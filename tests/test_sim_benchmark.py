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


def test_sim_v2_keeps_its_published_splits_and_has_a_val_split_of_its_own():
    """A split added later never changes the published ones' bytes (fixed by their seeds), and
    the val split's streets are its own."""
    sp = B.BENCHMARKS["sim-v2"].splits
    assert sp["train"] == B.SplitSpec(seed=20240101, sequences=12, frames=100)
    assert sp["test"] == B.SplitSpec(seed=20240202, sequences=4, frames=100)
    assert sp["val"].seed not in (sp["train"].seed, sp["test"].seed)
    assert sp["test2"].seed not in (sp["train"].seed, sp["test"].seed, sp["val"].seed)
    assert (sp["test2"].sequences, sp["test2"].frames) == (sp["test"].sequences, sp["test"].frames)


def test_validation_frames_come_from_the_val_split_where_there_is_one(tiny, monkeypatch):
    from dtsbench.projection import get_view
    from dtsbench.training.data import benchmark_val_examples, validation_split

    view = get_view("kitti-tracking")
    assert validation_split("tiny-test") == "train (validation tail)"
    tail = benchmark_val_examples("tiny-test", view)
    assert len(tail) == 1                                   # the last of the 2 train frames
    monkeypatch.setitem(B.BENCHMARKS, "tiny-test", B.BenchmarkSpec(
        "tiny-test", "a test benchmark", {**tiny.splits, "val": B.SplitSpec(seed=3, sequences=1, frames=3)},
        sim_version=tiny.sim_version))
    assert validation_split("tiny-test") == "val"
    val = benchmark_val_examples("tiny-test", view)
    assert len(val) == 3                                    # the whole val split
    assert len(benchmark_val_examples("tiny-test", view, max_val_frames=2)) == 2
    assert len(benchmark_val_examples("tiny-test", view, split="train")) == 1
    assert not (val.images[0] == tail.images[0]).all()
    with pytest.raises(DtsbenchError, match="not 'test'"):
        benchmark_val_examples("tiny-test", view, split="test")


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
