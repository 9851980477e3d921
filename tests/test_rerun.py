"""Rerun recordings of a run (dtsbench.outputs.recording; evaluate / render --rerun), read back with Rerun's own API."""
from __future__ import annotations

import sys

import numpy as np
import pytest

rr = pytest.importorskip("rerun")

import dtsbench  # noqa: E402
from dtsbench.cli import main  # noqa: E402
from dtsbench.fusers.association import associate  # noqa: E402
from dtsbench.labels import IGNORE, OBJECTS  # noqa: E402
from dtsbench.outputs.recording import RerunRecorder, read_recording  # noqa: E402
from dtsbench.scan import Scan  # noqa: E402
from readers_fixtures import SEMKITTI  # noqa: E402

needs_semkitti = pytest.mark.skipif(not SEMKITTI.exists(), reason="shared SemanticKITTI files absent")
POINT_ROWS = ("ground_truth", "segmenter", "fused/none", "fused/bayes",
              "flips/segmenter", "flips/none", "flips/bayes")


def _column(path, entity: str, component: str) -> list:
    from rerun.chunk import RrdReader

    out = []
    for chunk in RrdReader(str(path)).stream():
        if chunk.entity_path == entity and not chunk.is_static:
            batch = chunk.to_record_batch()
            scans = batch.column("scan").to_pylist()
            out.extend(zip(scans, batch.column(component).to_pylist()))
    return [v for _, v in sorted(out, key=lambda x: x[0])]


@needs_semkitti
def test_recording_of_ten_real_scans_holds_every_row_per_scan(tmp_path):
    seq = dtsbench.open_dataset(SEMKITTI).sequence("00")
    rng = np.random.default_rng(0)
    path = tmp_path / "run.rrd"
    flips_seg = {}
    with RerunRecorder(path) as rec:
        rec.reset("00", OBJECTS, ["none", "bayes"])
        prev = None
        for i in range(10):
            f = seq.frame(i)
            keep = slice(None, None, 25)  # every 25th real point: a small recording
            scan = Scan(f.scan.points[keep], f.scan.pose, f.scan.timestamp, "00", f.scan.frame)
            gt = None if f.labels is None else f.labels[keep]
            seg = rng.integers(0, 4, len(scan))
            rec.log_scan(scan, gt, seg, {"none": seg, "bayes": np.zeros(len(scan), np.int64)})
            if prev is not None:
                m = associate(prev[0], scan)
                ok = m >= 0
                flips_seg[i] = int((prev[1][m[ok]] != seg[ok]).sum())
            prev = (scan, seg)
    got = read_recording(path)
    ents = got["entities"]
    for row in POINT_ROWS:
        want = [0, 1, 2] if row == "ground_truth" else list(range(10))  # 3 labelled scans
        assert ents[f"/world/00/ego/{row}"]["scans"] == want, row
        assert "Points3D:positions" in ents[f"/world/00/ego/{row}"]["components"]
    assert ents["/world/00/ego"]["scans"] == list(range(10))
    assert "Transform3D:translation" in ents["/world/00/ego"]["components"]
    assert ents["/metrics/00/flip_rate/segmenter"]["scans"] == list(range(1, 10))
    assert ents["/metrics/00/iou/bayes"]["scans"] == [0, 1, 2]
    assert "/world/00" in got["static"]  # the class colours (AnnotationContext)
    assert "/world" in got["static"]  # z up
    # the ego pose drives the recording: translations are the scans' poses
    tr = np.array(_column(path, "/world/00/ego", "Transform3D:translation")).reshape(10, 3)
    np.testing.assert_allclose(tr, [seq.frame(i).scan.pose[:3, 3] for i in range(10)], atol=1e-5)
    # the flips entity holds exactly the points whose label changed along the association
    n_flips = [len(v) for v in _column(path, "/world/00/ego/flips/segmenter", "Points3D:positions")]
    assert n_flips[0] == 0 and all(n_flips[i] == flips_seg[i] for i in range(1, 10))
    assert all(len(v) == 0 for v in _column(path, "/world/00/ego/flips/bayes", "Points3D:positions"))
    ids = _column(path, "/world/00/ego/ground_truth", "Points3D:class_ids")[0]
    assert set(ids) <= {0, 1, 2, 3, len(OBJECTS.names)}  # not scored -> the extra id
    assert len(OBJECTS.names) in ids and IGNORE not in ids


