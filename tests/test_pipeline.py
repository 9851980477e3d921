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
