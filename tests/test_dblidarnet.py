"""The DBLiDARNet segmenter, its checkpoints and its fast CPU runner."""
from __future__ import annotations

import pickle
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from dtsbench import plugins
from dtsbench.errors import CheckpointError
from dtsbench.labels import OBJECTS
from dtsbench.projection import View, project
from dtsbench.scan import Scan
from dtsbench.segmenters.dblidarnet import checkpoint as ckpt
from dtsbench.segmenters.dblidarnet.segmenter import DBLiDARNetSegmenter
from dtsbench.segmenters.dblidarnet.fast import FastDBLiDARNet
from dtsbench.segmenters.dblidarnet.net import PRESETS, DBLiDARNet, build

TINY = View(16, 64, 3.0, -25.0, 90.0, "tiny")
# A slimmed network (2 dense layers a block) with the full structure, to keep tests quick.
SLIM = replace(PRESETS["dblidarnet"], encoder_layers=(2, 2, 2, 2), decoder_layers=(2, 2))
NORM = {"mean": [5.0, 0.0, -1.0, 0.3, 8.0], "std": [4.0, 3.0, 1.0, 0.2, 5.0]}


def randomise(model: torch.nn.Module, seed: int = 0) -> torch.nn.Module:
    """Non-trivial BatchNorm statistics, including negative and zero scales."""
    g = torch.Generator().manual_seed(seed)
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            n = m.num_features
            m.running_mean.copy_(torch.randn(n, generator=g) * 0.5)
            m.running_var.copy_(torch.rand(n, generator=g) + 0.2)
            w = torch.randn(n, generator=g)
            w[::7] = 0.0
            m.weight.data.copy_(w)
            m.bias.data.copy_(torch.randn(n, generator=g) * 0.5)
    return model.eval()


def tiny_checkpoint(path: Path, seed: int = 0, half: bool = False, **kw) -> Path:
    torch.manual_seed(seed)
    model = randomise(DBLiDARNet(config=SLIM), seed)
    return ckpt.save(path, model, classes=OBJECTS, view=kw.pop("view", TINY), norm=NORM,
                     meta={"note": "test"}, half=half, **kw)


def random_scan(n: int = 3000, seed: int = 0) -> Scan:
    rng = np.random.default_rng(seed)
    xyz = rng.uniform(-20, 20, (n, 3)).astype(np.float32)
    xyz[:, 2] = rng.uniform(-2, 1, n)
    pts = np.concatenate([xyz, rng.uniform(0, 1, (n, 1)).astype(np.float32)], 1)
    pts[:5] = pts[5]  # points sharing a pixel
    pts[5:10, :3] = [[-10, 0, 0]] * 5  # behind the sensor: outside the front view
    return Scan(pts)


# ---- fast runner -------------------------------------------------------------------------------

def _close(out: torch.Tensor, ref: torch.Tensor) -> bool:
    return out.shape == ref.shape and torch.allclose(
        out, ref, atol=1e-4 * float(ref.abs().max()), rtol=1e-4)


RUNNERS = [dict(kernels="numba"), dict(kernels="torch", fold_depthwise=True),
           dict(kernels="torch", fold_depthwise=False), dict(kernels="torch")]


@pytest.mark.slow
@pytest.mark.parametrize("opts", RUNNERS)
def test_fast_matches_plain_full_network_64x64(opts):
    torch.manual_seed(1)
    model = randomise(build(), 1)
    x = torch.randn(1, 5, 64, 64)
    with torch.no_grad():
        ref = model(x)
    assert _close(FastDBLiDARNet(model, **opts)(x), ref)


@pytest.mark.parametrize("preset", ["dblidarnet", "td-block", "downsample-8x",
                                    "downsample-width-4x", "db3-db2-depth-separable"])
def test_fast_matches_plain_on_every_ablation(preset):
    """Each architecture switch, on a slimmed network (2 layers a block) to keep it quick."""
    cfg = replace(PRESETS[preset], encoder_layers=(2, 2, 2, 2),
                  decoder_layers=(2,) * PRESETS[preset].num_pools)
    torch.manual_seed(3)
    model = randomise(DBLiDARNet(5, 4, cfg), 3)
    x = torch.randn(2, 5, 13, 37)  # batch of two, a size that needs padding
    with torch.no_grad():
        ref = model(x)
    for opts in RUNNERS:
        out = FastDBLiDARNet(model, **opts)(x)
        assert _close(out, ref), (preset, opts)
    assert not torch.equal(out[0], out[1])


