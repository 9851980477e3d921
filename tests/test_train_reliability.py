"""``dtsbench train`` as a user runs it (the installed command): bad values refused before any work,
a non-finite loss stops the run and keeps the last good checkpoint, a refused checkpoint write is
one line and keeps the old file, a resumed run is the uninterrupted one bit for bit.

The runs of the non-finite-loss test are forks of one process that has imported torch once
(``forked_cli``: each still a process of its own, through the same entry point); the others are
fresh processes of the installed command (the full-disk test's sitecustomize runs at start-up, and
the resume test must see a fresh interpreter, hash seed included, for every part of a run)."""
from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from dtsbench.segmenters.dblidarnet import checkpoint as ckpt
from forked_cli import ForkedCli

_HERE = Path(sys.executable).with_name("dtsbench")
DTSBENCH = str(_HERE) if _HERE.exists() else (shutil.which("dtsbench") or "dtsbench")
SMALL = ("--crop-width", "32", "--threads", "1", "--no-progress")


@pytest.fixture(scope="module")
def data(tmp_path_factory) -> Path:
    from dtsbench.sim.writer import simulate

    return simulate(tmp_path_factory.mktemp("sim") / "data", sequences=1, frames=4, seed=7)


def train(*args, env=None) -> subprocess.CompletedProcess:
    return subprocess.run([DTSBENCH, "train", *map(str, args), *SMALL], capture_output=True, text=True,
                          timeout=300, env=env)


@pytest.fixture(scope="module")
def forked():
    """``dtsbench train ARGS`` as forks of one process that has made train's imports."""
    cli = ForkedCli("import torch, dtsbench.cli, dtsbench.training.trainer, dtsbench.segmenters.dblidarnet.net\n"
                    "import dtsbench.segmenters.dblidarnet.checkpoint, dtsbench.training.data\n")
    yield lambda *args: cli.run(["train", *args, *SMALL], timeout=300)
    cli.close()


def one_error_line(p: subprocess.CompletedProcess) -> str:
    assert p.returncode == 2, (p.returncode, p.stdout, p.stderr[-2000:])
    assert "Traceback" not in p.stderr, p.stderr[-2000:]
    lines = [ln for ln in p.stderr.splitlines() if ln.startswith("dtsbench: ")
             and not ln.startswith("dtsbench: warning: ")]
    assert len(lines) == 1 and lines[0].startswith("dtsbench: error: "), p.stderr[-2000:]
    assert "wrote" not in p.stdout
    return lines[0]


@pytest.mark.parametrize("args, names", [
    (("--lr", "nan"), "--lr: lr = nan"),
    (("--lr", "-1"), "--lr: lr = -1.0"),
    (("--set", "dropout=2"), "--set dropout=2: dropout = 2.0"),
    (("--set", "val_fraction=1.5"), "--set val_fraction=1.5: val_fraction = 1.5"),
    (("--max-minutes", "nan"), "--max-minutes: max_minutes = nan"),
])
def test_values_out_of_range_are_refused_before_any_work(tmp_path, args, names):
    """One line naming the option, before the data is read (the data path does not even exist)."""
    p = train("--data", tmp_path / "no-such-data", "--out", tmp_path / "w.pt", *args)
    line = one_error_line(p)
    assert names in line and "no-such-data" not in line, line
    assert not (tmp_path / "w.pt").exists()


@pytest.mark.slow
def test_a_non_finite_loss_stops_the_run_and_keeps_the_last_good_checkpoint(data, tmp_path, forked):
    out, best = tmp_path / "w.pt", tmp_path / "best.pt"
    good = forked("--data", data, "--steps", "2", "--seed", "3", "--out", out, "--best-out", best)
    assert good.returncode == 0, good.stderr[-2000:]
    kept, kept_best = out.read_bytes(), best.read_bytes()
    nan = tmp_path / "nan.pt"
    obj = ckpt.load(out)
    key = next(k for k, v in obj["state_dict"].items() if v.is_floating_point() and v.dim() == 4)
    obj["state_dict"][key] = torch.full_like(obj["state_dict"][key], float("nan"))
    ckpt.save_obj(nan, obj)
    nan_bytes = nan.read_bytes()
    cases = [
        (("--resume", nan, "--out", nan, "--steps", "4"), nan, "step 3:", f"{nan} is as it was"),
        (("--lr", "1e30", "--out", out, "--best-out", best, "--steps", "4"), out, "step 2:", f"{out} is as it was"),
    ]
    for args, path, at, said in cases:
        line = one_error_line(forked("--data", data, "--seed", "3", *args))
        assert at in line and "not finite" in line and said in line, (args, line)
    # a setting that can only make the loss non-finite is refused before the first step
    for args, said in ((("--set", "l2=nan"), "--set l2=nan: l2 = nan must be a finite number >= 0"),
                       (("--class-weights", "nan,1,1,1"), "must be finite numbers >= 0")):
        line = one_error_line(forked("--data", data, "--seed", "3", *args, "--out", out, "--best-out", best))
        assert said in line and "step" not in line, (args, line)
    assert out.read_bytes() == kept and best.read_bytes() == kept_best and nan.read_bytes() == nan_bytes
    # a checkpoint written in the run before the loss went wrong is the one kept
    fresh = tmp_path / "fresh.pt"
    line = one_error_line(forked("--data", data, "--seed", "3", "--lr", "1e30", "--steps", "4",
                                "--set", "checkpoint_every=1", "--out", fresh))
    assert "step 2:" in line and f"{fresh} keeps step 1" in line, line
    assert ckpt.load(fresh)["progress"]["step"] == 1


