"""``dtsbench bench``: every stage timed, end to end, the real-time factor; the oracle marked diagnostic."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from dtsbench.evaluate import bench

from toydata_benchmark import SHARED_DATA, ConstantFuser, ToyDataset, write_semantic_kitti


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
    p = subprocess.run([sys.executable, "-m", "dtsbench.cli", "bench", "--data", str(SHARED_DATA / "semantickitti"),
                        "--segmenter", "oracle", "--fuser", "none", "--frames", "3", "--json"],
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    r = json.loads(p.stdout)
    assert r["scans"] == 3 and r["points_median"] > 100_000
    assert r["real_time_factor"] > 0 and r["stages"]["end_to_end"]["scans_per_s"] > 0


def test_bench_cli_table(tmp_path):
    root = write_semantic_kitti(tmp_path / "sk", n_seqs=1, n_frames=4, n_points=500)
    p = subprocess.run([sys.executable, "-m", "dtsbench.cli", "bench", "--data", str(root), "--segmenter", "oracle",
                        "--fuser", "none", "--frames", "2"], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    for word in ("read", "segment", "fuse:none", "score:none", "end to end", "real-time factor", "diagnostic"):
        assert word in p.stdout
