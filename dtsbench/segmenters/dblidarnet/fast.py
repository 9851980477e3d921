"""Fast CPU inference for a trained DBLiDARNet (eval mode only): the module's outputs, fewer passes.

Built once from a module's weights, the runner keeps every map channels-last and gives each dense
block one NHWC buffer for its whole stack, kept for the last input size (no page faults): layers
write their new maps into the next channels, and a decoder block's buffer holds the skip stack its
encoder block works inside. Dense layers run with ``kernels="torch"`` (default; BN + ReLU as one
clamp, depth-separable layers band by band or folded into one 3x3 conv) or ``kernels="numba"``
(``kernels.py``). Outputs equal the module's to float32 rounding; a runner is not thread-safe.
"""
from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from dtsbench.segmenters.dblidarnet.net import DBLiDARNet, DenseBlock

_CL = torch.channels_last

PRECISIONS = {"float32": torch.float32, "bfloat16": torch.bfloat16}
"""Convolution precisions: float32 (the default) or bfloat16 (opt-in: buffers and convolutions in
bfloat16 with float32 accumulation, bias and border terms; outputs within about 1e-2 relative)."""


def _bn_affine(bn: torch.nn.BatchNorm2d) -> tuple[torch.Tensor, torch.Tensor]:
    inv = torch.rsqrt(bn.running_var.double() + bn.eps)
    w = bn.weight.double() if bn.weight is not None else torch.ones_like(inv)
    b = bn.bias.double() if bn.bias is not None else torch.zeros_like(inv)
    scale = w * inv
    shift = b - bn.running_mean.double() * scale
    return scale.float().contiguous(), shift.float().contiguous()


def _wb(m, dtype: torch.dtype = torch.float32) -> tuple[torch.Tensor, torch.Tensor]:
    """A convolution's (weight in ``dtype``, channels-last; bias in float32)."""
    return m.weight.detach().to(dtype).contiguous(memory_format=_CL), m.bias.detach().float()


