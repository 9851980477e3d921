"""Fast CPU inference for a trained DBLiDARNet (eval mode only): same outputs, fewer passes.

What the plain module spends its time on, at 64x512: page faults of its fresh activations (with
glibc's default malloc, ~480,000 a call), NCHW depthwise convolutions (db_4, db_5), the dense
blocks' repeated ``torch.cat`` copies, and separate BatchNorm and ReLU passes per dense layer.
This runner, built once from a module's weights:

- keeps every feature map channels-last (NHWC), where oneDNN's convolutions are several times
  faster on CPU than NCHW;
- gives each dense block one NHWC buffer for its whole stack, kept between calls for the last
  input size (no page faults): the block input is written into the first channels, every layer
  writes its 16 new maps into the next slice, so nothing is concatenated; a decoder block's
  buffer takes the up-convolution output, then the skip stack, whose encoder block works inside
  it, so skips are never copied;
- with ``kernels="numba"`` (``kernels.py``; the segmenter's ``backend="fast-numba"``): a standard
  dense layer is one fused BN + ReLU pass into a scratch buffer, the oneDNN 3x3 convolution with the layer's own
  weights, and a store of the new maps; a depth-separable layer (db_4, db_5) is one fused
  BN + ReLU + 3x3 depthwise pass over row bands that stay in cache, each band multiplied by the
  pointwise weights (``torch.addmm``) while hot; max-pools write straight into the next block's
  buffer and the final 1x1 conv is one product on the stack's channels;
- with ``kernels="torch"`` (the default, torch ops only; faster on a quiet machine): each layer's
  BatchNorm and ReLU become one per-channel clamp with the BN scale folded into the conv weights
  (see ``_Layer``); a depth-separable layer (db_4, db_5) runs a band of ``BAND_ROWS`` rows at a
  time (BN + ReLU of the band, its depthwise convolution and the pointwise product while it is
  in cache; the float32 default), or folded into one 3x3 convolution (``fold_depthwise=True``;
  what bfloat16 runs, whose depthwise convolutions are slow);
- runs under ``torch.inference_mode``; dropout is the identity in eval mode and is skipped.

Outputs match the plain module to float32 rounding (the tests and ``scripts/bench_dblidarnet.py``
check the largest absolute difference). A runner is not thread-safe (it reuses its buffers).

Long because: the runner's layers, blocks and buffer plan are one data structure built from one
module's weights; split across files, each piece would need the others' buffer layout.
"""
from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from dtsbench.segmenters.dblidarnet.net import DBLiDARNet, DenseBlock

_CL = torch.channels_last

PRECISIONS = {"float32": torch.float32, "bfloat16": torch.bfloat16}
"""Convolution precisions: float32 (the default: outputs equal the module's to float rounding)
or bfloat16 (opt-in: the dense-block buffers and the convolutions in bfloat16, with float32
accumulation, bias and border terms; oneDNN runs them on AMX / AVX512-BF16 units where the CPU
has them; outputs then differ from the module's by up to about 1e-2 relative, see
``scripts/bench_dblidarnet.py`` for the measured difference and argmax agreement)."""


def _bn_affine(bn: torch.nn.BatchNorm2d) -> tuple[torch.Tensor, torch.Tensor]:
    inv = torch.rsqrt(bn.running_var.double() + bn.eps)
    w = bn.weight.double() if bn.weight is not None else torch.ones_like(inv)
    b = bn.bias.double() if bn.bias is not None else torch.zeros_like(inv)
    scale = w * inv
    shift = b - bn.running_mean.double() * scale
    return scale.float().contiguous(), shift.float().contiguous()


