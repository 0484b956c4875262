"""Training on several processes with DistributedDataParallel, as launched by torchrun:

    torchrun --nproc_per_node 2 -m cornet train --data data/train --out runs/ddp ...

torchrun starts one process per rank and tells each its ``RANK``, ``WORLD_SIZE`` and
``LOCAL_RANK`` in the environment; a process started without them is a world of one, and
trains exactly as before. Each step takes ``world × batch_size`` images of the data order
(rank r the r-th batch of them), DDP averages the gradients, so every rank holds the same
weights; rank 0 alone writes the log, the checkpoints and the validation figures. Gloo on the
CPU, NCCL on GPUs (one per local rank).
"""

from __future__ import annotations

import datetime
import os
from dataclasses import dataclass

import numpy as np
import torch

# Rank 0 validates while the others wait at the next step's gradient reduction.
_TIMEOUT = datetime.timedelta(hours=2)


@dataclass(frozen=True)
class Ranks:
    """Where this process stands among the training processes."""

    rank: int = 0
    world: int = 1

    @property
    def is_main(self) -> bool:
        """The rank that writes files and prints."""
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world > 1


def join(device: str) -> tuple[Ranks, str]:
    """Join the process group that torchrun prepared (if it did); this rank's device."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return Ranks(), device
    import torch.distributed as dist

    cuda = device.startswith("cuda")
    if cuda:
        local = int(os.environ.get("LOCAL_RANK", "0"))
        torch.cuda.set_device(local)
        device = f"cuda:{local}"
    if not dist.is_initialized():
        dist.init_process_group("nccl" if cuda else "gloo", timeout=_TIMEOUT)
    return Ranks(dist.get_rank(), dist.get_world_size()), device


def leave(ranks: Ranks) -> None:
    if ranks.distributed:
        import torch.distributed as dist

        if dist.is_initialized():
            dist.destroy_process_group()


def shard(order: np.ndarray, batch_size: int, ranks: Ranks) -> list[int]:
    """This rank's part of a data order (N,) cut into steps of ``world × batch_size`` images:
    the r-th batch of each step; an incomplete last step is dropped."""
    per_step = batch_size * ranks.world
    steps = len(order) // per_step
    table = np.asarray(order[: steps * per_step]).reshape(steps, ranks.world, batch_size)
    return table[:, ranks.rank].ravel().tolist()


def any_rank(flag: bool, ranks: Ranks) -> bool:
    """True on every rank when ``flag`` is on any: all ranks stop at the same step."""
    if not ranks.distributed:
        return flag
    import torch.distributed as dist

    value = torch.tensor([int(flag)])
    dist.all_reduce(value, op=dist.ReduceOp.MAX)
    return bool(value.item())


def mean_over_ranks(values: dict[str, float], ranks: Ranks) -> dict[str, float]:
    """The mean of each value over the ranks (the losses of the whole step's batch)."""
    if not ranks.distributed:
        return values
    import torch.distributed as dist

    stacked = torch.tensor(list(values.values()), dtype=torch.float64)
    dist.all_reduce(stacked)
    return dict(zip(values, (stacked / ranks.world).tolist(), strict=True))


def gather_rng_states(ranks: Ranks) -> list[torch.Tensor]:
    """Every rank's torch RNG state, rank by rank (the RPN and RoI sampling draw from it), so a
    resumed run continues each rank's draws."""
    state = torch.get_rng_state()
    if not ranks.distributed:
        return [state]
    import torch.distributed as dist

    states: list = [None] * ranks.world
    dist.all_gather_object(states, state)
    return states


def wrap(model: torch.nn.Module, ranks: Ranks, device: str) -> torch.nn.Module:
    """The module the training steps call: ``model`` itself, or a DDP wrapper of it (which
    copies rank 0's weights to the others when it is made)."""
    if not ranks.distributed:
        return model
    from torch.nn.parallel import DistributedDataParallel

    device_ids = [torch.device(device).index] if device.startswith("cuda") else None
    return DistributedDataParallel(model, device_ids=device_ids)