INJECT = '''
import errno, os
import torch
_save, _calls = torch.save, [0]
def save(obj, f, *a, **k):
    _calls[0] += 1
    if _calls[0] >= int(os.environ["FAIL_SAVE_FROM"]):
        with open(f, "wb") as fh:
            fh.write(b"PK\\x03\\x04 half a checkpoint")
        if os.environ.get("FAIL_AS") == "torch":   # what torch's own writer raises on a full disk
            raise RuntimeError("[enforce fail at inline_container.cc:672] . unexpected pos 704 vs 598")
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    return _save(obj, f, *a, **k)
torch.save = save
'''


@pytest.mark.slow
@pytest.mark.parametrize("fail_as", ["oserror", "torch"])
def test_a_full_disk_during_a_checkpoint_write_is_one_line_and_the_old_checkpoint_survives(data, tmp_path, fail_as):
    import os

    out = tmp_path / "run" / "w.pt"
    assert train("--data", data, "--steps", "1", "--seed", "3", "--out", out).returncode == 0
    kept = out.read_bytes()
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(INJECT)
    env = {**os.environ, "PYTHONPATH": str(site), "FAIL_SAVE_FROM": "1", "FAIL_AS": fail_as}
    line = one_error_line(train("--data", data, "--steps", "2", "--seed", "3", "--resume", out, "--out", out,
                                env=env))
    assert f"{out}: cannot be written" in line and "the checkpoint that was there is kept" in line, line
    assert ("No space left on device" in line) if fail_as == "oserror" else ("MB free there" in line)
    assert out.read_bytes() == kept
    assert sorted(p.name for p in out.parent.iterdir()) == ["w.pt"]      # no temporary file left


@pytest.mark.slow
def test_a_run_without_validation_says_so(data, tmp_path):
    p = train("--data", data, "--steps", "1", "--set", "val_fraction=0", "--out", tmp_path / "w.pt")
    assert p.returncode == 0, p.stderr[-2000:]
    assert "no validation" in p.stdout and "-1.000" not in p.stdout + p.stderr, p.stdout


@pytest.mark.slow
def test_a_resumed_run_is_the_uninterrupted_one_bit_for_bit(tmp_path_factory):
    """--seed 3 --steps 8 in one go, against --steps 5 (and --steps 3) then --resume to 8: the same
    loss at every step and the same weights, exactly. Dropout, crops, mirroring, sensor
    augmentation, the epoch order and weight EMA all draw or keep state; with 4 steps an epoch,
    step 3 and step 5 are stops in mid-epoch. (No lr_drop_at: it is a fraction of each run's
    own --steps.)"""
    from dtsbench.sim.writer import simulate

    tmp = tmp_path_factory.mktemp("resume")
    data = simulate(tmp / "data", sequences=1, frames=8, seed=7)
    common = ("--data", data, "--seed", "3", "--set", "weight_ema=0.9")
    whole = tmp / "whole.pt"
    p = train(*common, "--steps", "8", "--out", whole)
    assert p.returncode == 0, p.stderr[-2000:]
    a = ckpt.load(whole)
    assert a["progress"]["step"] == 8 and a["meta"]["steps_per_epoch"] == 4
    for k in (3, 5):
        part = tmp / f"part{k}.pt"
        p = train(*common, "--steps", k, "--out", part)
        assert p.returncode == 0, p.stderr[-2000:]
        p = train(*common, "--steps", "8", "--resume", part, "--out", part)
        assert p.returncode == 0, p.stderr[-2000:]
        b = ckpt.load(part)
        for entry in ("state_dict", "ema_state_dict"):
            diff = [n for n, v in a[entry].items() if not torch.equal(v, b[entry][n])]
            assert not diff, (k, entry, diff[:5])
        assert b["progress"]["losses"] == a["progress"]["losses"], k
        assert len(a["progress"]["losses"]) == 8


def test_the_help_says_how_to_train_on_several_gpus():
    import os

    p = subprocess.run([DTSBENCH, "train", "--help"], capture_output=True, text=True, timeout=60,
                       env={**os.environ, "COLUMNS": "100"})
    assert p.returncode == 0
    text = " ".join(p.stdout.split())
    assert "torchrun --nproc-per-node N -m dtsbench.cli train ARGS" in text, p.stdout
