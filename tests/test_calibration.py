"""dtsbench.training.calibration and ``dtsbench calibrate``: per-class logit offsets, fitted on
validation pixels, folded into the bias."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from dtsbench.cli import main
from dtsbench.errors import DtsbenchError
from dtsbench.runtime.atomic import sha256
from dtsbench.segmenters.dblidarnet import checkpoint as ckpt
from dtsbench.training.calibration import (BIAS_KEY, _iou_trying, _rival, fit_offsets, iou_at, mix_weights,
                                           scored_pixels, with_offsets)
from dtsbench.training.data import Examples
from test_dblidarnet import NORM, TINY, tiny_checkpoint


def _score(iou):
    return float(np.nanmean(iou[1:]))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(20, 400), c=st.integers(2, 5))
def test_fit_never_lowers_the_score_and_keeps_background_at_zero(seed, n, c):
    rng = np.random.default_rng(seed)
    logits = rng.normal(0, 1.5, (n, c)).astype(np.float32)
    labels = rng.integers(0, c, n)
    labels[rng.random(n) < 0.1] = -1                      # IGNORE pixels are not scored
    fit = fit_offsets(logits, labels, rounds=2)
    assert fit.offsets[0] == 0.0
    assert fit.miou_after >= fit.miou_before
    assert fit.miou_after == pytest.approx(_score(iou_at(logits, labels, fit.offsets)))
    assert fit.miou_before == pytest.approx(_score(iou_at(logits, labels, np.zeros(c))))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 200), c=st.integers(2, 5), k=st.integers(1, 4),
       g=st.integers(-10, 10), coarse=st.booleans())
def test_a_trial_against_the_fixed_rival_is_the_full_arg_max(seed, n, c, k, g, coarse):
    """Trying one class's offset against each pixel's best rival gives the IoU of the arg-max over
    all classes, ties included (coarse integer logits make them common: the lower id wins)."""
    k = min(k, c - 1)
    rng = np.random.default_rng(seed)
    logits = (rng.integers(-2, 3, (n, c)) if coarse else rng.normal(0, 1.5, (n, c))).astype(np.float32)
    labels = rng.integers(0, c, n)
    b = np.round(rng.integers(-5, 6, c) * 0.5, 6)
    b[0] = 0.0
    other, top = _rival(logits, b, k)
    trial = b.copy()
    trial[k] = g * 0.5
    np.testing.assert_array_equal(_iou_trying(logits, labels, k, g * 0.5, other, top),
                                  iou_at(logits, labels, trial))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 200), c=st.integers(2, 5),
       reps=st.lists(st.integers(0, 4), min_size=5, max_size=5))
def test_a_class_weighted_iou_is_the_iou_of_the_pixels_repeated(seed, n, c, reps):
    """Weighting class j's pixels by an integer m counts them as m copies: the weighted IoU (and so
    a trial against the fixed rival, which shares it) equals the plain IoU of the repeated pixels."""
    rng = np.random.default_rng(seed)
    logits = rng.normal(0, 1.5, (n, c)).astype(np.float32)
    labels = rng.integers(-1, c, n)
    m = np.asarray(reps[:c], np.float64)
    w = np.where(labels >= 0, m[np.clip(labels, 0, None)], 0.0)
    b = np.round(rng.integers(-4, 5, c) * 0.5, 6)
    rep = np.repeat(np.arange(n), w.astype(np.int64))
    np.testing.assert_allclose(iou_at(logits, labels, b, w), iou_at(logits[rep], labels[rep], b), rtol=1e-12)
    k = 1
    other, top = _rival(logits, b, k)
    np.testing.assert_allclose(_iou_trying(logits, labels, k, 0.5, other, top, w),
                               iou_at(logits, labels, np.r_[b[:k], 0.5, b[k + 1:]], w), rtol=1e-12)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), n=st.integers(1, 300), c=st.integers(2, 5))
def test_mix_weights_give_the_target_mix(seed, n, c):
    rng = np.random.default_rng(seed)
    labels = rng.integers(-1, c, n)
    target = rng.random(c) + 0.01
    w = mix_weights(labels, target) if (labels >= 0).any() else None
    if w is None:
        with pytest.raises(DtsbenchError):
            mix_weights(labels, target)
        return
    assert np.all(w[labels < 0] == 0)
    got = np.bincount(labels[labels >= 0], weights=w[labels >= 0], minlength=c)
    present = np.bincount(labels[labels >= 0], minlength=c) > 0
    want = np.where(present, target / target.sum(), 0.0)   # an absent class cannot be given weight
    np.testing.assert_allclose(got / len(labels[labels >= 0]), want, rtol=1e-9, atol=1e-12)


def test_reweighting_to_fewer_pedestrians_calls_fewer_pixels_pedestrian():
    """Ambiguous pixels (pedestrian and background equally likely in the logits): where pedestrians
    are common the IoU-best offset keeps calling them pedestrian; reweighted to a mix with few
    pedestrians, the fit moves the offset down (each false pedestrian costs more)."""
    rng = np.random.default_rng(0)
    n = 4000
    labels = rng.choice([0, 1], n, p=[0.5, 0.5])
    logits = np.zeros((n, 2), np.float32)
    logits[:, 1] = np.where(labels == 1, 1.0, -1.0) + rng.normal(0, 1.5, n).astype(np.float32)
    plain = fit_offsets(logits, labels)
    rare = fit_offsets(logits, labels, weights=mix_weights(labels, np.array([0.95, 0.05])))
    assert rare.offsets[1] < plain.offsets[1]
    with pytest.raises(DtsbenchError, match="class mix of 2 classes"):
        mix_weights(np.array([0, 2]), np.array([0.5, 0.5]))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000), shift=st.lists(st.integers(-20, 20), min_size=3, max_size=3))
def test_a_constant_shift_of_the_logits_is_undone(seed, shift):
    """Logits whose arg-max is the truth, then shifted per class by a constant on the grid: the fit
    restores a perfect score (the offsets need not be -shift exactly: any that separate do)."""
    rng = np.random.default_rng(seed)
    n = 600
    labels = rng.integers(0, 4, n)
    clean = rng.normal(0, 0.3, (n, 4)).astype(np.float32)
    clean[np.arange(n), labels] += 4.0                     # margin 4 over every other class
    s = np.array([0.0, *shift]) * 0.1
    fit = fit_offsets(clean + s.astype(np.float32), labels)
    assert fit.miou_after == pytest.approx(1.0)


def test_zero_offsets_when_nothing_helps():
    labels = np.array([0, 1, 2, 3] * 10)
    logits = np.eye(4, dtype=np.float32)[labels] * 5
    fit = fit_offsets(logits, labels)
    assert np.all(fit.offsets == 0) and fit.miou_after == 1.0 and fit.rounds == 1


def test_shapes_are_checked():
    with pytest.raises(ValueError, match="do not match"):
        fit_offsets(np.zeros((5, 4)), np.zeros(4, int))


def _examples(n=3, seed=0):
    rng = np.random.default_rng(seed)
    h, w = TINY.height, TINY.width
    img = np.zeros((n, h, w, 5), np.float32)
    img[..., 0] = rng.uniform(2, 30, (n, h, w))
    img[..., 1] = rng.uniform(-10, 10, (n, h, w))
    img[..., 2] = rng.uniform(-2, 1, (n, h, w))
    img[..., 3] = rng.uniform(0, 1, (n, h, w))
    img[..., 4] = np.linalg.norm(img[..., :3], axis=-1)
    lab = rng.integers(0, 4, (n, h, w)).astype(np.int8)
    lab[:, :2] = -1
    return Examples(img, lab, [("s", i) for i in range(n)])


def test_offsets_in_the_bias_shift_every_logit_by_exactly_them(tmp_path):
    obj = ckpt.load(tiny_checkpoint(tmp_path / "a.pt"))
    ex = _examples()
    off = np.array([0.0, -1.5, 0.7, 2.0])
    z0, y0 = scored_pixels(ckpt.build_model(obj), ex, NORM, torch.device("cpu"))
    cal = with_offsets(obj, off, {"why": "test"})
    z1, y1 = scored_pixels(ckpt.build_model(cal), ex, NORM, torch.device("cpu"))
    assert np.array_equal(y0, y1) and len(y0) == int((ex.labels >= 0).sum())
    np.testing.assert_allclose(z1 - z0, np.broadcast_to(off, z0.shape), atol=1e-4)
    assert cal["meta"]["calibrations"] == [{"offsets": off.tolist(), "why": "test"}]
    assert torch.equal(obj["state_dict"][BIAS_KEY], ckpt.load(tmp_path / "a.pt")["state_dict"][BIAS_KEY])
    again = with_offsets(cal, -off)                         # a second calibration is appended
    assert len(again["meta"]["calibrations"]) == 2
    torch.testing.assert_close(again["state_dict"][BIAS_KEY], obj["state_dict"][BIAS_KEY])


def test_a_half_precision_checkpoint_stays_half(tmp_path):
    obj = ckpt.load(tiny_checkpoint(tmp_path / "h.pt", half=True))
    cal = with_offsets(obj, np.array([0.0, 0.5, -0.5, 1.0]))
    assert cal["state_dict"][BIAS_KEY].dtype == torch.float16
    with pytest.raises(DtsbenchError, match="3 offsets for a classifier of 4"):
        with_offsets(obj, np.zeros(3))


def test_fit_scores_the_classes_asked_for():
    """``scored``: the mean is over those class ids only (the checkpoint's scored_classes)."""
    rng = np.random.default_rng(3)
    logits = rng.normal(0, 1.5, (300, 4)).astype(np.float32)
    labels = rng.integers(0, 4, 300)
    fit = fit_offsets(logits, labels, scored=(1, 2))
    assert fit.miou_before == pytest.approx(float(np.nanmean(iou_at(logits, labels, np.zeros(4))[[1, 2]])))
    assert fit.miou_after == pytest.approx(float(np.nanmean(iou_at(logits, labels, fit.offsets)[[1, 2]])))


def test_command_writes_a_loadable_calibrated_checkpoint(tmp_path, monkeypatch, capsys):
    import dtsbench.training.data as td

    src = tiny_checkpoint(tmp_path / "in.pt")
    seen = {}

    def fake_val(benchmark, view, max_val_frames=None, split=None):   # the benchmark's validation frames
        seen.update(benchmark=benchmark, view=view.name, max=max_val_frames, split=split)
        return _examples(4, seed=1)

    monkeypatch.setattr(td, "benchmark_val_examples", fake_val)
    monkeypatch.setattr("dtsbench.projection.get_view", lambda name: TINY)
    out, js = tmp_path / "out.pt", tmp_path / "fit.json"
    assert main(["calibrate", str(src), "--out", str(out), "--json", str(js)]) == 0
    assert seen == {"benchmark": "sim-v2", "view": "tiny", "max": None, "split": "val"}   # sim-v2 has one
    got = ckpt.load(out)
    rec = json.loads(js.read_text())
    assert got["meta"]["calibrations"][-1]["offsets"] == rec["offsets"]
    assert rec["val_miou_after"] >= rec["val_miou_before"] and rec["frames"] == 4
    assert rec["input"]["sha256"] == sha256(src) and rec["split"] == "val"
    assert rec["output_sha256"] == sha256(out)   # how the docs match a fit to its agreement run
    assert "optimizer" not in got and "wrote" in capsys.readouterr().out


def test_command_reweights_to_the_trained_class_mix_or_says_why_it_cannot(tmp_path, monkeypatch, capsys):
    import dtsbench.training.data as td

    monkeypatch.setattr(td, "benchmark_val_examples", lambda *a, **k: _examples(4, seed=1))
    monkeypatch.setattr("dtsbench.projection.get_view", lambda name: TINY)
    bare = tiny_checkpoint(tmp_path / "bare.pt")   # its meta records no training class mix
    assert main(["calibrate", str(bare), "--out", str(tmp_path / "x.pt"), "--class-mix", "trained"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("dtsbench: error:") and "bare.pt" in err
    assert "class_frequencies" in err
    assert not (tmp_path / "x.pt").exists()
    obj = ckpt.load(bare)
    obj["meta"] = {**obj["meta"], "class_frequencies": [0.9, 0.07, 0.02, 0.01]}
    src = tmp_path / "mixed.pt"
    ckpt.save_obj(src, obj)
    js_o, js_t = tmp_path / "o.json", tmp_path / "t.json"
    assert main(["calibrate", str(src), "--out", str(tmp_path / "o.pt"), "--json", str(js_o)]) == 0
    assert main(["calibrate", str(src), "--out", str(tmp_path / "t.pt"), "--json", str(js_t),
                 "--class-mix", "trained"]) == 0
    o, t = json.loads(js_o.read_text()), json.loads(js_t.read_text())
    assert o["class_mix"] == "observed" and t["class_mix"] == {"trained": [0.9, 0.07, 0.02, 0.01]}
    # the labels are uniform over 4 classes, so reweighting to 90 % background changes the IoUs fitted
    assert t["val_iou_before"] != o["val_iou_before"]
    assert ckpt.load(tmp_path / "t.pt")["meta"]["calibrations"][-1]["class_mix"] == t["class_mix"]
