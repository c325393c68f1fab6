"""Dataset lookup through the plugin registry, and the one DataLoader factory.

Reproducibility: the loader draws its shuffle order and the workers' base seed from a
``torch.Generator`` seeded with ``seed``, so the same seed gives the same order (epoch
after epoch the generator advances: epoch k is the same for the same seed). Each worker
seeds ``numpy`` and ``random`` from its torch seed (:func:`seed_worker`), so random
augmentations in ``__getitem__`` are reproducible too and differ between workers.

Stop signals: every featrecon DataLoader is a :class:`SignalSafeDataLoader`. A scheduler's
SIGTERM (``timeout``, Slurm, a container stop) and a terminal's Ctrl-C go to the whole process
group; a loader worker that died of it would make the next batch raise "DataLoader worker ... is
killed by signal" before the run could save. So its workers run in a process group of their
own (the main process decides when to stop and shuts them down; a worker whose parent died
exits by torch's watchdog), and they start with those signals blocked, so one sent to the group
while a worker starts does not reach it either. A signal sent to each process by pid (Slurm's
``scancel`` signals every process of a job step) still ends the workers.

Distributed: with ``distributed=True`` a ``DistributedSampler`` (seeded with ``seed``)
splits the data across ranks; the CALLER must call ``loader.sampler.set_epoch(epoch)``
at the start of every epoch, or every epoch repeats the same order.
"""
from __future__ import annotations

import os
import random
import signal
import threading

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from featrecon.errors import ConfigError
from featrecon.plugins import plugin_context

__all__ = ["SPLITS", "STOP_SIGNALS", "SignalSafeDataLoader", "build_dataset", "make_dataloader", "seed_worker"]

SPLITS = ("train", "val", "test")
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)


def build_dataset(cfg, split: str, plugins=None, **kwargs) -> Dataset:
    """Build the dataset named by ``data.dataset`` for ``split`` (train | val | test).

    ``cfg``: a :class:`~featrecon.config.Config` or its :class:`~featrecon.config.DataConfig`;
    ``plugins``: a loaded :class:`~featrecon.plugins.Plugins` (default: the process's, ``plugin_context()``);
    ``kwargs`` go to the dataset factory.
    """
    data_cfg = getattr(cfg, "data", cfg)
    if split not in SPLITS:
        raise ConfigError(f"dataset split must be one of {', '.join(SPLITS)}, got {split!r}")
    if plugins is None:
        plugins = plugin_context()
    entry = plugins.datasets.get(data_cfg.dataset)  # PluginError naming known datasets
    return entry.factory(data_cfg, split, **kwargs)


def seed_worker(worker_id: int) -> None:  # noqa: ARG001
    """``worker_init_fn``: seed numpy and random from this worker's torch seed (torch itself already
    runs each worker with one thread)."""
    seed = torch.initial_seed() % 2**32
    np.random.seed(seed)
    random.seed(seed)


class _WorkerInit:
    """A worker's start: its own process group (stop signals pending since the fork dropped), then the
    caller's ``worker_init_fn``."""

    def __init__(self, user_fn=None) -> None:
        self.user_fn = user_fn

    def __call__(self, worker_id: int) -> None:
        for s in STOP_SIGNALS:  # ignored while blocked: a group signal pending since the fork is dropped
            signal.signal(s, signal.SIG_IGN)
        os.setpgid(0, 0)  # a signal to the trainer's process group no longer reaches this worker
        signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)  # terminate() by pid (loader or interpreter shutdown) works
        if self.user_fn is not None:
            self.user_fn(worker_id)


class SignalSafeDataLoader(DataLoader):
    """A :class:`~torch.utils.data.DataLoader` whose workers leave a process-group SIGINT / SIGTERM to
    the main process (see the module docstring). Same arguments as the torch class."""

    def __init__(self, *args, worker_init_fn=None, **kwargs) -> None:
        super().__init__(*args, worker_init_fn=_WorkerInit(worker_init_fn), **kwargs)

    def _get_iterator(self):
        if self.num_workers == 0 or threading.current_thread() is not threading.main_thread():
            return super()._get_iterator()
        old = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)  # workers start with them blocked
        try:
            return super()._get_iterator()
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)  # a signal meanwhile reaches the main handler now


def make_dataloader(dataset: Dataset, batch_size: int, shuffle: bool = True, seed: int = 0, num_workers: int = 0,
                    drop_last: bool = True, distributed: bool = False, prefetch_factor: int = 2) -> DataLoader:
    """A seeded DataLoader (default collate of the sample schema).

    ``pin_memory`` when CUDA is available; ``persistent_workers`` and ``prefetch_factor``
    when ``num_workers > 0``. ``distributed``: DistributedSampler over the process group
    (call ``loader.sampler.set_epoch(epoch)`` every epoch).
    """
    if batch_size < 1:
        raise ConfigError(f"batch size must be >= 1, got {batch_size}")
    n = len(dataset)
    if drop_last and n < batch_size and not distributed:
        raise ConfigError(f"dataset has {n} sample(s), fewer than the batch size {batch_size} (drop_last: no batch)")
    g = torch.Generator()
    g.manual_seed(int(seed))
    sampler = None
    if distributed:
        from torch.utils.data.distributed import DistributedSampler

        sampler = DistributedSampler(dataset, shuffle=shuffle, seed=int(seed), drop_last=drop_last)
    extra = {}
    if num_workers > 0:
        extra = {"persistent_workers": True, "prefetch_factor": int(prefetch_factor)}
    return SignalSafeDataLoader(
        dataset,
        batch_size=int(batch_size),
        shuffle=bool(shuffle) if sampler is None else False,
        sampler=sampler,
        num_workers=int(num_workers),
        drop_last=bool(drop_last),
        generator=g,
        worker_init_fn=seed_worker,
        pin_memory=torch.cuda.is_available(),
        **extra,
    )
