"""Fused numba CPU kernels for DBLiDARNet's dense layers, on channels-last (H, W, C) stacks, each
cutting full passes over the stack through memory (``bn_relu``, ``put_rows``, ``max_pool``, and
``separable_bands`` with its ``SeparablePass``), each in a serial and a parallel build. Float32;
``fastmath`` only reorders sums (torch's results to float rounding).
"""
from __future__ import annotations

import numba as nb
import numpy as np
from numba import prange

_FASTMATH = {"reassoc", "contract", "nsz", "arcp"}
_ZERO = np.float32(0.0)  # float32: a 0.0 literal would make the ReLU a float64 op
_JIT = dict(fastmath=_FASTMATH, nogil=True, cache=True, boundscheck=False)
_PAIR = lambda f: (nb.njit(**_JIT)(f), nb.njit(parallel=True, **_JIT)(f))  # (serial, parallel) builds


def _bn_relu(x, c0, c, s, b, out):
    """out[h, w, :] = max(s * x[h, w, c0:c0 + c] + b, 0) for an (H, W, C) x, an (H, W, c) out."""
    for h in prange(x.shape[0]):
        for w in range(x.shape[1]):
            xi = x[h, w, c0:c0 + c]
            oi = out[h, w]
            for ch in range(c):
                v = s[ch] * xi[ch] + b[ch]
                oi[ch] = v if v > _ZERO else _ZERO


bn_relu_serial, bn_relu_parallel = _PAIR(_bn_relu)


def _put_rows(src, dst, r0, r1, ch0):
    """dst[r0:r1, :, ch0:ch0 + g] = src rows, for a contiguous ((r1 - r0) * W, g) src: a layer's
    new maps into its block's stack (a strided copy torch does 16 values at a time)."""
    width, g = dst.shape[1], src.shape[1]
    for r in prange(r1 - r0):
        for w in range(width):
            si = src[r * width + w]
            di = dst[r0 + r, w, ch0:ch0 + g]
            for o in range(g):
                di[o] = si[o]


put_rows_serial, put_rows_parallel = _PAIR(_put_rows)


def _max_pool(x, c0, c, ph, pw, out, d0):
    """out[i, j, d0:d0 + c] = max of x[i*ph:(i+1)*ph, j*pw:(j+1)*pw, c0:c0 + c] (stride = window):
    a max-pool from one stack straight into the next block's buffer."""
    for i in prange(out.shape[0]):
        for j in range(out.shape[1]):
            o = out[i, j, d0:d0 + c]
            first = x[i * ph, j * pw, c0:c0 + c]
            for ch in range(c):
                o[ch] = first[ch]
            for di in range(ph):
                for dj in range(pw):
                    if di or dj:
                        v = x[i * ph + di, j * pw + dj, c0:c0 + c]
                        for ch in range(c):
                            o[ch] = v[ch] if v[ch] > o[ch] else o[ch]


max_pool_serial, max_pool_parallel = _PAIR(_max_pool)


@nb.njit(inline="always", **_JIT)
def _ring_row(x, c0, c, s, b, row):
    """row[1:W+1] = BN + ReLU of channels c0..c0+c of one (W, C) input row; row[0] and row[W+1]
    stay zero."""
    for w in range(x.shape[0]):
        xi = x[w, c0:c0 + c]
        zi = row[w + 1]
        for ch in range(c):
            v = s[ch] * xi[ch] + b[ch]
            zi[ch] = v if v > _ZERO else _ZERO


@nb.njit(inline="always", **_JIT)
def _depthwise_row(za, zb, zc, k, d):
    """d[w] = sum of the 3x3 taps k (9, c) over the padded rows above (za), at (zb) and below
    (zc) of output row d."""
    width, c = d.shape
    k0 = k[0]; k1 = k[1]; k2 = k[2]; k3 = k[3]; k4 = k[4]; k5 = k[5]; k6 = k[6]; k7 = k[7]; k8 = k[8]
    for w in range(width):
        a0 = za[w]; a1 = za[w + 1]; a2 = za[w + 2]
        b0 = zb[w]; b1 = zb[w + 1]; b2 = zb[w + 2]
        c0 = zc[w]; c1 = zc[w + 1]; c2 = zc[w + 2]
        d0 = d[w]
        for ch in range(c):
            d0[ch] = (k0[ch] * a0[ch] + k1[ch] * a1[ch] + k2[ch] * a2[ch] + k3[ch] * b0[ch]
                      + k4[ch] * b1[ch] + k5[ch] * b2[ch] + k6[ch] * c0[ch] + k7[ch] * c1[ch]
                      + k8[ch] * c2[ch])


