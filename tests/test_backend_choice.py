"""``backend=auto``: DBLiDARNet's CPU backend timed once per machine, the fastest kept and
remembered (dtsbench.segmenters.dblidarnet.backend); the same probabilities as the plain module."""
from __future__ import annotations

import json

import numpy as np
import pytest

from dtsbench.segmenters.dblidarnet import speed as dblidarnet_speed
from dtsbench.segmenters.dblidarnet.segmenter import DBLiDARNetSegmenter

from test_dblidarnet_kernels import random_scan, tiny_checkpoint


def test_auto_times_once_then_remembers(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("DTSBENCH_CACHE_DIR", str(tmp_path / "cache"))
    path = tiny_checkpoint(tmp_path / "m.pt")
    seg = DBLiDARNetSegmenter(weights=path, device="cpu", backend="auto")
    assert capsys.readouterr().err == ""  # timed on the first scan, at the size it runs on
    scan = random_scan()
    first = seg.predict(scan)
    assert seg.backend in ("fast", "fast-numba")
    err = capsys.readouterr().err
    assert "backend=auto: timing" in err and f": {seg.backend} (remembered in" in err
    data = json.loads((tmp_path / "cache" / "backends.json").read_text())
    (key, rec), = data.items()
    assert rec["backend"] == seg.backend and set(rec["median_ms"]) >= {"fast"} and "plain" not in rec["median_ms"]
    assert "cores" in key and "torch" in key and "load_1_5_15" in rec

    def no_timing(*a, **k):
        raise AssertionError("timed again")

    monkeypatch.setattr(dblidarnet_speed, "compare_backends", no_timing)
    again = DBLiDARNetSegmenter(weights=path, device="cpu", backend="auto")
    probs = again.predict(scan)
    assert again.backend == seg.backend and capsys.readouterr().err == ""
    plain = DBLiDARNetSegmenter(weights=path, device="cpu", backend="plain").predict(scan)
    assert np.allclose(probs, plain, atol=1e-5) and np.allclose(first, plain, atol=1e-5)


def test_unknown_backend_still_refused(tmp_path):
    from dtsbench.errors import CheckpointError

    with pytest.raises(CheckpointError, match="backend must be one of"):
        DBLiDARNetSegmenter(weights=tiny_checkpoint(tmp_path / "m.pt"), device="cpu", backend="onnx")


def test_auto_is_the_default_and_chooses_again_for_another_thread_count(tmp_path, monkeypatch):
    """The free cores change with the load (dtsbench.runtime.threads): the backend is chosen for the
    thread count each scan runs with, once per count (the fastest at 1 thread may not be the
    fastest at 2)."""
    import torch

    from dtsbench.segmenters.dblidarnet import backend as backend_choice

    monkeypatch.setenv("DTSBENCH_CACHE_DIR", str(tmp_path / "cache"))
    asked = []

    def fake_choose(model, size, **kw):
        asked.append((tuple(size), torch.get_num_threads()))
        return "fast-numba" if torch.get_num_threads() == 1 else "fast"

    monkeypatch.setattr(backend_choice, "choose", fake_choose)
    seg = DBLiDARNetSegmenter(weights=tiny_checkpoint(tmp_path / "m.pt"), device="cpu")
    scan = random_scan()
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        one = seg.predict(scan)
        assert seg.backend == "fast-numba" and seg._runner.kernels == "numba"
        torch.set_num_threads(2)
        two = seg.predict(scan)
        assert seg.backend == "fast" and seg._runner.kernels == "torch"
        torch.set_num_threads(1)
        seg.predict(scan)
    finally:
        torch.set_num_threads(before)
    assert len(asked) == 2 and {t for _, t in asked} == {1, 2}      # each count chosen once
    np.testing.assert_allclose(one, two, atol=1e-5)
