"""Reliability (issue 12): exit codes, interrupts, concurrent runs, stale resumes, bad poses, outputs.

Every case runs the installed ``dtsbench`` command in a subprocess (or the public API) and checks
the one-line contract: ``dtsbench: error: FILE: what is wrong`` and exit 2, 130 for an interrupt,
never a traceback, nothing lost, nothing silently mixed.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from toydata_benchmark import write_semantic_kitti

DTSBENCH = shutil.which("dtsbench") or "dtsbench"


def run(*args, env=None, timeout=120, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([DTSBENCH, *map(str, args)], capture_output=True, text=True, timeout=timeout,
                          env=env, **kw)


def one_error_line(p: subprocess.CompletedProcess, code: int = 2) -> str:
    """The single ``dtsbench: error:`` line of a failed run (exit ``code``, no traceback)."""
    assert p.returncode == code, (p.returncode, p.stdout, p.stderr)
    assert "Traceback" not in p.stderr, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip() and not ln.startswith("dtsbench: warning: ")]
    assert len(lines) == 1, p.stderr
    assert lines[0].startswith("dtsbench: error: "), p.stderr
    return lines[0]


def semantic(tmp_path, n_seqs=2, n_frames=3, n_points=200, seed=0) -> Path:
    return write_semantic_kitti(tmp_path / "sk", n_seqs=n_seqs, n_frames=n_frames, n_points=n_points, seed=seed)


def evaluate_args(data, out, *extra):
    return ["evaluate", "--data", data, "--segmenter", "oracle", "--out", out, "--no-progress", *extra]


# -- 2: usage errors: click's usage message and exit 2, never a traceback ------------------------
@pytest.mark.parametrize("argv, says", [
    ([], "Usage: dtsbench"),
    (["nosuchcmd"], "No such command 'nosuchcmd'"),
    (["evaluate", "--limit", "3"], "No such option: --limit"),
    (["evaluate", "--max-frames", "abc"], "Invalid value for '--max-frames'"),
])
def test_usage_errors_exit_2_with_the_usage_message(argv, says):
    p = run(*argv)
    assert p.returncode == 2, (p.returncode, p.stderr)
    assert "Traceback" not in p.stderr and "Traceback" not in p.stdout
    shown = p.stdout + p.stderr  # typer prints the help (bare dtsbench) through rich on stdout
    assert says in shown and "Usage:" in shown


def test_bare_dtsbench_shows_the_help():
    p = run()
    shown = p.stdout + p.stderr
    assert "evaluate" in shown and "Commands" in shown


def test_help_exits_0():
    p = run("--help")
    assert p.returncode == 0 and "evaluate" in p.stdout


# -- 1: interrupts -------------------------------------------------------------------------------
SLOW_FUSER = '''
import os, time

class Slow:
    """After the first sequence: marks DTSB_MARK, then waits per scan (so that an interrupt or a
    second run lands mid-sequence): until the file DTSB_RELEASE exists where that is set, else 0.5 s."""
    def reset(self):
        pass
    def update(self, scan, probs):
        if scan.sequence != "00":
            with open(os.environ["DTSB_MARK"], "a") as fh:
                fh.write("x")
            release = os.environ.get("DTSB_RELEASE")
            deadline = time.time() + 120
            while release and not os.path.exists(release) and time.time() < deadline:
                time.sleep(0.05)
            if not release:
                time.sleep(0.5)
        return probs
'''

RAISING_FUSER = '''
class Raises:
    def reset(self):
        pass
    def update(self, scan, probs):
        if scan.sequence != "00":
            raise {exc}
        return probs
'''


def _wait_for(cond, proc, timeout=120.0):
    deadline = time.time() + timeout
    while time.time() < deadline:
        if cond():
            return
        if proc.poll() is not None:
            pytest.fail(f"exited early with {proc.returncode}: {proc.stderr.read()}")
        time.sleep(0.05)
    pytest.fail("the condition never held")


@pytest.mark.slow
def test_sigint_during_evaluate_exits_130_and_keeps_finished_sequences(tmp_path):
    data = semantic(tmp_path)
    plugin = tmp_path / "slow.py"
    plugin.write_text(SLOW_FUSER)
    out = tmp_path / "run"
    mark = tmp_path / "mark"
    proc = subprocess.Popen([DTSBENCH, *map(str, evaluate_args(data, out, "--fuser", f"none,{plugin}:Slow"))],
                            env=dict(os.environ, DTSB_MARK=str(mark), DTSB_RELEASE=str(tmp_path / "never"),
                                     PYTHONFAULTHANDLER="1"),
                            # a test runner started in the background inherits SIGINT ignored, and
                            # so would the child: give it the default disposition, as a terminal does
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
                            stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        _wait_for(lambda: mark.exists() and (out / "results.json").exists(), proc)
        proc.send_signal(signal.SIGINT)  # a real Ctrl-C
        try:
            stdout, stderr = proc.communicate(timeout=180)
        except subprocess.TimeoutExpired:
            # still running 3 minutes after Ctrl-C: abort it so that faulthandler prints where
            # every thread stands, and fail with that (a 60 s limit ran out twice in fresh-clone
            # CI under -n 2 on 2026-12-17, never alone or in subsets; cause not yet seen)
            proc.send_signal(signal.SIGABRT)
            _, stderr = proc.communicate(timeout=30)
            pytest.fail(f"no exit 180 s after SIGINT; its threads:\n{stderr[-6000:]}")
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, (proc.returncode, stderr)
    assert stderr.strip().splitlines()[-1] == "dtsbench: interrupted", stderr
    assert "Traceback" not in stderr
    kept = json.loads((out / "results.json").read_text())
    assert kept["complete"] is False
    assert {r["sequence"] for r in kept["records"]} == {"00"}  # the finished sequence is kept


def test_plugin_raising_keyboard_interrupt_exits_130(tmp_path):
    data = semantic(tmp_path)
    plugin = tmp_path / "raises.py"
    plugin.write_text(RAISING_FUSER.format(exc="KeyboardInterrupt"))
    out = tmp_path / "run"
    p = run(*evaluate_args(data, out, "--fuser", f"{plugin}:Raises"))
    assert p.returncode == 130, p.stderr
    assert p.stderr.strip().splitlines()[-1] == "dtsbench: interrupted"
    assert {r["sequence"] for r in json.loads((out / "results.json").read_text())["records"]} == {"00"}


@pytest.mark.parametrize("exc", ["SystemExit(0)", "SystemExit", "SystemExit(3)"])
def test_plugin_raising_system_exit_is_an_error_not_a_silent_success(tmp_path, exc):
    data = semantic(tmp_path)
    plugin = tmp_path / "raises.py"
    plugin.write_text(RAISING_FUSER.format(exc=exc))
    out = tmp_path / "run"
    line = one_error_line(run(*evaluate_args(data, out, "--fuser", f"{plugin}:Raises")))
    assert "Raises" in line and "SystemExit" in line and "01" in line
    assert {r["sequence"] for r in json.loads((out / "results.json").read_text())["records"]} == {"00"}


def test_system_exit_while_importing_a_plugin_names_the_file(tmp_path):
    data = semantic(tmp_path)
    plugin = tmp_path / "exits.py"
    plugin.write_text("import sys\nsys.exit(0)\n")
    line = one_error_line(run(*evaluate_args(data, tmp_path / "run", "--fuser", f"{plugin}:X")))
    assert str(plugin) in line and "SystemExit" in line


# -- 7 (and 4): non-finite or non-rigid poses and calibrations are refused in one line -------------
def _poses_lines(n, bad_frame=None, bad="nan 0 0 0 0 1 0 0 0 0 1 0"):
    return "".join((bad if f == bad_frame else f"1 0 0 {0.5 * f} 0 1 0 0 0 0 1 0") + "\n" for f in range(n))


@pytest.mark.parametrize("bad, says", [
    ("nan 0 0 0 0 1 0 0 0 0 1 0", "is not finite"),
    ("1 0 0 inf 0 1 0 0 0 0 1 0", "is not finite"),
    ("0 0 0 0 0 0 0 0 0 0 0 0", "is not a rigid transform"),     # all zero: was a LinAlgError
    ("2 0 0 0 0 2 0 0 0 0 2 0", "is not a rigid transform"),     # scaled
    ("1 0 0 0 0 1 0 0 0 0 -1 0", "is not a rigid transform"),    # a reflection (det -1)
])
def test_bad_pose_in_poses_txt_is_refused(tmp_path, bad, says):
    data = semantic(tmp_path, n_seqs=1, n_frames=3)
    poses = data / "sequences" / "00" / "poses.txt"
    poses.write_text(_poses_lines(3, bad_frame=1, bad=bad))
    line = one_error_line(run(*evaluate_args(data, tmp_path / "run", "--fuser", "none,bayes")))
    assert f"{poses}: pose of frame 1 (line 2) {says}" in line


def test_singular_tr_in_calib_txt_is_refused(tmp_path):
    data = semantic(tmp_path, n_seqs=1, n_frames=2)
    calib = data / "sequences" / "00" / "calib.txt"
    calib.write_text("Tr: 0 0 0 0 0 0 0 0 0 0 0 0\n")
    line = one_error_line(run("inspect", data))
    assert f"{calib}: Tr is not a rigid transform" in line


def test_nan_in_oxts_is_refused(tmp_path):
    from toydata_benchmark import write_kitti_tracking

    data = write_kitti_tracking(tmp_path / "kt", n_seqs=1, n_frames=3, n_points=100)
    oxts = data / "training" / "oxts" / "0000.txt"
    lines = oxts.read_text().splitlines()
    fields = lines[2].split()
    fields[5] = "nan"  # yaw of frame 2
    lines[2] = " ".join(fields)
    oxts.write_text("\n".join(lines) + "\n")
    line = one_error_line(run(*evaluate_args(data, tmp_path / "run", "--fuser", "none,bayes")))
    assert f"{oxts}: line 3 (frame 2)" in line and "non-finite" in line


@pytest.mark.parametrize("key", ["Tr_imu_velo", "Tr_velo_cam"])
def test_singular_transform_in_a_tracking_calib_is_refused(tmp_path, key):
    from toydata_benchmark import write_kitti_tracking

    data = write_kitti_tracking(tmp_path / "kt", n_seqs=1, n_frames=2, n_points=100)
    calib = data / "training" / "calib" / "0000.txt"
    lines = [(f"{key} " + " ".join(["0"] * 12)) if ln.split(" ", 1)[0].rstrip(":") == key else ln
             for ln in calib.read_text().splitlines()]
    calib.write_text("\n".join(lines) + "\n")
    line = one_error_line(run("inspect", data))
    assert f"{calib}: {key} is not a rigid transform" in line


def test_real_kitti_poses_and_calibrations_pass_the_rigidity_check():
    from readers_fixtures import REAL_CALIB, SEMKITTI

    from dtsbench.datasets.calib import read_tracking_calib
    from dtsbench.datasets.base import open_dataset

    if not SEMKITTI.exists():
        pytest.skip("shared SemanticKITTI absent")
    ds = open_dataset(SEMKITTI)
    assert all(ds.sequence(s).poses is not None for s in ds.sequences)
    read_tracking_calib(REAL_CALIB)


# -- 3: one run at a time in an --out folder ------------------------------------------------------
def _start_slow_run(tmp_path, data, out, fusers="none,{plugin}:Slow", release=None):
    """A run that is inside sequence 01 when this returns (and waits there until ``release`` exists)."""
    plugin = tmp_path / "slow.py"
    plugin.write_text(SLOW_FUSER)
    mark = tmp_path / "mark"
    if mark.exists():
        mark.unlink()
    args = [DTSBENCH, *map(str, evaluate_args(data, out, "--fuser", fusers.format(plugin=plugin)))]
    env = dict(os.environ, DTSB_MARK=str(mark), **({"DTSB_RELEASE": str(release)} if release else {}))
    proc = subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for(lambda: mark.exists(), proc)  # it is inside sequence 01, holding --out
    return proc, args


@pytest.mark.slow
def test_a_second_run_into_a_held_out_folder_is_refused(tmp_path):
    data = semantic(tmp_path)
    out = tmp_path / "run"
    release = tmp_path / "release"
    first, _ = _start_slow_run(tmp_path, data, out, release=release)
    try:
        second = run(*evaluate_args(data, out, "--fuser", "none"))  # while the first waits in 01
        release.write_text("")
        stdout, stderr = first.communicate(timeout=120)
    finally:
        if first.poll() is None:
            first.kill()
    line = one_error_line(second)
    assert f"{out}: another dtsbench run (pid {first.pid}) is writing into this folder" in line
    assert "Class IoU" not in second.stdout  # it prints no table, least of all the other run's
    assert first.returncode == 0, stderr
    results = json.loads((out / "results.json").read_text())
    assert results["complete"] and {r["fuser"] for r in results["records"]} == {"none", "Slow"}


@pytest.mark.slow
def test_a_killed_run_does_not_leave_the_out_folder_held(tmp_path):
    data = semantic(tmp_path)
    out = tmp_path / "run"
    proc, args = _start_slow_run(tmp_path, data, out)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    again = subprocess.run(args[:1] + args[1:], capture_output=True, text=True, timeout=120,
                           env=dict(os.environ, DTSB_MARK=str(tmp_path / "mark2")))
    assert again.returncode == 0, again.stderr
    assert json.loads((out / "results.json").read_text())["complete"] is True


def test_the_api_holds_out_too(tmp_path):
    """evaluate() refuses a folder another process holds (the CLI and the API share the lock)."""
    from dtsbench.errors import DtsbenchError
    from dtsbench.evaluation.evaluate import evaluate

    data = semantic(tmp_path, n_seqs=1, n_frames=2)
    out = tmp_path / "run"
    out.mkdir()
    holder = subprocess.Popen([sys.executable, "-c", (
        "import sys, time; from dtsbench.runtime.atomic import folder_lock\n"
        f"with folder_lock({str(out)!r}):\n    print('held', flush=True); time.sleep(60)")],
        stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(DtsbenchError, match="another dtsbench run"):
            evaluate(data=data, segmenter="oracle", fusers="none", out=out, progress=False)
    finally:
        holder.kill()
        holder.wait()
    records = evaluate(data=data, segmenter="oracle", fusers="none", out=out, progress=False)
    assert records  # free again once the holder died


# -- 5: outputs that cannot be written --------------------------------------------------------------
def test_out_naming_an_existing_file(tmp_path):
    data = semantic(tmp_path, n_seqs=1, n_frames=2)
    target = tmp_path / "results.txt"
    target.write_text("mine\n")
    line = one_error_line(run(*evaluate_args(data, target)))
    assert f"{target}: exists and is not a folder" in line
    assert target.read_text() == "mine\n"


def test_out_under_proc(tmp_path):
    data = semantic(tmp_path, n_seqs=1, n_frames=2)
    line = one_error_line(run(*evaluate_args(data, "/proc/dtsbench-out")))
    assert "/proc/dtsbench-out" in line and "cannot create the output folder" in line


def _in_a_tiny_filesystem(tmp_path, script: str, options: str = "size=256k") -> subprocess.CompletedProcess:
    """Run the shell ``script`` with $MNT a fresh tmpfs (a user and mount namespace: no root needed)."""
    if shutil.which("unshare") is None:
        pytest.skip("unshare absent")
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    probe = subprocess.run(["unshare", "-rm", "sh", "-c", f"mount -t tmpfs -o size=16k tmpfs {mnt}"],
                           capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs in a user namespace here: {probe.stderr.strip()}")
    full = f"mount -t tmpfs -o {options} tmpfs {mnt} && MNT={mnt} && {script}"
    return subprocess.run(["unshare", "-rm", "sh", "-c", full], capture_output=True, text=True, timeout=180)


def test_out_on_a_read_only_filesystem(tmp_path):
    data = semantic(tmp_path, n_seqs=1, n_frames=2)
    args = " ".join(map(str, evaluate_args(data, "$MNT/run")))
    p = _in_a_tiny_filesystem(tmp_path, f"mount -o remount,ro $MNT && {DTSBENCH} {args}")
    line = one_error_line(p)
    assert "/run" in line and "Read-only file system" in line


def test_out_on_a_full_disk(tmp_path):
    data = semantic(tmp_path, n_seqs=1, n_frames=2, n_points=3000)
    args = " ".join(map(str, evaluate_args(data, "$MNT/run", "--save-predictions", "$MNT/pred")))
    # fill the file system but for a few kB, then evaluate into it
    p = _in_a_tiny_filesystem(tmp_path, f"(dd if=/dev/zero of=$MNT/fill bs=1k count=250 2>/dev/null; true) && "
                                        f"{DTSBENCH} {args}")
    line = one_error_line(p)
    assert "No space left on device" in line and str(tmp_path / "mnt") in line


# -- 10: one predicted label per point of the original file -------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("classes", ["objects", "semantic-kitti-19"])
def test_predictions_have_one_label_per_original_point_nan_points_get_0(tmp_path, classes):
    data = semantic(tmp_path, n_seqs=1, n_frames=2, n_points=300)
    scan = data / "sequences" / "00" / "velodyne" / "000001.bin"
    pts = np.fromfile(scan, dtype="<f4").reshape(-1, 4)
    bad = np.zeros(len(pts), bool)
    bad[[0, 7, 100, len(pts) - 1]] = True
    pts[bad, 1] = np.nan
    pts[7, 0] = np.inf
    pts.tofile(scan)
    pred = tmp_path / "pred"
    p = run(*evaluate_args(data, tmp_path / "run", "--classes", classes, "--save-predictions", pred))
    assert p.returncode == 0, p.stderr
    assert "dropped 4 of 301 points" in p.stderr
    for f, n in (("000000", 300), ("000001", 301)):
        written = np.fromfile(pred / "sequences" / "00" / "predictions" / f"{f}.label", dtype="<u4")
        assert len(written) == n  # as many as the .bin has points: a valid submission
    written = np.fromfile(pred / "sequences" / "00" / "predictions" / "000001.label", dtype="<u4")
    assert (written[bad] == 0).all()
    if classes == "objects":
        return  # (its background id is item 11's business: test_objects_predictions_*)
    # the oracle predicts the ground truth: the kept points carry their (mapped) true labels
    gt = np.fromfile(data / "sequences" / "00" / "labels" / "000001.label", dtype="<u4") & 0xFFFF
    from dtsbench.datasets.semantic_kitti import label_lut

    lut = label_lut(classes)
    scored = ~bad & (lut[gt] >= 0)
    assert scored.sum() > 100
    assert (lut[written[scored] & 0xFFFF] == lut[gt[scored]]).all()


# -- 8: a resume refuses a changed plugin file or checkpoint (content hashes in the settings) ---------
PLUGIN_FUSER = '''
class Mine:
    def reset(self):
        pass
    def update(self, scan, probs):
        return probs * {scale}
'''

WEIGHTED_SEGMENTER = '''
import numpy as np
from dtsbench.labels import OBJECTS

class Const:
    """Predicts the one class its 'checkpoint' names (the file's first byte)."""
    classes = OBJECTS
    def __init__(self, weights):
        self.path = weights
        self.label = open(weights, "rb").read(1)[0] % 4
    def reset(self):
        pass
    def predict(self, scan):
        out = np.zeros((len(scan), 4), np.float32)
        out[:, self.label] = 1
        return out
'''


@pytest.mark.slow
def test_resume_refuses_an_edited_plugin_file(tmp_path):
    data = semantic(tmp_path, n_seqs=2, n_frames=2)
    plugin = tmp_path / "my_fuser.py"
    plugin.write_text(PLUGIN_FUSER.format(scale=1.0))
    out = tmp_path / "run"
    args = evaluate_args(data, out, "--fuser", f"none,{plugin}:Mine")
    assert run(*args).returncode == 0
    before = (out / "results.json").read_text()
    plugin.write_text(PLUGIN_FUSER.format(scale=2.0))  # edited in place, same path
    line = one_error_line(run(*args))
    assert f"fuser Mine source {plugin} changed since these results were computed" in line
    assert (out / "results.json").read_text() == before  # nothing mixed in
    plugin.write_text(PLUGIN_FUSER.format(scale=1.0))  # put back: the resume is accepted again
    assert run(*args).returncode == 0


@pytest.mark.slow
def test_resume_refuses_a_checkpoint_replaced_at_the_same_path(tmp_path):
    data = semantic(tmp_path, n_seqs=2, n_frames=2)
    seg = tmp_path / "seg.py"
    seg.write_text(WEIGHTED_SEGMENTER)
    weights = tmp_path / "model.ckpt"
    weights.write_bytes(b"\x01rest")
    out = tmp_path / "run"
    args = ["evaluate", "--data", data, "--segmenter", f"{seg}:Const", "--weights", weights, "--out", out,
            "--no-progress"]
    assert run(*args).returncode == 0
    weights.write_bytes(b"\x02rest")
    line = one_error_line(run(*args))
    assert f"file {weights} changed since these results were computed" in line


def test_fingerprints_cover_the_loaded_checkpoint_and_the_dtsbench_version(tmp_path):
    from dtsbench.agent import build_agent
    from dtsbench.evaluation.resume import fingerprints

    seg = tmp_path / "seg.py"
    seg.write_text(WEIGHTED_SEGMENTER)
    weights = tmp_path / "model.ckpt"
    weights.write_bytes(b"\x01")
    agent = build_agent(f"{seg}:Const", "none,bayes", {"weights": str(weights)})
    fp = fingerprints(agent)
    assert fp["dtsbench version"]
    assert f"file {weights}" in fp and f"segmenter source {seg}" in fp
    assert any(k.startswith("fuser bayes source ") and k.endswith("bayes.py") for k in fp)
    weights.write_bytes(b"\x02")
    assert fingerprints(agent)[f"file {weights}"] != fp[f"file {weights}"]


@pytest.mark.parametrize("content", ["[1, 2]", '"text"', '{"config": [], "records": []}', "\xff\xfe"])
def test_resume_from_a_results_json_that_is_not_a_results_object(tmp_path, content):
    data = semantic(tmp_path, n_seqs=1, n_frames=2)
    out = tmp_path / "run"
    out.mkdir()
    (out / "results.json").write_bytes(content.encode("latin-1"))
    line = one_error_line(run(*evaluate_args(data, out)))
    assert f"{out / 'results.json'}: cannot resume from it" in line


# -- 4: bad input that gave a traceback ends in one line naming the file ------------------------------
def run_without_root_override(*args) -> subprocess.CompletedProcess:
    """``dtsbench ARGS`` with file permissions enforced even for root (capsh drops DAC override)."""
    if os.geteuid() != 0:
        return run(*args)
    if shutil.which("capsh") is None:
        pytest.skip("running as root without capsh: permissions cannot be enforced")
    import shlex

    cmd = shlex.join([DTSBENCH, *map(str, args)])
    return subprocess.run(["capsh", "--drop=cap_dac_override,cap_dac_read_search", "--", "-c", cmd],
                          capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("which", ["velodyne/000001.bin", "labels/000001.label", "poses.txt", "times.txt"])
def test_unreadable_input_file(tmp_path, which):
    data = semantic(tmp_path, n_seqs=1, n_frames=2)
    seq = data / "sequences" / "00"
    (seq / "times.txt").write_text("0.0\n0.1\n")
    target = seq / which
    target.chmod(0)
    try:
        line = one_error_line(run_without_root_override("inspect", data))
    finally:
        target.chmod(0o644)
    assert str(target) in line and "Permission denied" in line


def test_binary_bytes_in_times_txt(tmp_path):
    data = semantic(tmp_path, n_seqs=1, n_frames=2)
    times = data / "sequences" / "00" / "times.txt"
    times.write_bytes(b"0.0\n\xff\xfe\x00\x01\n")
    line = one_error_line(run("inspect", data))
    assert f"{times}: times.txt is not text" in line or f"{times}: file is not text" in line


def test_binary_bytes_in_oxts(tmp_path):
    from toydata_benchmark import write_kitti_tracking

    data = write_kitti_tracking(tmp_path / "kt", n_seqs=1, n_frames=2, n_points=100)
    oxts = data / "training" / "oxts" / "0000.txt"
    oxts.write_bytes(oxts.read_bytes()[:40] + b"\x80\x81\xfe")
    line = one_error_line(run("inspect", data))
    assert f"{oxts}: oxts file is not text" in line


def test_binary_bytes_in_label_02(tmp_path):
    from readers_fixtures import TRACKING, build_tracking

    if not TRACKING.exists():
        pytest.skip("shared KITTI tracking labels absent")
    built = build_tracking(tmp_path, frames=1)
    label = built["split"] / "label_02" / "0000.txt"
    label.write_bytes(b"0 -1 Car \xc3\x28 0 0\n")
    line = one_error_line(run("inspect", tmp_path))
    assert f"{label}: label file is not text" in line


def _squeezeseg(tmp_path, array=None, raw: bytes | None = None) -> Path:
    root = tmp_path / "sq"
    root.mkdir()
    good = np.zeros((4, 8, 6), np.float32)
    good[..., 0] = 5.0
    good[..., 4] = 5.0
    np.save(root / "2011_09_26_0001_0000000000.npy", good)
    bad = root / "2011_09_26_0001_0000000001.npy"
    if raw is not None:
        bad.write_bytes(raw)
    else:
        np.save(bad, array)
    return bad


def _npz_bytes(tmp_path) -> bytes:
    np.savez(tmp_path / "x.npz", a=np.zeros(3))
    return (tmp_path / "x.npz").read_bytes()


def _huge_header() -> bytes:
    import io

    from numpy.lib import format as npformat

    buf = io.BytesIO()
    # 64000 x 512000 x 6 float32 = 732 GiB claimed, 96 bytes present
    npformat.write_array_header_1_0(buf, {"descr": "<f4", "fortran_order": False, "shape": (64000, 512000, 6)})
    return buf.getvalue() + bytes(96)


@pytest.mark.parametrize("make, says", [
    (lambda t: dict(array=np.array([["a"] * 6] * 8 * 4).reshape(4, 8, 6)), "dtype <U1"),
    (lambda t: dict(array=np.zeros((4, 8, 6), dtype=[("x", "<f4")])), "expected numbers"),
    (lambda t: dict(array=np.zeros((4, 8, 6), dtype="datetime64[s]")), "dtype datetime64[s]"),
    (lambda t: dict(raw=b""), "not a .npy array: an empty file"),
    (lambda t: dict(raw=_npz_bytes(t)), "not a .npy array: a .npz archive"),
    (lambda t: dict(raw=_huge_header()), "header claims shape (64000, 512000, 6)"),
])
def test_bad_npy_scan(tmp_path, make, says):
    bad = _squeezeseg(tmp_path, **make(tmp_path))
    line = one_error_line(run("inspect", bad.parent))
    assert f"{bad}: " in line and says in line


def test_fuser_without_update(tmp_path):
    data = semantic(tmp_path, n_seqs=1, n_frames=2)
    plugin = tmp_path / "half.py"
    plugin.write_text("class Half:\n    def reset(self):\n        pass\n")
    line = one_error_line(run(*evaluate_args(data, tmp_path / "run", "--fuser", f"none,{plugin}:Half")))
    assert f"fuser 'Half' ({plugin}:Half) has no update(scan, probs) method" in line


# -- 6: error lines keep the file and the cause; nothing printed around them ---------------------------
def _shipped_checkpoint():
    from dtsbench.segmenters.dblidarnet.segmenter import shipped_weights_path

    path = shipped_weights_path()
    if not path.exists():
        pytest.skip("shipped DBLiDARNet weights absent")
    import torch

    return torch.load(path, map_location="cpu", weights_only=True)


@pytest.mark.slow
@pytest.mark.parametrize("spoil, says", [
    (lambda o: o["norm"].pop("mean"), "bad 'norm.mean' in the checkpoint"),
    (lambda o: o.__setitem__("classes", 5), "bad 'classes' in the checkpoint: expected a mapping"),
    (lambda o: o["classes"].__setitem__("names", 7), "bad 'classes.names' in the checkpoint"),
    (lambda o: o["state_dict"].__setitem__("conv_0.weight", 1), "bad 'state_dict.conv_0.weight'"),
])
def test_checkpoint_field_errors_name_the_file_and_the_field(tmp_path, spoil, says):
    import torch

    obj = _shipped_checkpoint()
    spoil(obj)
    bad = tmp_path / "bad.pt"
    torch.save(obj, bad)
    data = semantic(tmp_path, n_seqs=1, n_frames=1)
    p = run(*["evaluate", "--data", data, "--weights", bad, "--out", tmp_path / "run", "--no-progress"])
    line = one_error_line(p)
    assert line.startswith(f"dtsbench: error: {bad}: {says}")
    assert "bad options" not in line


def test_a_fault_inside_a_plugin_constructor_is_not_called_bad_options(tmp_path):
    data = semantic(tmp_path, n_seqs=1, n_frames=1)
    plugin = tmp_path / "seg.py"
    plugin.write_text("class S:\n    def __init__(self, weights=None):\n        raise TypeError('inside')\n")
    ckpt = tmp_path / "w.bin"
    ckpt.write_bytes(b"x")
    line = one_error_line(run("evaluate", "--data", data, "--segmenter", f"{plugin}:S", "--weights", ckpt,
                              "--out", tmp_path / "run", "--no-progress"))
    assert f"could not be built from weights={ckpt}: TypeError: inside" in line
    line = one_error_line(run("evaluate", "--data", data, "--segmenter", f"{plugin}:S", "--segmenter-opt",
                              "nosuch=1", "--out", tmp_path / "run2", "--no-progress"))
    assert "bad options {'nosuch': 1}" in line


def test_open3d_complaints_are_inside_the_one_line(tmp_path):
    # a header the dtsbench check passes and RPly refuses: RPly prints its complaint from C++
    (tmp_path / "000000.ply").write_text("ply\nformat ascii 1.0\nelement vertex 1\nproperty float128 x\n"
                                         "end_header\n1\n")
    p = run("inspect", tmp_path)
    line = one_error_line(p)
    assert p.stdout == ""
    assert "RPly: Unexpected token 'float128'" in line and str(tmp_path / "000000.ply") in line


WARNING_FUSER = '''
import warnings

class Warns:
    def reset(self):
        pass
    def update(self, scan, probs):
        if scan.frame == 0:
            warnings.warn("something odd\\nover two lines")
        return probs
'''


@pytest.mark.slow
def test_warnings_are_one_line_each(tmp_path):
    data = semantic(tmp_path, n_seqs=1, n_frames=2)
    plugin = tmp_path / "warns.py"
    plugin.write_text(WARNING_FUSER)
    p = run(*evaluate_args(data, tmp_path / "run", "--fuser", f"{plugin}:Warns,bayes"))
    assert p.returncode == 0, p.stderr
    assert "dtsbench: warning: something odd over two lines" in p.stderr.splitlines()
    assert "UserWarning" not in p.stderr and "warnings.warn" not in p.stderr
    assert "TBB" not in p.stderr


# -- 9: input left out is named once per file and counted by inspect -----------------------------------
def _inspect_json(p):
    assert p.returncode == 0, p.stderr
    return json.loads(p.stdout)


def test_raw_label_ids_not_in_the_label_map_are_named_and_counted(tmp_path):
    data = semantic(tmp_path, n_seqs=1, n_frames=2, n_points=50)
    label = data / "sequences" / "00" / "labels" / "000001.label"
    raw = np.fromfile(label, dtype="<u4")
    raw[:7] = 9999
    raw[7:9] = 777 | (3 << 16)  # an instance id in the upper half does not hide it
    raw.tofile(label)
    p = run("inspect", data, "--json")
    summary = _inspect_json(p)
    warned = [ln for ln in p.stderr.splitlines() if ln.startswith("dtsbench: warning: ")]
    assert warned == [f"dtsbench: warning: {label}: 9 points have raw label ids not in the label map (777, 9999): "
                      "scored as ignored"]
    assert summary["left_out"] == {"points": 9, "files": 0}


def test_a_label_file_that_is_a_folder_is_named(tmp_path):
    data = semantic(tmp_path, n_seqs=1, n_frames=2, n_points=50)
    label = data / "sequences" / "00" / "labels" / "000001.label"
    label.unlink()
    label.mkdir()
    p = run("inspect", data, "--json")
    summary = _inspect_json(p)
    assert f"dtsbench: warning: {label}: not a regular file" in p.stderr
    assert summary["sequences"][0]["labelled_scans"] == 1 and summary["left_out"]["files"] == 1


def test_a_folder_and_a_looping_link_named_like_scans_are_named(tmp_path):
    data = semantic(tmp_path, n_seqs=1, n_frames=2, n_points=50)
    velo = data / "sequences" / "00" / "velodyne"
    (velo / "000003.bin").mkdir()
    (velo / "000004.bin").symlink_to(velo / "000004.bin")  # a link to itself: a loop
    p = run("inspect", data, "--json")
    summary = _inspect_json(p)
    assert f"dtsbench: warning: {velo / '000003.bin'}: a folder, not a scan file: skipped" in p.stderr
    assert f"dtsbench: warning: {velo / '000004.bin'}: a broken or looping link, not a scan file: skipped" in p.stderr
    assert summary["sequences"][0]["scans"] == 2 and summary["left_out"]["files"] == 2


def test_an_unreadable_velodyne_folder_is_named(tmp_path):
    data = semantic(tmp_path, n_seqs=1, n_frames=2, n_points=50)
    velo = data / "sequences" / "00" / "velodyne"
    velo.chmod(0)
    try:
        line = one_error_line(run_without_root_override("inspect", data))
    finally:
        velo.chmod(0o755)
    assert f"{velo}: cannot read the folder: Permission denied" in line


# -- small ones: results written after every sequence, synced, the CSV before the JSON ----------------
@pytest.mark.slow
def test_iou_png_is_written_after_every_sequence(tmp_path):
    data = semantic(tmp_path)
    out = tmp_path / "run"
    proc, _ = _start_slow_run(tmp_path, data, out)  # sequence 00 finished, 01 under way
    try:
        assert (out / "iou.png").is_file()
        assert {r["sequence"] for r in json.loads((out / "results.json").read_text())["records"]} == {"00"}
    finally:
        proc.kill()
        proc.wait()


def test_write_results_syncs_both_files_and_replaces_the_json_last(tmp_path, monkeypatch):
    from dtsbench.outputs.results import write_results

    synced, replaced = [], []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd):
        synced.append(os.readlink(f"/proc/self/fd/{fd}"))
        return real_fsync(fd)

    def replace(src, dst):
        replaced.append(Path(dst).name)
        return real_replace(src, dst)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    write_results(tmp_path, {"records": [], "totals": [], "class_names": [], "config": {}})
    assert replaced == ["results.csv", "results.json"]
    names = [Path(p).name for p in synced]
    assert any(n.startswith(".results.json.") for n in names) and any(n.startswith(".results.csv.") for n in names)
    assert str(tmp_path) in synced  # the folder too, after the renames
    assert json.loads((tmp_path / "results.json").read_text())["records"] == []


@pytest.mark.slow
def test_without_a_terminal_progress_is_plain_lines(tmp_path):
    data = semantic(tmp_path, n_seqs=2, n_frames=3)
    p = run("evaluate", "--data", data, "--segmenter", "oracle", "--out", tmp_path / "run")  # stderr: a pipe
    assert p.returncode == 0, p.stderr
    lines = p.stderr.splitlines()
    assert "\r" not in p.stderr and "\x1b" not in p.stderr
    for want in ("dtsbench: sequence 00: 0/3 scans", "dtsbench: sequence 00: 3/3 scans",
                 "dtsbench: sequence 01: 3/3 scans", "dtsbench: all sequences: 6/6 scans"):
        assert any(ln.startswith(want) for ln in lines), (want, p.stderr)
    quiet = run("evaluate", "--data", data, "--segmenter", "oracle", "--out", tmp_path / "run2", "--no-progress")
    assert quiet.returncode == 0 and "scans (" not in quiet.stderr


# -- small ones: one spelling for the same option across commands, the old ones as aliases -------------
@pytest.mark.slow
def test_inspect_evaluate_and_bench_spell_sequence_and_max_frames_alike(tmp_path):
    data = semantic(tmp_path, n_seqs=2, n_frames=3, n_points=100)
    a = _inspect_json(run("inspect", data, "--json", "--sequence", "01", "--max-frames", "2"))
    assert [s["id"] for s in a["sequences"]] == ["01"] and a["sequences"][0]["scans_read"] == 2
    assert [s["id"] for s in _inspect_json(run("inspect", data, "--json", "-s", "00,01"))["sequences"]] == ["00", "01"]
    out = tmp_path / "sequence"
    p = run(*evaluate_args(data, out, "--sequence", "01", "--max-frames", "2"))
    assert p.returncode == 0, p.stderr
    recs = json.loads((out / "results.json").read_text())["records"]
    assert [(r["sequence"], r["scans"]) for r in recs] == [("01", 2)]
    p = run("bench", "--data", data, "--segmenter", "oracle", "--sequence", "01", "--max-frames", "1", "--json")
    assert p.returncode == 0, p.stderr
    assert json.loads(p.stdout)["scans"] == 1


@pytest.mark.parametrize("made", [False, True], ids=["cache-unwritable", "benchmark-folder-unwritable"])
def test_a_benchmark_cache_without_write_permission(tmp_path, made):
    from dtsbench.sim.benchmark import DEFAULT_BENCHMARK

    cache = tmp_path / "cache"
    cache.mkdir()
    if made:
        (cache / DEFAULT_BENCHMARK).mkdir()
        (cache / DEFAULT_BENCHMARK).chmod(0o555)
    else:
        cache.chmod(0o555)
    env = dict(os.environ, DTSBENCH_CACHE=str(cache))
    try:
        if os.geteuid() == 0:
            if shutil.which("capsh") is None:
                pytest.skip("running as root without capsh")
            p = subprocess.run(["capsh", "--drop=cap_dac_override,cap_dac_read_search", "--", "-c",
                                f"{DTSBENCH} inspect"], capture_output=True, text=True, env=env, timeout=120)
        else:
            p = run("inspect", env=env)
    finally:
        cache.chmod(0o755)
        if made:
            (cache / DEFAULT_BENCHMARK).chmod(0o755)
    lines = [ln for ln in p.stderr.splitlines() if not ln.startswith("inspecting the embedded benchmark")]
    p = subprocess.CompletedProcess(p.args, p.returncode, p.stdout, "\n".join(lines))
    line = one_error_line(p)
    assert str(cache / DEFAULT_BENCHMARK) in line and "Permission denied" in line


@pytest.mark.slow
def test_a_full_disk_while_generating_the_benchmark_leaves_no_partial_copy(tmp_path):
    script = (f"DTSBENCH_CACHE=$MNT {DTSBENCH} inspect; echo rc=$? >&2; "
              "ls -A $MNT/*/ | grep -c partial >&2 || true")
    p = _in_a_tiny_filesystem(tmp_path, script, options="size=1m")
    err = [ln for ln in p.stderr.splitlines() if not ln.startswith("inspecting the embedded benchmark")]
    assert err[-2] == "rc=2", p.stderr
    assert err[-1] == "0", p.stderr  # no .test.partial-PID left in the cache
    errors = [ln for ln in err if ln.startswith("dtsbench: error: ")]
    assert len(errors) == 1 and "No space left on device" in errors[0] and "Traceback" not in p.stderr


def test_generating_the_benchmark_without_a_terminal_prints_plain_lines(tmp_path, monkeypatch, capsys):
    from dtsbench.sim import benchmark as bm

    spec = bm.BenchmarkSpec(name="tiny", description="two scans",
                            splits={"test": bm.SplitSpec(seed=1, sequences=1, frames=2)})
    monkeypatch.setitem(bm.BENCHMARKS, "tiny", spec)
    monkeypatch.setenv("DTSBENCH_CACHE", str(tmp_path))
    bm.benchmark_path("tiny", "test", progress=True)
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert lines[0] == f"dtsbench: generating benchmark tiny split test into {tmp_path / 'tiny' / 'test'} (once)"
    assert any(ln.startswith("dtsbench: simulating: 0/2 scans") for ln in lines)
    assert any(ln.startswith("dtsbench: simulating: 2/2 scans") for ln in lines)
    assert "\r" not in err


def test_a_run_that_fails_before_writing_leaves_no_out_folder(tmp_path):
    out = tmp_path / "runs" / "eval-1"
    p = run("evaluate", "--data", tmp_path / "missing", "--segmenter", "oracle", "--out", out, "--no-progress")
    assert p.returncode == 2
    assert not out.exists()


def test_save_predictions_below_an_existing_file_names_the_file(tmp_path):
    data = semantic(tmp_path, n_seqs=1, n_frames=1)
    blocker = tmp_path / "afile"
    blocker.write_text("x")
    line = one_error_line(run(*evaluate_args(data, tmp_path / "run", "--save-predictions", blocker)))
    assert f"{blocker}: exists and is not a folder" in line


def test_an_unreadable_kitti_tracking_velodyne_folder_is_named(tmp_path):
    from toydata_benchmark import write_kitti_tracking

    data = write_kitti_tracking(tmp_path / "kt", n_seqs=1, n_frames=2, n_points=50)
    velo = data / "training" / "velodyne"
    velo.chmod(0)
    try:
        line = one_error_line(run_without_root_override("inspect", data))
    finally:
        velo.chmod(0o755)
    assert f"{velo}: cannot read the folder: Permission denied" in line


@pytest.mark.parametrize("extra", [[], ["--json"]], ids=["tables", "json"])
def test_a_closed_stdout_stops_quietly(tmp_path, extra):
    """``dtsbench ... | head``: no error line blaming a SystemExit or a broken pipe, exit 1 (as click)."""
    data = semantic(tmp_path, n_seqs=1, n_frames=2)
    proc = subprocess.Popen([DTSBENCH, "inspect", str(data), *extra], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    proc.stdout.close()  # the reader is gone before anything is written
    stderr = proc.stderr.read()
    proc.wait(timeout=60)
    assert proc.returncode == 1, stderr
    assert "error" not in stderr and "Traceback" not in stderr and "Exception ignored" not in stderr


TORCH_FUSER = '''
import torch

class Torchy:
    """Reads the (read-only, shared) probabilities through torch: torch warns about that."""
    def reset(self):
        pass
    def update(self, scan, probs):
        return torch.from_numpy(probs).numpy().copy()
'''


@pytest.mark.slow
def test_a_torch_warning_is_one_line_around_a_run(tmp_path):
    data = semantic(tmp_path, n_seqs=1, n_frames=2)
    plugin = tmp_path / "torchy.py"
    plugin.write_text(TORCH_FUSER)
    p = run(*evaluate_args(data, tmp_path / "run", "--fuser", f"none,{plugin}:Torchy"))
    assert p.returncode == 0, p.stderr
    warned = [ln for ln in p.stderr.splitlines() if "not writable" in ln]
    assert len(warned) == 1 and warned[0].startswith("dtsbench: warning: The given NumPy array is not writable")
    assert p.stderr.strip().splitlines() == warned  # nothing else: no source line, no file:line prefix
