"""DBLiDARNet as a PyTorch module: the dense-block encoder-decoder of the paper's Table I.

The default configuration is the one the authors' code builds (docs/segmenters.md has its layers
and parameter counts); Table III's ablations are ``PRESETS``. Inputs not a multiple of the
down-sampling factor are zero-padded at the bottom / right and the output cropped back.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import torch
import torch.nn.functional as F
from torch import nn


@dataclass(frozen=True)
class DBLiDARNetConfig:
    """Every architectural choice of DBLiDARNet and its ablations."""

    in_channels: int = 5
    num_classes: int = 4
    stem_channels: int = 48
    growth: int = 16
    encoder_layers: tuple[int, ...] = (6, 8, 10, 15)  # layers of db_0 .. db_{E-1}; the last passes on its new maps
    num_pools: int = 2  # down-sampling steps, after db_0 .. db_{num_pools-1}
    decoder_layers: tuple[int, ...] = (8, 6)  # a block per up-sampling step, each passing on its new maps
    pool: tuple[int, int] = (2, 2)  # (rows, cols) factor of each down-sampling step: (2, 2) or (1, 2)
    downsample: str = "maxpool"  # or "td" (Tiramisu's transition-down)
    depth_separable: tuple[str, ...] = ("db_4", "db_5")  # the blocks of depth-separable layers
    dropout: float = 0.2

    def __post_init__(self) -> None:
        for key, kind in (("encoder_layers", int), ("decoder_layers", int), ("pool", int), ("depth_separable", str)):
            object.__setattr__(self, key, tuple(kind(v) for v in getattr(self, key)))
        if self.downsample not in ("maxpool", "td"):
            raise ValueError(f"downsample must be 'maxpool' or 'td', got {self.downsample!r}")
        if not 1 <= self.num_pools <= len(self.encoder_layers) - 1:
            raise ValueError("num_pools must leave at least one encoder block at the bottom")
        if len(self.decoder_layers) != self.num_pools:
            raise ValueError(f"one decoder block per down-sampling step: {self.num_pools} pools but "
                             f"{len(self.decoder_layers)} decoder blocks")
        if len(self.pool) != 2 or min(self.pool) < 1:
            raise ValueError(f"pool must be (rows, cols) >= 1, got {self.pool}")
        names = {f"db_{i}" for i in range(len(self.encoder_layers) + len(self.decoder_layers))}
        unknown = [n for n in self.depth_separable if n not in names]
        if unknown:
            raise ValueError(f"depth_separable names unknown blocks {unknown}; blocks: {sorted(names)}")

    @property
    def factor(self) -> tuple[int, int]:
        """Total down-sampling (rows, cols): input sizes are padded to multiples of this."""
        return (self.pool[0] ** self.num_pools, self.pool[1] ** self.num_pools)

    def to_dict(self) -> dict:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, d: dict) -> "DBLiDARNetConfig":
        extra = sorted(set(d) - set(cls.__dataclass_fields__))
        if extra:
            raise ValueError(f"unknown DBLiDARNet config keys {extra}")
        return cls(**d)


DEFAULT_CONFIG = DBLiDARNetConfig()

PRESETS: dict[str, DBLiDARNetConfig] = {
    # The paper's network (Table I as the authors' code builds it): 2,867,972 parameters.
    "dblidarnet": DEFAULT_CONFIG,
    # Standard convolutions in the decoder too: the paper's "3.6M" (3,631,476).
    "no-depth-separable": replace(DEFAULT_CONFIG, depth_separable=()),
    # Table III: Tiramisu transition-down blocks instead of max-pooling.
    "td-block": replace(DEFAULT_CONFIG, downsample="td"),
    # Table III: down-sample 8x: a third max-pool after db_2, a third up-sampling stage (db_4..db_6).
    "downsample-8x": replace(DEFAULT_CONFIG, num_pools=3, decoder_layers=(10, 8, 6),
                             depth_separable=("db_4", "db_5", "db_6")),
    # Table III: down-sample 4x along the width only (pool 1x2 twice), as SqueezeSeg does.
    "downsample-width-4x": replace(DEFAULT_CONFIG, pool=(1, 2)),
    # Table III: db_3 depth-separable as well (1,896,932 parameters).
    "db3-depth-separable": replace(DEFAULT_CONFIG, depth_separable=("db_3", "db_4", "db_5")),
    # Table III: db_2 and db_3 depth-separable as well (1,487,572 parameters).
    "db3-db2-depth-separable": replace(DEFAULT_CONFIG, depth_separable=("db_2", "db_3", "db_4", "db_5")),
}


class DenseLayer(nn.Module):
    """BN -> ReLU -> 3x3 conv (or depthwise 3x3 + pointwise 1x1) -> dropout: ``growth`` new maps."""

    def __init__(self, in_channels: int, growth: int, depth_separable: bool, dropout: float):
        super().__init__()
        self.depth_separable = depth_separable
        self.norm = nn.BatchNorm2d(in_channels)
        if depth_separable:
            self.depthwise = nn.Conv2d(in_channels, in_channels, 3, padding=1, groups=in_channels, bias=False)
            self.pointwise = nn.Conv2d(in_channels, growth, 1, bias=True)
        else:
            self.conv = nn.Conv2d(in_channels, growth, 3, padding=1, bias=True)
        self.drop = nn.Dropout(dropout) if dropout > 0 else nn.Identity()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = F.relu(self.norm(x))
        return self.drop(self.pointwise(self.depthwise(x)) if self.depth_separable else self.conv(x))


class DenseBlock(nn.Module):
    """Dense layers, each fed the block input and all earlier new maps; returns that whole stack
    or, with ``new_only``, just the new maps."""

    def __init__(self, in_channels: int, num_layers: int, growth: int, depth_separable: bool,
                 dropout: float, new_only: bool):
        super().__init__()
        self.in_channels, self.growth, self.new_only = in_channels, growth, new_only
        self.layers = nn.ModuleList(DenseLayer(in_channels + i * growth, growth, depth_separable, dropout)
                                    for i in range(num_layers))

    @property
    def out_channels(self) -> int:
        new = len(self.layers) * self.growth
        return new if self.new_only else self.in_channels + new

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        stack = x
        new: list[torch.Tensor] = []
        for layer in self.layers:
            new.append(layer(stack))
            stack = torch.cat([stack, new[-1]], dim=1)
        return torch.cat(new, dim=1) if self.new_only else stack


class TransitionDown(nn.Module):
    """Tiramisu's transition down: BN -> ReLU -> 1x1 conv -> dropout -> max-pool."""

    def __init__(self, channels: int, pool: tuple[int, int], dropout: float):
        super().__init__()
        self.norm = nn.BatchNorm2d(channels)
        self.conv = nn.Conv2d(channels, channels, 1, bias=True)
        self.drop = nn.Dropout(dropout) if dropout > 0 else nn.Identity()
        self.pool = nn.MaxPool2d(pool, stride=pool)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.pool(self.drop(self.conv(F.relu(self.norm(x)))))