def _slim(seed: int, shape: tuple[int, ...]):
    """(model, input, plain output): DBLiDARNet with 2 layers a block, random weights and BN."""
    cfg = replace(PRESETS["dblidarnet"], encoder_layers=(2, 2, 2, 2), decoder_layers=(2, 2))
    torch.manual_seed(seed)
    model = randomise(DBLiDARNet(5, 4, cfg), seed)
    x = torch.randn(*shape)
    with torch.no_grad():
        return model, x, model(x)


def test_fast_bfloat16_is_close_and_refuses_unknown_precisions():
    model, x, ref = _slim(4, (1, 5, 16, 32))
    out = FastDBLiDARNet(model, precision="bfloat16")(x)
    assert out.dtype == torch.float32 and out.shape == ref.shape
    assert float((out - ref).abs().max()) < 0.05 * float(ref.abs().max())
    with pytest.raises(ValueError):
        FastDBLiDARNet(model, precision="float16")


# ---- checkpoints -------------------------------------------------------------------------------

def test_checkpoint_round_trip_gives_identical_outputs(tmp_path):
    torch.manual_seed(0)
    model = randomise(DBLiDARNet(config=replace(SLIM, depth_separable=("db_3", "db_4", "db_5"))))
    path = ckpt.save(tmp_path / "m.pt", model, classes=OBJECTS, view=TINY, norm=NORM)
    obj = ckpt.load(path)
    again = ckpt.build_model(obj, path)
    x = torch.randn(1, 5, 16, 64)
    with torch.no_grad():
        assert torch.equal(model(x), again(x))
    assert again.config == model.config and ckpt.view_of(obj) == TINY
    assert obj["norm"] == NORM


def test_half_checkpoint_is_small_and_close(tmp_path):
    full = tiny_checkpoint(tmp_path / "f.pt")
    half = tiny_checkpoint(tmp_path / "h.pt", half=True)
    assert half.stat().st_size < 0.6 * full.stat().st_size
    a = ckpt.build_model(ckpt.load(full))
    b = ckpt.build_model(ckpt.load(half))
    x = torch.randn(1, 5, 16, 64)
    with torch.no_grad():
        ya, yb = a(x), b(x)
    assert torch.allclose(ya, yb, atol=0.05 * float(ya.abs().max()))


def _refused(path, **kw) -> str:
    with pytest.raises(CheckpointError) as info:
        DBLiDARNetSegmenter(weights=path, **kw)
    msg = str(info.value)
    assert "\n" not in msg and str(path) in msg
    return msg


def test_bad_checkpoints_are_refused_with_one_line(tmp_path):
    assert "no such" in _refused(tmp_path / "missing.pt")
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\x00not a checkpoint" * 10)
    assert "not a PyTorch checkpoint" in _refused(junk)
    other = tmp_path / "other.pt"
    torch.save({"state_dict": DBLiDARNet(config=SLIM).state_dict()}, other)
    assert "not a DBLiDARNet checkpoint" in _refused(other)
    plain = tmp_path / "plain.pt"
    torch.save(DBLiDARNet(config=SLIM).state_dict(), plain)
    assert "not a DBLiDARNet checkpoint" in _refused(plain)
    evil = tmp_path / "evil.pt"
    evil.write_bytes(pickle.dumps({"format": ckpt.FORMAT, "x": object()}))
    _refused(evil)
    evil_zip = tmp_path / "evil_zip.pt"
    torch.save({"format": ckpt.FORMAT, "x": Path("/")}, evil_zip)  # a pickled non-tensor object
    assert "refused without unpickling" in _refused(evil_zip)
    good = tiny_checkpoint(tmp_path / "good.pt")
    assert "view" in _refused(good, view="squeezeseg")
    assert "classes" in _refused(good, num_classes=20)
    obj = ckpt.load(good)
    obj["version"] = 99
    torch.save(obj, tmp_path / "v99.pt")
    assert "version" in _refused(tmp_path / "v99.pt")
    obj = ckpt.load(good)
    del obj["state_dict"]["conv_2.bias"]
    torch.save(obj, tmp_path / "broken.pt")
    assert "do not fit" in _refused(tmp_path / "broken.pt")
    obj = ckpt.load(good)
    obj["config"]["encoder_layers"] = [1]
    torch.save(obj, tmp_path / "cfg.pt")
    assert "config" in _refused(tmp_path / "cfg.pt")


