"""Process-group set-up for single-process, torchrun and multi-node runs, and the batch arithmetic.

Nothing here assumes a GPU count, a device or a path: rank, world size and local rank come from the
environment torchrun (or SLURM through `scripts/`) sets; the backend is NCCL when CUDA is available and
gloo otherwise.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from datetime import timedelta

import torch
import torch.distributed as dist

__all__ = ["DistInfo", "init_distributed", "cleanup_distributed", "accumulation_steps"]


@dataclass(frozen=True)
class DistInfo:
    rank: int  # global rank
    world_size: int  # number of processes
    local_rank: int  # rank on this node (picks the GPU)
    device: torch.device

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


def init_distributed(device: str | None = None, timeout_minutes: float = 30.0) -> DistInfo:
    """Join the process group torchrun describes (or run alone) and pick this process's device.

    `device` forces "cpu" or "cuda"; by default CUDA is used when available. `timeout_minutes`: how
    long a collective waits for the other ranks (`train.dist_timeout_minutes`; rank 0 writing
    validation samples keeps the others waiting in the next collective).
    """
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    use_cuda = torch.cuda.is_available() if device is None else device.startswith("cuda")
    if use_cuda:
        dev = torch.device("cuda", local % max(1, torch.cuda.device_count()))
        torch.cuda.set_device(dev)
    else:
        dev = torch.device("cpu")
    if world > 1 and not dist.is_initialized():
        dist.init_process_group(backend="nccl" if use_cuda else "gloo", rank=rank, world_size=world,
                                timeout=timedelta(minutes=timeout_minutes))
    return DistInfo(rank=rank, world_size=world, local_rank=local, device=dev)


def cleanup_distributed() -> None:
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def accumulation_steps(global_batch: int, micro_batch: int, world_size: int) -> int:
    """Gradient accumulation steps so that micro x accumulation x world == global, or ValueError."""
    per_step = micro_batch * world_size
    if global_batch % per_step:
        raise ValueError(
            f"global batch {global_batch} is not a multiple of micro batch {micro_batch} x world size "
            f"{world_size} = {per_step}; choose train.micro_batch_size so that it divides "
            f"{global_batch // world_size if global_batch % world_size == 0 else global_batch}"
        )
    return global_batch // per_step