@needs_semkitti
@pytest.mark.slow
def test_render_rerun_ten_scans_of_semantic_kitti(tmp_path, capsys):
    path = tmp_path / "render.rrd"
    rc = main(["render", str(SEMKITTI), "--frames", "0:10", "--warmup", "0", "--segmenter", "projection",
               "--fuser", "none,bayes", "--rerun", str(path), "--out", str(tmp_path)])
    assert rc == 0, capsys.readouterr().err
    ents = read_recording(path)["entities"]
    for row in POINT_ROWS:
        want = [0, 1, 2] if row == "ground_truth" else list(range(10))
        assert ents[f"/world/00/ego/{row}"]["scans"] == want, row
    assert (tmp_path / "strip.png").exists()  # 10 scans still fit a strip


@needs_semkitti
@pytest.mark.slow
def test_evaluate_rerun_on_a_bag_and_warm_up_scans_are_not_logged(tmp_path, capsys):
    pytest.importorskip("rosbags")
    from dtsbench.datasets.rosbag import write_bag

    seq = dtsbench.open_dataset(SEMKITTI).sequence("00")
    bag = write_bag(tmp_path / "drive", [seq.frame(i).scan for i in range(3)])
    path = tmp_path / "eval.rrd"
    assert main(["evaluate", "--data", str(bag), "--segmenter", "projection", "--fuser", "none,bayes",
                 "--out", str(tmp_path / "o"), "--no-progress", "--json", "--rerun", str(path)]) == 0
    ents = read_recording(path)["entities"]
    assert "/world/drive/ego/ground_truth" not in ents  # a bag has no labels
    assert not any(e.startswith("/metrics/drive/iou") for e in ents)
    assert ents["/world/drive/ego/fused/bayes"]["scans"] == [0, 1, 2]
    path2 = tmp_path / "render.rrd"
    assert main(["render", str(bag), "--frames", "1:3", "--warmup", "1", "--segmenter", "projection",
                 "--fuser", "bayes", "--rerun", str(path2), "--out", str(tmp_path)]) == 0
    ents = read_recording(path2)["entities"]
    assert ents["/world/drive/ego/segmenter"]["scans"] == [1, 2]
    assert ents["/metrics/drive/flip_rate/bayes"]["scans"] == [1, 2]  # scan 0 ran as the previous scan
    capsys.readouterr()


@needs_semkitti
def test_render_rerun_beyond_a_strip_writes_the_recording_only(tmp_path, capsys):
    pytest.importorskip("rosbags")
    from dtsbench.datasets.rosbag import write_bag

    seq = dtsbench.open_dataset(SEMKITTI).sequence("00")
    scans = []
    for k in range(14):  # 14 scans: more than a strip holds (every 40th real point, poses driving on)
        s = seq.frame(k % 10).scan
        scans.append(Scan(s.points[::40], s.pose, 0.1 * k, "00", k))
    bag = write_bag(tmp_path / "long", scans, tf=False)
    path = tmp_path / "long.rrd"
    assert main(["render", str(bag), "--frames", "0:14", "--segmenter", "projection", "--fuser", "none",
                 "--rerun", str(path), "--out", str(tmp_path)]) == 0
    assert capsys.readouterr().out.split() == [str(path)]
    assert not (tmp_path / "strip.png").exists()
    assert read_recording(path)["entities"]["/world/long/ego/fused/none"]["scans"] == list(range(14))
    assert main(["render", str(bag), "--frames", "0:14", "--segmenter", "projection"]) == 2  # no --rerun: too wide
    assert "at most 12 scans" in capsys.readouterr().err


def test_missing_rerun_names_the_viewer_group(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "rerun", None)
    for argv in (["render", "--rerun", str(tmp_path / "x.rrd"), "--segmenter", "projection"],
                 ["evaluate", "--rerun", str(tmp_path / "x.rrd"), "--segmenter", "projection",
                  "--data", str(tmp_path), "--out", str(tmp_path / "o")]):
        rc = main(argv)
        err = capsys.readouterr().err.strip().splitlines()
        assert rc == 2 and len(err) == 1, err
        assert err[0].startswith("dtsbench: error: ") and "optional dependency group 'viewer'" in err[0]
