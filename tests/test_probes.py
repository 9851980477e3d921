"""Reliability, third round (issue 30): what probing the ROS, Rerun, Ray, sweep and training paths
found, each case through the installed ``dtsbench`` command: one line and exit 2 (or a clean
exit 0), never a signal, a traceback or a silently wrong or lost result.

The tests that run the command many times (``forked``) run it as forks of one process that has made
evaluate's slow imports (torch, Open3D, matplotlib) once (``forked_cli``): each run is still a process
of its own through the same entry point, with its own exit status, signal and output; the other tests
run the installed command."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from forked_cli import ForkedCli
from toydata_benchmark import SHARED_DATA, write_semantic_kitti

DTSBENCH = shutil.which("dtsbench") or "dtsbench"
REAL = SHARED_DATA / "semantickitti"


def run(*args, timeout=300, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([DTSBENCH, *map(str, args)], capture_output=True, text=True, timeout=timeout, **kw)


@pytest.fixture(scope="module")
def forked():
    """``forked(*args)``: ``run(*args)`` as a fork of one process that has imported what evaluate imports."""
    cli = ForkedCli()
    yield lambda *args, timeout=300: cli.run(args, timeout=timeout)
    cli.close()


NOTES = ("dtsbench: warning: ", "dtsbench: starting a local Ray instance", "dtsbench sweep: ",
         "dtsbench: backend=auto")
KERNELS_NOTE = "numba kernels are not cached yet"


def one_error_line(p: subprocess.CompletedProcess) -> str:
    """The single ``dtsbench: error:`` line of a failed run (exit 2, no traceback)."""
    assert p.returncode == 2, (p.returncode, p.stdout, p.stderr)
    assert "Traceback" not in p.stderr, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip() and not ln.startswith(NOTES) and KERNELS_NOTE not in ln]
    assert len(lines) == 1 and lines[0].startswith("dtsbench: error: "), p.stderr
    return lines[0]


def semantic(tmp_path, **kw) -> Path:
    kw = {"n_seqs": 2, "n_frames": 3, "n_points": 200, "seed": 0, **kw}
    return write_semantic_kitti(tmp_path / "sk", **kw)


# -- 1: an output path never replaces what is not a regular file --------------------------------
def test_an_output_that_is_a_pipe_or_a_folder_is_refused_not_replaced(tmp_path):
    data = semantic(tmp_path, n_seqs=1, n_frames=2)
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    p = run("bench", "--data", data, "--segmenter", "oracle", "--workers", "1", "--max-frames", "1",
            "--save", fifo, timeout=600)
    assert "is a named pipe, not a regular file" in one_error_line(p) and str(fifo) in p.stderr
    assert Path(fifo).is_fifo()
    out = tmp_path / "out"
    out.mkdir()
    os.mkfifo(out / "results.csv")
    p = run("evaluate", "--data", data, "--segmenter", "oracle", "--out", out, "--no-progress")
    assert "results.csv: exists and is a named pipe" in one_error_line(p)
    assert (out / "results.csv").is_fifo() and not (out / "results.json").exists()
    (tmp_path / "iou").mkdir()
    p = run("evaluate", "--data", data, "--segmenter", "oracle", "--out", tmp_path / "iou2", "--no-progress",
            "--rerun", tmp_path / "iou")
    assert "is a folder" in one_error_line(p)


@pytest.mark.skipif(os.geteuid() != 0, reason="making a device node needs root")
@pytest.mark.skipif(not REAL.is_dir(), reason="shared SemanticKITTI sample absent")
def test_training_into_a_device_node_leaves_the_device(tmp_path):
    dev = tmp_path / "fakenull"
    os.mknod(dev, 0o666 | 0o020000, os.makedev(1, 3))
    p = run("train", "--data", REAL, "--steps", "1", "--batch-size", "1", "--crop-width", "64", "--out", dev,
            timeout=600)
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr
    errors = [ln for ln in p.stderr.splitlines() if ln.startswith("dtsbench: error: ")]
    assert len(errors) == 1 and "is a device, not a regular file" in errors[0]
    assert dev.is_char_device()


# -- 3: a Rerun recording is written whole, and never lost to a rerun or a failed run ----------
def test_rerun_recordings_survive_reruns_and_failures(tmp_path, forked):
    pytest.importorskip("rerun")
    data = semantic(tmp_path, n_seqs=2, n_frames=3)
    rrd, out = tmp_path / "run.rrd", tmp_path / "out"
    args = ["evaluate", "--data", data, "--segmenter", "oracle", "--fuser", "none,bayes", "--out", out,
            "--no-progress", "--rerun", rrd]
    p = forked(*args)
    assert p.returncode == 0, p.stderr
    size = rrd.stat().st_size
    assert size > 10_000 and not list(tmp_path.glob(".run.rrd.*"))
    # the same command again: every sequence is finished, the recording stays as it was
    p = forked(*args)
    assert p.returncode == 0, p.stderr
    assert "kept as it was" in p.stderr and rrd.stat().st_size == size
    # a run that fails (bad input) leaves the old recording
    bad = tmp_path / "bad"
    shutil.copytree(data, bad)
    (bad / "sequences" / "00" / "velodyne" / "000001.bin").write_bytes(b"\0" * 7)
    p = forked("evaluate", "--data", bad, "--segmenter", "oracle", "--out", tmp_path / "out2", "--no-progress",
            "--rerun", rrd)
    assert "000001.bin" in one_error_line(p)
    assert rrd.stat().st_size == size and not list(tmp_path.glob(".run.rrd.*"))
    # a resumed run would record only the remaining sequences: refused, the file kept
    partial = tmp_path / "partial"
    assert forked("evaluate", "--data", data, "--segmenter", "oracle", "--fuser", "none,bayes", "--out", partial,
               "--no-progress", "--sequence", "00").returncode == 0
    cfg = json.loads((partial / "results.json").read_text())
    cfg["config"]["sequences"] = ["00", "01"]   # as if the run had stopped after its first sequence
    cfg["complete"] = False
    (partial / "results.json").write_text(json.dumps(cfg))
    p = forked("evaluate", "--data", data, "--segmenter", "oracle", "--fuser", "none,bayes", "--out", partial,
            "--no-progress", "--rerun", rrd)
    assert "a resumed run records only the sequences it computes: 00 finished before" in one_error_line(p)
    assert rrd.stat().st_size == size
    # places where no file can be made: one line each
    for where in ("/proc/x/run.rrd", "/proc/run.rrd"):
        line = one_error_line(forked("evaluate", "--data", data, "--segmenter", "oracle", "--out", tmp_path / "o3",
                                  "--rerun", where))
        assert line.startswith("dtsbench: error: /proc/"), line


# -- 6: a plugin cannot change the scan the others see -----------------------------------------
EDITS = '''
import numpy as np

class EditPoints:
    def reset(self):
        pass
    def update(self, scan, probs):
        scan.points[:, 2] += 5.0
        return probs

class EditPose:
    def reset(self):
        pass
    def update(self, scan, probs):
        scan.pose[0, 3] = 100.0
        return probs

class Loud:
    name = "loud"
    classes = None
    def __init__(self, scale=10.0, shift=0.0):
        self.scale, self.shift = float(scale), float(shift)
    def reset(self):
        pass
    def predict(self, scan):
        p = np.full((len(scan), 4), 0.25, np.float32)
        return p * self.scale + self.shift
'''


@pytest.mark.parametrize("cls", ["EditPoints", "EditPose"])
def test_a_fuser_that_edits_the_scan_fails_in_one_line(tmp_path, cls):
    plugin = tmp_path / "edits.py"
    plugin.write_text(EDITS)
    data = semantic(tmp_path, n_seqs=1, n_frames=2)
    p = run("evaluate", "--data", data, "--segmenter", "oracle", "--fuser", f"bayes,{plugin}:{cls}",
            "--out", tmp_path / "out", "--no-progress", "--workers", "1")
    line = one_error_line(p)
    assert f"fuser '{cls}'" in line and "read-only" in line


# -- 7: a segmenter's output must be probabilities ---------------------------------------------
@pytest.mark.parametrize("opts", [["scale=10"], ["scale=-1"], ["scale=0"]], ids=["x10", "negative", "zero-rows"])
def test_a_segmenter_that_returns_no_probabilities_fails_in_one_line(tmp_path, opts):
    plugin = tmp_path / "edits.py"
    plugin.write_text(EDITS)
    data = semantic(tmp_path, n_seqs=1, n_frames=2)
    p = run("evaluate", "--data", data, "--segmenter", f"{plugin}:Loud", *[f"--segmenter-opt={o}" for o in opts],
            "--fuser", "bayes", "--out", tmp_path / "out", "--no-progress", "--workers", "1")
    assert "not probabilities" in one_error_line(p)


# -- 11: --save-predictions on a resumed run ---------------------------------------------------
def test_save_predictions_on_a_resumed_run_is_refused_or_complete(tmp_path, forked):
    data = semantic(tmp_path, n_seqs=2, n_frames=2)
    out = tmp_path / "out"
    assert forked("evaluate", "--data", data, "--segmenter", "oracle", "--out", out, "--no-progress").returncode == 0
    p = forked("evaluate", "--data", data, "--segmenter", "oracle", "--out", out, "--no-progress",
            "--save-predictions", tmp_path / "pred")
    assert "has no files of sequence(s) 00, 01" in one_error_line(p)
    out2, pred = tmp_path / "out2", tmp_path / "pred2"
    args = ["evaluate", "--data", data, "--segmenter", "oracle", "--out", out2, "--no-progress", "--save-predictions", pred]
    assert forked(*args).returncode == 0
    p = forked(*args)   # the same run again: its predictions are all there
    assert p.returncode == 0, p.stderr
    assert len(list(pred.rglob("*.label"))) == 4


# -- 12: a Ray address where nothing answers ----------------------------------------------------
def test_a_ray_address_where_nothing_answers_is_one_line_in_seconds(tmp_path):
    pytest.importorskip("ray")
    import time

    data = semantic(tmp_path, n_seqs=2, n_frames=2)
    t0 = time.monotonic()
    p = run("evaluate", "--data", data, "--segmenter", "oracle", "--out", tmp_path / "out", "--no-progress",
            "--ray-address", "127.0.0.1:1", timeout=120)
    assert "cannot join the Ray cluster at 127.0.0.1:1: nothing answers there" in one_error_line(p)
    assert time.monotonic() - t0 < 60


# -- 4: every option that changes what is read is a setting of the run, in every worker ---------
def _two_topic_bag(tmp_path) -> Path:
    pytest.importorskip("rosbags")
    from test_rosbag import PC2, PTS, TF, cloud, tf_msg, write_messages

    msgs = []
    for k in range(3):
        stamp = (k + 1) * 10**8
        msgs += [("/front", PC2, stamp, cloud(PTS + k, stamp=stamp)), ("/rear", PC2, stamp, cloud(PTS[:1] - k, stamp=stamp)),
                 ("/tf", TF, stamp, tf_msg("odom", "velodyne", [k, 0, 0], [0, 0, 0, 1], stamp=stamp))]
    return write_messages(tmp_path / "two", msgs)


def test_the_topic_is_a_setting_a_resume_must_find_unchanged(tmp_path):
    bag = _two_topic_bag(tmp_path)
    out = tmp_path / "out"
    base = ["evaluate", "--data", bag, "--segmenter", "projection", "--out", out, "--no-progress", "--workers", "1"]
    p = run(*base, "--topic", "/front")
    assert p.returncode == 0, p.stderr
    assert "data_opts" in one_error_line(run(*base, "--topic", "/rear"))
    assert "--topic: not an option of the semantic_kitti reader" in one_error_line(
        run("evaluate", "--data", semantic(tmp_path), "--segmenter", "oracle", "--topic", "/x", "--out", tmp_path / "o"))


@pytest.mark.slow
def test_ray_workers_read_the_topic_and_the_fixed_frame_asked_for(tmp_path, forked):
    pytest.importorskip("ray")
    bag = _two_topic_bag(tmp_path)
    base = ["evaluate", "--data", bag, "--segmenter", "projection", "--no-progress", "--workers", "2"]
    p = forked(*base, "--topic", "/rear", "--out", tmp_path / "ray", timeout=600)
    assert p.returncode == 0, p.stderr
    rec = json.loads((tmp_path / "ray" / "results.json").read_text())["records"][0]
    assert rec["scans"] == 3
    assert "--fixed-frame 'nowhere' is not in /tf" in one_error_line(
        forked(*base, "--topic", "/rear", "--fixed-frame", "nowhere", "--out", tmp_path / "ray2", timeout=600))


# -- 8: time runs forward ----------------------------------------------------------------------
def test_times_that_do_not_increase_are_refused_naming_the_line(tmp_path):
    data = semantic(tmp_path, n_seqs=1, n_frames=4)
    (data / "sequences" / "00" / "times.txt").write_text("0.0\n0.1\n0.05\n0.3\n")
    p = run("evaluate", "--data", data, "--segmenter", "oracle", "--out", tmp_path / "out", "--no-progress",
            "--clock", "stream", "--stage-ms", "segment=10")
    line = one_error_line(p)
    assert "times.txt: line 3: time 0.05 s is not after line 2's 0.1 s" in line


def test_scans_out_of_time_order_are_refused_by_the_stream():
    from dtsbench.datasets.base import Frame
    from dtsbench.errors import DataError
    from dtsbench.evaluation.loop import stream
    from dtsbench.scan import Scan

    class Seq:
        id = "s"

        def __len__(self):
            return 3

        def frame(self, i):
            return Frame(Scan(np.zeros((1, 4), np.float32), timestamp=[0.0, 0.2, 0.2][i], source=f"f{i}.bin"))

    with pytest.raises(DataError, match="f2.bin: timestamp 0.2 s is not after the previous scan's 0.2 s"):
        list(stream(Seq()))


# -- 2: no input crashes the process; impossible coordinates are dropped, naming the file ------
@pytest.mark.skipif(not REAL.is_dir(), reason="shared SemanticKITTI sample absent")
@pytest.mark.parametrize("kind", ["bag-endian", "bag-extreme", "pcd-extreme", "pcd-garbage"])
def test_wrong_byte_order_and_extreme_coordinates_do_not_crash(tmp_path, kind):
    from scripts_loader import load_script

    fuzz = load_script("fuzz_inputs")
    if kind.startswith("bag"):
        pytest.importorskip("rosbags")
    data = fuzz.make_case(kind, tmp_path, np.random.default_rng(3))
    p = run("evaluate", "--data", data, "--segmenter", "projection", "--fuser", "bayes,vote,ema", "--max-frames", "2",
            "--workers", "1", "--out", tmp_path / "out", "--no-progress")
    assert p.returncode in (0, 2), (p.returncode, p.stderr[-3000:])   # never a signal (-11: a segfault)
    assert "Traceback" not in p.stderr
    if p.returncode == 2:
        line = one_error_line(p)
        assert str(tmp_path) in line and "fuser" not in line   # the file is named, not a fuser blamed
    elif kind != "pcd-garbage":
        assert "dropped" in p.stderr and str(tmp_path) in p.stderr   # the warning names the file


@pytest.mark.skipif(not REAL.is_dir(), reason="shared SemanticKITTI sample absent")
@pytest.mark.parametrize("which", [0, 1, 2])
def test_a_scan_with_every_point_beyond_range_is_an_empty_scan_every_fuser_takes(tmp_path, which):
    """All of one scan's points beyond 1 km (fuzz case 88 of seed 0): the scan is empty after the
    warning, and the fusers go on; the Open3D registration printed 'Failed due to no data' to stdout."""
    from scripts_loader import load_script

    fuzz = load_script("fuzz_inputs")
    scans = [s[:3000].copy() for s in fuzz.real_scans(3)]
    scans[which][:, 0] = 1e6
    data = fuzz.write_pcds(tmp_path / "case", scans)
    p = run("evaluate", "--data", data, "--segmenter", "projection", "--fuser", "none,bayes,vote,ema",
            "--fuser-opt", "bayes:pose=auto", "--max-frames", "3", "--workers", "1", "--out", tmp_path / "out",
            "--no-progress")
    assert p.returncode == 0, p.stderr[-3000:]
    assert f"{data / f'{which:06d}.pcd'}: dropped 3000 of 3000 points" in p.stderr
    assert "Open3D" not in p.stdout + p.stderr


# -- 5: dtsbench sweep: a failed trial is one line, an edited plugin is no resume, no duplicates -
SWEEP_FUSER = '''
class Picky:
    def __init__(self, level=1):
        if level == 5:
            raise ValueError("level 5 is refused on purpose")
        self.level = level
    def reset(self):
        pass
    def update(self, scan, probs):
        return probs
'''


def test_a_grid_with_a_value_twice_is_refused(tmp_path):
    out = tmp_path / "never-made-sweep"
    p = run("sweep", "--fuser", "bayes", "--grid", "clamp=5,5", "--out", out)
    assert "5 given twice" in one_error_line(p)
    assert not out.exists()


@pytest.mark.slow
def test_sweep_failures_are_one_line_each_and_an_edited_plugin_is_no_resume(tmp_path, forked):
    pytest.importorskip("ray.tune")
    data = semantic(tmp_path, n_seqs=1, n_frames=2)
    plugin = tmp_path / "picky.py"
    plugin.write_text(SWEEP_FUSER)
    out = tmp_path / "sweep"
    args = ["sweep", "--data", data, "--segmenter", "oracle", "--fuser", f"{plugin}:Picky", "--out", out,
            "--workers", "2", "--grid", "level=1,2,5,6"]
    p = forked(*args, timeout=900)
    assert p.returncode == 2 and "Traceback" not in p.stderr, p.stderr[-3000:]
    failed = [ln for ln in p.stderr.splitlines() if "failed:" in ln]
    assert len(failed) == 1 and "{'level': 5}" in failed[0] and "level 5 is refused on purpose" in failed[0]
    assert p.stderr.strip().splitlines()[-1].startswith("dtsbench: error: 1 of 4 sweep settings failed")
    assert len(p.stderr.strip().splitlines()) < 12, p.stderr
    # the plugin changes: the finished trials are not kept beside new ones
    plugin.write_text(SWEEP_FUSER + "\n# edited\n")
    p = forked(*args[:-1], "level=1,2", timeout=900)
    assert "changed since this trial ran" in one_error_line(p)


# -- 13: the smaller ones ----------------------------------------------------------------------
def test_a_broken_tf_message_is_counted_on_its_own_topic(tmp_path):
    pytest.importorskip("rosbags")
    from test_rosbag import PC2, PTS, TF, cloud, tf_msg, write_messages

    good = tf_msg("odom", "velodyne", [0, 0, 0], [0, 0, 0, 1])
    bad = tf_msg("odom", "velodyne", [float("nan"), 0, 0], [0, 0, 0, 1], stamp=2 * 10**9)
    msgs = [("/tf_static", TF, 10**9, tf_msg("map", "odom", [0, 0, 0], [0, 0, 0, 1])),
            ("/tf_static", TF, 10**9, tf_msg("map", "base", [0, 0, 0], [0, 0, 0, 1])),
            ("/tf", TF, 10**9, good), ("/tf", TF, 2 * 10**9, bad), ("/points", PC2, 10**9, cloud(PTS))]
    bag = write_messages(tmp_path / "tf", msgs)
    line = one_error_line(run("evaluate", "--data", bag, "--segmenter", "projection", "--out", tmp_path / "o",
                              "--no-progress"))
    assert "/tf message 1: the transform odom -> velodyne is not finite" in line


def test_an_error_is_one_line_with_no_blank_line_after_it(tmp_path):
    folder = tmp_path / "scans"
    folder.mkdir()
    (folder / "000000.pcd").write_bytes(b"# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\n\x00\xff garbage\n")
    p = run("evaluate", "--data", folder, "--segmenter", "projection", "--out", tmp_path / "o", "--no-progress")
    assert p.returncode == 2 and "000000.pcd" in one_error_line(p)
    said = [ln for ln in p.stderr.split("\n") if KERNELS_NOTE not in ln]
    assert said[-1] == "" and all(said[:-1]) and p.stdout == ""   # no blank line, nothing else
