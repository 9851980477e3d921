"""Fast CPU inference for a trained DBLiDARNet (eval mode only): same outputs, fewer copies.

What the plain module spends its time on, at 64x512 on 2 cores: NCHW depthwise convolutions
(db_4, db_5), the dense blocks' repeated ``torch.cat`` copies, and a separate BatchNorm and ReLU
pass per dense layer. This runner, built once from a module's weights:

- keeps every feature map channels-last (NHWC), where oneDNN's convolutions are several times
  faster on CPU than NCHW, depthwise ones above all;
- gives each dense block one preallocated NHWC buffer for its whole stack: the block input is
  written into the first channels, every layer writes its 16 new maps into the next slice, so
  nothing is concatenated; a decoder block's buffer takes the up-convolution output and the skip
  stack directly, and the encoder's skip stacks are simply kept buffers;
- folds each layer's BatchNorm and ReLU into one per-channel clamp, written straight into a
  scratch buffer, and the BN scale into the layer's conv weights (see ``_Layer``): one pass over
  the stack per layer instead of a BN pass and a ReLU pass. (Each layer has its own BN of the
  shared stack, so this cannot be done once per channel for all consumers);
- folds a depth-separable pair (3x3 depthwise without bias, then 1x1 pointwise with bias) into
  one ordinary 3x3 convolution with weights ``pointwise[o, j] * depthwise[j]`` where that is
  faster (``fold_depthwise``): mathematically the same map, computed in one oneDNN call;
- runs under ``torch.inference_mode``; dropout is the identity in eval mode and is skipped.

Outputs match the plain module to float32 rounding (the tests and ``scripts/bench_dblidarnet.py``
check the largest absolute difference).
"""
from __future__ import annotations

import torch
import torch.nn.functional as F

from dtsbench.segmenters.dblidarnet_net import DBLiDARNet, DenseBlock

_CL = torch.channels_last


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

    def __init__(self, layer, fold_depthwise: bool):
        scale, shift = _bn_affine(layer.norm)
        s, b = scale.double(), shift.double()
        self.c = c = s.numel()
        inf = torch.tensor(float("inf"), dtype=torch.float64)
        thr = torch.where(s != 0, -b / torch.where(s != 0, s, torch.ones_like(s)), torch.zeros_like(s))
        self.lo = torch.where(s > 0, thr, torch.where(s < 0, -inf, torch.zeros_like(s))).float()
        self.hi = torch.where(s < 0, thr, torch.where(s > 0, inf, torch.zeros_like(s))).float()
        self.d = torch.where(s != 0, b, b.clamp_min(0.0))
        self.separable = None
        if layer.depth_separable:
            dw = layer.depthwise.weight.detach().double()          # (c, 1, 3, 3)
            pw = layer.pointwise.weight.detach().double()           # (g, c, 1, 1)
            self.bias64 = layer.pointwise.bias.detach().double()
            self.w64 = pw[:, :, 0, 0, None, None] * dw[:, 0][None]  # the same map as one 3x3 conv
            if not fold_depthwise:
                self.separable = ((dw * s[:, None, None, None]).float().contiguous(memory_format=_CL),
                                  pw.float().contiguous(memory_format=_CL))
        else:
            self.w64 = layer.conv.weight.detach().double()
            self.bias64 = layer.conv.bias.detach().double()
        self.weight = (self.w64 * s[None, :, None, None]).float().contiguous(memory_format=_CL)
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
        if self.separable is None:
            out = F.conv2d(y, self.weight, bias, padding=1)
        else:
            dw, pw = self.separable
            out = F.conv2d(F.conv2d(y, dw, None, padding=1, groups=self.c), pw, bias)
        if full is not None:
            out += full
        else:
            top, bottom, left, right = borders
            out[:, :, 0, :] += top
            out[:, :, -1, :] += bottom
            out[:, :, 1:-1, 0] += left
            out[:, :, 1:-1, -1] += right
        return out


