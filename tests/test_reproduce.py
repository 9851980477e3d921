"""``dtsbench reproduce``: the protocols are the paper's, the tables come out beside its numbers,
a rerun resumes, and bad input is one line."""
from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from dtsbench.errors import DtsbenchError
from dtsbench.training import reproduce as R

TEX = Path(__file__).resolve().parents[2] / "shared" / "paper" / "DeepTemporalSeg.tex"


def test_split_resolution_and_recipe_are_the_papers():
    from dtsbench.projection import get_view
    from dtsbench.segmenters.dblidarnet.net import PRESETS
    from dtsbench.training.losses import class_weights

    paper = R.paper_tables()
    assert get_view(R.VIEWS["table4"]).shape == (64, 324)
    assert get_view(R.VIEWS["table2"]).shape == get_view(R.VIEWS["table3"]).shape == (64, 512)
    assert (R.RECIPE["lr"], R.RECIPE["l2"], R.RECIPE["batch_size"]) == (1e-4, 5e-4, 2)
    w = class_weights(R.RECIPE["class_weights"], np.full(4, 0.25))
    assert list(w) == [1, 4, 10, 20]       # heavier pedestrian and cyclist, as the paper says
    if TEX.is_file():
        tex = TEX.read_text()
        assert "64 \\times 324 \\times 5" in tex and "64 \\times 512 \\times 5" in tex
        assert re.search(r"learning rate of \$1e\^\{-4\}\$, weight decay of \$5e\^\{-4\}\$ and batch size of \$2\$", tex)
        assert "contains 20 sequences" in tex and "train on the second set and test on the first set" in tex
    rows = list(paper["table4"]["rows"])
    assert len(rows) == 20 and "0001" not in rows
    folds = R.table4_folds(rows)
    assert folds[0]["train"] == folds[1]["test"] and folds[1]["train"] == folds[0]["test"]
    assert not set(folds[0]["test"]) & set(folds[1]["test"])
    assert sorted(folds[0]["test"] + folds[1]["test"]) == sorted(rows)
    assert folds[0]["test"] == ["0000", "0003", "0005", "0007", "0009", "0011", "0013", "0015", "0017", "0019"]
    assert all(p in PRESETS for p in paper["table3"]["presets"].values())
    assert {u["preset"] for u in R.units("table3", Path("."), None, True)} == set(paper["table3"]["presets"].values())


@given(st.sets(st.integers(0, 9999), min_size=0, max_size=30))
@settings(max_examples=60, deadline=None)
def test_folds_share_no_sequence_and_each_trains_on_the_others_test(ids):
    seqs = [f"{i:04d}" for i in ids]
    if len(seqs) < 2:
        with pytest.raises(DtsbenchError, match="fold"):
            R.table4_folds(seqs)
        return
    a, b = R.table4_folds(seqs)
    assert a["train"] == b["test"] and b["train"] == a["test"] and a["test"] and b["test"]
    assert not set(a["test"]) & set(b["test"]) and set(a["test"]) | set(b["test"]) == set(seqs)
    assert abs(len(a["test"]) - len(b["test"])) <= 1


def test_rows_hold_ours_the_papers_and_the_difference():
    r = R._row("0000", "DBLiDARNet", {"car": 0.5, "pedestrian": None, "cyclist": 0.25}, [76.2, "-", 29.6])
    assert r["ours"] == {"car": 50.0, "pedestrian": None, "cyclist": 25.0, "mean": 37.5}
    assert r["paper"]["pedestrian"] is None and r["diff"]["car"] == pytest.approx(-26.2)
    assert r["diff"]["cyclist"] == pytest.approx(-4.6) and r["diff"]["pedestrian"] is None


def _one_line(capsys, argv) -> str:
    from dtsbench.cli import main

    assert main(argv) == 2
    lines = capsys.readouterr().err.strip().splitlines()   # notes (a benchmark generated) come before it
    errors = [line for line in lines if line.startswith("dtsbench: error:")]
    assert len(errors) == 1 and errors[0] == lines[-1]
    return errors[0]


def test_bad_input_is_one_line(tmp_path, capsys):
    import torch

    kitti = tmp_path / "kitti" / "training" / "label_02"
    kitti.mkdir(parents=True)
    (kitti / "0000.txt").write_text("")
    err = _one_line(capsys, ["reproduce", "table4", "--data", str(tmp_path / "kitti"), "--out", str(tmp_path / "o")])
    assert "velodyne" in err and "data_tracking_velodyne.zip" in err
    (tmp_path / "sq" / "lidar_2d").mkdir(parents=True)
    err = _one_line(capsys, ["reproduce", "table2", "--data", str(tmp_path / "sq"), "--out", str(tmp_path / "o")])
    assert "ImageSet" in err and "train.txt" in err and "SqueezeSeg" in err
    if not torch.cuda.is_available():
        err = _one_line(capsys, ["reproduce", "table4", "--device", "cuda", "--out", str(tmp_path / "o")])
        assert "CUDA is not available" in err
    assert not (tmp_path / "o" / "results.json").exists()


@pytest.fixture(scope="module")
def sim_cache(tmp_path_factory):
    return tmp_path_factory.mktemp("cache")