# ---- the segmenter -----------------------------------------------------------------------------

def test_registered_as_a_segmenter_plugin():
    assert plugins.load("segmenters", "dblidarnet") is DBLiDARNetSegmenter


def test_predict_probabilities_per_point(tmp_path):
    path = tiny_checkpoint(tmp_path / "m.pt")
    seg = DBLiDARNetSegmenter(weights=path, device="cpu", coverage="view")
    assert seg.classes is OBJECTS and seg.view == TINY and seg.name == "dblidarnet"
    scan = random_scan()
    seg.reset()
    p = seg.predict(scan)
    assert p.shape == (len(scan), 4) and p.dtype == np.float32
    assert np.allclose(p.sum(1), 1, atol=1e-5) and (p >= 0).all()
    proj = project(scan.points, TINY)
    assert np.array_equal(p[~proj.in_view], np.tile([1, 0, 0, 0], ((~proj.in_view).sum(), 1)))
    assert np.array_equal(p[0], p[4])  # same pixel, same prediction
    # the probabilities are the network's softmax on the normalised image, read at each pixel
    model = ckpt.build_model(ckpt.load(path))
    x = (proj.image - np.asarray(NORM["mean"], np.float32)) / np.asarray(NORM["std"], np.float32)
    with torch.no_grad():
        ref = torch.softmax(model(torch.from_numpy(x.transpose(2, 0, 1).copy())[None]), 1)[0]
    ref = ref.permute(1, 2, 0).numpy()
    inside = proj.in_view
    assert np.allclose(p[inside], ref[proj.rows[inside], proj.cols[inside]], atol=1e-5)
    plain = DBLiDARNetSegmenter(weights=path, device="cpu", backend="plain", coverage="view").predict(scan)
    assert np.allclose(plain, p, atol=1e-5)
    uni = DBLiDARNetSegmenter(weights=path, outside="uniform", coverage="view").predict(scan)
    assert np.allclose(uni[~inside], 0.25)


def _softmax_of(path, image):
    """The checkpoint's softmax on one raw (H, W, 5) range image, (H, W, C): the reference."""
    model = ckpt.build_model(ckpt.load(path))
    x = (image - np.asarray(NORM["mean"], np.float32)) / np.asarray(NORM["std"], np.float32)
    with torch.no_grad():
        ref = torch.softmax(model(torch.from_numpy(x.transpose(2, 0, 1).copy())[None]), 1)[0]
    return ref.permute(1, 2, 0).numpy()


def _turned(points, deg):
    """The points turned by -deg about z (direction deg faces +x), float64 then float32."""
    a = np.radians(deg)
    out = np.array(points, np.float64, copy=True)
    out[:, 0] = np.cos(a) * points[:, 0] + np.sin(a) * points[:, 1]
    out[:, 1] = np.cos(a) * points[:, 1] - np.sin(a) * points[:, 0]
    return out.astype(np.float32)


