"""DBLiDARNet's architecture: the paper's parameter counts, Table I's shapes, the ablations."""
from __future__ import annotations

from dataclasses import replace

import pytest
import torch

from dtsbench.segmenters.dblidarnet.net import (
    PRESETS,
    DBLiDARNet,
    DBLiDARNetConfig,
    DenseLayer,
    build,
    count_parameters,
)


def _shapes(model: DBLiDARNet, h: int, w: int) -> dict[str, tuple[int, ...]]:
    """Output shape (H, W, C) of every named top-level layer for one (1, 5, h, w) input."""
    seen: dict[str, tuple[int, ...]] = {}
    hooks = [
        mod.register_forward_hook(
            lambda _m, _i, out, name=name: seen.__setitem__(
                name, (out.shape[2], out.shape[3], out.shape[1])
            )
        )
        for name, mod in model.named_children()
    ]
    model.eval()
    with torch.no_grad():
        out = model(torch.zeros(1, model.config.in_channels, h, w))
    for hk in hooks:
        hk.remove()
    seen["output"] = (out.shape[2], out.shape[3], out.shape[1])
    return seen


@pytest.mark.parametrize(
    "preset, count",
    [
        ("dblidarnet", 2_867_972),          # the paper's "2.8M"
        ("no-depth-separable", 3_631_476),  # the paper's "3.6M"
        ("db3-depth-separable", 1_896_932),
        ("db3-db2-depth-separable", 1_487_572),
        ("downsample-width-4x", 2_867_972),  # pooling has no parameters
    ],
)
def test_parameter_counts(preset, count):
    assert count_parameters(build(preset)) == count


def test_default_is_five_inputs_four_classes():
    m = DBLiDARNet()
    assert m.conv_0.in_channels == 5 and m.conv_2.out_channels == 4
    assert count_parameters(m) == 2_867_972


TABLE_I = {  # layer: (H, W, C) at 64 x 512, the paper's Table I
    "conv_0": (64, 512, 48),
    "conv_1": (64, 512, 48),
    "db_0": (64, 512, 144),
    "db_1": (32, 256, 272),
    "db_2": (16, 128, 432),
    "db_3": (16, 128, 240),
    "up_conv_0": (32, 256, 240),
    "db_4": (32, 256, 128),
    "up_conv_1": (64, 512, 128),
    "db_5": (64, 512, 96),
    "conv_2": (64, 512, 4),
}


def test_table_i_shapes_at_64x512():
    shapes = _shapes(build(), 64, 512)
    for layer, expected in TABLE_I.items():
        assert shapes[layer] == expected, layer
    assert shapes["pool_0"] == (32, 256, 144)
    assert shapes["pool_1"] == (16, 128, 272)


def test_depth_separable_only_in_db_4_and_db_5():
    m = build()
    for i in range(6):
        block = getattr(m, f"db_{i}")
        assert all(layer.depth_separable == (i in (4, 5)) for layer in block.layers)
    layer = m.db_4.layers[0]
    assert layer.depthwise.groups == layer.depthwise.in_channels == 512
    assert layer.depthwise.bias is None and layer.pointwise.bias is not None


def test_dense_layer_order_bn_relu_conv_dropout():
    layer = DenseLayer(8, 16, depth_separable=False, dropout=0.0).eval()
    x = torch.randn(1, 8, 5, 7)
    ref = layer.conv(torch.relu(layer.norm(x)))
    assert torch.allclose(layer(x), ref)
    assert layer.conv.bias is not None


def test_transposed_conv_doubles_size_exactly():
    m = build()
    assert m.up_conv_0.stride == (2, 2) and m.up_conv_0.kernel_size == (3, 3)
    assert m.up_conv_0.in_channels == m.up_conv_0.out_channels == 240


def test_ablation_td_blocks():
    m = build("td-block")
    assert not hasattr(m, "pool_0") and hasattr(m, "td_0") and hasattr(m, "td_1")
    td = m.td_0
    assert td.conv.kernel_size == (1, 1) and td.conv.in_channels == td.conv.out_channels == 144
    # the TD blocks add BN + 1x1 conv parameters on top of the default network
    extra = sum(2 * c + c * c + c for c in (144, 272))
    assert count_parameters(m) == 2_867_972 + extra
    shapes = _shapes(m, 16, 64)
    assert shapes["td_0"] == (8, 32, 144) and shapes["td_1"] == (4, 16, 272)
    assert shapes["output"] == (16, 64, 4)


def test_ablation_downsample_8x():
    m = build("downsample-8x")
    shapes = _shapes(m, 16, 64)
    assert shapes["db_2"] == (4, 16, 432) and shapes["pool_2"] == (2, 8, 432)
    assert shapes["db_3"] == (2, 8, 240)
    assert shapes["up_conv_0"] == (4, 16, 240)
    assert shapes["db_4"] == (4, 16, 160)
    assert shapes["up_conv_2"] == (16, 64, 128)
    assert shapes["db_6"] == (16, 64, 96)
    assert shapes["output"] == (16, 64, 4)


def test_ablation_downsample_width_only():
    m = build("downsample-width-4x")
    shapes = _shapes(m, 16, 64)
    assert shapes["db_1"] == (16, 32, 272) and shapes["db_3"] == (16, 16, 240)
    assert shapes["up_conv_0"] == (16, 32, 240) and shapes["up_conv_1"] == (16, 64, 128)
    assert shapes["output"] == (16, 64, 4)


@pytest.mark.parametrize("preset, ds_blocks", [
    ("db3-depth-separable", {3, 4, 5}),
    ("db3-db2-depth-separable", {2, 3, 4, 5}),
    ("no-depth-separable", set()),
])
def test_ablation_depth_separable_blocks(preset, ds_blocks):
    m = build(preset)
    for i in range(6):
        assert all(l.depth_separable == (i in ds_blocks) for l in getattr(m, f"db_{i}").layers)
    assert _shapes(m, 16, 32)["output"] == (16, 32, 4)


def test_every_preset_runs_on_a_width_not_a_power_of_two():
    """Each preset's structure (slimmed to 2 layers a block for speed) at 8 x 36, a size that
    needs padding (324 / 4 = 81: the KITTI-tracking view's width, scaled down)."""
    for name, cfg in PRESETS.items():
        slim = replace(cfg, encoder_layers=(2, 2, 2, 2), decoder_layers=(2,) * cfg.num_pools)
        assert _shapes(DBLiDARNet(5, 4, slim), 8, 36)["output"] == (8, 36, 4), name


def test_odd_sizes_are_padded_and_cropped():
    m = build().eval()
    x = torch.randn(1, 5, 13, 37)
    with torch.no_grad():
        out = m(x)
    assert out.shape == (1, 4, 13, 37)


def test_other_channel_and_class_counts():
    m = DBLiDARNet(in_channels=3, num_classes=20)
    assert _shapes(m, 16, 32)["output"] == (16, 32, 20)


def test_config_round_trip_and_validation():
    cfg = PRESETS["downsample-8x"]
    assert DBLiDARNetConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError):
        DBLiDARNetConfig(num_pools=3)  # 3 pools need 3 decoder blocks
    with pytest.raises(ValueError):
        DBLiDARNetConfig(depth_separable=("db_9",))
    with pytest.raises(ValueError):
        DBLiDARNetConfig.from_dict({"width": 3})
    with pytest.raises(ValueError):
        build("no-such-preset")
