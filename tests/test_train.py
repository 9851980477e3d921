"""Training DBLiDARNet: the recipe's pieces, and a seconds-long run that learns and checkpoints."""
from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dtsbench.errors import DtsbenchError
from dtsbench.labels import IGNORE, OBJECTS
from dtsbench.projection import View, project
from dtsbench.segmenters.dblidarnet import checkpoint as ckpt
from dtsbench.training.config import TrainConfig
from dtsbench.training.data import Batcher, pixel_labels, project_frames, split_frames
from dtsbench.training.losses import class_weights, conv_weight_l2, weighted_loss
from dtsbench.training.trainer import train

TINY = View(16, 64, 3.0, -25.0, 90.0, "tiny")


def synthetic_scan(rng: np.random.Generator, view: View = TINY):
    """One point per pixel centre: ground / wall at 12 m, a 'car' block at 5 m, a 'pedestrian'
    column at 4 m, and a few points behind the sensor (outside the view, IGNORE-free)."""
    h, w = view.height, view.width
    rows, cols = np.meshgrid(np.arange(h) + 0.5, np.arange(w) + 0.5, indexing="ij")
    pitch = np.radians(view.fov_up_deg - rows / h * (view.fov_up_deg - view.fov_down_deg))
    yaw = np.radians((0.5 - cols / w) * view.hfov_deg)
    rng_m = np.full((h, w), 12.0)
    lab = np.zeros((h, w), np.int64)
    c0 = int(rng.integers(4, w - 20))
    lab[h // 3:, c0:c0 + 12] = 1
    rng_m[lab == 1] = 5.0
    p0 = int(rng.integers(4, w - 6))
    if abs(p0 - c0) > 14:
        lab[h // 4:, p0:p0 + 3] = 2
        rng_m[lab == 2] = 4.0
    lab[0, :3] = IGNORE
    x = rng_m * np.cos(pitch) * np.cos(yaw)
    y = rng_m * np.cos(pitch) * np.sin(yaw)
    z = rng_m * np.sin(pitch)
    inten = np.where(lab > 0, 0.8, 0.2) + rng.normal(0, 0.02, (h, w))
    pts = np.stack([x, y, z, inten], -1).reshape(-1, 4).astype(np.float32)
    behind = np.array([[-5.0, 0.0, 0.0, 0.1], [-3.0, 1.0, 0.0, 0.1]], np.float32)
    return np.concatenate([pts, behind]), np.concatenate([lab.reshape(-1), [0, 0]])


def _frames(n: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    return [(*synthetic_scan(rng), ("s", i)) for i in range(n)]


def test_pixel_labels_take_the_owner_label_and_ignore_empty():
    pts = np.array([[10, 0, 0, 0], [5, 0, 0, 0], [0, 10, 0, 0]], np.float32)
    proj = project(pts, TINY)
    lab = pixel_labels(proj, np.array([2, 1, 3]))
    r, c = proj.rows[1], proj.cols[1]
    assert lab[r, c] == 1  # the nearer point owns the pixel
    assert (lab == IGNORE).sum() == lab.size - 1  # only that pixel is filled in view


def test_split_holds_out_each_sequence_tail_and_thins_evenly():
    train_ids, val_ids = split_frames({"a": 10, "b": 20}, 0.1, None, None)
    assert val_ids == [("a", 9), ("b", 18), ("b", 19)]
    assert not set(train_ids) & set(val_ids) and len(train_ids) == 27
    thin, _ = split_frames({"a": 100}, 0.1, 10, None)
    assert len(thin) == 10 and thin[0] == ("a", 0) and thin[-1] == ("a", 89)


def test_class_weights():
    f = np.array([0.9, 0.09, 0.01, 0.0])
    w = class_weights("inverse-sqrt", f)
    assert w[0] == 1.0 and np.isclose(w[1], np.sqrt(10)) and np.isclose(w[2], np.sqrt(90))
    assert w[3] == w[2]  # absent class gets the largest weight
    assert list(class_weights("squeezeseg", f)) == [1, 4, 10, 20]
    assert list(class_weights("1,2,3,4", f)) == [1, 2, 3, 4]
    from dtsbench.errors import DtsbenchError

    with pytest.raises(DtsbenchError):
        class_weights("1,2", f)
    with pytest.raises(DtsbenchError):
        class_weights("bogus", f)


def test_loss_ignores_unscored_pixels_and_l2_is_conv_weights_only():
    logits = torch.randn(1, 4, 2, 2)
    target = torch.tensor([[[1, IGNORE], [IGNORE, IGNORE]]])
    w = torch.ones(4)
    expect = torch.nn.functional.cross_entropy(logits[:, :, 0, 0], target[:, 0, 0])
    assert torch.isclose(weighted_loss(logits, target, w), expect)
    assert weighted_loss(logits, torch.full((1, 2, 2), IGNORE), w) == 0
    from dtsbench.segmenters.dblidarnet.net import DBLiDARNet

    m = DBLiDARNet()
    expect = sum((mod.weight ** 2).sum() / 2 for mod in m.modules()
                 if isinstance(mod, (torch.nn.Conv2d, torch.nn.ConvTranspose2d)))
    assert torch.isclose(conv_weight_l2(m), expect)


def test_crops_and_flips_keep_image_and_labels_aligned():
    ex = project_frames(_frames(2), TINY)
    cfg = TrainConfig(view=TINY, crop_width=32, object_crop_prob=1.0, flip=True, augment=False)
    norm = {"mean": [0.0] * 5, "std": [1.0] * 5}
    b = Batcher(ex, norm, cfg, np.random.default_rng(0))
    for _ in range(10):
        img, lab = b.item(0)
        assert img.shape == (16, 32, 5) and lab.shape == (16, 32)
        assert (lab > 0).any()  # object-centred crop
        # the car block is at 5 m in the range channel wherever its label is
        assert np.allclose(img[..., 4][lab == 1], 5.0, atol=0.05)


def test_real_masks_empty_the_simulated_pixels_where_a_real_scan_has_no_return():
    from dtsbench.training.data import Examples, real_mask

    ex = project_frames(_frames(2), TINY)
    rng = np.random.default_rng(1)
    masks = rng.random((3, 16, TINY.width)) < 0.3
    masks[0, -4:] = True                      # an ego-vehicle shadow on the lowest rings
    img, lab = ex.images[0], ex.labels[0]
    out, olab = real_mask(img, lab, masks[:1], np.random.default_rng(0))
    m = masks[0]
    assert (out[m] == 0).all() and (olab[m] == IGNORE).all()
    assert np.array_equal(out[~m], img[~m]) and np.array_equal(olab[~m], lab[~m])
    # in the Batcher: only simulated items, with the chance asked; pseudo-labelled ones untouched
    cfg = TrainConfig(view=TINY, real_masks=1.0, augment=False, flip=False)
    pseudo = Examples(np.where(masks[..., None], 0.0, 1.0).astype(np.float32) * ex.images[:1],
                      np.zeros((3, 16, TINY.width), np.int8), [("real", i) for i in range(3)])
    b = Batcher(ex, {"mean": [0.0] * 5, "std": [1.0] * 5}, cfg, np.random.default_rng(2), pseudo=pseudo)
    for _ in range(8):
        got, glab = b.item(0)
        empty = got[..., 4] == 0
        assert any(np.array_equal(empty, (img[..., 4] <= 0) | mk) for mk in masks)
    real_img, _ = b.item(len(ex))              # a pseudo-labelled item: as it was
    assert np.array_equal(real_img, pseudo.images[0])
    off = Batcher(ex, {"mean": [0.0] * 5, "std": [1.0] * 5}, TrainConfig(view=TINY, flip=False, augment=False),
                  np.random.default_rng(2), pseudo=pseudo)
    assert np.array_equal(off.item(0)[0], img)


def test_cli_refuses_real_masks_without_real_scans_and_a_missing_anchor(capsys, tmp_path):
    from dtsbench.cli import main

    assert main(["train", "--benchmark", "sim-v2", "--set", "real_masks=0.5", "--steps", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "real_masks" in err and "--unlabelled" in err and "\n" not in err
    assert main(["train", "--benchmark", "sim-v2", "--set", f"distill={tmp_path / 'gone.pt'}", "--steps", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "--set distill=" in err and "gone.pt" in err and "no such checkpoint" in err and "\n" not in err


@pytest.mark.slow
def test_short_training_run_learns_and_checkpoint_loads_and_resumes(tmp_path: Path):
    torch.manual_seed(0)
    frames = _frames(14)
    tr = project_frames(frames[:12], TINY)
    va = project_frames(frames[12:], TINY)
    cfg = TrainConfig(view=TINY, epochs=1, lr=3e-3, batch_size=2, crop_width=32,
                      checkpoint_every=4, seed=1, dropout=0.0)
    out, best = tmp_path / "w.pt", tmp_path / "best.pt"
    logs: list[str] = []
    meta = train(tr, va, OBJECTS, cfg, out, best_out=best, log=logs.append)
    assert meta["step"] == 6 and meta["epoch"] == 1  # 12 frames, batch 2
    cfg.epochs = 2
    meta = train(tr, va, OBJECTS, cfg, out, best_out=best, resume=out, log=logs.append)
    assert any("resumed" in m for m in logs)
    assert meta["step"] == 12 and [h["epoch"] for h in meta["history"]] == [1, 2]
    losses = [h["train_loss"] for h in meta["history"]]
    assert losses[-1] < losses[0]
    assert set(meta["history"][-1]["val_iou"]) == set(OBJECTS.names)
    obj = ckpt.load(out)
    assert "optimizer" in obj and obj["progress"]["step"] == 12
    assert obj["meta"]["train_config"]["lr"] == 3e-3
    small = ckpt.load(best)
    assert "optimizer" not in small
    assert all(v.dtype == torch.float16 for v in small["state_dict"].values() if v.is_floating_point())
    model = ckpt.build_model(obj, out)
    assert ckpt.view_of(obj) == TINY
    with torch.no_grad():
        assert model(torch.zeros(1, 5, 16, 64)).shape == (1, 4, 16, 64)


def test_fine_tuning_a_finished_checkpoint_is_a_new_run_at_the_full_learning_rate(tmp_path: Path):
    """A checkpoint whose run ended after its learning-rate drop, fine-tuned (cfg.teacher set,
    no optimiser state): step 0, no inherited history, and the learning rate starts undropped
    (it once inherited the drop and trained at a tenth of the rate it was given)."""
    torch.manual_seed(0)
    frames = _frames(7)
    tr, va = project_frames(frames[:6], TINY), project_frames(frames[6:], TINY)
    cfg = TrainConfig(view=TINY, epochs=1, lr=1e-3, crop_width=32, seed=1, dropout=0.0, lr_drop_at=0.5)
    first, best = tmp_path / "w.pt", tmp_path / "best.pt"
    logs: list[str] = []
    train(tr, va, OBJECTS, cfg, first, best_out=best, log=logs.append)
    assert ckpt.load(first)["meta"]["lr_dropped"] is True
    logs.clear()
    ft = TrainConfig(view=TINY, epochs=1, lr=1e-3, crop_width=32, seed=2, dropout=0.0, lr_drop_at=0.5,
                     teacher="projection+bayes")
    meta = train(tr, va, OBJECTS, ft, tmp_path / "ft.pt", resume=best, log=logs.append)
    assert meta["step"] == 3 and meta["init_from"]["path"] == str(best)
    assert [h["step"] for h in meta["history"]] == [3]
    assert sum("learning rate dropped" in m for m in logs) == 1    # dropped in this run, once


def test_cli_needs_exactly_one_data_source(capsys):
    from dtsbench.cli import main

    assert main(["train", "--steps", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("dtsbench: error:") and "--data" in err and "\n" not in err
    assert main(["train", "--data", "/no/such/folder"]) == 2
    assert "/no/such/folder" in capsys.readouterr().err


@pytest.mark.slow
def test_cli_trains_on_simulated_kitti_scans_and_the_checkpoint_predicts(tmp_path: Path):
    from dtsbench import open_dataset
    from dtsbench.cli import main
    from dtsbench.segmenters.dblidarnet.segmenter import DBLiDARNetSegmenter
    from dtsbench.sim.writer import simulate

    root = simulate(tmp_path / "sim", sequences=1, frames=3, seed=7)
    out, best = tmp_path / "w.pt", tmp_path / "best.pt"
    rc = main(["train", "--data", str(root), "--steps", "2", "--crop-width", "32",
               "--set", "max_val_frames=1", "--out", str(out), "--best-out", str(best),
               "--lr", "1e-3", "--seed", "3", "--no-progress"])
    assert rc == 0 and out.exists() and best.exists()
    meta = ckpt.load(out)["meta"]
    assert meta["step"] == 2 and meta["data"]["train_frames"] == 2 and meta["data"]["val_frames"] == 1
    assert meta["train_config"]["crop_width"] == 32
    seg = DBLiDARNetSegmenter(weights=best)
    assert seg.view.name == "kitti-tracking" and seg.classes is OBJECTS
    frame = open_dataset(root).sequence("0000").frame(2)
    p = seg.predict(frame.scan)
    assert p.shape == (len(frame.scan), 4) and np.allclose(p.sum(1), 1, atol=1e-5)


def test_a_benchmark_with_a_val_split_validates_on_it_and_trains_on_all_of_train(tmp_path, monkeypatch, capsys):
    """--benchmark NAME where NAME has a val split: every train-split frame trains, the val split's
    frames (streets of their own) validate; without one, the train split's tail validates."""
    from dtsbench.cli import main
    from dtsbench.sim import benchmark as B

    monkeypatch.setenv("DTSBENCH_CACHE", str(tmp_path / "cache"))
    sim = B.BENCHMARKS[B.DEFAULT_BENCHMARK].sim_version
    splits = {"train": B.SplitSpec(seed=1, sequences=1, frames=3), "test": B.SplitSpec(seed=2, sequences=1, frames=2)}
    monkeypatch.setitem(B.BENCHMARKS, "tiny-tail", B.BenchmarkSpec("tiny-tail", "", splits, sim_version=sim))
    monkeypatch.setitem(B.BENCHMARKS, "tiny-val", B.BenchmarkSpec(
        "tiny-val", "", {**splits, "val": B.SplitSpec(seed=3, sequences=1, frames=2)}, sim_version=sim))
    args = ["--steps", "1", "--crop-width", "32", "--seed", "3", "--no-progress"]
    assert main(["train", "--benchmark", "tiny-val", "--out", str(tmp_path / "v.pt"), *args]) == 0
    data = ckpt.load(tmp_path / "v.pt")["meta"]["data"]
    assert data["validation"] == "val" and data["train_frames"] == 3 and data["val_frames"] == 2
    said = capsys.readouterr()
    assert "2 validation frames from the tiny-val val split" in said.out + said.err
    # the model card says where validation came from
    from scripts_loader import load_script

    monkeypatch.setattr("sys.argv", ["model_card.py", "--weights", str(tmp_path / "v.pt")])
    load_script("model_card").main()
    assert "2 frames of the benchmark's val split for validation" in capsys.readouterr().out
    assert main(["train", "--benchmark", "tiny-tail", "--out", str(tmp_path / "t.pt"), *args]) == 0
    data = ckpt.load(tmp_path / "t.pt")["meta"]["data"]
    assert data["validation"] == "train (validation tail)" and data["train_frames"] == 2 and data["val_frames"] == 1


@pytest.mark.slow
def test_cli_pools_several_data_sets_and_refuses_mixed_class_sets(tmp_path: Path, capsys, monkeypatch):
    """--data twice: both data sets' frames train one model (their records kept apart); a data set
    in another class set is refused in one line naming it."""
    from dtsbench.cli import main
    from dtsbench.sim.writer import simulate

    a = simulate(tmp_path / "a", sequences=1, frames=3, seed=7)
    b = simulate(tmp_path / "b", sequences=1, frames=4, seed=8)
    out = tmp_path / "w.pt"
    rc = main(["train", "--data", str(a), "--data", str(b), "--steps", "1", "--crop-width", "32",
               "--set", "max_val_frames=1", "--out", str(out), "--seed", "3", "--no-progress"])
    assert rc == 0
    data = ckpt.load(out)["meta"]["data"]
    assert [d["path"] for d in data["datasets"]] == [str(a), str(b)]
    assert data["train_frames"] == 2 + 3 and data["val_frames"] == 2 and data["frames_available"] == 3 + 4
    assert len(data["sequences"]) == 2
    # a data set in another class set is refused in one line naming it
    import dtsbench.datasets.base as base
    from dtsbench.labels import ClassSet

    real_open = base.open_dataset

    class OtherClasses:  # the data set b, read as if it were labelled in another class set
        classes = ClassSet(name="other", names=("background", "thing"), colors=((0, 0, 0), (1, 1, 1)))

        def __init__(self, ds):
            self._ds = ds

        def __getattr__(self, name):
            return getattr(self._ds, name)

    def open_other(path, **kw):
        ds = real_open(path, **kw)
        return OtherClasses(ds) if Path(path) == b else ds

    monkeypatch.setattr(base, "open_dataset", open_other)
    capsys.readouterr()
    rc = main(["train", "--data", str(a), "--data", str(b), "--steps", "1",
               "--out", str(tmp_path / "x.pt"), "--no-progress"])
    err = capsys.readouterr().err.strip().splitlines()[-1]
    assert rc == 2 and err.startswith("dtsbench: error:") and str(b) in err and "class set" in err and "\n" not in err


def test_held_out_real_scans_are_validated_in_the_views_inference_runs(tmp_path):
    """A held-out pseudo-labelled scan is scored over its whole turn, at the directions DBLiDARNet's
    coverage="full" turns a scan to (its front view alone says little of the rear and the sides,
    where a front-view network sees most of a real turn)."""
    from test_dblidarnet import TINY, tiny_checkpoint

    from dtsbench.projection import get_view
    from dtsbench.segmenters.dblidarnet.segmenter import DBLiDARNetSegmenter
    from dtsbench.training.data import held_out_yaws

    assert held_out_yaws(get_view("kitti-tracking")) == [i * 45.0 for i in range(8)]
    assert held_out_yaws(get_view("full")) == [0.0]
    seg = DBLiDARNetSegmenter(weights=tiny_checkpoint(tmp_path / "m.pt"), device="cpu")
    assert list(seg.sector_angles()) == held_out_yaws(TINY)


def test_weight_ema_is_the_moving_average_of_the_weights_and_survives_resume(tmp_path: Path):
    """--weight-ema d: after each step E <- d E + (1 - d) W (BatchNorm statistics too), started
    from the weights fine-tuned; the working checkpoint keeps E, a resume continues it, and the
    best model written is E, not W."""
    torch.manual_seed(0)
    frames = _frames(7)
    tr, va = project_frames(frames[:6], TINY), project_frames(frames[6:], TINY)
    w0 = tmp_path / "w0.pt"
    train(tr, va, OBJECTS, TrainConfig(view=TINY, steps=1, crop_width=32, seed=1), tmp_path / "init.pt",
          best_out=w0, log=lambda m: None)
    d = 0.75
    cfg = TrainConfig(view=TINY, steps=1, lr=1e-2, crop_width=32, seed=2, dropout=0.0, weight_ema=d,
                      teacher="projection+bayes")
    out, best = tmp_path / "w.pt", tmp_path / "best.pt"
    train(tr, va, OBJECTS, cfg, out, best_out=best, resume=w0, log=lambda m: None)
    a, first = ckpt.load(w0)["state_dict"], ckpt.load(out)
    e1, w1 = first["ema_state_dict"], first["state_dict"]
    moved = [k for k, v in w1.items() if v.is_floating_point() and not torch.allclose(v, a[k].float())]
    assert moved
    for k in moved:
        torch.testing.assert_close(e1[k], d * a[k].float() + (1 - d) * w1[k], atol=2e-3, rtol=1e-3)
    kept = ckpt.load(best)["state_dict"]
    k = moved[0]
    torch.testing.assert_close(kept[k].float(), e1[k], atol=2e-3, rtol=1e-2)   # best = E (half)
    cfg.steps = 2
    train(tr, va, OBJECTS, cfg, out, best_out=best, resume=out, log=lambda m: None)
    second = ckpt.load(out)
    e2, w2 = second["ema_state_dict"], second["state_dict"]
    for k in moved:
        torch.testing.assert_close(e2[k], d * e1[k] + (1 - d) * w2[k], atol=1e-5, rtol=1e-5)
    with pytest.raises(DtsbenchError, match="weight_ema"):
        train(tr, va, OBJECTS, TrainConfig(view=TINY, steps=1, weight_ema=1.5), tmp_path / "x.pt",
              log=lambda m: None)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_distill_loss_is_a_kl_over_the_masked_pixels_only(seed):
    from dtsbench.training.losses import distill_loss

    g = torch.Generator().manual_seed(seed)
    s, a = torch.randn(2, 4, 3, 5, generator=g), torch.randn(2, 4, 3, 5, generator=g)
    mask = torch.rand(2, 3, 5, generator=g) < 0.5
    mask[0, 0, 0] = True
    loss = distill_loss(s, a, mask)
    assert float(loss) >= 0.0 and float(distill_loss(a, a, mask)) == pytest.approx(0.0, abs=1e-6)
    moved = s.clone()
    moved[:, :, ~mask[0]] += 5.0 * torch.randn(4, int((~mask[0]).sum()), generator=g).unsqueeze(0)
    moved[1] = s[1]
    # pixels outside the mask do not count (sample 0's unmasked pixels moved; sample 1 as it was)
    keep = mask.clone()
    keep[1] = False
    assert float(distill_loss(moved, a, keep)) == pytest.approx(float(distill_loss(s, a, keep)), rel=1e-5)
    p, q = torch.softmax(a, 1), torch.log_softmax(s, 1)
    kl = (p * (torch.log(p) - q)).sum(1)
    assert float(loss) == pytest.approx(float(kl[mask].mean()), rel=1e-4)
    assert float(distill_loss(s, a, torch.zeros_like(mask))) == 0.0


def test_anchor_reads_the_student_input_in_its_own_normalisation(tmp_path: Path):
    from dtsbench.segmenters.dblidarnet.net import PRESETS, DBLiDARNet
    from dtsbench.training.trainer import load_anchor

    anchor_norm = {"mean": [1.0, -2.0, 0.5, 0.3, 8.0], "std": [2.0, 3.0, 0.5, 0.1, 4.0]}
    student_norm = {"mean": [0.0, 1.0, -1.0, 0.2, 10.0], "std": [5.0, 1.0, 2.0, 0.2, 6.0]}
    net = DBLiDARNet(5, 4, PRESETS["dblidarnet"])
    ckpt.save(tmp_path / "a.pt", net, classes=OBJECTS, view=TINY, norm=anchor_norm, meta={})
    model, scale, shift = load_anchor(tmp_path / "a.pt", TINY, 4, student_norm, torch.device("cpu"))
    assert not any(p.requires_grad for p in model.parameters())
    raw = torch.randn(2, 5, 4, 6) * 5
    def norm(x, n):
        return (x - torch.tensor(n["mean"]).view(1, -1, 1, 1)) / torch.tensor(n["std"]).view(1, -1, 1, 1)
    assert torch.allclose(norm(raw, student_norm) * scale + shift, norm(raw, anchor_norm), atol=1e-5)
    with pytest.raises(Exception):
        load_anchor(tmp_path / "a.pt", TINY, 3, student_norm, torch.device("cpu"))   # other classes


@pytest.mark.slow
def test_distillation_pulls_the_student_towards_the_anchor(tmp_path: Path):
    """Trained from the same start on the same frames, the run with --distill ends nearer the
    anchor's outputs (mean KL on held-out frames) than the run without."""
    from dtsbench.training.losses import distill_loss
    from dtsbench.training.trainer import load_anchor

    frames = _frames(10)
    tr, va = project_frames(frames[:8], TINY), project_frames(frames[8:], TINY)
    torch.manual_seed(0)
    base = TrainConfig(view=TINY, epochs=2, lr=3e-3, crop_width=32, seed=1, dropout=0.0, augment=False)
    train(tr, va, OBJECTS, base, tmp_path / "a.pt", best_out=tmp_path / "anchor.pt", log=lambda m: None)
    kls = {}
    plain = TrainConfig(view=TINY, epochs=3, lr=3e-3, crop_width=32, seed=5, dropout=0.0, augment=False)
    for name, cfg in (("plain", plain),
                      ("distill", replace(plain, distill=str(tmp_path / "anchor.pt"), distill_weight=20.0))):
        torch.manual_seed(7)
        train(tr, va, OBJECTS, cfg, tmp_path / f"{name}.pt", log=lambda m: None)
        obj = ckpt.load(tmp_path / f"{name}.pt")
        student = ckpt.build_model(obj, tmp_path / f"{name}.pt").eval()
        anchor, scale, shift = load_anchor(tmp_path / "anchor.pt", TINY, 4, obj["norm"], torch.device("cpu"))
        mean, std = (torch.tensor(obj["norm"][k], dtype=torch.float32).view(1, -1, 1, 1) for k in ("mean", "std"))
        x = (torch.from_numpy(va.images).permute(0, 3, 1, 2) - mean) / std
        with torch.no_grad():
            kls[name] = float(distill_loss(student(x), anchor(x * scale + shift),
                                           torch.from_numpy(va.labels >= 0)))
    assert kls["distill"] < 0.7 * kls["plain"], kls


@pytest.mark.parametrize("name", ["dblidarnet-sim-v2-real-kitti-tracking.pt", "dblidarnet-sim-v2-kitti-tracking.pt"])
def test_the_shipped_weights_recorded_validation_is_the_mean_over_the_scored_classes(name):
    """Every validation record of the shipped checkpoints is the mean of its per-class IoUs over
    ``scored_classes`` (by name: car, pedestrian, cyclist), what validation computes today."""
    from dtsbench.labels import get_class_set
    from dtsbench.metrics.confusion import scored_classes

    obj = ckpt.load(Path(__file__).resolve().parents[1] / "baselines" / "weights" / name)
    names = obj["classes"]["names"]
    scored = [names[i] for i in scored_classes(get_class_set(obj["classes"]["name"]))]
    assert scored == ["car", "pedestrian", "cyclist"]
    history = obj["meta"]["history"]
    assert history
    for h in history:
        for key in ("val", "val_pseudo"):
            if f"{key}_iou" not in h:
                continue
            present = [h[f"{key}_iou"][n] for n in scored if h[f"{key}_iou"][n] is not None]
            assert h[f"{key}_miou"] == pytest.approx(float(np.mean(present)), abs=1e-4), (h["step"], key)
    best = [h for h in history if h.get("best")][-1]
    parts = [best[k] for k in ("val_miou", "val_pseudo_miou") if k in best]
    assert obj["meta"]["best_val_miou"] == pytest.approx(float(np.mean(parts)), abs=1e-4)
