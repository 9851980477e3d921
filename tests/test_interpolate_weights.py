"""scripts/interpolate_weights.py: weight-space interpolation of two checkpoints and its alpha rule."""
from __future__ import annotations

from pathlib import Path

import pytest
from scripts_loader import load_script
import torch

from dtsbench.segmenters.dblidarnet import checkpoint as ckpt
from test_dblidarnet import NORM, TINY, tiny_checkpoint

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def mod():
    return load_script("interpolate_weights")


def test_end_points_and_middle(mod, tmp_path):
    a = ckpt.load(tiny_checkpoint(tmp_path / "a.pt", seed=0))["state_dict"]
    b = ckpt.load(tiny_checkpoint(tmp_path / "b.pt", seed=1))["state_dict"]
    for alpha, want in ((0.0, a), (1.0, b)):
        got = mod.interpolate(a, b, alpha)
        assert all(torch.equal(got[k], want[k]) for k in got)
    mid = mod.interpolate(a, b, 0.25)
    k = next(k for k, v in a.items() if v.is_floating_point() and not torch.equal(v, b[k]))
    assert torch.allclose(mid[k], 0.75 * a[k] + 0.25 * b[k], atol=1e-6)
    ints = [k for k, v in a.items() if not v.is_floating_point()]
    assert ints and all(torch.equal(mid[k], b[k]) for k in ints)      # BatchNorm step counts: B's


def test_refuses_what_cannot_be_mixed(mod, tmp_path):
    pa = tiny_checkpoint(tmp_path / "a.pt")
    other = dict(NORM, mean=[0.0] * 5)
    import dataclasses

    from dtsbench.labels import OBJECTS
    from dtsbench.segmenters.dblidarnet.net import DBLiDARNet
    from test_dblidarnet import SLIM

    pb = ckpt.save(tmp_path / "b.pt", DBLiDARNet(config=SLIM), classes=OBJECTS, view=TINY, norm=other)
    with pytest.raises(ValueError, match="norm differ"):
        mod.check_pair(ckpt.load(pa), ckpt.load(pb), pa, pb)
    pc = ckpt.save(tmp_path / "c.pt", DBLiDARNet(config=dataclasses.replace(SLIM, decoder_layers=(1, 1))),
                   classes=OBJECTS, view=TINY, norm=NORM)
    with pytest.raises(ValueError, match="config differ"):
        mod.check_pair(ckpt.load(pa), ckpt.load(pc), pa, pc)
    with pytest.raises(ValueError, match="different tensors|shapes"):
        mod.interpolate(ckpt.load(pa)["state_dict"], ckpt.load(pc)["state_dict"], 0.5)


def test_alpha_rule_takes_the_largest_alpha_within_the_budget(mod):
    seen = []

    def score(alpha):               # falls by 10 points per unit of alpha
        seen.append(alpha)
        return 70.0 - 10.0 * alpha

    alpha, trials = mod.choose_alpha(score, budget=3.0)
    assert alpha == pytest.approx(0.3)
    assert seen[0] == 0.0 and seen[1] == 1.0 and seen[-1] == pytest.approx(0.3)
    assert trials[-1]["score"] == pytest.approx(67.0)
    assert mod.choose_alpha(lambda a: 50.0, budget=0.0)[0] == 1.0       # B loses nothing: B
    assert mod.choose_alpha(lambda a: 50.0 - 100 * a, budget=1.0)[0] == 0.0


def test_cli_writes_a_loadable_checkpoint_with_its_parents(mod, tmp_path):
    from dtsbench.segmenters.dblidarnet.segmenter import DBLiDARNetSegmenter

    pa = tiny_checkpoint(tmp_path / "a.pt", seed=0, half=True)
    pb = tiny_checkpoint(tmp_path / "b.pt", seed=1, half=True)
    assert mod.main([str(pa), str(pb), "--alpha", "0.5", "--out", str(tmp_path / "c.pt")]) == 0
    obj = ckpt.load(tmp_path / "c.pt")
    info = obj["meta"]["interpolated"]
    assert info["alpha"] == 0.5 and info["a"]["sha256"] == ckpt.sha256(pa) and info["b"]["sha256"] == ckpt.sha256(pb)
    assert all(v.dtype == torch.float16 for v in obj["state_dict"].values() if v.is_floating_point())
    DBLiDARNetSegmenter(weights=tmp_path / "c.pt", device="cpu")
    assert mod.main([str(pa), str(pb), "--alpha", "1.5", "--out", str(tmp_path / "d.pt")]) == 2