@nb.njit(inline="always", **_JIT)
def _depthwise_rows2(za, zb, zc, zd, k, d, e):
    """``_depthwise_row`` for two output rows at once (d from za..zc, e from zb..zd): the
    weights and the two shared input rows are loaded once for both."""
    width, c = d.shape
    k0 = k[0]; k1 = k[1]; k2 = k[2]; k3 = k[3]; k4 = k[4]; k5 = k[5]; k6 = k[6]; k7 = k[7]; k8 = k[8]
    for w in range(width):
        a0 = za[w]; a1 = za[w + 1]; a2 = za[w + 2]
        b0 = zb[w]; b1 = zb[w + 1]; b2 = zb[w + 2]
        c0 = zc[w]; c1 = zc[w + 1]; c2 = zc[w + 2]
        e0 = zd[w]; e1 = zd[w + 1]; e2 = zd[w + 2]
        d0, d1 = d[w], e[w]
        for ch in range(c):
            B0 = b0[ch]; B1 = b1[ch]; B2 = b2[ch]; C0 = c0[ch]; C1 = c1[ch]; C2 = c2[ch]
            K0 = k0[ch]; K1 = k1[ch]; K2 = k2[ch]; K3 = k3[ch]; K4 = k4[ch]; K5 = k5[ch]
            K6 = k6[ch]; K7 = k7[ch]; K8 = k8[ch]
            d0[ch] = (K0 * a0[ch] + K1 * a1[ch] + K2 * a2[ch] + K3 * B0 + K4 * B1 + K5 * B2
                      + K6 * C0 + K7 * C1 + K8 * C2)
            d1[ch] = (K0 * B0 + K1 * B1 + K2 * B2 + K3 * C0 + K4 * C1 + K5 * C2
                      + K6 * e0[ch] + K7 * e1[ch] + K8 * e2[ch])


@nb.njit(inline="always", **_JIT)
def _fill(x, c0, c, s, b, ring, h):
    """Ring slot h % 4 = BN + ReLU row h of x, or zeros for a row outside the image."""
    if 0 <= h < x.shape[0]:
        _ring_row(x[h], c0, c, s, b, ring[h % 4])
    else:
        ring[h % 4] = 0.0


@nb.njit(inline="always", **_JIT)
def _separable_rows(x, c0, c, s, b, k, ring, d, r0, r1, fresh):
    """d[h - r0] = depthwise_k(BN + ReLU of x[..., c0:c0 + c]) for rows r0 <= h < r1. ``ring``
    (4, W + 2, c) holds BN + ReLU rows in slots row % 4; on entry to output row h it holds rows
    h - 1 and h: ``fresh`` fills those two first, else the ring is where the call for the rows up
    to r0 left it. Rows go in pairs (``_depthwise_rows2``) where they can."""
    if fresh:
        ring[:, 0, :] = 0.0
        ring[:, ring.shape[1] - 1, :] = 0.0
        _fill(x, c0, c, s, b, ring, r0 - 1)
        _fill(x, c0, c, s, b, ring, r0)
    h = r0
    while h < r1:
        if h + 1 < r1:
            _fill(x, c0, c, s, b, ring, h + 1)
            _fill(x, c0, c, s, b, ring, h + 2)
            _depthwise_rows2(ring[(h + 3) % 4], ring[h % 4], ring[(h + 1) % 4], ring[(h + 2) % 4],
                             k, d[h - r0], d[h + 1 - r0])
            h += 2
        else:
            _fill(x, c0, c, s, b, ring, h + 1)
            _depthwise_row(ring[(h + 3) % 4], ring[h % 4], ring[(h + 1) % 4], k, d[h - r0])
            h += 1


def _separable_bands(x, c0, c, s, b, k, rings, d, starts, step, band):
    """Band ``step`` of every thread's share: thread t owns rows starts[t] .. starts[t + 1] and
    writes depthwise rows starts[t] + step * band ... (at most ``band``) into d[t]."""
    for t in prange(rings.shape[0]):
        r0 = starts[t] + step * band
        r1 = min(r0 + band, starts[t + 1])
        if r0 < r1:
            _separable_rows(x, c0, c, s, b, k, rings[t], d[t], r0, r1, step == 0)


