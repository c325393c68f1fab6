"""An iteration-based, resumable, distributed batch sampler.

The order is one global stream: epoch ``e`` is ``randperm(n, seed + e)`` (or ``arange``
when not shuffling), epochs follow each other. Every optimisation step consumes one
*global* batch of ``batch_size * world_size`` consecutive indices of the stream; rank
``r`` takes its slice ``[r * batch_size, (r + 1) * batch_size)``. The position is the
number of samples consumed, stored in checkpoints, so a run resumes exactly where it
stopped -- also with a different number of processes.
"""
from __future__ import annotations

import torch
from torch.utils.data import Sampler


class ResumableBatchSampler(Sampler):
    def __init__(self, n: int, batch_size: int, seed: int = 0, shuffle: bool = True, rank: int = 0,
                 world_size: int = 1, start_sample: int = 0, num_steps: int | None = None):
        if n <= 0:
            raise ValueError("dataset is empty")
        self.n, self.batch_size, self.seed, self.shuffle = n, batch_size, seed, shuffle
        self.rank, self.world_size = rank, world_size
        self.start_sample = start_sample
        self.num_steps = num_steps

    def _epoch(self, e: int) -> torch.Tensor:
        if not self.shuffle:
            return torch.arange(self.n)
        return torch.randperm(self.n, generator=torch.Generator().manual_seed(self.seed + e))

    def __iter__(self):
        gbs = self.batch_size * self.world_size
        pos = self.start_sample
        e, off = divmod(pos, self.n)
        perm = self._epoch(e)
        steps = 0
        while self.num_steps is None or steps < self.num_steps:
            batch = []
            while len(batch) < gbs:
                take = min(gbs - len(batch), self.n - off)
                batch.extend(perm[off:off + take].tolist())
                off += take
                if off == self.n:
                    e, off = e + 1, 0
                    perm = self._epoch(e)
            yield batch[self.rank * self.batch_size:(self.rank + 1) * self.batch_size]
            steps += 1

    def __len__(self):
        if self.num_steps is None:
            raise TypeError("infinite sampler")
        return self.num_steps