def test_coverage_full_runs_the_own_view_on_the_scan_turned_to_each_sector(tmp_path):
    """coverage="full" with a front-view checkpoint: the scan is turned so that each of 8
    directions 45 degrees apart faces forward, the network runs on its own view of each, and a
    point's probabilities are the mean over the views that saw it (computed here by hand). Every
    point within the vertical field of view gets the network's output, behind the sensor too."""
    path = tiny_checkpoint(tmp_path / "m.pt")
    scan = random_scan()
    full = DBLiDARNetSegmenter(weights=path, device="cpu", coverage="full")
    assert full.sectors == 8 and full.active_mode() == "full"
    assert np.allclose(full.sector_angles(), np.arange(8) * 45.0)
    p = full.predict(scan)
    total = np.zeros((len(scan), 4))
    seen = np.zeros(len(scan))
    for deg in np.arange(8) * 45.0:
        proj = project(_turned(scan.points, deg), TINY)
        ref = _softmax_of(path, proj.image)
        inside = proj.in_view
        total[inside] += ref[proj.rows[inside], proj.cols[inside]]
        seen += inside
    hit = seen > 0
    assert (seen[hit] == 2).mean() > 0.95            # 90-degree views, 45 degrees apart
    assert hit[5:10].all()                           # behind the sensor
    assert np.allclose(p[hit], total[hit] / seen[hit, None], atol=1e-4)
    assert np.array_equal(p[~hit], np.tile([1, 0, 0, 0], ((~hit).sum(), 1)))
    four = DBLiDARNetSegmenter(weights=path, device="cpu", coverage="full", sectors=4).predict(scan)
    assert np.allclose(four.sum(1), 1, atol=1e-5) and not np.allclose(four, p, atol=1e-3)
    with pytest.raises(CheckpointError, match="sectors=3: 4 views"):
        DBLiDARNetSegmenter(weights=path, coverage="full", sectors=3)


def test_coverage_full_turns_with_the_scan(tmp_path):
    """Turning the scan by a multiple of the sector step about z only relabels the sectors, so
    every point keeps its probabilities (to float rounding): the network sees each part of the
    turn in the coordinates it was trained on, wherever it lies."""
    path = tiny_checkpoint(tmp_path / "m.pt")
    scan = random_scan(seed=3)
    full = DBLiDARNetSegmenter(weights=path, device="cpu", coverage="full")
    turned = Scan(np.concatenate([_turned(scan.points, 90.0)[:, :3], scan.points[:, 3:]], 1))
    a, b = full.predict(scan), full.predict(turned)
    close = np.isclose(a, b, atol=1e-4).all(1)
    assert close.mean() > 0.99                       # pixel floors may differ at rounding edges


def test_coverage_auto_and_full_turn_checkpoints(tmp_path):
    """"auto" is "view" for data scored in the camera's field of view only, else "full"; a
    checkpoint trained on the whole turn runs on its own view in one pass whatever the coverage."""
    path = tiny_checkpoint(tmp_path / "m.pt")
    scan = random_scan()
    auto = DBLiDARNetSegmenter(weights=path, device="cpu")
    assert auto.active_mode() == "full"
    auto.scored_field = "camera"
    assert auto.active_mode() == "view"
    assert np.array_equal(auto.predict(scan),
                          DBLiDARNetSegmenter(weights=path, device="cpu", coverage="view").predict(scan))
    ring = View(16, 128, 3.0, -25.0, 360.0, "tiny-360")
    assert ring.full_turn
    ring_path = tiny_checkpoint(tmp_path / "ring.pt", view=ring)        # trained on the whole turn
    for mode in ("full", "view"):
        whole = DBLiDARNetSegmenter(weights=ring_path, device="cpu", coverage=mode)
        assert whole.active_mode() == "view" and whole.view == ring
        p = whole.predict(scan)
        proj = project(scan.points, ring)
        ref = _softmax_of(ring_path, proj.image)
        inside = proj.in_view
        assert inside.sum() > project(scan.points, TINY).in_view.sum()   # behind the sensor too
        assert np.allclose(p[inside], ref[proj.rows[inside], proj.cols[inside]], atol=1e-5)
    for gone in ("half", "panorama"):
        with pytest.raises(CheckpointError, match="coverage"):
            DBLiDARNetSegmenter(weights=path, coverage=gone)


def test_sets_no_thread_counts_and_refuses_removed_options_in_one_line(tmp_path):
    """Building and running the segmenter leaves torch's thread count as the caller set it; the
    options it no longer has (threads, fast, adapt) are refused by the agent in one line."""
    from dtsbench.agent import build_agent
    from dtsbench.errors import PluginError

    path = tiny_checkpoint(tmp_path / "m.pt")
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(1)
        for backend in ("fast", "fast-numba"):
            DBLiDARNetSegmenter(weights=path, device="cpu", backend=backend).predict(random_scan())
            assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)
    for opts in ({"threads": 1}, {"fast": False}, {"adapt": "bn"}):
        with pytest.raises(PluginError) as err:
            build_agent("dblidarnet", ["none"], segmenter_opts={"weights": str(path), **opts})
        assert "\n" not in str(err.value) and next(iter(opts)) in str(err.value)


