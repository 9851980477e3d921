"""Resume: an evaluation killed half way (SIGKILL, no clean-up) and rerun with the same --out
gives the same final results, and the sequences that had finished are not recomputed."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import pytest

from toydata_benchmark import write_semantic_kitti

SLOW_FUSER = '''
import os, time

class Slow:
    """Logs every scan it fuses; sleeps per scan after the first sequence when DTSB_SLOW is set."""
    def reset(self):
        pass
    def update(self, scan, probs):
        with open(os.environ["DTSB_LOG"], "a") as fh:
            fh.write(f"{scan.sequence} {scan.frame}\\n")
        if os.environ.get("DTSB_SLOW") and scan.sequence != "00":
            time.sleep(0.5)
        return probs
'''


def _strip(records):
    drop = {"timings_ms", "timings_mean_ms", "scans_per_s"}
    return [{k: v for k, v in r.items() if k not in drop} for r in records]


@pytest.mark.slow
def test_kill_and_resume(tmp_path):
    root = write_semantic_kitti(tmp_path / "sk", n_seqs=3, n_frames=4, n_points=300, seed=3)
    plugin = tmp_path / "slow_fuser.py"
    plugin.write_text(SLOW_FUSER)
    out = tmp_path / "run"
    log = tmp_path / "fused.log"
    args = [sys.executable, "-m", "dtsbench.cli", "evaluate", "--data", str(root), "--segmenter", "oracle",
            "--fuser", f"none,{plugin}:Slow", "--out", str(out), "--no-progress"]
    env = dict(os.environ, DTSB_LOG=str(log), DTSB_SLOW="1")
    proc = subprocess.Popen(args, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        deadline = time.time() + 60
        while time.time() < deadline:
            # kill once sequence 00 is on disk and sequence 01 has begun (its scans sleep 0.5 s
            # each, so 01 cannot finish within the next 1.5 s): a kill mid-sequence, every time
            started = log.exists() and any(line.startswith("01 ") for line in log.read_text().splitlines())
            if started and (out / "results.json").exists():
                recs = json.loads((out / "results.json").read_text())["records"]
                if recs:
                    break
            assert proc.poll() is None, proc.stderr.read().decode()
            time.sleep(0.05)
        else:
            pytest.fail("the first sequence never finished, or the second never began")
        os.kill(proc.pid, signal.SIGKILL)  # a crash: nothing gets to clean up
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    killed = json.loads((out / "results.json").read_text())
    assert killed["complete"] is False
    assert {r["sequence"] for r in killed["records"]} == {"00"}
    first_run = log.read_text().split("\n")

    log.write_text("")
    env.pop("DTSB_SLOW")
    p = subprocess.run(args, env=env, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    second_run = [line for line in log.read_text().splitlines() if line]
    assert not [line for line in second_run if line.startswith("00 ")]  # finished: not recomputed
    assert sorted(second_run) == sorted(f"{s} {f}" for s in ("01", "02") for f in range(4))
    assert any(line.startswith("01 ") for line in first_run)  # it really was killed mid-sequence

    ref_out = tmp_path / "ref"
    ref_args = [a if a != str(out) else str(ref_out) for a in args]
    p = subprocess.run(ref_args, env=env, capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    resumed = json.loads((out / "results.json").read_text())
    ref = json.loads((ref_out / "results.json").read_text())
    assert resumed["complete"] is True
    assert resumed["machine_resumed_from"] == killed["machine"]   # where sequence 00 was timed
    assert "machine_resumed_from" not in ref
    assert _strip(resumed["records"]) == _strip(ref["records"])
    assert _strip(resumed["totals"]) == _strip(ref["totals"])
    assert (out / "results.csv").read_text().count("\n") == 1 + 2 * 3 + 2
