"""What a training task supplies to the one run loop (:class:`~featrecon.training.run.Run`).

The loop owns everything generic: the run directory, resume state (step, sampler position, RNG
of torch / numpy / random, optimiser, scheduler, scaler, bad steps, metrics), the cadence of
logging, validation, panels and checkpoints, stop signals (and their DDP reduction), the
non-finite policy (sync-free with fused Adam, BatchNorm statistics restored on a skipped step),
AMP, gradient clipping, the learning-rate schedule, ``metrics.jsonl`` / ``val.jsonl`` /
TensorBoard and ``summary.json``. A task supplies its modules, data, step and what it reports.

A task is registered through the ``featrecon_register_tasks`` hook (``registry.add(name,
factory)``, ``factory(cfg, plugins) -> Task``) and is then trained by ``featrecon train-task
NAME --out RUN_DIR`` with resume, signals and logs, with no loop code of its own. The built-in
tasks are the depth-VO trainer (``depth_vo``, :mod:`featrecon.training.trainer`), the descriptor
and FeatDepth (their plugins).

Override in a subclass (the defaults say what happens without):

* :attr:`KIND` -- the checkpoint's ``kind``; :attr:`COMMAND` -- recorded in ``run.json``;
* :attr:`RESUME_SECTIONS` / :attr:`RESUME_IGNORE` -- config sections a resume may not change,
  and their top-level keys that it may (e.g. ``steps``);
* :meth:`settings` -- the ``train:`` settings the loop runs with (default ``cfg.train``; a task
  with its own section maps its ``steps``, ``batch_size``, ``lr``, ``seed`` over them);
* :meth:`build` (required) -- the module trained: ``module(batch) -> (total loss, {term: 0-d
  tensor or number}, outputs)``, on the run's device; :meth:`checkpoint_modules` -- the modules
  saved under ``models`` (default ``{KIND: module}``); :meth:`param_groups`;
* :meth:`datasets` (required) -- ``(train, held-out or None)``;
* :meth:`validate` -- a dict of held-out results (with ``"loss"`` for the plateau schedule);
  :attr:`VALIDATE_AT_START`; :meth:`validation_line`;
* :meth:`log_extra`, :meth:`on_log` (a warning to print, or None), :meth:`panel`,
  :meth:`progress`;
* :meth:`extra_state` / :meth:`load_extra_state` / :meth:`rng_state` -- the task's own
  checkpoint entries, :meth:`load_models`; :meth:`run_info`, :meth:`summary_extra`,
  :meth:`on_finish` -- its own ``run.json`` / summary entries and files;
* :meth:`compile` (``train.compile``), :meth:`init_weights` (``train.init_from``).
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import torch

from featrecon.checkpoint import load_state
from featrecon.errors import CheckpointError, ConfigError

__all__ = ["Task"]


class Task:
    """A training task: see the module docstring for the contract."""

    KIND = "task"
    COMMAND = "train-task"
    RESUME_SECTIONS: tuple[str, ...] = ()
    RESUME_IGNORE: tuple[str, ...] = ("steps",)
    VALIDATE_AT_START = False
    RATE_KEY = "samples_per_s"  # the throughput's key in metrics.jsonl
    CHANNELS_LAST = False  # the module and 4-D batch tensors may use train.channels_last
    WHAT = "loss"  # the non-finite error names it: "N consecutive steps with a non-finite WHAT"

    def __init__(self, cfg) -> None:
        self.cfg = cfg
        self.module = None  # set by build()

    # ------------------------------------------------------------------ what is trained
    def settings(self):
        """The run's ``train:`` settings (a :class:`~featrecon.defaults.TrainConfig`)."""
        return self.cfg.train

    def with_own(self, section, **fixed):
        """``cfg.train`` with ``steps``, ``batch_size``, ``lr`` and ``seed`` of the task's own config
        ``section`` (and ``schedule`` and ``weight_decay`` when it has them), plus ``fixed`` values."""
        own = {k: getattr(section, k) for k in ("steps", "batch_size", "lr", "seed", "schedule", "weight_decay")
               if hasattr(section, k)}
        return dataclasses.replace(self.cfg.train, **own, **fixed)

    def build(self, device):
        """Create the module trained (on ``device``) and return it; also kept as ``self.module``."""
        raise NotImplementedError

    def checkpoint_modules(self) -> dict:
        """``{name: module}`` saved under the checkpoint's ``models`` and loaded on resume."""
        return {self.KIND: self.module}

    def param_groups(self, settings) -> list[dict]:
        """Adam's parameter groups (each with ``lr`` and ``lr_mult``): one group at ``settings.lr``."""
        params = [p for p in self.module.parameters() if p.requires_grad]
        return [{"params": params, "lr": settings.lr, "lr_mult": 1.0, "weight_decay": settings.weight_decay}]

    def datasets(self) -> tuple:
        """``(train dataset, held-out dataset or None)``."""
        raise NotImplementedError

    def load_models(self, ckpt: dict, path) -> None:
        """Resume: load every module of :meth:`checkpoint_modules` from ``ckpt["models"]``."""
        for name, module in self.checkpoint_modules().items():
            if name not in ckpt["models"]:
                raise CheckpointError(f"{path}: cannot resume: the checkpoint has no {name!r} model")
            load_state(getattr(module, "_orig_mod", module), ckpt["models"][name], name, path)

    def compile(self) -> None:
        """``train.compile``: ``torch.compile`` the module (a task may compile its parts instead)."""
        self.module = torch.compile(self.module)

    def init_weights(self, path: str, verbose: bool = True) -> None:
        """``train.init_from=PATH``: load weights before the first step (default: refused); ``verbose``:
        this process may print (rank 0)."""
        raise ConfigError(f"train.init_from={path}: the task {self.KIND!r} does not fine-tune from a checkpoint")

    # ------------------------------------------------------------------ what is reported
    def validate(self, run, dataset) -> dict | None:
        """Held-out results on ``dataset`` (the second of :meth:`datasets`) at ``run.step``, the
        module in eval mode as the task sets it (the loop puts it back in training mode); None:
        nothing to record."""
        return None

    def validation_line(self, res: dict) -> str:
        """The console line of one validation round."""
        loss = res.get("loss")
        return f"loss {loss:.4g}" if isinstance(loss, (int, float)) else "loss -"

    def log_extra(self, batch, total, terms, out) -> dict:
        """More ``metrics.jsonl`` entries of a log step (e.g. health statistics)."""
        return {}

    def on_log(self, run, record: dict) -> str | None:
        """Called with every logged record; a warning to print, or None."""
        return None

    def progress(self, record: dict) -> dict:
        """The progress bar's postfix of a logged record."""
        return {"loss": _fmt(record.get("loss")), "s": _fmt(record.get(self.RATE_KEY), ".1f")}

    def panel(self, batch, out, step: int):
        """An (H, W, 3) uint8 image every ``train.panel_every`` steps, or None."""
        return None

    # ------------------------------------------------------------------ checkpoint and summary
    def extra_state(self) -> dict:
        """The task's own checkpoint entries."""
        return {}

    def rng_state(self) -> dict:
        """The task's own generators' states, stored beside the global RNG states."""
        return {}

    def load_extra_state(self, ckpt: dict, path: Path) -> None:
        """Check and restore :meth:`extra_state` / :meth:`rng_state` on resume (before the rest)."""

    def run_info(self) -> dict:
        """The task's own ``run.json`` entries."""
        return {}

    def summary_extra(self) -> dict:
        """The task's own ``summary.json`` entries."""
        return {}

    def on_finish(self, run, summary: dict) -> None:
        """After a finished run's ``summary.json``: the task's own files (e.g. summary.md)."""


def _fmt(x, spec: str = ".4g") -> str:
    return "-" if not isinstance(x, (int, float)) else format(x, spec)