class _Layer:
    """One dense layer, BN and ReLU folded into one clamp and the convolution.

    With the eval BN as ``scale * x + shift``, the conv input is ``z = relu(scale * x + shift)``.
    Per channel ``z = scale * y + d`` where ``y = clamp(x, lo, hi)`` (``lo = -shift/scale`` for
    scale > 0, ``hi = -shift/scale`` for scale < 0, ``y = 0`` for scale == 0) and ``d = shift``
    (``relu(shift)`` for scale == 0). So ``conv(z) = conv_{W*scale}(y) + conv_W(d)``: the scale
    goes into the weights, and ``conv_W(d)`` of the constant image ``d`` (zero-padded at the
    border like the real input) is a per-output constant inside the image plus a correction on
    the border rows and columns, both computed once per image size. One pass over the stack
    (the clamp) instead of an affine pass and a ReLU pass.
    """

    def __init__(self, layer, banded: bool, dtype: torch.dtype = torch.float32):
        self.dtype = dtype
        scale, shift = _bn_affine(layer.norm)
        self.banded = None
        if layer.depth_separable and banded:
            # BN + ReLU, depthwise and pointwise as the module has them, run band by band
            self.c = scale.numel()
            self.banded = (scale, shift,
                           layer.depthwise.weight.detach().float().contiguous(memory_format=_CL),
                           layer.pointwise.weight.detach().float()[:, :, 0, 0].t().contiguous(),
                           layer.pointwise.bias.detach().float().contiguous())
            return
        s, b = scale.double(), shift.double()
        self.c = s.numel()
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
                borders = (e[:, 0, :].float(), e[:, -1, :].float(),
                           e[:, 1:-1, 0].float(), e[:, 1:-1, -1].float())
                self._const[key] = (inner.float(), borders, None)
            else:
                self._const[key] = (None, None, full.float())
        return self._const[key]

    def conv(self, y: torch.Tensor) -> torch.Tensor:
        """The layer's new maps (B, g, H, W) from the clamped stack ``y`` (channels-last)."""
        h, w = y.shape[-2:]
        bias, borders, full = self.constant(h, w)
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
"""Output rows a band of the banded depth-separable layers (the float32 default). On the 2-core
development machine (shipped weights, 64x512, one interleaved run) the banded layers make the
whole runner 5-10 % faster than folded 3x3 convolutions and whole-image depthwise + pointwise
passes (one thread 416 vs 446 ms, two threads 240 vs 257 ms); on one db_5 layer 4 rows a band
were faster on one thread and slower on two, 2 and 16 rows slower on both."""


class _FusedLayer:
    """One dense layer for the numba kernels: its BN as (s, b), its convolution unchanged.

    Standard: ``z = bn_relu(x)`` in one pass into a scratch buffer, then the oneDNN 3x3 conv of
    ``z`` with the layer's own weights and bias (zero padding of ``z`` is exactly the module's).
    Depth-separable: the 3x3 depthwise taps as (9, c) for ``separable_bands`` and the pointwise
    weights as a (c, g) matrix for one product a band.
    """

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
            self.weight = layer.conv.weight.detach().float().contiguous(memory_format=_CL)
            self.bias = layer.conv.bias.detach().float().contiguous()


