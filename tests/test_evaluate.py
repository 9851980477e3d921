"""The evaluation loop: oracle scores, several fusers on one segmenter output, unlabelled scans,
plugin faults, resume, class sets, saved predictions, the scorer hook, the CLI end to end."""
from __future__ import annotations

import json
import re
import subprocess
import sys

import numpy as np
import pytest

import dtsbench
from dtsbench.errors import DtsbenchError, PluginError
from dtsbench.evaluation.evaluate import evaluate
from dtsbench.labels import IGNORE
from dtsbench.metrics import ConfusionMatrix

from toydata_benchmark import (SHARED_DATA, ConstantFuser, RandomFuser, ToyDataset, write_kitti_tracking,
                               write_semantic_kitti)

SEMANTIC_KITTI = SHARED_DATA / "semantickitti"


def _per_seq(records):
    return [r for r in records if r["sequence"] != "total"]


def test_oracle_scores_one_on_present_classes_only():
    ds = ToyDataset(n_seqs=2, n_frames=3, n_points=200)
    # make class 3 absent from sequence 0001's ground truth
    seq = ds.sequence("0001")
    orig = seq.frame

    def no_cyclists(i):
        f = orig(i)
        lab = f.labels.copy()
        lab[lab == 3] = IGNORE
        return type(f)(f.scan, lab, None)

    seq.frame = no_cyclists
    records = dtsbench.evaluate(ds, segmenter="oracle", fusers=["none"], progress=False)
    assert [r["sequence"] for r in records] == ["0000", "0001", "total"]
    for r in records:
        assert r["diagnostic"] is True and r["segmenter"] == "oracle"
        assert r["miou"] == 1.0
    assert records[1]["iou"]["cyclist"] is None  # absent: "-", not 0 or 1
    assert records[0]["iou"] == {"background": 1.0, "car": 1.0, "pedestrian": 1.0, "cyclist": 1.0}
    assert records[2]["iou"]["cyclist"] == 1.0 and records[2]["scans"] == 6


def test_scores_equal_summed_confusion_and_totals_sum_before_dividing():
    ds = ToyDataset(n_seqs=2, n_frames=3, n_points=150)
    records = evaluate(ds, segmenter="oracle", fusers=[RandomFuser(3)], progress=False)
    total_cm = ConfusionMatrix(4)
    for r in _per_seq(records):
        f = RandomFuser(3)
        cm = ConfusionMatrix(4)
        for i in range(3):
            frame = ds.sequence(r["sequence"]).frame(i)
            probs = np.zeros((len(frame.scan), 4), np.float32)
            cm.update(frame.labels, f.update(frame.scan, probs).argmax(1))
        assert r["confusion"] == cm.tolist()
        assert r["iou"]["car"] == pytest.approx(cm.compute()[1])
        assert r["miou"] == pytest.approx(cm.miou([1, 2, 3]))
        total_cm.merge(cm)
    total = records[-1]
    assert total["sequence"] == "total" and total["confusion"] == total_cm.tolist()
    assert total["miou"] == pytest.approx(total_cm.miou([1, 2, 3]))


class CountingSegmenter:
    """Uniform probabilities; counts predict calls."""

    name = "counting"

    def __init__(self):
        from dtsbench.labels import OBJECTS

        self.classes = OBJECTS
        self.calls = 0
        self.resets = 0

    def reset(self):
        self.resets += 1

    def predict(self, scan):
        self.calls += 1
        p = np.full((len(scan), 4), 0.1, np.float32)
        p[:, 0] = 0.7
        return p


class SeeingFuser:
    """Records what it is given."""

    name = "seeing"

    def __init__(self):
        self.seen = []
        self.probs_ids = []

    def reset(self):
        pass

    def update(self, scan, probs):
        self.seen.append((scan.sequence, scan.frame))
        self.probs_ids.append(id(probs))
        return probs


