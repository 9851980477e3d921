"""scripts/real_agreement.py: checkpoint vs teacher agreement on held-out scans (the proxy for
unseen real scans): IoU per class over the whole turn, ignored pixels left out."""
from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from scripts_loader import load_script
from test_dblidarnet import random_scan, tiny_checkpoint

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def mod():
    return load_script("real_agreement")


def test_agreement_is_one_with_itself_and_ignores_unlabelled_points(mod, tmp_path):
    from dtsbench.segmenters.dblidarnet.segmenter import DBLiDARNetSegmenter

    w = tiny_checkpoint(tmp_path / "m.pt")
    scan = random_scan(seed=5)
    own = DBLiDARNetSegmenter(weights=w, coverage="full").predict(scan).argmax(1).astype(np.int8)
    frame = SimpleNamespace(points=scan.points, labels=own.copy())
    got = mod.agreement(w, [frame])
    present = set(own.tolist())
    assert all(got[mod.NAMES[c]] == 1.0 for c in present)
    assert all(got[n] is None for c, n in enumerate(mod.NAMES) if c not in present)
    flipped = own.copy()
    flipped[::2] = -1                                   # ignored: no effect
    assert mod.agreement(w, [SimpleNamespace(points=scan.points, labels=flipped)]) == got
    wrong = (own + 1) % 4                               # every label wrong
    assert all(v in (0.0, None) for v in mod.agreement(w, [SimpleNamespace(points=scan.points, labels=wrong.astype(np.int8))]).values())