class _Block:
    def __init__(self, block: DenseBlock, banded: bool, dtype: torch.dtype = torch.float32,
                 kernels: str = "torch"):
        self.cin = block.in_channels
        self.g = block.growth
        self.new_only = block.new_only
        self.kernels = kernels
        if kernels == "numba":
            self.layers = [_FusedLayer(l) for l in block.layers]
            self.ctot = self.cin + len(self.layers) * self.g
            self._passes: dict = {}
            return
        self.layers = [_Layer(l, banded, dtype) for l in block.layers]
        self.ctot = self.cin + len(self.layers) * self.g

    def run(self, parent: torch.Tensor, off: int, scratch: torch.Tensor) -> torch.Tensor:
        """Run the block on the stack ``parent[..., off:off + ctot]`` of a contiguous
        (B, H, W, P) buffer, whose first ``cin`` channels hold the block input.

        Returns the block output as an NCHW-shaped, channels-last-strided view of ``parent``.
        """
        if self.kernels == "numba":
            self._run_fused(parent, off, scratch)
        else:
            buf = parent[..., off:off + self.ctot]
            b, h, w, _ = buf.shape
            c = self.cin
            for layer in self.layers:
                if layer.banded is not None:
                    self._banded(layer, buf, c, scratch)
                    c += self.g
                    continue
                s = scratch[: b * h * w * c].view(b, h, w, c)
                torch.clamp(buf[..., :c], layer.lo, layer.hi, out=s)
                y = layer.conv(s.permute(0, 3, 1, 2))             # (B, g, H, W) channels-last
                buf[..., c:c + self.g].copy_(y.permute(0, 2, 3, 1))
                c += self.g
        first = off + (self.cin if self.new_only else 0)
        return parent[..., first:off + self.ctot].permute(0, 3, 1, 2)

    def _banded(self, layer: "_Layer", buf: torch.Tensor, c: int, scratch: torch.Tensor) -> None:
        """One depth-separable layer a band of ``BAND_ROWS`` output rows at a time: BN + ReLU of
        the band's rows and their neighbours (zero rows beyond the image: the module's padding),
        the 3x3 depthwise convolution of those, the 1x1 pointwise product, all while the band is
        in cache; then the new maps into the stack."""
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
            x = img.numpy()
            c = self.cin
            for layer in self.layers:
                if layer.separable:
                    self._separable(layer, img, x, off, c, n)
                else:
                    z = scratch[: h * w * c].view(1, h, w, c)
                    _kern.bn_relu(x, off, c, layer.s, layer.b, z[0].numpy())
                    y = F.conv2d(z.permute(0, 3, 1, 2), layer.weight, layer.bias, padding=1)
                    _kern.put_rows(y[0].permute(1, 2, 0).reshape(h * w, self.g).numpy(), x, 0, h,
                                   off + c)
                c += self.g

    def _separable(self, layer: _FusedLayer, img: torch.Tensor, x: np.ndarray, off: int, c: int,
                   n: int) -> None:
        """One depth-separable layer: depthwise bands from the kernel, pointwise by addmm."""
        _kern = numba_kernels()
        h, w, _ = img.shape
        key = (h, w, n)
        sp = self._passes.get(key)
        if sp is None:
            sp = self._passes[key] = _kern.SeparablePass(h, w, self.ctot, n)
        rings, d = sp.buffers(c)
        d_t = torch.from_numpy(d).view(-1, c)
        out = torch.empty(d_t.shape[0], self.g)
        rows_per = sp.band * w
        out_np = out.numpy()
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
"""Dense-layer kernels of ``FastDBLiDARNet``: "torch" (the default: torch ops only, a per-channel
clamp with BN folded into the weights, see ``_Layer``) or "numba" (fused BN + ReLU passes and a
fused depth-separable pass, ``kernels.py``)."""


