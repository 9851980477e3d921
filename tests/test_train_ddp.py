"""``dtsbench train`` under torch.distributed: 2 CPU processes (gloo) on a global batch of 4
compute the same losses and weights as one process on the same batch of 4 (dtsbench.training.distributed:
the batch sharded rank::world, the loss over the global weight sum, BatchNorm over the global
batch), to float rounding; only rank 0 writes the checkpoint."""
from __future__ import annotations

import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from dtsbench.labels import OBJECTS
from dtsbench.segmenters.dblidarnet import checkpoint as ckpt
from dtsbench.training.config import TrainConfig
from dtsbench.training.data import project_frames
from dtsbench.training.trainer import train

from test_train import TINY, _frames

pytestmark = pytest.mark.skipif(not dist.is_available() or not dist.is_gloo_available(),
                                reason="torch.distributed with gloo not available")


def _cfg() -> TrainConfig:
    # dropout 0: its masks are drawn per process; val_every 1: a loss record after every step
    return TrainConfig(view=TINY, epochs=1, steps=3, lr=3e-3, batch_size=4, crop_width=32,
                       seed=1, dropout=0.0, val_every=1, threads=1, augment=False)


def _data():
    frames = _frames(14)
    return project_frames(frames[:12], TINY), project_frames(frames[12:], TINY)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _one_step_grads(ctx) -> dict:
    """One forward / backward of the recipe's loss on the first global batch, through ``ctx``
    (a DistContext) exactly as train() runs it: the gradients, after DDP's average."""
    import numpy as np

    from dtsbench.segmenters.dblidarnet.net import PRESETS, DBLiDARNet
    from dtsbench.training.data import Batcher, class_frequencies, normalisation
    from dtsbench.training.losses import class_weights, conv_weight_l2
    from dataclasses import replace

    cfg = _cfg()
    tr, _ = _data()
    torch.manual_seed(cfg.seed)
    model = DBLiDARNet(5, OBJECTS.num_classes, replace(PRESETS[cfg.preset], dropout=0.0))
    model = model.to(memory_format=torch.channels_last)
    net = ctx.wrap(model)
    rng = np.random.default_rng(cfg.seed)
    batcher = Batcher(tr, normalisation(tr.images), cfg, rng)
    w = torch.tensor(class_weights(cfg.class_weights, class_frequencies(tr.labels, 4)), dtype=torch.float32)
    img, lab = batcher.batch(batcher.epoch_order()[:cfg.batch_size])
    img, lab = ctx.shard(img), ctx.shard(lab)
    x = torch.from_numpy(img).permute(0, 3, 1, 2).contiguous(memory_format=torch.channels_last)
    loss, value = ctx.weighted_loss(net(x), torch.from_numpy(lab.astype(np.int64)), w)
    (loss + cfg.l2 * conv_weight_l2(model)).backward()
    return {"loss": value, **{k: p.grad.detach().clone() for k, p in model.named_parameters()}}


def _rank_main(rank: int, world: int, port: int, out: str) -> None:
    from dtsbench.training.distributed import DistContext

    os.environ.update(RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE=str(world),
                      MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port))
    torch.set_num_threads(1)
    ctx = DistContext.from_env("cpu")
    grads = _one_step_grads(ctx)
    if rank == 0:
        torch.save(grads, Path(out) / "grads.pt")
    torch.manual_seed(0)
    tr, va = _data()
    out_path = Path(out) / ("w.pt" if rank == 0 else f"w-rank{rank}.pt")
    train(tr, va, OBJECTS, _cfg(), out_path, log=lambda m: None)
    assert dist.is_initialized()  # train() joined the group it found and left it open
    ctx.close()


def _losses(meta):
    return [h["train_loss"] for h in meta["history"]]


@pytest.mark.slow
def test_two_processes_match_one_process_on_the_same_global_batch(tmp_path):
    torch.manual_seed(0)
    tr, va = _data()
    one = tmp_path / "one.pt"
    meta1 = train(tr, va, OBJECTS, _cfg(), one, log=lambda m: None)

    two = tmp_path / "two"
    two.mkdir()
    mp.spawn(_rank_main, args=(2, _free_port(), str(two)), nprocs=2, join=True)
    assert (two / "w.pt").exists() and not (two / "w-rank1.pt").exists()  # rank 0 writes alone
    # one step's gradients: the same to float rounding
    from dtsbench.training.distributed import DistContext

    g1, g2 = _one_step_grads(DistContext()), torch.load(two / "grads.pt")
    assert g2["loss"] == pytest.approx(g1["loss"], rel=1e-5)
    # (to the largest gradient's rounding: a conv bias before a BatchNorm has a gradient of
    # float noise only, 0 in exact arithmetic)
    scale = max(float(g.abs().max()) for k, g in g1.items() if k != "loss")
    for k in g1:
        if k != "loss":
            torch.testing.assert_close(g2[k], g1[k], rtol=1e-3, atol=1e-5 * scale)

    # three training steps: the same losses, and the same weights but for the parameters whose
    # gradient is rounding noise (a conv bias before a BatchNorm: 0 in exact arithmetic), which
    # Adam moves by about lr * sign(noise) whatever the number of processes
    noise = {k for k, g in g1.items() if k != "loss" and float(g.abs().max()) < 1e-5 * scale}
    a, b = ckpt.load(one), ckpt.load(two / "w.pt")
    assert b["progress"]["step"] == a["progress"]["step"] == 3
    assert _losses(b["meta"]) == pytest.approx(_losses(meta1), rel=1e-4, abs=1e-5)
    sa, sb = a["state_dict"], b["state_dict"]
    assert sa.keys() == sb.keys()
    bad = {}
    for k in sa:
        if k in noise:
            continue
        if sa[k].is_floating_point():
            # a BatchNorm's running mean follows the noise-driven bias of the conv before it:
            # it may differ by that bias's drift (3 steps of lr, times the momentum)
            atol = 3 * _cfg().lr * 0.1 if k.endswith("running_mean") else 1e-4
            close = torch.isclose(sb[k], sa[k], rtol=1e-3, atol=atol)
            if float(close.float().mean()) < 0.98:
                bad[k] = float((sb[k] - sa[k]).abs().max())
        elif not torch.equal(sa[k], sb[k]):
            bad[k] = "differs"
    assert not bad, (sorted(noise), bad)


@pytest.mark.slow
def test_torchrun_two_processes_train_from_the_command_line(tmp_path):
    """``torchrun --nproc-per-node 2 -m dtsbench.cli train ...`` (torch.distributed.run is torchrun):
    the documented command trains, and rank 0 alone writes the checkpoint."""
    from dtsbench.sim.writer import simulate

    root = simulate(tmp_path / "sim", sequences=1, frames=3, seed=7)
    out = tmp_path / "w.pt"
    p = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--nproc-per-node", "2",
                        "--master-port", str(_free_port()), "-m", "dtsbench.cli", "train", "--data", str(root),
                        "--steps", "2", "--batch-size", "2", "--threads", "1", "--crop-width", "32",
                        "--set", "max_val_frames=1", "--out", str(out), "--seed", "3", "--no-progress"],
                       capture_output=True, text=True, timeout=400)
    assert p.returncode == 0, p.stderr[-3000:]
    meta = ckpt.load(out)["meta"]
    assert meta["step"] == 2 and meta["data"]["train_frames"] == 2
    assert list(tmp_path.glob("*.pt")) == [out]