class _Block:
    def __init__(self, block: DenseBlock, fold_depthwise: bool):
        self.cin = block.in_channels
        self.g = block.growth
        self.new_only = block.new_only
        self.layers = [_Layer(l, fold_depthwise) for l in block.layers]
        self.ctot = self.cin + len(self.layers) * self.g

    def run(self, buf: torch.Tensor, scratch: torch.Tensor) -> torch.Tensor:
        """``buf`` (B, H, W, ctot) holds the block input in its first ``cin`` channels.

        Returns the block output as an NCHW-shaped, channels-last-strided view of ``buf``.
        """
        b, h, w, _ = buf.shape
        c = self.cin
        for layer in self.layers:
            s = scratch[: b * h * w * c].view(b, h, w, c)
            torch.clamp(buf[..., :c], layer.lo, layer.hi, out=s)
            y = layer.conv(s.permute(0, 3, 1, 2))             # (B, g, H, W) channels-last
            buf[..., c:c + self.g].copy_(y.permute(0, 2, 3, 1))
            c += self.g
        out = buf[..., self.cin:] if self.new_only else buf
        return out.permute(0, 3, 1, 2)


class FastDBLiDARNet:
    """Eval-mode CPU runner of a DBLiDARNet's weights: ``runner(x) -> logits`` like ``model(x)``.

    The runner copies the weights when built; rebuild it after changing the module.
    """

    def __init__(self, model: DBLiDARNet, fold_depthwise: bool = True):
        self.config = cfg = model.config
        self.conv_0 = (model.conv_0.weight.detach().float().contiguous(memory_format=_CL),
                       model.conv_0.bias.detach().float())
        self.conv_1 = (model.conv_1.weight.detach().float().contiguous(memory_format=_CL),
                       model.conv_1.bias.detach().float())
        n_enc = len(cfg.encoder_layers)
        self.blocks = [_Block(getattr(model, f"db_{i}"), fold_depthwise)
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
            self.up.append((m.weight.detach().float().contiguous(memory_format=_CL),
                            m.bias.detach().float(), m.stride, m.padding, m.output_padding))
        self.conv_2 = (model.conv_2.weight.detach().float().contiguous(memory_format=_CL),
                       model.conv_2.bias.detach().float())
        self.num_classes = model.conv_2.out_channels
        self._scratch: torch.Tensor | None = None

    def _scratch_for(self, numel: int) -> torch.Tensor:
        if self._scratch is None or self._scratch.numel() < numel:
            self._scratch = torch.empty(numel, dtype=torch.float32)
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

        x = F.conv2d(x, *self.conv_0, padding=1)
        x = F.conv2d(x, *self.conv_1, padding=1)
        n_enc = len(cfg.encoder_layers)
        skips = []
        for i in range(n_enc):
            blk = self.blocks[i]
            bh, bw = x.shape[-2:]
            buf = torch.empty(b, bh, bw, blk.ctot)
            buf[..., : blk.cin].copy_(x.permute(0, 2, 3, 1))
            x = blk.run(buf, scratch)
            if i < cfg.num_pools:
                skips.append(x)
                x = self._down(i, x)
        for j in range(len(cfg.decoder_layers)):
            wt, bias, stride, padding, out_pad = self.up[j]
            up = F.conv_transpose2d(x, wt, bias, stride=stride, padding=padding,
                                    output_padding=out_pad)
            skip = skips[cfg.num_pools - 1 - j]
            blk = self.blocks[n_enc + j]
            bh, bw = up.shape[-2:]
            buf = torch.empty(b, bh, bw, blk.ctot)
            cu = up.shape[1]
            buf[..., :cu].copy_(up.permute(0, 2, 3, 1))
            buf[..., cu: blk.cin].copy_(skip.permute(0, 2, 3, 1))
            x = blk.run(buf, scratch)
        x = F.conv2d(x, *self.conv_2)
        if ph or pw:
            x = x[..., :h, :w]
        return x.contiguous()
