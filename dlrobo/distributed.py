"""Data-parallel full-batch training under PyTorch's torchrun (torch.distributed, gloo on CPU).

A training command started by `torchrun --nproc-per-node N $(which dlrobo) ...` (or across machines
with torchrun's `--nnodes` / `--rdzv-endpoint`) finds torchrun's environment, joins the process group,
and gives each rank a share of the training examples. L-BFGS needs the whole batch's objective as well
as its gradient at every trial step of its line search, so each rank computes its share's objective
weighted by the share's size, and one all-reduce per evaluation sums the objective and the gradients:
every rank then holds the full-batch values and takes the same step. (DistributedDataParallel's
gradient hooks cover the gradient only, and only through a module's `forward`.) Only rank 0 writes
files and prints. Started without torchrun, everything here is a no-op.
"""

from __future__ import annotations

import os

import torch

from dlrobo.errors import BadInputError


def start() -> tuple[int, int]:
    """(rank, world size); joins torchrun's process group on first call when torchrun started us."""
    import torch.distributed as dist  # noqa: PLC0415

    if int(os.environ.get("WORLD_SIZE", "1")) > 1 and not dist.is_initialized():
        dist.init_process_group("gloo")
    return rank_and_world()


def rank_and_world() -> tuple[int, int]:
    import torch.distributed as dist  # noqa: PLC0415

    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def is_main() -> bool:
    return rank_and_world()[0] == 0


def shard(x: torch.Tensor) -> torch.Tensor:
    """This rank's share of the examples along the first axis (every world-size-th, from the rank)."""
    rank, world = rank_and_world()
    if world > max(1, len(x)):
        raise BadInputError(f"{len(x)} training examples cannot be shared by {world} ranks; start fewer")
    return x if world == 1 else x[rank::world]


def share(*tensors: torch.Tensor) -> tuple[float, list[torch.Tensor]]:
    """This rank's part of each tensor (`shard`) and the fraction of the examples it holds (1.0 without
    torchrun): the weight by which a rank's per-example mean, or its share of a penalty, enters the sum."""
    parts = [shard(t) for t in tensors]
    return len(parts[0]) / len(tensors[0]), parts


def broadcast_parameters(params: list[torch.Tensor]) -> None:
    """Rank 0's values of `params` on every rank (as DistributedDataParallel does at construction)."""
    import torch.distributed as dist  # noqa: PLC0415

    if rank_and_world()[1] > 1:
        with torch.no_grad():
            for p in params:
                dist.broadcast(p.data, 0)


def sum_objective(value: torch.Tensor, params: list[torch.Tensor]) -> torch.Tensor:
    """After `value.backward()` on every rank: the sum of the ranks' values, the gradients of `params`
    summed in place, in one all-reduce."""
    import torch.distributed as dist  # noqa: PLC0415

    if rank_and_world()[1] == 1:
        return value
    grads = [p.grad if p.grad is not None else torch.zeros_like(p) for p in params]
    flat = torch.cat([value.detach().reshape(1)] + [g.reshape(-1) for g in grads])
    dist.all_reduce(flat)
    offset = 1
    for p, g in zip(params, grads, strict=True):
        n = g.numel()
        if p.grad is None:
            p.grad = torch.zeros_like(p)
        p.grad.copy_(flat[offset : offset + n].view_as(g))
        offset += n
    return flat[0].to(value.dtype)


def agree(value: float) -> float:
    """Rank 0's value of a float on every rank (a validation score that decides which iterate is kept)."""
    import torch.distributed as dist  # noqa: PLC0415

    if rank_and_world()[1] == 1:
        return value
    t = torch.tensor([value], dtype=torch.float64)
    dist.broadcast(t, 0)
    return float(t[0])


def barrier() -> None:
    import torch.distributed as dist  # noqa: PLC0415

    if rank_and_world()[1] > 1:
        dist.barrier()
