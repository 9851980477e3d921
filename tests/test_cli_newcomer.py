"""What a newcomer's commands print: a run without ground truth says what it did (no tables of '-'),
``inspect`` says what a folder lacks for scoring, fusion and training, ``render`` says when the
fusers' warm-up is cut short by the sequence's start."""
from __future__ import annotations

import json

import numpy as np

from dtsbench.cli import main

from toydata_benchmark import write_semantic_kitti


def _scans_folder(root, n=3, points=300):
    """A plain folder of .bin scans: no labels, no poses."""
    root.mkdir()
    rng = np.random.default_rng(0)
    for i in range(n):
        pts = np.c_[rng.uniform(5, 30, points), rng.uniform(-5, 5, points), rng.uniform(-1.5, 0.5, points),
                    rng.uniform(0, 1, points)].astype(np.float32)
        pts.tofile(root / f"{i:06d}.bin")
    return root


def test_predict_only_run_prints_a_summary_not_tables(tmp_path, capsys):
    data = _scans_folder(tmp_path / "scans")
    pred = tmp_path / "pred"
    assert main(["evaluate", "--data", str(data), "--segmenter", "projection", "--fuser", "none",
                 "--out", str(tmp_path / "run"), "--save-predictions", str(pred), "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "no ground truth: 3 scans through projection and none in" in out and "nothing scored" in out
    assert str(tmp_path / "run" / "results.json") in out and f"{pred} (3 files)" in out
    assert "│" not in out and " - " not in out   # no tables


def test_inspect_says_what_a_folder_lacks(tmp_path, capsys):
    data = _scans_folder(tmp_path / "scans")
    assert main(["inspect", str(data), "--json"]) == 0
    uses = json.loads(capsys.readouterr().out)["uses"]
    assert uses["scoring"].startswith("lacks ground truth") and uses["training"].startswith("lacks labelled")
    assert uses["fusion"].startswith("lacks poses") and "ICP" in uses["fusion"]
    sk = write_semantic_kitti(tmp_path / "sk", n_seqs=1, n_frames=3, n_points=200)
    assert main(["inspect", str(sk)]) == 0
    out = " ".join(capsys.readouterr().out.split())
    assert "scoring: ready (3 labelled scans)" in out and "fusion: ready" in out and "training: ready" in out


def test_render_says_when_the_warm_up_is_cut_short(tmp_path, capsys):
    sk = write_semantic_kitti(tmp_path / "sk", n_seqs=1, n_frames=3, n_points=200)
    assert main(["render", str(sk), "--segmenter", "oracle", "--fuser", "none", "--frames", "1:3",
                 "--warmup", "5", "--out", str(tmp_path / "fig")]) == 0
    err = " ".join(capsys.readouterr().err.split())
    assert "the fusers see 1 scans before frame 1, not --warmup 5" in err
    assert (tmp_path / "fig" / "strip.png").is_file()