def test_clone_gives_the_same_answer_with_its_own_runner(tmp_path):
    seg = DBLiDARNetSegmenter(tiny_checkpoint(tmp_path / "t.pt"), backend="fast-numba")
    twin = seg.clone()
    assert twin._runner is not seg._runner and twin.model is seg.model
    scan = random_scan(seed=3)
    np.testing.assert_array_equal(twin.predict(scan), seg.predict(scan))


def test_empty_scan(tmp_path):
    seg = DBLiDARNetSegmenter(weights=tiny_checkpoint(tmp_path / "m.pt"))
    assert seg.predict(Scan(np.zeros((0, 4), np.float32))).shape == (0, 4)


def test_shipped_weights_load_when_present():
    from dtsbench.segmenters.dblidarnet.segmenter import shipped_weights_path

    if not shipped_weights_path().exists():
        with pytest.raises(CheckpointError):
            DBLiDARNetSegmenter()
        pytest.skip("no shipped weights in this checkout")
    seg = DBLiDARNetSegmenter()
    assert seg.classes is OBJECTS and seg.view.name == "kitti-tracking"
    assert shipped_weights_path().stat().st_size <= 12 * 1024 * 1024
    p = seg.predict(random_scan(500))
    assert p.shape == (500, 4)


def test_cli_refuses_a_bad_weights_file_in_one_line(tmp_path, capsys):
    from dtsbench.cli import main
    from dtsbench.sim.writer import simulate

    root = simulate(tmp_path / "sim", sequences=1, frames=1, seed=3)
    junk = tmp_path / "junk.pt"
    junk.write_text("not weights")
    rc = main(["evaluate", "--data", str(root), "--segmenter", "dblidarnet", "--weights", str(junk),
               "--fuser", "none", "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("dtsbench: error:") and str(junk) in err
    assert len(err.splitlines()) == 1


@pytest.mark.parametrize("rows", [1, 2, 3, 64])
def test_banded_depth_separable_layers_match_plain_for_any_band_height(monkeypatch, rows):
    """The banded depth-separable layers (the default) give the module's outputs whatever the
    band height: one-row bands, bands that do not divide the image, one band for all."""
    import dtsbench.segmenters.dblidarnet.fast as fast

    monkeypatch.setattr(fast, "BAND_ROWS", rows)
    model, x, ref = _slim(5, (2, 5, 21, 40))
    assert _close(FastDBLiDARNet(model)(x), ref)


def test_shipped_weights_are_found_in_a_checkout_or_where_a_wheel_puts_them(tmp_path, monkeypatch):
    import sys
    import tomllib

    from dtsbench.segmenters.dblidarnet import segmenter as dblidarnet

    repo = Path(__file__).resolve().parents[1]
    assert dblidarnet.shipped_weights_path() == repo / "baselines" / "weights" / dblidarnet.DEFAULT_WEIGHTS
    # a wheel installs the file as a data file: pyproject must name the shipped one
    spec = tomllib.loads((repo / "pyproject.toml").read_text())["tool"]["setuptools"]["data-files"]
    assert f"baselines/weights/{dblidarnet.DEFAULT_WEIGHTS}" in spec["share/dtsbench/weights"]
    assert f"baselines/weights/{dblidarnet.SIM_ONLY_WEIGHTS}" in spec["share/dtsbench/weights"]
    assert (repo / "baselines" / "weights" / dblidarnet.SIM_ONLY_WEIGHTS).is_file()
    # not a checkout (the name is not under baselines/): found under <prefix>/share/dtsbench/weights
    monkeypatch.setattr(dblidarnet, "DEFAULT_WEIGHTS", "from-a-wheel.pt")
    assert not dblidarnet.shipped_weights_path().exists()
    share = tmp_path / "share" / "dtsbench" / "weights"
    share.mkdir(parents=True)
    (share / "from-a-wheel.pt").write_bytes(b"x")
    monkeypatch.setattr(sys, "prefix", str(tmp_path))
    assert dblidarnet.shipped_weights_path() == share / "from-a-wheel.pt"
