"""DistributedDataParallel under ``torchrun`` (gloo on CPU, NCCL on CUDA).

One node, several GPUs::

    torchrun --standalone --nproc_per_node=4 -m featrecon train --config ... --set train.device=cuda

Several nodes (run on every node, with its own ``--node_rank``)::

    torchrun --nnodes=2 --node_rank=0 --nproc_per_node=8 --rdzv_backend=c10d \
             --rdzv_endpoint=HOST:29500 -m featrecon train --config ...

``train.batch_size`` is per process; the global batch is ``batch_size * world_size``.
"""
from __future__ import annotations

import os

import torch
import torch.distributed as dist

from featrecon.errors import ConfigError


def setup(device: str) -> tuple[int, int, torch.device]:
    """Initialise the process group when launched by torchrun -> (rank, world_size, device)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"train.device={device}: CUDA is not available (torch.cuda.is_available() is false)")
    if world <= 1:
        return 0, 1, torch.device(device)
    rank = int(os.environ["RANK"])
    local = int(os.environ.get("LOCAL_RANK", "0"))
    if device.startswith("cuda"):
        torch.cuda.set_device(local)
        dev = torch.device("cuda", local)
        backend = "nccl"
    else:
        dev = torch.device("cpu")
        backend = "gloo"
    if not dist.is_initialized():
        dist.init_process_group(backend=backend)
    return rank, world, dev


def wrap_ddp(module: torch.nn.Module, device: torch.device):
    ids = [device.index] if device.type == "cuda" else None
    return torch.nn.parallel.DistributedDataParallel(module, device_ids=ids)


def cleanup() -> None:
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()
