"""Several processes, one model: torchrun's environment, the process group, reductions.

`torchrun --nproc-per-node=G -m mmtp train ...` (or `torchrun --nnodes ... --rdzv-endpoint ...` for
several nodes) sets RANK, WORLD_SIZE, LOCAL_RANK, MASTER_ADDR and MASTER_PORT; `from_environment`
reads them, and `setup` joins the process group: NCCL for CUDA devices, gloo for the CPU.
Without those variables a run is one process and nothing here does anything. Training wraps the
model in `DistributedDataParallel` (gradients averaged over processes after every backward).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

ENV_KEYS = ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT")


@dataclass(frozen=True)
class Context:
    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def from_environment(env=None) -> Context:
    """The process's place in a torchrun launch (RANK, WORLD_SIZE, LOCAL_RANK), or one process.
    Raises ValueError for values that are not integers or are inconsistent."""
    env = os.environ if env is None else env
    if "WORLD_SIZE" not in env:
        return Context()
    try:
        rank, world = int(env.get("RANK", "0")), int(env["WORLD_SIZE"])
        local = int(env.get("LOCAL_RANK", str(rank)))
    except ValueError:
        raise ValueError(f"torchrun environment: RANK/WORLD_SIZE/LOCAL_RANK must be integers, got "
                         f"{[env.get(k) for k in ENV_KEYS[:3]]}") from None
    if world < 1 or not 0 <= rank < world or local < 0:
        raise ValueError(f"torchrun environment: expected 0 <= RANK < WORLD_SIZE and LOCAL_RANK >= 0, got RANK={rank}, "
                         f"WORLD_SIZE={world}, LOCAL_RANK={local}")
    return Context(rank, world, local)


def setup(context: Context, device: torch.device) -> None:
    """Join the process group (once) when the run has several processes."""
    if not context.distributed or (dist.is_available() and dist.is_initialized()):
        return
    backend = "nccl" if device.type == "cuda" else "gloo"
    dist.init_process_group(backend=backend, rank=context.rank, world_size=context.world_size)


def teardown(context: Context) -> None:
    if context.distributed and dist.is_initialized():
        dist.destroy_process_group()


def all_sum(values: list[float], context: Context, device: torch.device) -> list[float]:
    """Element-wise sum of a list of numbers over all processes (the list itself in one process)."""
    if not context.distributed:
        return list(values)
    t = torch.tensor(values, dtype=torch.float64, device=device)
    dist.all_reduce(t, op=dist.ReduceOp.SUM)
    return t.tolist()


def barrier(context: Context) -> None:
    if context.distributed:
        dist.barrier()


def resolve_device(name: str, context: Context) -> torch.device:
    """`name` as a torch.device; "cuda" under torchrun means cuda:LOCAL_RANK. Refuses a CUDA
    device where torch has none (ValueError)."""
    try:
        device = torch.device(name)
    except RuntimeError as exc:
        raise ValueError(f"device: {exc}") from None
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"device {name!r}: this torch build sees no CUDA device")
        if device.index is None:
            device = torch.device("cuda", context.local_rank)
        torch.cuda.set_device(device)
    return device


__all__ = ["Context", "all_sum", "barrier", "from_environment", "resolve_device", "setup", "teardown"]