@pytest.fixture
def tiny_benchmark(sim_cache, monkeypatch):
    """A small simulated benchmark as the default one (4 x 4 train scans, 2 x 3 test scans),
    generated once per module."""
    from dtsbench.sim import benchmark as B

    monkeypatch.setenv("DTSBENCH_CACHE", str(sim_cache))
    sim = B.BENCHMARKS[B.DEFAULT_BENCHMARK].sim_version
    splits = {"train": B.SplitSpec(seed=1, sequences=4, frames=4), "test": B.SplitSpec(seed=2, sequences=2, frames=3)}
    monkeypatch.setitem(B.BENCHMARKS, "tiny", B.BenchmarkSpec("tiny", "", splits, sim_version=sim))
    monkeypatch.setattr(B, "DEFAULT_BENCHMARK", "tiny")
    return B


def test_an_empty_fold_is_one_line(tiny_benchmark, tmp_path, capsys):
    err = _one_line(capsys, ["reproduce", "table4", "--sequence", "0000", "--out", str(tmp_path / "o")])
    assert "fold 2" in err and "--sequence" in err


def test_the_squeezeseg_reader_reads_what_the_simulator_writes(tiny_benchmark, tmp_path):
    from dtsbench.datasets.base import open_dataset
    from dtsbench.projection import get_view, project
    from dtsbench.sim.squeezeseg_layout import write_lidar_2d

    train, test = (tiny_benchmark.benchmark_path("tiny", s) for s in ("train", "test"))
    root = write_lidar_2d(tmp_path / "sq", {"train": train, "val": test}, max_frames=2)
    names = (root / "ImageSet" / "train.txt").read_text().split()
    assert len(names) == 4 * 2 and len((root / "ImageSet" / "val.txt").read_text().split()) == 2 * 2
    ds = open_dataset(root, options={"split": "train"})
    assert ds.format == "squeezeseg" and len(ds.sequences) == 4
    assert sum(len(ds.sequence(s)) for s in ds.sequences) == 8
    assert len(open_dataset(root, options={"split": "val"}).sequences) == 2
    fr = ds.sequence(ds.sequences[0]).frame(0)
    src = open_dataset(train).sequence("0000").frame(0)
    proj = project(src.scan.points, get_view("squeezeseg"))
    assert np.allclose(fr.scan.points, proj.image[proj.mask][:, :4])
    assert np.array_equal(fr.labels, np.maximum(src.labels[proj.owner[proj.mask]], 0))
    assert set(np.unique(fr.labels)) <= {0, 1, 2, 3}


def _run(capsys, argv) -> str:
    from dtsbench.cli import main

    assert main(argv) == 0
    return capsys.readouterr().out


@pytest.mark.slow
def test_table4_end_to_end_and_a_rerun_resumes(tiny_benchmark, tmp_path, capsys):
    out = tmp_path / "t4"
    # --max-frames 2 (of 4): fewer scans to train on and score; the folds, the rows and the resume are the same
    argv = ["reproduce", "table4", "--steps", "2", "--max-frames", "2", "--out", str(out), "--no-progress"]
    first = _run(capsys, argv)
    data = json.loads((out / "results.json").read_text())
    assert data["complete"] and data["view"] == "kitti-tracking" and data["data"]["simulated"]
    a, b = data["folds"]
    assert a["train"] == b["test"] and b["train"] == a["test"] and not set(a["test"]) & set(b["test"])
    assert {u["step"] for u in data["done"]} == {2} and all(Path(u["checkpoint"]).is_file() for u in data["done"])
    assert data["versions"] and data["recipe"]["lr"] == 1e-4
    assert "79.2" in first and "53.2" in first and "not the paper's data" in first
    assert {r["method"] for r in data["rows"]} == {"DBLiDARNet", "Bayes filter"}
    scored = {(r["sequence"], r["fuser"]) for u in data["done"] for r in u["records"]}
    assert scored == {(f"{i:04d}", f) for i in range(4) for f in ("none", "bayes")}
    stamp = (out / "fold1" / "model.pt").stat().st_mtime_ns
    assert _run(capsys, argv) == first                          # a rerun skips what is finished
    assert (out / "fold1" / "model.pt").stat().st_mtime_ns == stamp
    csv = (out / "results.csv").read_text().splitlines()
    assert csv[0] == "row,method,class,ours,paper,diff" and len(csv) == 1 + 4 * len(data["rows"])
    # an interrupted unit: its evaluation and record gone, the checkpoint kept -> resumed, not retrained
    data["done"] = data["done"][:1]
    (out / "results.json").write_text(json.dumps(data))
    assert _run(capsys, argv) == first
    other = ["reproduce", "table4", "--steps", "3", "--max-frames", "2", "--out", str(out)]
    assert "other settings" in _one_line(capsys, other)


@pytest.mark.slow
def test_table2_on_the_simulated_squeezeseg_layout(tiny_benchmark, tmp_path, capsys):
    out = tmp_path / "t2"
    text = _run(capsys, ["reproduce", "table2", "--steps", "1", "--max-frames", "2", "--out", str(out), "--no-progress"])
    data = json.loads((out / "results.json").read_text())
    assert data["view"] == "squeezeseg" and data["complete"] and (out / "sim-squeezeseg" / "ImageSet" / "val.txt").is_file()
    assert [r["row"] for r in data["rows"]] == list(R.paper_tables()["table2"]["rows"])
    mine = next(r for r in data["rows"] if r["row"] == "DBLiDARNet")
    assert mine["paper"]["car"] == 75.1 and mine["method"] == "dblidarnet"
    assert "75.1" in text and "SqueezeSegV2" in text
    assert {u["test"]["split"] for u in data["done"]} == {"val"}
