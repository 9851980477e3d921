"""``dtsbench sweep``: every setting of a grid as a Ray Tune trial on ONE recording of the
segmenter's outputs; a setting's records equal a live evaluation of that fuser; resumable;
one table and one plot."""
from __future__ import annotations

import json
import subprocess
import sys

import pytest

from dtsbench.errors import DtsbenchError
from dtsbench.evaluation.sweep import parse_grid, settings, setting_name

from toydata_benchmark import write_semantic_kitti


def _strip(records):
    drop = {"timings_ms", "timings_mean_ms", "scans_per_s", "segmenter", "fuser", "diagnostic"}
    return [{k: v for k, v in r.items() if k not in drop} for r in records]


def test_grid_parsing():
    g = parse_grid(["clamp=3,5,10", "gate=0.25,0.5"])
    assert g == {"clamp": [3, 5, 10], "gate": [0.25, 0.5]}
    assert len(settings(g)) == 6 and settings(g)[1] == {"clamp": 3, "gate": 0.5}
    assert setting_name("bayes", {"clamp": 3}) == "bayes clamp=3"
    for bad in (["clamp"], ["=3"], ["clamp="]):
        with pytest.raises(DtsbenchError, match="--grid"):
            parse_grid(bad)


@pytest.mark.slow
def test_sweep_equals_live_fusers_and_resumes(tmp_path):
    pytest.importorskip("ray.tune", reason="optional group tune (ray[tune]) not installed")
    root = write_semantic_kitti(tmp_path / "sk", n_seqs=2, n_frames=3, n_points=200, seed=11)
    out = tmp_path / "sweep"
    args = [sys.executable, "-m", "dtsbench.cli", "sweep", "--data", str(root), "--segmenter", "oracle",
            "--fuser", "bayes", "--grid", "clamp=3,10", "gate=0.5", "--out", str(out), "--workers", "2"]
    p = subprocess.run(args, capture_output=True, text=True, timeout=400)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "gain vs none" in p.stdout
    for f in ("sweep.csv", "sweep.md", "sweep.png"):
        assert (out / f).stat().st_size > 0
    assert (out / "sweep.csv").read_text().splitlines()[0].startswith("clamp,gate,miou,gain_vs_none")

    from dtsbench.evaluation.evaluate import evaluate
    from dtsbench.fusers.bayes import BayesFuser

    for clamp in (3, 10):
        name = f"bayes clamp={clamp} gate=0.5"
        got = json.loads((out / "trials" / name.replace(" ", "_") / "results.json").read_text())
        live = evaluate(root, segmenter="oracle", fusers={name: BayesFuser(clamp=clamp, gate=0.5)}, progress=False)
        assert _strip(got["records"] + got["totals"]) == _strip(live)

    p = subprocess.run(args, capture_output=True, text=True, timeout=400)  # resumed: nothing to run
    assert p.returncode == 0, p.stderr[-3000:]
    assert "2 finished before; running 0" in p.stderr and "starting a local Ray" not in p.stderr