separable_bands_serial, separable_bands_parallel = _PAIR(_separable_bands)


def threads() -> int:
    """numba threads to use: torch's intra-op thread count, capped by numba's pool."""
    import torch
    return max(1, min(torch.get_num_threads(), nb.config.NUMBA_NUM_THREADS))


def _run(serial, parallel, *args, parallel_ok: bool = True) -> None:
    """A kernel on numba's threads (``threads()``), or its serial build on one."""
    n = threads()
    if n > 1 and parallel_ok:
        nb.set_num_threads(n)
        parallel(*args)
    else:
        serial(*args)


def bn_relu(x: np.ndarray, c0: int, c: int, s: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """out = max(s * x[..., c0:c0 + c] + b, 0) (contiguous float32 x, out)."""
    _run(bn_relu_serial, bn_relu_parallel, x, c0, c, s, b, out)


def put_rows(src: np.ndarray, dst: np.ndarray, r0: int, r1: int, ch0: int) -> None:
    """dst[r0:r1, :, ch0:ch0 + g] = src viewed as (r1 - r0, W, g); src contiguous (rows * W, g)."""
    _run(put_rows_serial, put_rows_parallel, src, dst, r0, r1, ch0, parallel_ok=r1 - r0 > 8)


def max_pool(x: np.ndarray, c0: int, c: int, pool: tuple[int, int], out: np.ndarray, d0: int) -> None:
    """``_max_pool`` with a (rows, cols) ``pool`` (both arrays contiguous float32)."""
    _run(max_pool_serial, max_pool_parallel, x, c0, c, pool[0], pool[1], out, d0)


def band_rows(width: int, c: int, budget_bytes: int = 1 << 20) -> int:
    """Rows a band: an even number (rows go in pairs), at least 2, and otherwise as many as
    keep a thread's depthwise buffer (rows, W, c) within about ``budget_bytes``."""
    return max(2, budget_bytes // (4 * width * c) // 2 * 2)


class SeparablePass:
    """Band bookkeeping and buffers for the depth-separable layers of one block at one size: rows
    split into ``n`` contiguous thread shares (``starts``); ``run`` fills band ``step`` of every
    share into ``d`` (n, band * W, c) for the caller's pointwise product. Flat buffers, viewed
    contiguously per layer width c (unit-stride channels vectorise)."""

    def __init__(self, height: int, width: int, max_c: int, n_threads: int):
        self.height, self.width = height, width
        self.n = n = max(1, min(n_threads, height))
        self.starts = np.linspace(0, height, n + 1).round().astype(np.int64)
        share = int((self.starts[1:] - self.starts[:-1]).max())
        # one thread: cache-sized bands; several: one band a share, so that a layer is one parallel
        # call (each may wait a scheduler slice for its threads on a loaded machine) and one product
        self.band = min(band_rows(width, max_c), share) if n == 1 else share
        self.steps = -(-share // self.band)
        self._ring = np.empty(n * 4 * (width + 2) * max_c, np.float32)
        self._d = np.empty(n * self.band * width * max_c, np.float32)

    def buffers(self, c: int) -> tuple[np.ndarray, np.ndarray]:
        """Contiguous (n, 4, W + 2, c) rings and (n, band, W, c) depthwise rows for width c."""
        n, w = self.n, self.width
        rings = self._ring[: n * 4 * (w + 2) * c].reshape(n, 4, w + 2, c)
        d = self._d[: n * self.band * w * c].reshape(n, self.band, w, c)
        return rings, d

    def shares(self, step: int) -> list[tuple[int, int, int]]:
        """(thread, r0, r1) of band ``step``, for the shares that still have rows."""
        r0 = self.starts[:-1] + step * self.band
        r1 = np.minimum(r0 + self.band, self.starts[1:])
        return [(t, int(a), int(b)) for t, (a, b) in enumerate(zip(r0, r1)) if a < b]

    def run(self, x, c0, c, s, b, k, rings, d, step: int) -> None:
        """Band ``step`` of depthwise(BN + ReLU(x[..., c0:c0 + c])) of every share into ``d``."""
        if self.n > 1:
            nb.set_num_threads(min(self.n, nb.config.NUMBA_NUM_THREADS))
            separable_bands_parallel(x, c0, c, s, b, k, rings, d, self.starts, step, self.band)
        else:
            separable_bands_serial(x, c0, c, s, b, k, rings, d, self.starts, step, self.band)
