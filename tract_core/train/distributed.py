"""Device choice and torch.distributed set-up: one process per device under ``torchrun``.

With ``WORLD_SIZE`` > 1 in the environment (torchrun sets it, plus ``RANK``, ``LOCAL_RANK``,
``MASTER_ADDR``/``MASTER_PORT``) the process group is initialised from those variables (NCCL on
CUDA, gloo on CPU); otherwise everything runs in one process and no group exists.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch
import torch.distributed as dist

from tract_core.errors import UsageError


@dataclass(frozen=True)
class DistContext:
    rank: int
    world: int
    device: torch.device

    @property
    def main(self) -> bool:
        return self.rank == 0


def pick_device(choice: str, local_rank: int = 0) -> torch.device:
    """``auto`` → CUDA when present, else CPU; ``cuda`` without a GPU is a usage error."""
    if choice not in ("auto", "cpu", "cuda"):
        raise UsageError(f"unknown device {choice!r} (auto, cpu, cuda)")
    if choice == "cpu" or (choice == "auto" and not torch.cuda.is_available()):
        return torch.device("cpu")
    if not torch.cuda.is_available():
        raise UsageError("--device cuda but no CUDA device is available")
    return torch.device("cuda", local_rank)


def init_distributed(choice: str) -> DistContext:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return DistContext(0, 1, pick_device(choice))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    device = pick_device(choice, local_rank)
    if device.type == "cuda":
        torch.cuda.set_device(device)
    if not dist.is_initialized():
        dist.init_process_group("nccl" if device.type == "cuda" else "gloo")
    return DistContext(dist.get_rank(), dist.get_world_size(), device)


def barrier(ctx: DistContext) -> None:
    if ctx.world > 1:
        dist.barrier()


def mean_over_ranks(values: dict[str, float], ctx: DistContext) -> dict[str, float]:
    """Average logged scalars over ranks (identity on one process)."""
    if ctx.world == 1:
        return values
    keys = sorted(values)
    t = torch.tensor([values[k] for k in keys], dtype=torch.float64, device=ctx.device)
    dist.all_reduce(t)
    return dict(zip(keys, (t / ctx.world).tolist(), strict=True))


def check_replicas(model: torch.nn.Module, ctx: DistContext) -> None:
    """Fail loudly if the ranks' weights differ (DDP keeps replicas bit-identical by construction)."""
    if ctx.world == 1:
        return
    with torch.no_grad():
        total = sum(p.detach().double().sum() for p in model.parameters())
        sig = torch.stack([total, -total]).to(ctx.device)
    dist.all_reduce(sig, op=dist.ReduceOp.MAX)
    if float(sig[0] + sig[1]) != 0.0:
        raise RuntimeError("data-parallel replicas diverged: the ranks hold different weights")


def shutdown(ctx: DistContext) -> None:
    if ctx.world > 1 and dist.is_initialized():
        dist.destroy_process_group()