def test_segmenter_runs_once_per_scan_for_several_fusers_and_unlabelled_scans_stream():
    ds = ToyDataset(n_seqs=2, n_frames=4, n_points=100, labelled={0, 2})
    seg, a, b = CountingSegmenter(), SeeingFuser(), SeeingFuser()
    b.name = "seeing2"
    records = evaluate(ds, segmenter=seg, fusers=[a, b, ConstantFuser(1)], progress=False)
    assert seg.calls == 8 and seg.resets == 2
    assert a.seen == b.seen == [(s, i) for s in ("0000", "0001") for i in range(4)]
    assert a.probs_ids == b.probs_ids  # the same array handed to every fuser
    for r in _per_seq(records):
        assert r["scans"] == 4 and r["scored_scans"] == 2
        assert r["diagnostic"] is False
    assert [r["fuser"] for r in records[:3]] == ["seeing", "seeing2", "constant"]


def test_plugin_faults_are_one_line_errors_naming_the_plugin(tmp_path):
    class Raising(SeeingFuser):
        name = "raising"

        def update(self, scan, probs):
            if scan.sequence == "0001":
                raise ValueError("boom\nsecond line")
            return probs

    class BadShape(SeeingFuser):
        name = "badshape"

        def update(self, scan, probs):
            return probs[:-1]

    class NaNs(SeeingFuser):
        name = "nans"

        def update(self, scan, probs):
            out = probs.copy()
            out[0, 0] = np.nan
            return out

    class Ints(SeeingFuser):
        name = "ints"

        def update(self, scan, probs):
            return probs.astype(np.int64)

    ds = ToyDataset(n_seqs=2, n_frames=2, n_points=50)
    out = tmp_path / "run"
    with pytest.raises(PluginError) as exc:
        evaluate(ds, segmenter="oracle", fusers=[Raising()], out=out, progress=False)
    msg = str(exc.value)
    assert "raising" in msg and "ValueError: boom second line" in msg and "0001" in msg and "\n" not in msg
    kept = json.loads((out / "results.json").read_text())
    assert [r["sequence"] for r in kept["records"]] == ["0000"] and kept["complete"] is False
    assert (out / "results.csv").read_text().count("\n") == 3  # header, 0000, total
    for cls, words in ((BadShape, "shape (49, 4), expected (50, 4)"), (NaNs, "NaN"), (Ints, "dtype int64")):
        with pytest.raises(PluginError, match=cls.name) as exc:
            evaluate(ds, segmenter="oracle", fusers=[cls()], progress=False)
        assert words in str(exc.value)


def test_resume_skips_finished_sequences_and_gives_the_same_results(tmp_path):
    ds = ToyDataset(n_seqs=3, n_frames=3, n_points=120)
    ref = evaluate(ds, segmenter="oracle", fusers=["none", RandomFuser(5)], progress=False)

    class FailOnce(RandomFuser):
        fail = True

        def reset(self):
            super().reset()

        def update(self, scan, probs):
            if scan.sequence == "0001" and scan.frame == 1 and FailOnce.fail:
                raise RuntimeError("injected fault")
            return super().update(scan, probs)

    flaky = FailOnce(5)
    flaky.name = "random"
    out = tmp_path / "run"
    with pytest.raises(PluginError, match="injected fault"):
        evaluate(ds, segmenter="oracle", fusers=["none", flaky], out=out, progress=False)
    reads_before = {s: ds.sequence(s).reads for s in ds.sequences}
    FailOnce.fail = False
    again = evaluate(ds, segmenter="oracle", fusers=["none", flaky], out=out, progress=False)
    reads = {s: ds.sequence(s).reads - reads_before[s] for s in ds.sequences}
    assert reads == {"0000": 0, "0001": 3, "0002": 3}  # the finished sequence was not recomputed

    def strip(rs):
        return [{k: v for k, v in r.items() if not k.startswith("timings") and k != "scans_per_s"} for r in rs]

    assert strip(again) == strip(ref)
    saved = json.loads((out / "results.json").read_text())
    assert saved["complete"] is True and strip(saved["records"] + saved["totals"]) == strip(ref)
    # A third run with the same --out recomputes nothing.
    before = {s: ds.sequence(s).reads for s in ds.sequences}
    evaluate(ds, segmenter="oracle", fusers=["none", flaky], out=out, progress=False)
    assert {s: ds.sequence(s).reads for s in ds.sequences} == before
    # Other settings into the same folder are refused, not mixed.
    with pytest.raises(DtsbenchError, match="other settings"):
        evaluate(ds, segmenter="oracle", fusers=["none"], out=out, progress=False)


