"""The predictions segmenter (issue 28): probabilities and hard labels read back, every mismatch one
line naming the file, round trips through evaluate on the shared SemanticKITTI frames, and a full
disk under --save-probabilities."""
from __future__ import annotations

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

import dtsbench.outputs.predictions as outp
from dtsbench.errors import DataError, DtsbenchError, OutputError
from dtsbench.evaluation.evaluate import evaluate
from dtsbench.evaluation.scorers import evaluation_scorers
from dtsbench.labels import OBJECTS, SEMANTIC_KITTI_19
from dtsbench.scan import Scan
from dtsbench.segmenters.predictions import PredictionsSegmenter
from toydata_benchmark import SHARED_DATA, ToyDataset

SK = SHARED_DATA / "semantickitti"
needs_sk = pytest.mark.skipif(not SK.is_dir(), reason="shared SemanticKITTI sample absent")
slow = pytest.mark.timeout(1800)   # whole evaluations of 124k-point scans (and numba compiles on a cold cache)


def scan(n: int, seq: str = "00", frame: int = 0) -> Scan:
    return Scan(np.zeros((n, 4), np.float32), sequence=seq, frame=frame)


def write_npz(root, probs, classes=OBJECTS.names, seq="00", stem="000000"):
    p = outp.probability_path(root, seq, stem)
    p.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(p, probs=probs, classes=np.asarray(classes))
    return p


def write_label(root, ids, seq="00", stem="000000"):
    p = root / "sequences" / seq / "predictions" / f"{stem}.label"
    p.parent.mkdir(parents=True, exist_ok=True)
    np.asarray(ids, "<u4").tofile(p)
    return p


# -- every mismatch: one line naming the file --------------------------------------------------
@pytest.mark.parametrize("probs, classes, match", [
    (np.full((5, 4), 0.25, np.float32), OBJECTS.names, None),
    (np.full((4, 4), 0.25, np.float32), OBJECTS.names, "shape"),
    (np.full((5, 4), 1, np.int64), OBJECTS.names, "int64"),
    (np.full((5, 4), np.nan, np.float32), OBJECTS.names, "not finite"),
    (np.full((5, 4), 0.5, np.float32), OBJECTS.names, "do not sum to 1"),
    (np.full((5, 4), 0.25, np.float32), ("a", "b", "c", "d"), "the run scores"),
])
def test_probability_mismatches(tmp_path, probs, classes, match):
    p = write_npz(tmp_path, probs, classes)
    seg = PredictionsSegmenter(tmp_path, classes="objects")
    if match is None:
        assert seg.predict(scan(5)).shape == (5, 4)
        return
    with pytest.raises(DataError, match=match) as e:
        seg.predict(scan(5))
    assert str(p) in str(e.value) and "\n" not in str(e.value)


def test_truncated_and_missing_files(tmp_path):
    p = write_npz(tmp_path, np.full((5, 4), 0.25, np.float32))
    seg = PredictionsSegmenter(tmp_path)
    p.write_bytes(p.read_bytes()[:40])
    with pytest.raises(DataError, match="truncated") as e:
        seg.predict(scan(5))
    assert str(p) in str(e.value)
    with pytest.raises(DataError, match="no predictions for this scan"):
        seg.predict(scan(5, frame=1))
    lab = tmp_path / "lab"
    q = write_label(lab, [10, 40, 30, 31, 40])
    segl = PredictionsSegmenter(lab, confidence=0.9)
    segl.classes = OBJECTS
    q.write_bytes(q.read_bytes()[:-2])
    with pytest.raises(DataError, match="truncated") as e:
        segl.predict(scan(5))
    assert str(q) in str(e.value)
    write_label(lab, [10, 40, 30, 31])
    with pytest.raises(DataError, match="holds 4 uint32 labels; the scan has 5"):
        segl.predict(scan(5))
    write_label(lab, [10, 40, 30, 31, 77777])
    with pytest.raises(DataError, match="outside the label map"):
        segl.predict(scan(5))
    with pytest.raises(DataError, match="give their likelihood"):
        PredictionsSegmenter(lab)