class _Layer:
    """One dense layer, BN and ReLU folded into one clamp and the convolution: per channel
    ``z = relu(scale * x + shift) = scale * y + d`` with ``y = clamp(x, lo, hi)`` (``lo`` or ``hi``
    = -shift/scale by the sign of scale, d = shift; y = 0 and d = relu(shift) where scale is 0), so
    ``conv(z) = conv_{W*scale}(y) + conv_W(d)``: the scale goes into the weights, and ``conv_W`` of
    the constant image d (zero-padded like the input) is a constant inside the image plus border
    corrections, computed once per image size."""

    def __init__(self, layer, banded: bool, dtype: torch.dtype = torch.float32):
        self.dtype = dtype
        scale, shift = _bn_affine(layer.norm)
        self.banded = None
        if layer.depth_separable and banded:
            # BN + ReLU, depthwise and pointwise as the module has them, run band by band
            self.banded = (scale, shift,
                           layer.depthwise.weight.detach().float().contiguous(memory_format=_CL),
                           layer.pointwise.weight.detach().float()[:, :, 0, 0].t().contiguous(),
                           layer.pointwise.bias.detach().float().contiguous())
            return
        s, b = scale.double(), shift.double()
        inf = torch.tensor(float("inf"), dtype=torch.float64)
        thr = torch.where(s != 0, -b / torch.where(s != 0, s, torch.ones_like(s)), torch.zeros_like(s))
        self.lo = torch.where(s > 0, thr, torch.where(s < 0, -inf, torch.zeros_like(s))).to(dtype)
        self.hi = torch.where(s < 0, thr, torch.where(s > 0, inf, torch.zeros_like(s))).to(dtype)
        self.d = torch.where(s != 0, b, b.clamp_min(0.0))
        if layer.depth_separable:
            dw = layer.depthwise.weight.detach().double()          # (c, 1, 3, 3)
            pw = layer.pointwise.weight.detach().double()           # (g, c, 1, 1)
            self.bias64 = layer.pointwise.bias.detach().double()
            self.w64 = pw[:, :, 0, 0, None, None] * dw[:, 0][None]  # the same map as one 3x3 conv
        else:
            self.w64 = layer.conv.weight.detach().double()
            self.bias64 = layer.conv.bias.detach().double()
        self.weight = (self.w64 * s[None, :, None, None]).to(dtype).contiguous(memory_format=_CL)
        self._const: dict[tuple[int, int], tuple] = {}

    def constant(self, h: int, w: int):
        """(bias, borders) for an h x w input: conv_W(d) + conv bias = bias inside the image,
        plus ``borders`` corrections (rows 0 / -1, columns 0 / -1)."""
        key = (h, w)
        if key not in self._const:
            # conv_W of a constant image: per tap the weights contracted with d (g, 3, 3),
            # summed over the taps that land inside the image (a one-channel convolution).
            taps = torch.einsum("ojkl,j->okl", self.w64, self.d)
            ones = torch.ones(1, 1, h, w, dtype=torch.float64)
            full = F.conv2d(ones, taps[:, None], self.bias64, padding=1)[0]  # (g, h, w)
            if h >= 3 and w >= 3:
                inner = full[:, h // 2, w // 2].clone()
                e = full - inner[:, None, None]
                borders = (e[:, 0, :].float(), e[:, -1, :].float(), e[:, 1:-1, 0].float(), e[:, 1:-1, -1].float())
                self._const[key] = (inner.float(), borders, None)
            else:
                self._const[key] = (None, None, full.float())
        return self._const[key]

    def conv(self, y: torch.Tensor) -> torch.Tensor:
        """The layer's new maps (B, g, H, W) from the clamped stack ``y`` (channels-last)."""
        bias, borders, full = self.constant(*y.shape[-2:])
        if self.dtype != torch.float32:
            # reduced-precision convolution (oneDNN / AMX), bias and border terms in float32
            out = F.conv2d(y, self.weight, None, padding=1).float()
            if bias is not None:
                out += bias[:, None, None]
        else:
            out = F.conv2d(y, self.weight, bias, padding=1)
        if full is not None:
            out += full
        else:
            top, bottom, left, right = borders
            out[:, :, 0, :] += top
            out[:, :, -1, :] += bottom
            out[:, :, 1:-1, 0] += left
            out[:, :, 1:-1, -1] += right
        return out


BAND_ROWS = 8
"""Output rows a band of the banded depth-separable layers (float32; measured fastest)."""


class _FusedLayer:
    """One dense layer for the numba kernels: its BN as (s, b); a standard layer's 3x3 conv as it
    is (it reads ``bn_relu``'s output, zero-padded like the module's), a depth-separable layer's
    depthwise taps as (9, c) for ``separable_bands`` and pointwise weights as a (c, g) matrix."""

    def __init__(self, layer):
        scale, shift = _bn_affine(layer.norm)
        self.c = scale.numel()
        self.s, self.b = scale.detach().numpy(), shift.detach().numpy()
        self.separable = layer.depth_separable
        if self.separable:
            dw = layer.depthwise.weight.detach().float()[:, 0]        # (c, 3, 3)
            self.taps = np.ascontiguousarray(dw.reshape(self.c, 9).t().numpy())
            self.pw_t = layer.pointwise.weight.detach().float()[:, :, 0, 0].t().contiguous()
            self.bias = layer.pointwise.bias.detach().float().contiguous()
        else:
            self.weight, self.bias = _wb(layer.conv)


class _Block:
    def __init__(self, block: DenseBlock, banded: bool, dtype: torch.dtype = torch.float32, kernels: str = "torch"):
        self.cin, self.g, self.new_only, self.kernels = block.in_channels, block.growth, block.new_only, kernels
        if kernels == "numba":
            self.layers = [_FusedLayer(l) for l in block.layers]
            self._passes: dict = {}
        else:
            self.layers = [_Layer(l, banded, dtype) for l in block.layers]
        self.ctot = self.cin + len(self.layers) * self.g

    def run(self, parent: torch.Tensor, off: int, scratch: torch.Tensor) -> torch.Tensor:
        """Run the block on the stack ``parent[..., off:off + ctot]`` of a contiguous (B, H, W, P)
        buffer whose first ``cin`` channels hold the block input; its output as an NCHW-shaped,
        channels-last-strided view of ``parent``."""
        if self.kernels == "numba":
            self._run_fused(parent, off, scratch)
        else:
            buf = parent[..., off:off + self.ctot]
            b, h, w, _ = buf.shape
            c = self.cin
            for layer in self.layers:
                if layer.banded is not None:
                    self._banded(layer, buf, c, scratch)
                else:
                    s = scratch[: b * h * w * c].view(b, h, w, c)
                    torch.clamp(buf[..., :c], layer.lo, layer.hi, out=s)
                    y = layer.conv(s.permute(0, 3, 1, 2))             # (B, g, H, W) channels-last
                    buf[..., c:c + self.g].copy_(y.permute(0, 2, 3, 1))
                c += self.g
        return parent[..., off + (self.cin if self.new_only else 0):off + self.ctot].permute(0, 3, 1, 2)

    def _banded(self, layer: "_Layer", buf: torch.Tensor, c: int, scratch: torch.Tensor) -> None:
        """One depth-separable layer a band of ``BAND_ROWS`` output rows at a time: BN + ReLU of
        the band's rows and their neighbours (zero rows beyond the image), the depthwise and the
        pointwise convolution while the band is in cache, then the new maps into the stack."""
        scale, shift, dw, pw_t, pw_b = layer.banded
        b, h, w, _ = buf.shape
        rows = min(BAND_ROWS, h)
        band = scratch[: b * (rows + 2) * w * c].view(b, rows + 2, w, c)
        for r0 in range(0, h, rows):
            r1 = min(r0 + rows, h)
            a, e = max(r0 - 1, 0), min(r1 + 1, h)
            top = 1 if r0 == 0 else 0                  # band row of image row a
            z = band[:, top:top + e - a]
            torch.addcmul(shift, buf[:, a:e, :, :c], scale, out=z)
            z.clamp_min_(0.0)
            if r0 == 0:
                band[:, 0].zero_()
            if r1 == h:
                band[:, top + e - a].zero_()
            n = r1 - r0
            d = F.conv2d(band[:, :n + 2].permute(0, 3, 1, 2), dw, None, padding=(0, 1), groups=c)
            out = torch.addmm(pw_b, d.permute(0, 2, 3, 1).reshape(-1, c), pw_t)
            buf[:, r0:r1, :, c:c + self.g].copy_(out.view(b, n, w, self.g))

    def _run_fused(self, parent: torch.Tensor, off: int, scratch: torch.Tensor) -> None:
        """``run`` with the numba kernels (``kernels.py``), image by image."""
        b, h, w, _ = parent.shape
        _kern = numba_kernels()
        n = _kern.threads()
        for i in range(b):
            img = parent[i]
            x, c = img.numpy(), self.cin
            for layer in self.layers:
                if layer.separable:
                    self._separable(layer, img, x, off, c, n)
                else:
                    z = scratch[: h * w * c].view(1, h, w, c)
                    _kern.bn_relu(x, off, c, layer.s, layer.b, z[0].numpy())
                    y = F.conv2d(z.permute(0, 3, 1, 2), layer.weight, layer.bias, padding=1)
                    _kern.put_rows(y[0].permute(1, 2, 0).reshape(h * w, self.g).numpy(), x, 0, h, off + c)
                c += self.g

    def _separable(self, layer: _FusedLayer, img: torch.Tensor, x: np.ndarray, off: int, c: int, n: int) -> None:
        """One depth-separable layer: depthwise bands from the kernel, pointwise by addmm."""
        _kern = numba_kernels()
        h, w, _ = img.shape
        sp = self._passes.get((h, w, n))
        if sp is None:
            sp = self._passes[(h, w, n)] = _kern.SeparablePass(h, w, self.ctot, n)
        rings, d = sp.buffers(c)
        d_t = torch.from_numpy(d).view(-1, c)
        out = torch.empty(d_t.shape[0], self.g)
        rows_per, out_np = sp.band * w, out.numpy()
        for step in range(sp.steps):
            sp.run(x, off, c, layer.s, layer.b, layer.taps, rings, d, step)
            torch.addmm(layer.bias, d_t, layer.pw_t, out=out)
            for t, r0, r1 in sp.shares(step):
                _kern.put_rows(out_np[t * rows_per:], x, r0, r1, off + c)


def numba_kernels():
    """The numba kernels (``kernels.py``), or ImportError with one line saying why (no numba)."""
    try:
        from dtsbench.segmenters.dblidarnet import kernels
    except ImportError as exc:
        raise ImportError(f"the numba kernels need numba ({exc}); pip install numba, "
                          "or use kernels='torch'") from None
    return kernels


KERNELS = ("numba", "torch")
"""Dense-layer kernels of ``FastDBLiDARNet`` (the module's docstring); "torch" is the default."""


class FastDBLiDARNet:
    """Eval-mode CPU runner of a DBLiDARNet's weights (copied when built): ``runner(x) -> logits``
    like ``model(x)``. ``fold_depthwise`` (torch kernels): True runs each depth-separable layer as
    one 3x3 convolution, False band by band; None (the default) is False in float32, True in bfloat16."""

    def __init__(self, model: DBLiDARNet, fold_depthwise: bool | None = None,
                 precision: str = "float32", kernels: str = "torch"):
        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
        if kernels not in KERNELS:
            raise ValueError(f"kernels must be one of {', '.join(KERNELS)}, got {kernels!r}")
        self.dtype = dt = PRECISIONS[precision]
        if dt != torch.float32:
            fold_depthwise = True  # reduced-precision depthwise convs are slower than the folded ones
            kernels = "torch"      # the numba kernels are float32
        banded = not fold_depthwise
        if kernels == "numba":
            numba_kernels()        # fail here, in one line, rather than on the first call
        self.kernels = kernels
        self.config = cfg = model.config
        self.conv_0, self.conv_1 = _wb(model.conv_0, dt), _wb(model.conv_1, dt)
        self.blocks = [_Block(getattr(model, f"db_{i}"), banded, dt, kernels)
                       for i in range(len(cfg.encoder_layers) + len(cfg.decoder_layers))]
        tds = [getattr(model, f"td_{i}") if cfg.downsample == "td" else None for i in range(cfg.num_pools)]
        self.td = [None if td is None else (*_bn_affine(td.norm), *_wb(td.conv)) for td in tds]
        ups = [getattr(model, f"up_conv_{j}") for j in range(len(cfg.decoder_layers))]
        self.up = [(*_wb(m, dt), m.stride, m.padding, m.output_padding) for m in ups]
        self.conv_2 = _wb(model.conv_2)
        self.conv_2_t = (model.conv_2.weight.detach().float()[:, :, 0, 0].t().contiguous(),
                         model.conv_2.bias.detach().float())
        self._scratch: torch.Tensor | None = None
        self._bufs: tuple | None = None

    def _conv(self, x: torch.Tensor, w: torch.Tensor, b: torch.Tensor, conv=F.conv2d, **kw) -> torch.Tensor:
        """``conv`` in the runner's precision, its bias added in float32."""
        if self.dtype == torch.float32:
            return conv(x, w, b, **kw)
        out = conv(x.to(self.dtype), w, None, **kw).float()
        out += b[:, None, None]
        return out

    def _down(self, i: int, x: torch.Tensor) -> torch.Tensor:
        pool, td = self.config.pool, self.td[i]
        if td is not None:
            scale, shift, w, b = td
            y = torch.addcmul(shift, x.permute(0, 2, 3, 1), scale).clamp_min_(0.0)
            x = F.conv2d(y.permute(0, 3, 1, 2), w, b)
        return F.max_pool2d(x, pool, stride=pool)

    def _buffers(self, b: int, hh: int, ww: int) -> list[tuple[torch.Tensor, int]]:
        """(parent, channel offset) of every block's stack for a (b, hh, ww) padded input: a decoder
        block's buffer holds the up-convolution output, the skip stack (its encoder block works
        inside it) and its new maps. Kept for the last input size (fresh ones page-fault)."""
        key = (b, hh, ww)
        if self._bufs is not None and self._bufs[0] == key:
            return self._bufs[1]
        self._bufs = None
        cfg = self.config
        n_enc = len(cfg.encoder_layers)
        sizes = [(hh // cfg.pool[0] ** min(i, cfg.num_pools), ww // cfg.pool[1] ** min(i, cfg.num_pools))
                 for i in range(n_enc)]
        out: list = [None] * len(self.blocks)
        for j in range(len(cfg.decoder_layers)):
            i = cfg.num_pools - 1 - j
            blk = self.blocks[n_enc + j]
            parent = torch.empty(b, *sizes[i], blk.ctot, dtype=self.dtype)
            out[n_enc + j] = (parent, 0)
            out[i] = (parent, self.up[j][0].shape[1])
        for i in range(n_enc):
            if out[i] is None:
                out[i] = (torch.empty(b, *sizes[i], self.blocks[i].ctot, dtype=self.dtype), 0)
        self._bufs = (key, out)
        return out

    def _place(self, x: torch.Tensor, parent: torch.Tensor, off: int) -> None:
        """parent[..., off:off + C] = the (B, C, H, W) maps x (a block input)."""
        c = x.shape[1]
        if self.kernels != "numba":
            parent[..., off:off + c].copy_(x.permute(0, 2, 3, 1))
            return
        put = numba_kernels().put_rows
        for k in range(x.shape[0]):
            rows = x[k].permute(1, 2, 0).reshape(-1, c)  # a view when x is channels-last
            put(rows.numpy(), parent[k].numpy(), 0, parent.shape[1], off)

    @torch.inference_mode()
    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        cfg = self.config
        x = x.float()
        h, w = x.shape[-2:]
        fh, fw = cfg.factor
        ph, pw = (-h) % fh, (-w) % fw
        if ph or pw:
            x = F.pad(x, (0, pw, 0, ph))
        x = x.contiguous(memory_format=_CL)
        b, _, hh, ww = x.shape
        need = b * hh * ww * max(blk.ctot for blk in self.blocks)
        if self._scratch is None or self._scratch.numel() < need:
            self._scratch = torch.empty(need, dtype=self.dtype)
        scratch = self._scratch
        bufs = self._buffers(b, hh, ww)
        x = self._conv(self._conv(x, *self.conv_0, padding=1), *self.conv_1, padding=1)
        n_enc = len(cfg.encoder_layers)
        for i in range(n_enc):
            blk = self.blocks[i]
            parent, off = bufs[i]
            if x is not None:
                self._place(x, parent, off)
            x = blk.run(parent, off, scratch)
            if i < cfg.num_pools:
                if self.kernels == "numba" and cfg.downsample == "maxpool":
                    _kern = numba_kernels()
                    nxt, noff = bufs[i + 1]
                    for k in range(b):
                        _kern.max_pool(parent[k].numpy(), off, blk.ctot, cfg.pool, nxt[k].numpy(), noff)
                    x = None  # already in the next block's buffer
                else:
                    x = self._down(i, x)
        for j in range(len(cfg.decoder_layers)):
            wt, bias, stride, padding, out_pad = self.up[j]
            up = self._conv(x, wt, bias, F.conv_transpose2d, stride=stride, padding=padding, output_padding=out_pad)
            blk = self.blocks[n_enc + j]
            parent, off = bufs[n_enc + j]
            self._place(up, parent, off)
            x = blk.run(parent, off, scratch)
        if self.kernels == "numba":
            # the 1x1 conv_2 as one product straight from the (strided) stack channels
            (parent, off), blk = bufs[-1], self.blocks[-1]
            flat = parent[..., off + blk.cin:off + blk.ctot].reshape(-1, blk.ctot - blk.cin)
            x = torch.addmm(self.conv_2_t[1], flat, self.conv_2_t[0])
            x = x.view(b, hh, ww, -1).permute(0, 3, 1, 2)
        else:
            x = F.conv2d(x.float(), *self.conv_2)
        if ph or pw:
            x = x[..., :h, :w]
        return x.contiguous()