class Counts:
    """A scorer's result: scans and car points, summed across sequences with ``+``."""

    def __init__(self, scans=0, car=0):
        self.scans, self.car = scans, car

    def __add__(self, other):
        return Counts(self.scans + other.scans, self.car + other.car)


class CountScorer:
    """An extra per-fuser scorer: counts scans and the points labelled car."""

    name = "toy_score"

    def reset(self, sequence, classes, fusers):
        self.counts = {f: Counts() for f in fusers}
        self.lat = []

    def update(self, out):
        assert out.frame.labels is not None  # scorers see the ground truth
        for f, c in self.counts.items():
            self.counts[f] = c + Counts(1, int((out.step.labels[f] == 1).sum()))
        self.lat.append(out.latency(next(iter(self.counts))))

    def state(self):
        return dict(self.counts)

    @staticmethod
    def fields(c, classes):
        return {"toy_score": {"scans": c.scans, "car_points": c.car}}

    @staticmethod
    def restore(record):
        return Counts(record["toy_score"]["scans"], record["toy_score"]["car_points"])


def test_scorer_hook_results_land_in_records_and_totals(tmp_path):
    ds = ToyDataset(n_seqs=2, n_frames=3, n_points=100)
    records = evaluate(ds, segmenter="oracle", fusers=["none", ConstantFuser(1)], scorers=[CountScorer()],
                       out=tmp_path / "o", progress=False)
    by = {(r["sequence"], r["fuser"]): r for r in records}
    assert by[("0000", "none")]["toy_score"]["scans"] == 3
    assert by[("0000", "constant")]["toy_score"]["car_points"] == sum(len(ds.sequence("0000").frame(i).scan) for i in range(3))
    assert by[("total", "constant")]["toy_score"]["scans"] == 6
    header = (tmp_path / "o" / "results.csv").read_text().splitlines()[0]
    assert "toy_score.scans" in header and "toy_score.car_points" in header


def test_class_set_follows_the_segmenter_and_mismatch_is_refused(tmp_path):
    root = write_semantic_kitti(tmp_path / "sk", n_seqs=1, n_frames=2, n_points=100)
    r19 = evaluate(root, segmenter="oracle", fusers="none", classes="semantic-kitti-19", progress=False)
    assert r19[0]["classes"] == "semantic-kitti-19" and len(r19[0]["iou"]) == 19
    assert len(r19[0]["scored_classes"]) == 19
    objs = evaluate(root, segmenter="oracle", fusers="none", progress=False)
    assert objs[0]["classes"] == "objects" and objs[0]["scored_classes"] == ["car", "pedestrian", "cyclist"]
    seg = CountingSegmenter()  # predicts OBJECTS
    with pytest.raises(DtsbenchError, match="segmenter predicts 'objects'"):
        evaluate(root, segmenter=seg, fusers="none", classes="semantic-kitti-19", progress=False)
    with pytest.raises(DtsbenchError, match="no-such-set"):
        evaluate(root, segmenter="oracle", fusers="none", classes="no-such-set", progress=False)


def test_save_predictions_semantic_kitti_original_ids(tmp_path):
    from dtsbench.datasets.semantic_kitti import label_lut

    root = write_semantic_kitti(tmp_path / "sk", n_seqs=1, n_frames=3, n_points=200, unlabelled_from=2)
    for classes, expect in (("semantic-kitti-19", None), ("objects", {0: 40, 1: 10, 2: 30, 3: 31})):
        pred_dir = tmp_path / f"pred-{classes}"
        evaluate(root, segmenter="oracle", fusers="none", classes=classes, save_predictions=pred_dir, progress=False)
        files = sorted((pred_dir / "sequences" / "00" / "predictions").glob("*.label"))
        assert [f.name for f in files] == ["000000.label", "000001.label", "000002.label"]  # unlabelled too
        raw = np.fromfile(root / "sequences" / "00" / "labels" / "000001.label", dtype="<u4") & 0xFFFF
        pred = np.fromfile(files[1], dtype="<u4")
        assert pred.shape == raw.shape
        lut = label_lut(classes)
        ours = lut[raw]
        ok = ours != IGNORE
        if expect is None:
            # the original ids back, moving classes as their static class (252 moving-car -> 10 car)
            want = np.where(raw == 252, 10, raw)
            assert np.array_equal(pred[ok], want[ok])
        else:
            assert np.array_equal(pred[ok], np.vectorize(expect.get)(ours[ok]))


