"""``dtsbench train`` under ``torchrun``: data-parallel training with torch.distributed (DDP).

Every process draws the same global batch from the same seed and keeps items ``rank::world``; the
loss is normalised by the global weight sum and BatchNorm by the global batch (``wrap``;
SyncBatchNorm is CUDA-only), so N processes compute what one does, to float rounding (docs/scaling.md).
"""
from __future__ import annotations

import functools
import os
from dataclasses import dataclass


@dataclass
class DistContext:
    """This process's place in a distributed run; world 1: a plain single-process run."""

    rank: int = 0
    world: int = 1
    local_rank: int = 0
    owns_group: bool = False

    @property
    def active(self) -> bool:
        return self.world > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @classmethod
    def from_env(cls, device: str | None = None) -> "DistContext":
        """Join the process group torchrun describes (env://), or a single-process context."""
        import torch
        import torch.distributed as dist
        try:
            if int(os.environ.get("WORLD_SIZE", "1")) <= 1:
                return cls()
        except ValueError:
            return cls()
        owns = not dist.is_initialized()
        if owns:
            cuda = (device or ("cuda" if torch.cuda.is_available() else "cpu")).startswith("cuda")
            dist.init_process_group(backend="nccl" if cuda else "gloo", init_method="env://")
        return cls(rank=dist.get_rank(), world=dist.get_world_size(),
                   local_rank=int(os.environ.get("LOCAL_RANK", "0")), owns_group=owns)

    def device(self, device):
        """cuda -> this process's GPU (cuda:LOCAL_RANK); anything else unchanged."""
        import torch
        if self.active and device.type == "cuda" and device.index is None:
            torch.cuda.set_device(self.local_rank)
            return torch.device("cuda", self.local_rank)
        return device

    def wrap(self, model):
        """The module to run forward through: ``model`` itself, or its DDP wrapper with global
        BatchNorm (parameters and buffers stay ``model``'s: checkpoints save ``model``)."""
        if not self.active:
            return model
        from torch import nn
        from torch.nn.parallel import DistributedDataParallel as DDP
        for mod in model.modules():   # in place: same parameters, buffers and state-dict keys
            if isinstance(mod, nn.BatchNorm2d) and not getattr(type(mod), "_dtsbench_global", False):
                mod.__class__ = _global_class(type(mod))
        dev = next(model.parameters()).device
        return DDP(model, device_ids=[dev.index] if dev.type == "cuda" else None)

    def shard(self, batch):
        """This process's items of a global batch (rank::world)."""
        return batch if not self.active else batch[self.rank::self.world]

    def weighted_loss(self, logits, target, weights):
        """(loss to back-propagate, the global batch's loss as a float): ``losses.weighted_loss``, or
        distributed, this share's weighted cross-entropy sum over the global weight sum, times world."""
        import torch
        import torch.distributed as dist
        from dtsbench.training.losses import weighted_ce, weighted_loss
        if not self.active:
            loss = weighted_loss(logits, target, weights)
            return loss, float(loss.detach())
        ce, w = weighted_ce(logits, target, weights)
        sums = torch.stack([(ce.detach() * w).sum(), w.sum()]).double()
        dist.all_reduce(sums)
        denom = float(sums[1])
        if denom <= 0:
            return logits.sum() * 0.0, 0.0
        loss = (ce * w).sum() / denom * self.world
        return loss, float(sums[0]) / denom

    def all_ranks(self, flag: bool) -> bool:
        """Whether ``flag`` holds in every process (itself in a plain run)."""
        if not self.active:
            return flag
        import torch
        import torch.distributed as dist
        # a collective's tensor lives on this process's GPU under nccl, else on the CPU
        t = torch.tensor([0.0 if flag else 1.0],
                         device=torch.device("cuda", self.local_rank) if dist.get_backend() == "nccl" else "cpu")
        dist.all_reduce(t)
        return float(t) == 0.0

    def close(self) -> None:
        if self.owns_group:
            import torch.distributed as dist
            dist.destroy_process_group()
            self.owns_group = False


def _global_bn_forward(self, x):
    """BatchNorm2d over the items of every process (training); the module's own otherwise."""
    import torch
    import torch.distributed as dist
    if not (self.training and dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1):
        return type(self).__mro__[1].forward(self, x)
    from torch.distributed.nn.functional import all_reduce
    c = x.shape[1]
    xs = x.float()
    # two passes (the global mean, then the mean squared deviation); all_reduce is differentiable
    n_local = float(x.shape[0] * x.shape[2] * x.shape[3])
    s1 = all_reduce(torch.cat([xs.sum((0, 2, 3)), torch.full((1,), n_local, device=x.device)]))
    n = s1[-1].detach()
    mean = s1[:c] / n
    var = all_reduce(((xs - mean[None, :, None, None]) ** 2).sum((0, 2, 3))) / n
    if self.track_running_stats:
        with torch.no_grad():
            self.num_batches_tracked += 1
            m = self.momentum if self.momentum is not None else 1.0 / float(self.num_batches_tracked)
            unbiased = var.detach() * (n / (n - 1).clamp_min(1))
            self.running_mean.mul_(1 - m).add_(mean.detach().to(self.running_mean.dtype), alpha=m)
            self.running_var.mul_(1 - m).add_(unbiased.to(self.running_var.dtype), alpha=m)
    y = (xs - mean[None, :, None, None]) * torch.rsqrt(var + self.eps)[None, :, None, None]
    if self.affine:
        y = y * self.weight[None, :, None, None] + self.bias[None, :, None, None]
    return y.to(x.dtype)


@functools.cache
def _global_class(cls: type) -> type:
    return type(f"Global{cls.__name__}", (cls,), {"forward": _global_bn_forward, "_dtsbench_global": True})
