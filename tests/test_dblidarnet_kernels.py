"""The numba kernels of the fast DBLiDARNet runner against torch, and the segmenter's backends."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from dtsbench.errors import CheckpointError
from dtsbench.segmenters.dblidarnet import fast as dblidarnet_fast
from dtsbench.segmenters.dblidarnet import kernels as K
from dtsbench.segmenters.dblidarnet.segmenter import BACKENDS, DBLiDARNetSegmenter
from dtsbench.segmenters.dblidarnet.fast import FastDBLiDARNet
from dtsbench.segmenters.dblidarnet.net import PRESETS, DBLiDARNet, build

from test_dblidarnet import _close, random_scan, randomise, tiny_checkpoint


def _bn(c: int, rng) -> tuple[np.ndarray, np.ndarray]:
    s = rng.normal(size=c).astype(np.float32)
    s[::5] = 0.0  # zero scales: the ReLU of the shift alone
    return s, rng.normal(size=c).astype(np.float32)


def _z(x: np.ndarray, c0: int, c: int, s, b) -> torch.Tensor:
    """torch's BN + ReLU of channels c0..c0+c, as (1, c, H, W)."""
    t = torch.from_numpy(x[..., c0:c0 + c]).permute(2, 0, 1)[None]
    return torch.relu(t * torch.from_numpy(s)[:, None, None] + torch.from_numpy(b)[:, None, None])


def test_bn_relu_reads_an_offset_prefix():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(5, 7, 40)).astype(np.float32)
    s, b = _bn(19, rng)
    out = np.full((5, 7, 19), np.nan, np.float32)
    K.bn_relu(x, 6, 19, s, b, out)
    assert np.allclose(out, _z(x, 6, 19, s, b)[0].permute(1, 2, 0).numpy(), atol=1e-6)


@pytest.mark.parametrize("height,width,budget,threads", [
    (1, 1, 1 << 20, 1), (2, 3, 1 << 20, 1), (7, 9, 1, 1), (8, 5, 1, 2), (13, 4, 1 << 20, 2), (3, 6, 1, 3)])
def test_separable_pass_is_bn_relu_then_depthwise(height, width, budget, threads, monkeypatch):
    """Every band size and thread split (odd heights, single rows, shares of unequal length),
    a channel offset: the kernel's rows equal torch's zero-padded depthwise conv."""
    monkeypatch.setattr(K, "band_rows", lambda w, c, budget_bytes=budget: max(2, budget // (4 * w * c) // 2 * 2))
    rng = np.random.default_rng(height * 100 + width)
    c0, c = 3, 21
    x = rng.normal(size=(height, width, c0 + c + 4)).astype(np.float32)
    s, b = _bn(c, rng)
    k = rng.normal(size=(c, 1, 3, 3)).astype(np.float32)
    taps = np.ascontiguousarray(k[:, 0].reshape(c, 9).T)
    ref = F.conv2d(_z(x, c0, c, s, b), torch.from_numpy(k), padding=1, groups=c)[0].permute(1, 2, 0)
    sp = K.SeparablePass(height, width, c + 8, threads)
    rings, d = sp.buffers(c)
    got = np.full((height, width, c), np.nan, np.float32)
    for step in range(sp.steps):
        sp.run(x, c0, c, s, b, taps, rings, d, step)
        for t, r0, r1 in sp.shares(step):
            got[r0:r1] = d[t, :r1 - r0]
    assert np.allclose(got, ref.numpy(), atol=1e-5)


@pytest.mark.parametrize("pool", [(2, 2), (1, 2)])
def test_max_pool_into_another_buffer(pool):
    rng = np.random.default_rng(1)
    x = rng.normal(size=(8, 12, 30)).astype(np.float32)
    out = np.full((8 // pool[0], 12 // pool[1], 40), np.nan, np.float32)
    K.max_pool(x, 4, 20, pool, out, 7)
    ref = F.max_pool2d(torch.from_numpy(x[..., 4:24]).permute(2, 0, 1)[None], pool, stride=pool)
    assert np.array_equal(out[..., 7:27], ref[0].permute(1, 2, 0).numpy())
    assert np.isnan(out[..., :7]).all() and np.isnan(out[..., 27:]).all()


def test_put_rows_writes_only_its_slice():
    rng = np.random.default_rng(2)
    dst = np.zeros((6, 5, 40), np.float32)
    src = rng.normal(size=(3 * 5, 16)).astype(np.float32)
    K.put_rows(src, dst, 2, 5, 9)
    assert np.array_equal(dst[2:5, :, 9:25], src.reshape(3, 5, 16))
    dst[2:5, :, 9:25] = 0
    assert not dst.any()


def test_numba_runner_reuses_buffers_across_sizes_and_batches():
    cfg = replace(PRESETS["dblidarnet"], encoder_layers=(2, 3, 2, 2), decoder_layers=(3, 2))
    torch.manual_seed(5)
    model = randomise(DBLiDARNet(5, 4, cfg), 5)
    fast = FastDBLiDARNet(model, kernels="numba")
    assert fast.kernels == "numba"
    for shape in [(1, 5, 16, 40), (2, 5, 9, 23), (1, 5, 16, 40)]:
        x = torch.randn(*shape)
        with torch.no_grad():
            ref = model(x)
        out = fast(x)
        assert _close(out, ref), shape
        assert out.is_contiguous()


def test_numba_runner_output_is_not_a_view_of_its_buffers():
    torch.manual_seed(6)
    model = randomise(DBLiDARNet(5, 4, replace(PRESETS["dblidarnet"], encoder_layers=(2, 2, 2, 2),
                                                decoder_layers=(2, 2))), 6)
    fast = FastDBLiDARNet(model, kernels="numba")
    x1, x2 = torch.randn(1, 5, 16, 32), torch.randn(1, 5, 16, 32)
    a = fast(x1)
    keep = a.clone()
    fast(x2)
    assert torch.equal(a, keep)


def test_refuses_unknown_kernels():
    with pytest.raises(ValueError, match="kernels"):
        FastDBLiDARNet(build(), kernels="cuda")


# ---- segmenter backends ------------------------------------------------------------------------

def test_segmenter_backends_agree(tmp_path):
    path = tiny_checkpoint(tmp_path / "m.pt")
    scan = random_scan()
    probs = {}
    for backend in BACKENDS:
        seg = DBLiDARNetSegmenter(weights=path, device="cpu", backend=backend)
        assert seg.backend == backend
        probs[backend] = seg.predict(scan)
    assert DBLiDARNetSegmenter(weights=path, device="cpu").backend == "fast"
    for backend in BACKENDS:
        assert np.allclose(probs[backend], probs["plain"], atol=1e-5), backend


def test_segmenter_backend_errors_and_fallback(tmp_path, monkeypatch):
    path = tiny_checkpoint(tmp_path / "m.pt")
    with pytest.raises(CheckpointError, match="backend must be one of auto, fast, fast-numba, plain"):
        DBLiDARNetSegmenter(weights=path, device="cpu", backend="onnx")

    def missing():
        raise ImportError("the numba kernels need numba (No module named 'numba'); pip install numba")

    monkeypatch.setattr(dblidarnet_fast, "numba_kernels", missing)
    with pytest.raises(CheckpointError) as err:
        DBLiDARNetSegmenter(weights=path, device="cpu", backend="fast-numba")
    assert "\n" not in str(err.value) and "numba" in str(err.value)
    seg = DBLiDARNetSegmenter(weights=path, device="cpu")  # the default needs no numba
    assert seg.backend == "fast" and seg._runner.kernels == "torch"
