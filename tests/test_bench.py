"""``dtsbench bench``: every stage timed, end to end, the real-time factor; the oracle marked diagnostic."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from dtsbench.evaluation.bench import bench

from toydata_benchmark import SHARED_DATA, ConstantFuser, ToyDataset, write_semantic_kitti


def _bench_cli(data, *args, timeout=120):
    """``dtsbench bench --data DATA ARGS`` in a fresh interpreter."""
    return subprocess.run([sys.executable, "-m", "dtsbench.cli", "bench", "--data", str(data), *args],
                          capture_output=True, text=True, timeout=timeout)


def test_bench_api_stages_and_real_time_factor():
    ds = ToyDataset(n_seqs=1, n_frames=6, n_points=2000)
    r = bench(ds, segmenter="oracle", fusers=["none", ConstantFuser(1)], frames=4, warmup=2)
    assert r["scans"] == 4 and r["diagnostic"] is True and r["fusers"] == ["none", "constant"]
    for k in ("read", "segment", "fuse:none", "fuse:constant", "score:none", "score:constant", "end_to_end"):
        assert r["stages"][k]["median_ms"] >= 0
    e2e = r["stages"]["end_to_end"]["median_ms"]
    assert e2e >= r["stages"]["segment"]["median_ms"]
    assert r["real_time_factor"] == pytest.approx(100.0 / e2e)
    if "project" in r["stages"]:
        assert r["view"] == "full"


@pytest.mark.skipif(not (SHARED_DATA / "semantickitti").is_dir(), reason="shared SemanticKITTI sample absent")
def test_bench_cli_json_real_scans():
    p = _bench_cli(SHARED_DATA / "semantickitti", "--segmenter", "oracle", "--fuser", "none", "--max-frames", "3", "--json")
    assert p.returncode == 0, p.stderr
    r = json.loads(p.stdout)
    assert r["scans"] == 3 and r["points_median"] > 100_000
    assert r["real_time_factor"] > 0 and r["stages"]["end_to_end"]["scans_per_s"] > 0


def test_bench_cli_table(tmp_path):
    root = write_semantic_kitti(tmp_path / "sk", n_seqs=1, n_frames=4, n_points=500)
    p = _bench_cli(root, "--segmenter", "oracle", "--fuser", "none", "--max-frames", "2")
    assert p.returncode == 0, p.stderr
    for word in ("read", "segment", "fuse:none", "score:none", "end to end", "real-time factor", "diagnostic"):
        assert word in p.stdout


def test_backends_are_timed_side_by_side_and_equal_the_plain_module():
    import torch

    from dtsbench.segmenters.dblidarnet.net import build
    from dtsbench.segmenters.dblidarnet.speed import compare_backends

    torch.manual_seed(0)
    model = build().eval()
    for m in model.modules():  # BN away from the identity, so that folding it matters
        if isinstance(m, torch.nn.BatchNorm2d):
            m.running_mean.uniform_(-0.2, 0.2)
            m.running_var.uniform_(0.5, 1.5)
    rows = compare_backends(model, [(16, 32)], repeats=2)
    assert [r["runner"] for r in rows] == ["plain", "fast", "fast-numba"]
    assert [r["repeats"] for r in rows] == [2, 2, 2]
    for r in rows:
        assert r["size"] == "16x32" and r["median_ms"] > 0 and r["ratio_vs_plain"] > 0
        assert r["max_abs_diff"] <= 1e-4 * max(1.0, r["max_abs_logit"]) and r["argmax_agreement"] == 1.0
    assert rows[0]["ratio_vs_plain"] == pytest.approx(1.0)


def test_bench_backends_need_a_dblidarnet_network():
    from dtsbench.errors import DtsbenchError

    ds = ToyDataset(n_seqs=1, n_frames=3, n_points=500)
    with pytest.raises(DtsbenchError, match="--backends"):
        bench(ds, segmenter="oracle", fusers=["none"], frames=1, warmup=0, backends=True)


@pytest.mark.slow
@pytest.mark.skipif(not (SHARED_DATA / "semantickitti").is_dir(), reason="shared SemanticKITTI sample absent")
def test_bench_cli_backends_table_with_the_shipped_network():
    p = _bench_cli(SHARED_DATA / "semantickitti", "--segmenter", "dblidarnet", "--fuser", "none", "--max-frames", "1",
                   "--backends", "--repeats", "1", timeout=600)
    assert p.returncode == 0, p.stderr
    for word in ("DBLiDARNet CPU inference", "plain", "fast-numba", "64x324", "64x512", "vs plain", "1 repeat(s)"):
        assert word in p.stdout, word