def test_cli_truncated_prediction_exits_2(tmp_path):
    q = write_label(tmp_path, np.zeros(10, np.uint32))
    p = subprocess.run([sys.executable, "-m", "dtsbench.cli", "evaluate", "--data", str(SK), "--segmenter",
                        "predictions", "--segmenter-opt", f"path={tmp_path}", "--segmenter-opt", "confidence=0.9",
                        "--fuser", "none", "--max-frames", "1", "--no-progress"],
                       capture_output=True, text=True, timeout=300)
    assert p.returncode == 2, p.stderr
    err = [ln for ln in p.stderr.splitlines() if str(q) in ln]
    assert len(err) == 1 and "truncated" in err[0], p.stderr


def test_likelihoods(tmp_path):
    write_label(tmp_path, [10, 40, 30, 31, 0])   # car, road (background), person, bicyclist, unlabeled
    seg = PredictionsSegmenter(tmp_path, confidence=0.7)
    seg.classes = OBJECTS
    probs = seg.predict(scan(5))
    np.testing.assert_allclose(probs[:4], np.array([[0.1, 0.7, 0.1, 0.1], [0.7, 0.1, 0.1, 0.1],
                                                    [0.1, 0.1, 0.7, 0.1], [0.1, 0.1, 0.1, 0.7]]), atol=1e-6)
    np.testing.assert_allclose(probs[4], 0.25)   # known but unscored: no information
    cm = np.array([[90, 5, 0, 0], [10, 80, 0, 0], [0, 0, 8, 4], [0, 0, 2, 6]])
    res = tmp_path / "results.json"
    res.write_text(json.dumps({"class_names": list(OBJECTS.names),
                               "totals": [{"fuser": "none", "confusion": cm.tolist()}]}))
    seg = PredictionsSegmenter(tmp_path, confusion=res)
    seg.classes = OBJECTS
    probs = seg.predict(scan(5))
    m = cm + 1.0
    np.testing.assert_allclose(probs[0], m[:, 1] / m[:, 1].sum(), rtol=1e-6)   # P(true | predicted car)
    seg.classes = SEMANTIC_KITTI_19
    with pytest.raises(DataError, match="the run scores") as e:
        seg.predict(scan(5))
    assert str(res) in str(e.value)
    with pytest.raises(DtsbenchError, match="not both"):
        PredictionsSegmenter(tmp_path, confidence=0.9, confusion=res)


@settings(max_examples=60, deadline=None)
@given(arrays(np.float64, (20, 4), elements=st.floats(0.0, 1.0)), st.floats(0.0, 1e-3))
def test_float16_keeps_the_arg_max(raw, eps):
    p = raw + 1e-9
    p[:, 1] = p[:, 0] + eps   # near ties that float16 merges or swaps
    p /= p.sum(axis=1, keepdims=True)
    q = outp.to_float16(p)
    assert q.dtype == np.float16 and (q.argmax(axis=1) == p.argmax(axis=1)).all()
    assert np.abs(q.astype(np.float64).sum(axis=1) - 1).max() < 1e-2


# -- round trips through evaluate on the shared SemanticKITTI frames -------------------------
def _run(tmp, name, fusers, **kw):
    return evaluate(str(SK), fusers=fusers, out=tmp / name, progress=False, figure=False,
                    scorers=evaluation_scorers(fusers.split(",")), **kw)


def _same(a, b, tol):
    for ra, rb in zip(a.records + a.totals, b.records + b.totals):
        assert ra["fuser"] == rb["fuser"]
        for c, v in ra["iou"].items():
            assert (v is None and rb["iou"][c] is None) or abs(v - rb["iou"][c]) <= tol, (ra["fuser"], c)
        fa, fb = ra["consistency"]["flip_rate"], rb["consistency"]["flip_rate"]
        assert (fa is None and fb is None) or abs(fa - fb) <= tol


