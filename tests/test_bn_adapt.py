"""``adapt=bn``: online BatchNorm statistics over the stream (``dtsbench.segmenters.dblidarnet.bn_adapt``)
and the DBLiDARNet segmenter's copies for scan-parallel runs (``clone``)."""
from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dtsbench.errors import CheckpointError
from dtsbench.segmenters.dblidarnet.bn_adapt import BNAdapter
from dtsbench.segmenters.dblidarnet.segmenter import DBLiDARNetSegmenter

from test_dblidarnet import random_scan, tiny_checkpoint


def _bn_net(c: int = 3) -> torch.nn.Module:
    net = torch.nn.Sequential(torch.nn.BatchNorm2d(c), torch.nn.Dropout(0.5), torch.nn.Conv2d(c, 2, 1))
    net[0].running_mean.fill_(5.0)
    net[0].running_var.fill_(4.0)
    return net.eval()


@settings(max_examples=40, deadline=None)
@given(means=st.lists(st.floats(-10, 10), min_size=1, max_size=8), prior=st.integers(0, 5))
def test_running_mean_is_the_mean_of_the_source_and_every_scan(means, prior):
    """While 1/(t+1+prior) is above the momentum floor, the statistics are the plain mean of the
    source's (weight ``prior``) and every scan's own."""
    net = _bn_net()
    ad = BNAdapter(net, prior=prior, momentum=1e-3)
    for m in means:
        x = torch.full((1, 3, 4, 5), float(m)) + torch.linspace(-1, 1, 20).reshape(1, 1, 4, 5)
        ad.update(x)
    want = (prior * 5.0 + sum(means)) / (prior + len(means))
    assert torch.allclose(net[0].running_mean, torch.full((3,), want, dtype=torch.float32), atol=1e-4)
    assert not net.training and not net[0].training  # eval mode again, dropout off


def test_momentum_floor_reset_and_refusals():
    net = _bn_net()
    ad = BNAdapter(net, prior=0, momentum=0.25)
    assert ad.rate() == 1.0
    for _ in range(10):
        ad.update(torch.zeros(1, 3, 2, 2))
    assert ad.rate() == 0.25
    assert torch.allclose(net[0].running_mean, torch.zeros(3))
    ad.reset()
    assert torch.allclose(net[0].running_mean, torch.full((3,), 5.0)) and ad.steps == 0
    with pytest.raises(ValueError, match="momentum"):
        BNAdapter(net, momentum=0)
    with pytest.raises(ValueError, match="BatchNorm"):
        BNAdapter(torch.nn.Conv2d(1, 1, 1))


def test_segmenter_adapts_per_sequence_and_resets(tmp_path):
    path = tiny_checkpoint(tmp_path / "t.pt")
    plain = DBLiDARNetSegmenter(path, backend="fast")
    seg = DBLiDARNetSegmenter(path, backend="fast", adapt="bn", adapt_prior=1)
    assert plain.stateless and not seg.stateless
    a, b = random_scan(seed=1), random_scan(seed=2)
    first = seg.predict(a)
    assert not np.allclose(first, plain.predict(a), atol=1e-4)  # the statistics did change
    seg.predict(b)
    later = seg.predict(a)                 # a third scan's statistics: another answer
    assert not np.allclose(later, first, atol=1e-5)
    seg.reset()                            # a new sequence starts from the checkpoint's
    np.testing.assert_allclose(seg.predict(a), first, atol=1e-5)
    # the plain module with the adapted statistics agrees with the refolded fast runner
    ref = DBLiDARNetSegmenter(path, backend="plain", adapt="bn", adapt_prior=1)
    np.testing.assert_allclose(ref.predict(a), first, atol=1e-4)
    with pytest.raises(CheckpointError, match="adapt"):
        DBLiDARNetSegmenter(path, adapt="tent")
    with pytest.raises(CheckpointError, match="momentum"):
        DBLiDARNetSegmenter(path, adapt="bn", adapt_momentum=2)


def test_clone_gives_the_same_answer_with_its_own_runner(tmp_path):
    seg = DBLiDARNetSegmenter(tiny_checkpoint(tmp_path / "t.pt"), backend="fast-numba")
    twin = seg.clone()
    assert twin._runner is not seg._runner and twin.model is seg.model
    scan = random_scan(seed=3)
    np.testing.assert_array_equal(twin.predict(scan), seg.predict(scan))
