"""Run by test_distributed.py under torchrun (2 processes, gloo): DistributedBatchNorm2d on half a
batch per rank must equal one BatchNorm2d on the whole batch — output, input gradient, parameter
gradient (summed over ranks) and running statistics. Writes OK to argv[1] on rank 0."""

import sys

import torch
import torch.distributed as dist
from torch import nn

from training.distributed import convert_sync_batchnorm, env_from_torchrun, init_distributed


def main(out_file: str) -> None:
    env = env_from_torchrun()
    assert env.world_size == 2, env
    init_distributed(env, torch.device("cpu"))
    g = torch.Generator().manual_seed(0)
    x = torch.randn(6, 5, 7, 9, generator=g, dtype=torch.float64) * 3 + 1
    w_out = torch.randn(6, 5, 7, 9, generator=g, dtype=torch.float64)  # a fixed linear read-out

    ref = nn.BatchNorm2d(5).double()
    with torch.no_grad():
        ref.weight.copy_(torch.linspace(0.5, 1.5, 5))
        ref.bias.copy_(torch.linspace(-1, 1, 5))
    model = convert_sync_batchnorm(nn.Sequential(nn.BatchNorm2d(5).double()), torch.device("cpu"))
    model[0].load_state_dict(ref.state_dict())
    assert type(model[0]).__name__ == "DistributedBatchNorm2d"

    xr = x.clone().requires_grad_(True)
    yr = ref(xr)
    (yr * w_out).sum().backward()

    s = slice(3 * env.rank, 3 * env.rank + 3)
    xl = x[s].clone().requires_grad_(True)
    yl = model(xl)
    (yl * w_out[s]).sum().backward()
    gw, gb = model[0].weight.grad.clone(), model[0].bias.grad.clone()
    dist.all_reduce(gw)
    dist.all_reduce(gb)

    torch.testing.assert_close(yl, yr[s].detach(), rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(xl.grad, xr.grad[s], rtol=1e-9, atol=1e-10)
    torch.testing.assert_close(gw, ref.weight.grad, rtol=1e-9, atol=1e-10)
    torch.testing.assert_close(gb, ref.bias.grad, rtol=1e-9, atol=1e-10)
    torch.testing.assert_close(model[0].running_mean, ref.running_mean, rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(model[0].running_var, ref.running_var, rtol=1e-10, atol=1e-12)
    model.eval()
    torch.testing.assert_close(model(x[s]), ref.eval()(x[s]), rtol=1e-10, atol=1e-10)
    # torch's own SyncBatchNorm refuses CPU tensors: the reason DistributedBatchNorm2d exists
    sync = nn.SyncBatchNorm(5).double().train()
    try:
        sync(x[s])
        refused = False
    except ValueError:
        refused = True
    if env.rank == 0:
        with open(out_file, "w") as f:
            f.write(f"OK torch_syncbn_refuses_cpu={refused}\n")
    dist.destroy_process_group()


if __name__ == "__main__":
    main(sys.argv[1])