def test_save_predictions_kitti_tracking_layout(tmp_path):
    pytest.importorskip("dtsbench.sim.kitti_format")
    root = write_kitti_tracking(tmp_path / "kt", n_seqs=1, n_frames=2, n_points=100)
    pred_dir = tmp_path / "pred"
    evaluate(root, segmenter="oracle", fusers=["none", ConstantFuser(2)], save_predictions=pred_dir, progress=False)
    gt = np.fromfile(root / "training" / "point_labels" / "0000" / "000001.label", dtype="<u4") & 0xFFFF
    none = np.fromfile(pred_dir / "none" / "0000" / "000001.label", dtype="<u4")
    const = np.fromfile(pred_dir / "constant" / "0000" / "000001.label", dtype="<u4")
    ds = dtsbench.open_dataset(root)
    labels = ds.sequence("0000").frame(1).labels
    ok = labels != IGNORE
    assert np.array_equal(none[ok], gt[ok]) and set(const.tolist()) == {2}


def test_api_forwarder_and_max_frames():
    ds = ToyDataset(n_seqs=2, n_frames=5, n_points=50)
    import dtsbench.evaluation.evaluate  # noqa: F401  (the submodule import must not break dtsbench.evaluate(...))

    records = dtsbench.evaluate(ds, sequences=["0001"], segmenter="oracle", fusers="none", max_frames=2, progress=False)
    assert [r["sequence"] for r in records] == ["0001", "total"] and records[0]["scans"] == 2
    with pytest.raises(DtsbenchError, match="no sequence 0009"):
        dtsbench.evaluate(ds, sequences=["0009"], segmenter="oracle", fusers="none", progress=False)


# -- the command line ---------------------------------------------------------------------------
def _cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "dtsbench.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=120, **kw)


@pytest.mark.skipif(not SEMANTIC_KITTI.is_dir(), reason="shared SemanticKITTI sample absent")
def test_cli_oracle_on_real_semantic_kitti(tmp_path):
    out = tmp_path / "run"
    p = _cli("evaluate", "--data", SEMANTIC_KITTI, "--segmenter", "oracle", "--fuser", "none",
             "--out", out, "--no-progress")
    assert p.returncode == 0, p.stderr
    assert "oracle (diagnostic)" in p.stdout and "100.0" in p.stdout
    res = json.loads((out / "results.json").read_text())
    rec = res["records"][0]
    assert rec["sequence"] == "00" and rec["scans"] == 10 and rec["scored_scans"] == 3
    present = [n for n, v in rec["iou"].items() if v is not None]
    assert "car" in present and all(rec["iou"][n] == 1.0 for n in present)
    assert res["command"].startswith("dtsbench evaluate") and "numpy" in res["versions"]
    m = res["machine"]   # what its timings are true on
    assert m["cpus"] >= 1 and len(m["load_1_5_15"]) == 3 and m["cpu"]
    assert (out / "iou.png").stat().st_size > 1000
    assert (out / "results.csv").read_text().splitlines()[1].startswith("00,oracle (diagnostic),none,objects,1")


def test_cli_plugin_error_is_one_line_and_results_stay(tmp_path):
    plugin = tmp_path / "bad_fuser.py"
    plugin.write_text(
        "class Bad:\n"
        "    def reset(self):\n        pass\n"
        "    def update(self, scan, probs):\n"
        "        if scan.sequence == '01':\n            raise KeyError('no such thing')\n"
        "        return probs\n"
    )
    root = write_semantic_kitti(tmp_path / "sk", n_seqs=2, n_frames=2, n_points=80)
    out = tmp_path / "run"
    p = _cli("evaluate", "--data", root, "--segmenter", "oracle", "--fuser", f"{plugin}:Bad", "--out", out)
    assert p.returncode == 2
    # without a terminal, progress comes as plain lines "dtsbench: sequence 00: 2/2 scans (0 s)"
    progress = re.compile(r"^dtsbench: [^:]+: \d+/\S+ scans \(")
    lines = [ln for ln in p.stderr.strip().splitlines() if not progress.match(ln)]
    assert len(lines) == 1 and lines[0].startswith("dtsbench: error: fuser 'Bad'") and "KeyError" in lines[0]
    assert "Traceback" not in p.stderr
    kept = json.loads((out / "results.json").read_text())
    assert [r["sequence"] for r in kept["records"]] == ["00"]


