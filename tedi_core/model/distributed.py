"""Data-parallel training with torch's own engine (torchrun + DistributedDataParallel).

`tedi-train` under `torchrun --nproc_per_node=N` (or across nodes with --nnodes) reads RANK,
WORLD_SIZE and LOCAL_RANK from the environment, joins a process group (gloo on CPU, nccl on
GPU) and wraps the network in DDP; without torchrun it is one plain process.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass
from pathlib import Path

import torch
import torch.distributed as dist
from torch import nn
from torch.nn.parallel import DistributedDataParallel


@dataclass(frozen=True)
class DistInfo:
    rank: int = 0
    world: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    def wrap(self, network: nn.Module) -> nn.Module:
        if self.world == 1:
            return network
        device_ids = (
            [self.local_rank]
            if torch.cuda.is_available() and next(network.parameters()).is_cuda
            else None
        )
        return DistributedDataParallel(network, device_ids=device_ids)

    def check_replicas(self, network: nn.Module, out: Path) -> None:
        """Every rank must hold the same weights: gather their digests and record them."""
        if self.world == 1:
            return
        digest = weights_digest(network)
        digests: list[str | None] = [None] * self.world
        dist.all_gather_object(digests, digest)
        if self.is_main:
            (out / "replicas.txt").write_text(
                "".join(f"rank {r}: {d}\n" for r, d in enumerate(digests))
            )
        if len(set(digests)) != 1:
            raise RuntimeError(f"replicas diverged: {digests}")


def weights_digest(network: nn.Module) -> str:
    h = hashlib.sha256()
    for name, tensor in sorted(network.state_dict().items()):
        h.update(name.encode())
        h.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


def init_distributed(device: torch.device) -> DistInfo:
    """Join the process group torchrun set up, or run alone."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world == 1:
        return DistInfo()
    backend = "nccl" if device.type == "cuda" else "gloo"
    if not dist.is_initialized():
        dist.init_process_group(backend)
    return DistInfo(dist.get_rank(), dist.get_world_size(), int(os.environ.get("LOCAL_RANK", "0")))


def shutdown() -> None:
    if dist.is_initialized():
        dist.destroy_process_group()