class FastDBLiDARNet:
    """Eval-mode CPU runner of a DBLiDARNet's weights: ``runner(x) -> logits`` like ``model(x)``.

    ``fold_depthwise`` (torch kernels): True runs each depth-separable layer as one 3x3
    convolution, False band by band (``BAND_ROWS``); None (the default) is False in float32 and
    True in bfloat16. The runner copies the weights when built; rebuild it after changing the
    module.
    """

    def __init__(self, model: DBLiDARNet, fold_depthwise: bool | None = None,
                 precision: str = "float32", kernels: str = "torch"):
        if precision not in PRECISIONS:
            raise ValueError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
        if kernels not in KERNELS:
            raise ValueError(f"kernels must be one of {', '.join(KERNELS)}, got {kernels!r}")
        self.precision = precision
        self.dtype = dt = PRECISIONS[precision]
        if dt != torch.float32:
            fold_depthwise = True  # reduced-precision depthwise convs are slower than the folded ones
            kernels = "torch"      # the numba kernels are float32
        banded = not fold_depthwise
        if kernels == "numba":
            numba_kernels()        # fail here, in one line, rather than on the first call
        self.kernels = kernels
        self.config = cfg = model.config
        self.conv_0 = (model.conv_0.weight.detach().to(dt).contiguous(memory_format=_CL),
                       model.conv_0.bias.detach().float())
        self.conv_1 = (model.conv_1.weight.detach().to(dt).contiguous(memory_format=_CL),
                       model.conv_1.bias.detach().float())
        n_enc = len(cfg.encoder_layers)
        self.blocks = [_Block(getattr(model, f"db_{i}"), banded, dt, kernels)
                       for i in range(n_enc + len(cfg.decoder_layers))]
        self.td = []
        for i in range(cfg.num_pools):
            if cfg.downsample == "td":
                td = getattr(model, f"td_{i}")
                scale, shift = _bn_affine(td.norm)
                self.td.append((scale, shift, td.conv.weight.detach().float().contiguous(memory_format=_CL),
                                td.conv.bias.detach().float()))
            else:
                self.td.append(None)
        self.up = []
        for j in range(len(cfg.decoder_layers)):
            m = getattr(model, f"up_conv_{j}")
            self.up.append((m.weight.detach().to(dt).contiguous(memory_format=_CL),
                            m.bias.detach().float(), m.stride, m.padding, m.output_padding))
        self.conv_2 = (model.conv_2.weight.detach().float().contiguous(memory_format=_CL),
                       model.conv_2.bias.detach().float())
        self.conv_2_t = (model.conv_2.weight.detach().float()[:, :, 0, 0].t().contiguous(),
                         model.conv_2.bias.detach().float())
        self.num_classes = model.conv_2.out_channels
        self._scratch: torch.Tensor | None = None
        self._bufs: tuple | None = None

    def _conv(self, x: torch.Tensor, w: torch.Tensor, b: torch.Tensor, **kw) -> torch.Tensor:
        if self.dtype == torch.float32:
            return F.conv2d(x, w, b, **kw)
        out = F.conv2d(x.to(self.dtype), w, None, **kw).float()
        out += b[:, None, None]
        return out

    def _scratch_for(self, numel: int) -> torch.Tensor:
        if self._scratch is None or self._scratch.numel() < numel:
            self._scratch = torch.empty(numel, dtype=self.dtype)
        return self._scratch

    def _down(self, i: int, x: torch.Tensor) -> torch.Tensor:
        pool = self.config.pool
        td = self.td[i]
        if td is not None:
            scale, shift, w, b = td
            y = torch.addcmul(shift, x.permute(0, 2, 3, 1), scale).clamp_min_(0.0)
            x = F.conv2d(y.permute(0, 3, 1, 2), w, b)
        return F.max_pool2d(x, pool, stride=pool)

    def __call__(self, x: torch.Tensor) -> torch.Tensor:
        with torch.inference_mode():
            return self._forward(x)

    def _buffers(self, b: int, hh: int, ww: int) -> list[tuple[torch.Tensor, int]]:
        """(parent, channel offset) of every block's stack for a (b, hh, ww) padded input.

        A decoder block's buffer holds, in order, the up-convolution output, the skip stack and
        its new maps; the encoder block whose stack is that skip works inside it (offset = the
        up-convolution's channels), so skips are never copied. Kept for the last input size:
        fresh buffers of this size would cost a page fault per 4 KiB on every call.
        """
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

    def _forward(self, x: torch.Tensor) -> torch.Tensor:
        cfg = self.config
        x = x.float()
        h, w = x.shape[-2:]
        fh, fw = cfg.factor
        ph, pw = (-h) % fh, (-w) % fw
        if ph or pw:
            x = F.pad(x, (0, pw, 0, ph))
        x = x.contiguous(memory_format=_CL)
        b, _, hh, ww = x.shape
        max_c = max(blk.ctot for blk in self.blocks)
        scratch = self._scratch_for(b * hh * ww * max_c)
        bufs = self._buffers(b, hh, ww)

        x = self._conv(x, *self.conv_0, padding=1)
        x = self._conv(x, *self.conv_1, padding=1)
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
            if self.dtype == torch.float32:
                up = F.conv_transpose2d(x, wt, bias, stride=stride, padding=padding,
                                        output_padding=out_pad)
            else:
                up = F.conv_transpose2d(x.to(self.dtype), wt, None, stride=stride, padding=padding,
                                        output_padding=out_pad).float()
                up += bias[:, None, None]
            blk = self.blocks[n_enc + j]
            parent, off = bufs[n_enc + j]
            self._place(up, parent, off)
            x = blk.run(parent, off, scratch)
        if self.kernels == "numba":
            # the 1x1 conv_2 as one product straight from the (strided) stack channels
            parent, off = bufs[-1]
            blk = self.blocks[-1]
            flat = parent[..., off + blk.cin:off + blk.ctot].reshape(-1, blk.ctot - blk.cin)
            x = torch.addmm(self.conv_2_t[1], flat, self.conv_2_t[0])
            x = x.view(b, hh, ww, -1).permute(0, 3, 1, 2)
        else:
            x = F.conv2d(x.float(), *self.conv_2)
        if ph or pw:
            x = x[..., :h, :w]
        return x.contiguous()