def test_cli_options_parse_as_yaml_scalars():
    from dtsbench.cli.options import parse_fuser_opts, parse_opts

    assert parse_opts(["a=0.3", "b=true", "c=3", "d=hello", "e=null"], "x") == \
        {"a": 0.3, "b": True, "c": 3, "d": "hello", "e": None}
    with pytest.raises(DtsbenchError):
        parse_opts(["novalue"], "--segmenter-opt")
    assert parse_fuser_opts(["none:x=1"], ["none"]) == {"none": {"x": 1}}
    with pytest.raises(DtsbenchError, match="takes"):
        parse_fuser_opts(["gate=0.3"], ["none"])  # NoFuser takes no options
    with pytest.raises(DtsbenchError, match="no fuser 'bayes'"):
        parse_fuser_opts(["bayes:gate=0.3"], ["none"])


def test_default_data_is_the_embedded_benchmark_test_split(tmp_path, monkeypatch):
    bm = pytest.importorskip("dtsbench.sim.benchmark")
    pytest.importorskip("dtsbench.sim.kitti_format")
    root = write_kitti_tracking(tmp_path / "kt", n_seqs=1, n_frames=2, n_points=100)
    calls = []

    def fake(name=bm.DEFAULT_BENCHMARK, split="test", progress=True):
        calls.append((name, split))
        return root

    monkeypatch.setattr(bm, "benchmark_path", fake)
    records = evaluate(segmenter="oracle", fusers="none", progress=False)
    assert calls == [(bm.DEFAULT_BENCHMARK, "test")] and records[0]["miou"] == 1.0
    evaluate(benchmark=bm.DEFAULT_BENCHMARK, split="train", segmenter="oracle", fusers="none", progress=False)
    assert calls[-1] == (bm.DEFAULT_BENCHMARK, "train")
    import gymnasium as gym

    import dtsbench.env  # noqa: F401

    env = gym.make("dtsbench/Synthetic-v0", max_points=1024).unwrapped
    assert calls[-1] == (bm.DEFAULT_BENCHMARK, "test") and env.sequence_id == "0000"
    with pytest.raises(DtsbenchError, match="not both"):
        evaluate(root, benchmark=bm.DEFAULT_BENCHMARK, segmenter="oracle", fusers="none", progress=False)


def test_fusers_cannot_change_each_others_input():
    class InPlace(SeeingFuser):
        name = "inplace"

        def update(self, scan, probs):
            probs *= 0.5
            return probs

    ds = ToyDataset(n_seqs=1, n_frames=2, n_points=50)
    with pytest.raises(PluginError, match="inplace.*read-only"):
        evaluate(ds, segmenter="oracle", fusers=["none", InPlace()], progress=False)
    alone = evaluate(ds, segmenter="oracle", fusers=[InPlace()], progress=False)  # its own copy to spoil
    assert alone[0]["miou"] == 1.0


def test_an_evaluation_without_the_network_does_not_import_torch(tmp_path):
    """torch (2 s to import) is DBLiDARNet's: the projection baseline with no fuser runs the whole
    command without it (the resume fingerprint once pulled it in through the checkpoint reader's hash)."""
    root = write_kitti_tracking(tmp_path / "kt", n_seqs=1, n_frames=2, n_points=200, seed=0)
    code = ("import sys; from dtsbench.cli import entry\n"
            f"sys.argv = ['dtsbench', 'evaluate', '--data', {str(root)!r}, '--segmenter', 'projection', "
            f"'--fuser', 'none', '--out', {str(tmp_path / 'run')!r}, '--no-progress']\n"
            "try:\n    entry()\nexcept SystemExit as e:\n    assert not e.code, e.code\n"
            "print('torch' in sys.modules)")
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert p.stdout.strip().splitlines()[-1] == "False"