@slow
@needs_sk
def test_round_trip_probabilities_and_labels(tmp_path):
    P, L = tmp_path / "P", tmp_path / "L"
    first = _run(tmp_path, "a", "none,bayes", segmenter="projection", save_probabilities=P)
    again = _run(tmp_path, "b", "none,bayes", segmenter="predictions", segmenter_opts={"path": P})
    _same(first, again, 1e-6)
    assert again.totals[1]["gain_ci"] and again.totals[1]["bootstrap"]["resamples"] > 0
    hard = _run(tmp_path, "c", "none", segmenter="projection", save_predictions=L)
    replay = _run(tmp_path, "d", "none", segmenter="predictions", segmenter_opts={"path": L, "confidence": 0.8})
    assert [r["iou"] for r in hard.records] == [r["iou"] for r in replay.records]
    assert [r["confusion"] for r in hard.totals] == [r["confusion"] for r in replay.totals]
    # the labelled run's confusion matrix as the likelihood
    # the labelled run's confusion matrix as the likelihood: a point labelled j takes, with no fusion,
    # the class most likely true given j (column j's arg-max), so each column of the confusion moves there
    cm = _run(tmp_path, "e", "none", segmenter="predictions", segmenter_opts={"path": L, "confusion": tmp_path / "c" / "results.json"})
    m = np.asarray(hard.totals[0]["confusion"], dtype=np.float64) + 1.0
    to = (m / m.sum(axis=0, keepdims=True)).T.astype(np.float32).argmax(axis=1)
    assert (to != np.arange(len(to))).any()   # the projection's cyclists are mostly wrong: a column moves
    for rh, rc in zip(hard.records + hard.totals, cm.records + cm.totals):
        moved = np.zeros_like(np.asarray(rh["confusion"]))
        np.add.at(moved.T, to, np.asarray(rh["confusion"]).T)
        assert np.asarray(rc["confusion"]).tolist() == moved.tolist()


@slow
@needs_sk
def test_ground_truth_as_19_class_predictions(tmp_path):
    pred = tmp_path / "pred" / "sequences" / "00" / "predictions"
    pred.mkdir(parents=True)
    for f in sorted((SK / "sequences" / "00" / "labels").glob("*.label")):
        shutil.copy(f, pred / f.name)
    res = _run(tmp_path, "r", "none,bayes", segmenter="predictions", classes="semantic-kitti-19", max_frames=3,
               segmenter_opts={"path": tmp_path / "pred", "confidence": 0.9})
    none = next(r for r in res.totals if r["fuser"] == "none")
    present = [c for c, v in none["iou"].items() if v is not None]
    assert len(present) > 5 and all(none["iou"][c] == 1.0 for c in present)
    assert any(r["fuser"] == "bayes" for r in res.totals)


# -- a full disk under --save-probabilities ----------------------------------------------------
def test_full_disk_loses_no_finished_sequence(tmp_path, monkeypatch):
    ds = ToyDataset(n_seqs=2, n_frames=3, n_points=60)
    P, out = tmp_path / "P", tmp_path / "out"
    real, calls = outp.atomic_write_bytes, []

    def full(path, data, **kw):
        calls.append(path)
        if len(calls) == 5:   # the second scan of the second sequence
            raise OSError(28, "No space left on device")
        return real(path, data, **kw)

    monkeypatch.setattr(outp, "atomic_write_bytes", full)
    with pytest.raises(OutputError, match="No space left") as e:
        evaluate(ds, segmenter="oracle", fusers="none", out=out, save_probabilities=P, progress=False, figure=False)
    assert "\n" not in str(e.value)
    res = json.loads((out / "results.json").read_text())
    assert {r["sequence"] for r in res["records"]} == {"0000"}
    assert sorted(p.name for p in (P / "sequences" / "0000" / "probabilities").iterdir()) == \
        ["000000.npz", "000001.npz", "000002.npz"]   # all of it, and no temporary file
    monkeypatch.setattr(outp, "atomic_write_bytes", real)
    evaluate(ds, segmenter="oracle", fusers="none", out=out, save_probabilities=P, progress=False, figure=False)
    assert len(list(P.glob("sequences/*/probabilities/*.npz"))) == 6
    replay = evaluate(ds, segmenter="predictions", segmenter_opts={"path": P}, fusers="none", progress=False,
                      figure=False)
    assert all(v in (None, 1.0) for r in replay.totals for v in r["iou"].values())


def test_bench_shows_the_replay_ratio():
    from rich.console import Console

    from dtsbench.outputs.tables import bench_table, replay_ratio

    st = {k: {"median_ms": v, "scans_per_s": 1000 / v} for k, v in
          (("read", 20.0), ("segment", 10.0), ("fuse:bayes", 25.0), ("score:bayes", 5.0), ("end_to_end", 60.0))}
    res = {"segmenter": "predictions", "fusers": ["bayes"], "sequence": "00", "scans": 8, "points_median": 124000,
           "stages": st, "sensor_hz": 10.0, "real_time_factor": 100 / 60}
    assert replay_ratio(res) == 2.0
    con = Console(width=100, record=True)
    con.print(bench_table(res))
    text = con.export_text()
    assert "end to end / reading" in text and "2.00x" in text
