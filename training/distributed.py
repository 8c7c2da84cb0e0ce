"""Multi-process training helpers: torchrun detection, process group, synchronised BatchNorm, reductions.

``scvo train`` under ``torchrun --nproc_per_node N`` (or several machines) finds RANK, WORLD_SIZE
and LOCAL_RANK in the environment, joins a process group (NCCL on CUDA, gloo on CPU) and trains
with DistributedDataParallel; rank 0 alone writes checkpoints, logs and the progress bar.

BatchNorm: a batch of 2B in one process and two processes with B each only compute the same thing
when BatchNorm normalises with the statistics of the *global* batch. ``torch.nn.SyncBatchNorm`` does
that on GPUs but refuses CPU tensors (torch 2.13: "SyncBatchNorm expected input tensor to be on GPU
or XPU"), so on CPU ``convert_sync_batchnorm`` swaps in ``DistributedBatchNorm2d``: the same
parameters, buffers and state-dict keys, with the mean and variance all-reduced over the ranks
through a differentiable all-reduce (its backward all-reduces the gradient), so autograd
carries each rank's share of the gradient through the shared statistics, exactly as a single
BatchNorm over the concatenated batch would. Outside training mode, or in a single process, it is
plain BatchNorm.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist
from torch import nn


@dataclass(frozen=True)
class DistEnv:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def env_from_torchrun(environ=None) -> DistEnv:
    """RANK / WORLD_SIZE / LOCAL_RANK as torchrun sets them; a single process otherwise."""
    environ = os.environ if environ is None else environ
    if "WORLD_SIZE" not in environ:
        return DistEnv()
    try:
        world = int(environ["WORLD_SIZE"])
        rank = int(environ.get("RANK", "0"))
        local = int(environ.get("LOCAL_RANK", str(rank)))
    except ValueError:
        raise ValueError(
            f"RANK/WORLD_SIZE/LOCAL_RANK must be integers, got {environ.get('RANK')!r}/"
            f"{environ.get('WORLD_SIZE')!r}/{environ.get('LOCAL_RANK')!r}"
        ) from None
    if world < 1 or not 0 <= rank < world:
        raise ValueError(f"bad torchrun environment: RANK={rank} WORLD_SIZE={world}")
    return DistEnv(rank, world, local)


def init_distributed(env: DistEnv, device: torch.device) -> None:
    """Join the process group torchrun prepared (MASTER_ADDR/PORT in the environment)."""
    if not env.distributed or dist.is_initialized():
        return
    for key in ("MASTER_ADDR", "MASTER_PORT"):
        if key not in os.environ:
            raise ValueError(f"WORLD_SIZE={env.world_size} but {key} is not set: start multi-process runs with torchrun")
    backend = "nccl" if device.type == "cuda" else "gloo"
    if device.type == "cuda":
        torch.cuda.set_device(device)
    dist.init_process_group(backend=backend, rank=env.rank, world_size=env.world_size)


def shutdown_distributed() -> None:
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def is_distributed() -> bool:
    return dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1


def barrier() -> None:
    if is_distributed():
        dist.barrier()


def all_reduce_mean(x: torch.Tensor) -> torch.Tensor:
    """Mean of ``x`` over the ranks (a copy; ``x`` itself in a single process)."""
    if not is_distributed():
        return x
    y = x.detach().clone()
    dist.all_reduce(y, op=dist.ReduceOp.SUM)
    return y / dist.get_world_size()


def broadcast_object(obj, src: int = 0):
    if not is_distributed():
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src=src)
    return box[0]


class _AllReduceSum(torch.autograd.Function):
    """Differentiable sum over the ranks: the gradient of a sum is the sum of the gradients."""

    @staticmethod
    def forward(ctx, x: torch.Tensor) -> torch.Tensor:
        y = x.clone(memory_format=torch.contiguous_format)
        dist.all_reduce(y, op=dist.ReduceOp.SUM)
        return y

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> torch.Tensor:
        return _AllReduceSum.apply(grad)


class DistributedBatchNorm2d(nn.BatchNorm2d):
    """BatchNorm2d whose training-mode statistics cover the whole global batch (all ranks).

    Works on any backend (gloo on CPU); see the module docstring. Two-pass statistics (mean, then
    the mean squared deviation) as in single-process BatchNorm, for the same numerical behaviour.
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not (self.training and is_distributed()):
            return super().forward(x)
        if x.dim() != 4:
            raise ValueError(f"expected a (B, C, H, W) input, got {tuple(x.shape)}")
        dims = (0, 2, 3)
        count = x.new_tensor([float(x.numel() // x.shape[1])])
        sums = _AllReduceSum.apply(torch.cat([x.sum(dims), count]))
        n = sums[-1]
        mean = sums[:-1] / n
        centred = x - mean.view(1, -1, 1, 1)
        var = _AllReduceSum.apply(centred.pow(2).sum(dims)) / n  # biased, used to normalise
        if self.track_running_stats:
            with torch.no_grad():
                self.num_batches_tracked.add_(1)
                m = self.momentum if self.momentum is not None else 1.0 / float(self.num_batches_tracked)
                unbiased = var.detach() * (n / (n - 1).clamp(min=1))
                self.running_mean.mul_(1 - m).add_(mean.detach(), alpha=m)
                self.running_var.mul_(1 - m).add_(unbiased, alpha=m)
        y = centred * torch.rsqrt(var + self.eps).view(1, -1, 1, 1)
        if self.affine:
            y = y * self.weight.view(1, -1, 1, 1) + self.bias.view(1, -1, 1, 1)
        return y


def convert_sync_batchnorm(module: nn.Module, device: torch.device) -> nn.Module:
    """Synchronise every BatchNorm2d of ``module`` across the ranks, in place (state dict unchanged).

    CUDA: ``torch.nn.SyncBatchNorm``. CPU: ``DistributedBatchNorm2d`` (see the module docstring).
    """
    if device.type == "cuda":
        return nn.SyncBatchNorm.convert_sync_batchnorm(module)

    def swap(m: nn.Module) -> nn.Module:
        if type(m) is nn.BatchNorm2d:
            new = DistributedBatchNorm2d(m.num_features, m.eps, m.momentum, m.affine, m.track_running_stats)
            like = m.weight if m.affine else m.running_mean
            if like is not None:
                new.to(device=like.device, dtype=like.dtype)
            new.load_state_dict(m.state_dict())
            if m.affine:  # keep frozen layers frozen
                new.weight.requires_grad_(m.weight.requires_grad)
                new.bias.requires_grad_(m.bias.requires_grad)
            new.train(m.training)
            return new
        for name, child in m.named_children():
            setattr(m, name, swap(child))
        return m

    return swap(module)