class DBLiDARNet(nn.Module):
    """DBLiDARNet: (B, in_channels, H, W) range image -> (B, num_classes, H, W) class logits; the
    sub-modules carry the paper's layer names (``conv_0``, ``db_3``, ``up_conv_1``, ``conv_2``...) so
    forward hooks see Table I's layers; max-pools are ``pool_i`` (or TD blocks ``td_i``)."""

    def __init__(self, in_channels: int = 5, num_classes: int = 4, config: DBLiDARNetConfig | None = None):
        super().__init__()
        self.config = cfg = replace(config or DEFAULT_CONFIG, in_channels=in_channels, num_classes=num_classes)
        g, c = cfg.growth, cfg.stem_channels
        self.conv_0 = nn.Conv2d(in_channels, c, 3, padding=1, bias=True)
        self.conv_1 = nn.Conv2d(c, c, 3, padding=1, bias=True)
        n_enc = len(cfg.encoder_layers)
        self.skip_channels: list[int] = []
        for i, n in enumerate(cfg.encoder_layers):
            name = f"db_{i}"
            block = DenseBlock(c, n, g, name in cfg.depth_separable, cfg.dropout, new_only=(i == n_enc - 1))
            self.add_module(name, block)
            c = block.out_channels
            if i < cfg.num_pools:
                self.skip_channels.append(c)
                if cfg.downsample == "td":
                    self.add_module(f"td_{i}", TransitionDown(c, cfg.pool, cfg.dropout))
                else:
                    self.add_module(f"pool_{i}", nn.MaxPool2d(cfg.pool, stride=cfg.pool))
        for j, n in enumerate(cfg.decoder_layers):
            # a 3x3 transposed conv that multiplies the size by the pool factor exactly (TF 'SAME')
            self.add_module(f"up_conv_{j}", nn.ConvTranspose2d(c, c, 3, stride=cfg.pool, padding=1, bias=True,
                                                               output_padding=(cfg.pool[0] - 1, cfg.pool[1] - 1)))
            c = c + self.skip_channels[cfg.num_pools - 1 - j]
            name = f"db_{n_enc + j}"
            block = DenseBlock(c, n, g, name in cfg.depth_separable, cfg.dropout, new_only=True)
            self.add_module(name, block)
            c = block.out_channels
        self.conv_2 = nn.Conv2d(c, num_classes, 1, bias=True)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        cfg = self.config
        h, w = x.shape[-2:]
        fh, fw = cfg.factor
        ph, pw = (-h) % fh, (-w) % fw
        if ph or pw:
            x = F.pad(x, (0, pw, 0, ph))
        x = self.conv_1(self.conv_0(x))
        skips = []
        for i in range(len(cfg.encoder_layers)):
            x = getattr(self, f"db_{i}")(x)
            if i < cfg.num_pools:
                skips.append(x)
                x = getattr(self, f"td_{i}" if cfg.downsample == "td" else f"pool_{i}")(x)
        n_enc = len(cfg.encoder_layers)
        for j in range(len(cfg.decoder_layers)):
            x = torch.cat([getattr(self, f"up_conv_{j}")(x), skips[cfg.num_pools - 1 - j]], dim=1)
            x = getattr(self, f"db_{n_enc + j}")(x)
        x = self.conv_2(x)
        if ph or pw:
            x = x[..., :h, :w]
        return x


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def build(preset: str = "dblidarnet", in_channels: int = 5, num_classes: int = 4) -> DBLiDARNet:
    """A DBLiDARNet for one of ``PRESETS``."""
    if preset not in PRESETS:
        raise ValueError(f"unknown DBLiDARNet preset {preset!r}; known: {', '.join(PRESETS)}")
    return DBLiDARNet(in_channels, num_classes, PRESETS[preset])
