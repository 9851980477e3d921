"""dtsbench's predictions scored by the logic of the official SemanticKITTI API.

``api_scores`` re-implements what ``evaluate_semantics.py`` (numpy backend) of
github.com/PRBonn/semantic-kitti-api computes, without installing it: it reads the label maps from
a data config yaml (the 19-class ``semantic-kitti.yaml`` and, for the objects task,
``semantic-kitti-objects-api.yaml``, both shipped in ``dtsbench/data``), remaps the lower 16 bits of
every label and prediction through a lookup table of size max raw id + 100 (unknown ids -> 0),
adds (prediction, ground truth) pairs to a confusion matrix, zeroes the columns of ignored
learning classes, and takes IoU = tp / (tp + fp + fn + 1e-15) per class and its mean over the
classes not ignored.
"""
from __future__ import annotations

import json
import shutil
import subprocess
from importlib import resources
from pathlib import Path

import numpy as np
import pytest
import yaml

from toydata_benchmark import write_semantic_kitti

DTSBENCH = shutil.which("dtsbench") or "dtsbench"


def shipped_config(name: str) -> dict:
    return yaml.safe_load(resources.files("dtsbench.data").joinpath(f"{name}.yaml").read_text())


def api_scores(dataset: Path, predictions: Path, cfg: dict, sequences: list[str]) -> tuple[float, np.ndarray]:
    """(mean IoU, IoU per learning class) as the API's evaluate_semantics.py computes them."""
    learning_map = {int(k): int(v) for k, v in cfg["learning_map"].items()}
    n = len(cfg["learning_map_inv"])
    ignored = [int(k) for k, v in cfg["learning_ignore"].items() if v]
    included = [c for c in range(n) if c not in ignored]
    remap = np.zeros(max(learning_map) + 100, dtype=np.int32)
    remap[list(learning_map)] = list(learning_map.values())
    conf = np.zeros((n, n), dtype=np.int64)  # rows: prediction, columns: ground truth
    for seq in sequences:
        labels = sorted((dataset / "sequences" / seq / "labels").glob("*.label"))
        preds = sorted((predictions / "sequences" / seq / "predictions").glob("*.label"))
        assert [p.name for p in preds] == [p.name for p in labels]
        for lf, pf in zip(labels, preds):
            gt = remap[np.fromfile(lf, dtype=np.int32) & 0xFFFF]
            pr = remap[np.fromfile(pf, dtype=np.int32) & 0xFFFF]
            assert gt.shape == pr.shape  # the API pairs the i-th label with the i-th prediction
            np.add.at(conf, (pr, gt), 1)
    conf[:, ignored] = 0
    tp = np.diag(conf).astype(np.float64)
    fp = conf.sum(axis=1) - tp
    fn = conf.sum(axis=0) - tp
    iou = tp / (tp + fp + fn + 1e-15)
    return float(iou[included].mean()), iou


NOISY_FUSER = '''
import numpy as np

class Noisy:
    """Replaces a seeded 30 % of the points' scores with random ones (errors of every kind)."""
    def __init__(self):
        self.rng = np.random.default_rng(7)
    def reset(self):
        pass
    def update(self, scan, probs):
        out = probs.copy()
        pick = self.rng.random(len(out)) < 0.3
        out[pick] = self.rng.random((int(pick.sum()), out.shape[1])).astype(out.dtype)
        return out
'''


def _evaluate(tmp_path, classes):
    root = write_semantic_kitti(tmp_path / "sk", n_seqs=2, n_frames=3, n_points=800, seed=5)
    plugin = tmp_path / "noisy.py"
    plugin.write_text(NOISY_FUSER)
    pred, out = tmp_path / "pred", tmp_path / "run"
    p = subprocess.run([DTSBENCH, "evaluate", "--data", str(root), "--segmenter", "oracle", "--fuser",
                        f"{plugin}:Noisy", "--classes", classes, "--save-predictions", str(pred),
                        "--out", str(out), "--no-progress"], capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stderr
    results = json.loads((out / "results.json").read_text())
    return root, pred, results, p.stdout


@pytest.mark.slow
def test_objects_predictions_are_scored_by_the_api_with_the_shipped_config(tmp_path):
    root, pred, results, _ = _evaluate(tmp_path, "objects")
    cfg = shipped_config("semantic-kitti-objects-api")
    mean, iou = api_scores(root, pred, cfg, ["00", "01"])
    total = results["totals"][0]
    names = results["class_names"]  # background, car, pedestrian, cyclist = learning ids 1..4
    for i, name in enumerate(names):
        assert iou[i + 1] == pytest.approx(total["iou"][name], rel=1e-12, abs=1e-15), name
    assert all(0 < total["iou"][n] < 1 for n in names)  # errors of every kind: a real comparison
    # the API's mean runs over its 4 learning classes (background included)
    assert mean == pytest.approx(np.mean([total["iou"][n] for n in names]), rel=1e-12)
    # before: background was written as 0 (unlabeled), which no API config can score
    written = np.concatenate([np.fromfile(f, dtype="<u4") for f in sorted(pred.rglob("*.label"))])
    assert set(np.unique(written & 0xFFFF)) <= {40, 10, 30, 31}


def test_the_objects_api_config_agrees_with_dtsbench_label_maps():
    from dtsbench.datasets.semantic_kitti import label_lut
    from dtsbench.labels import IGNORE

    cfg = shipped_config("semantic-kitti-objects-api")
    lut = label_lut("objects")
    sk = shipped_config("semantic-kitti")
    assert set(cfg["learning_map"]) == set(sk["learning_map"])
    for raw, lid in cfg["learning_map"].items():
        assert lid == (0 if lut[raw] == IGNORE else lut[raw] + 1), raw
    for lid, raw in cfg["learning_map_inv"].items():
        assert cfg["learning_map"][raw] == lid  # what dtsbench writes reads back as itself
    assert cfg["learning_map"][31] == cfg["learning_map"][32] == 4  # bicyclist and motorcyclist: cyclist


@pytest.mark.slow
def test_semantic_kitti_19_iou_and_official_miou_equal_the_apis(tmp_path):
    root, pred, results, stdout = _evaluate(tmp_path, "semantic-kitti-19")
    cfg = shipped_config("semantic-kitti")
    mean, iou = api_scores(root, pred, cfg, ["00", "01"])
    total = results["totals"][0]
    for i, name in enumerate(results["class_names"]):  # learning ids 1..19
        want = total["iou"][name]
        assert iou[i + 1] == pytest.approx(0.0 if want is None else want, rel=1e-12, abs=1e-15), name
    assert total["miou_official"] == pytest.approx(mean, rel=1e-12)
    assert "official mIoU" in stdout and "SemanticKITTI API" in stdout


def test_only_semantic_kitti_19_records_carry_an_official_miou(tmp_path):
    from dtsbench.evaluation.evaluate import evaluate

    root = write_semantic_kitti(tmp_path / "sk", n_seqs=1, n_frames=2, n_points=300)
    recs = evaluate(root, segmenter="oracle", fusers="none", classes="objects", progress=False)
    assert all("miou_official" not in r for r in recs)
    recs = evaluate(root, segmenter="oracle", fusers="none", classes="semantic-kitti-19", progress=False)
    for r in recs:
        present = [v for v in r["iou"].values() if v is not None]
        assert r["miou"] == pytest.approx(np.mean(present))
        assert r["miou_official"] == pytest.approx(sum(present) / 19)
