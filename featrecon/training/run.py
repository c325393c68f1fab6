"""The one run loop: :class:`Run` trains any :class:`~featrecon.training.task.Task`.

Run directory layout (``out``)::

    config.yaml      resolved config           run.json       version, git commit, command lines, threads
    metrics.jsonl    one object per logged step (step, loss, terms, lr, throughput, bad steps, the task's)
    val.jsonl        one object per validation round (the task's held-out results)
    latest.pt        the latest checkpoint (atomic; always loadable)
    panels/          step_XXXXXXX.png panels   summary.json   written when the run finishes
    events.out.tfevents.*                      the same scalars (and panels) for TensorBoard

Checkpoints hold the task's models, optimiser, scheduler, scaler, RNG states (torch, numpy,
random and the task's own), the sampler position, the bad-step count, the metrics and the
resolved config; ``resume=True`` continues exactly (same data order, same parameters). Under
``torchrun`` the run uses DistributedDataParallel; rank 0 logs and saves. SIGINT / SIGTERM (also
sent to the whole process group: the loader workers ignore them, :mod:`featrecon.data.loader`)
end the run after the current step with a checkpoint; the caller exits 128 + signum.

Non-finite steps: with fused Adam (``train.fused_adam``, no fp16 GradScaler) a step whose loss or
gradient is not finite is skipped on the device (``found_inf``) with no host sync, and the
bad-step counters are read at log, checkpoint and validation steps; otherwise every step is
checked on the host. Either way a skipped step changes neither the parameters, nor Adam's
state, nor the BatchNorm statistics, and ``train.max_bad_steps`` consecutive ones stop the run
with :class:`NumericalFault` (:mod:`featrecon.training.optimizer_steps`).
"""
from __future__ import annotations

import itertools
import json
import sys
from pathlib import Path

import torch

from featrecon.checkpoint import (LATEST, checkpoint_config, load_checkpoint, rng_state, save_checkpoint, seed_all,
                                  set_rng_state)
from featrecon.config import difference_text, first_difference, to_dict
from featrecon.data.loader import SignalSafeDataLoader
from featrecon.errors import CheckpointError, ConfigError
from featrecon.io import atomic_write_text
from featrecon.runtime import flush_denormals
from featrecon.training import distributed as dist_utils
from featrecon.training.loop import (BadSteps, BufferSnapshot, JsonlLog, StopSignals, Throughput, append_jsonl, every,
                                     guard_run_dir, is_ckpt_step, is_log_step, is_val_step, progress_bar, start_run)
from featrecon.training.nonfinite_counters import NonFiniteCounters
from featrecon.training.optimizer_steps import NumericalFault, OptimizerSteps
from featrecon.training.panels import write_png
from featrecon.training.run_dir import json_safe
from featrecon.training.sampler import ResumableBatchSampler
from featrecon.training.schedule import lr_factor, lr_period
from featrecon.training.system import autocast_context
from featrecon.training.tensorboard import EventLog

__all__ = ["Run", "NumericalFault", "unwrapped"]


def unwrapped(module):
    """The original module behind torch.compile / DDP wrappers."""
    return getattr(module, "_orig_mod", module)


def _to_device(batch: dict, device: torch.device, channels_last: bool) -> dict:
    out = {}
    for k, v in batch.items():
        if torch.is_tensor(v):
            v = v.to(device, non_blocking=True)
            if channels_last and v.dim() == 4:
                v = v.contiguous(memory_format=torch.channels_last)
        out[k] = v
    return out


def _number(v):
    """A logged value: a tensor as a float, anything else as it is."""
    return float(v.detach()) if torch.is_tensor(v) else v


class Run(OptimizerSteps):
    """``Run(task, out, resume=False, quiet=False).run() -> summary dict`` (the optimiser step and the
    non-finite policy: :class:`~featrecon.training.optimizer_steps.OptimizerSteps`)."""

    def __init__(self, task, out, resume: bool = False, quiet: bool = False):
        self.task, self.cfg, self.out, self.quiet = task, task.cfg, Path(out), quiet
        self.t = t = task.settings()
        self.rank, self.world, self.device = dist_utils.setup(t.device)
        self.is_main = self.rank == 0
        if t.deterministic:
            torch.use_deterministic_algorithms(True)
            torch.backends.cudnn.benchmark = False
        flush_denormals(self.cfg.train.flush_denormal)
        seed_all(t.seed + self.rank)
        self.step = 0
        self.samples = 0  # global samples consumed (sampler position)
        self.skipped = BadSteps(t.max_bad_steps)  # the checked path's streak; total = the run's bad steps
        self.metrics: dict = {}
        self.saved_step: int | None = None  # step of the checkpoint in out/latest.pt, when known
        self.stop = StopSignals()
        self.events = None  # the run's EventLog while the loop runs
        resume_from = guard_run_dir(self.out, resume)
        self.channels_last = bool(task.CHANNELS_LAST and t.channels_last)
        self.system = task.module = task.build(self.device)
        if self.channels_last:
            self.system.to(memory_format=torch.channels_last)
        if t.init_from and resume_from is None:
            task.init_weights(t.init_from, verbose=self.is_main)
        if t.compile:
            self._compile()
        self.model = dist_utils.wrap_ddp(self.system, self.device) if self.world > 1 else self.system
        groups = task.param_groups(t)
        self.params = [p for g in groups for p in g["params"]]
        self.optimizer = self._adam(groups)
        self.scheduler = self._scheduler(groups)
        self.scaler = torch.amp.GradScaler("cuda") if (t.amp == "fp16" and self.device.type == "cuda") else None
        # sync-free steps need fused Adam's found_inf; fp16's GradScaler keeps the checked path
        self.sync_free = self.fused and self.scaler is None
        if resume_from is not None:
            self._load_resume(resume_from)

    @property
    def bad_steps(self) -> int:
        """Non-finite (skipped) steps of the whole run, resumed segments included."""
        return self.skipped.total

    @bad_steps.setter
    def bad_steps(self, n: int) -> None:
        self.skipped.total = int(n)

    # ------------------------------------------------------------------ setup
    def _adam(self, groups) -> torch.optim.Adam:
        """Adam with the fused kernel when ``train.fused_adam`` and this torch/device support it."""
        t = self.t
        kw = dict(lr=t.lr, betas=tuple(t.betas), eps=t.eps, weight_decay=t.weight_decay)
        self.fused = False
        if t.fused_adam:
            try:
                opt = torch.optim.Adam(groups, fused=True, **kw)
                self.fused = True
                return opt
            except (RuntimeError, TypeError, ValueError) as exc:  # e.g. an old torch without CPU fused Adam
                print(f"warning: fused Adam unavailable ({exc}); using the foreach implementation, which checks "
                      "every step for non-finite values with a host sync", file=sys.stderr)
        return torch.optim.Adam(groups, **kw)

    def _scheduler(self, groups):
        t = self.t
        if t.warmup_steps > 0 and t.schedule in ("step", "none"):
            return torch.optim.lr_scheduler.LambdaLR(self.optimizer, lr_factor(t))
        if t.schedule == "step":
            return torch.optim.lr_scheduler.StepLR(self.optimizer, lr_period(t), t.lr_gamma)
        if t.schedule == "plateau":
            return torch.optim.lr_scheduler.ReduceLROnPlateau(
                self.optimizer, factor=t.lr_gamma, patience=t.plateau_patience,
                min_lr=[t.min_lr * g.get("lr_mult", 1.0) for g in groups])  # the multipliers' ratios hold
        return None

    def _compile(self) -> None:
        try:
            self.task.compile()
            self.system = self.task.module
        except Exception as exc:  # unsupported platform: keep eager mode
            print(f"warning: torch.compile unavailable ({type(exc).__name__}: {exc}); running eagerly",
                  file=sys.stderr)

    def base_lr(self) -> float:
        """train.lr as the scheduler has moved it: a group's rate over its multiplier."""
        g = next((g for g in self.optimizer.param_groups if g.get("lr_mult", 1.0) > 0), self.optimizer.param_groups[0])
        return g["lr"] / g.get("lr_mult", 1.0)

    _base_lr = base_lr

    # ------------------------------------------------------------------ state
    def state(self) -> dict:
        models = {name: unwrapped(m).state_dict() for name, m in self.task.checkpoint_modules().items()}
        return {
            "kind": self.task.KIND, "step": self.step, "config": to_dict(self.cfg), "models": models,
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict() if self.scheduler is not None else {},
            "scaler": self.scaler.state_dict() if self.scaler is not None else {},
            "sampler": {"samples": self.samples, "world_size": self.world},
            "bad_steps": self.bad_steps, "metrics": self.metrics, **self.task.extra_state(),
            "rng": {**rng_state(), **self.task.rng_state()},
        }

    def save(self) -> Path:
        """Write ``out/latest.pt`` (rank 0). Parameters that are not finite are never saved: a
        :class:`NumericalFault` keeps the previous checkpoint (e.g. a step that was finite itself but
        left NaN weights behind, as an infinite learning rate does)."""
        path = self.out / LATEST
        named = list(self.system.named_parameters())
        finite = torch.stack([torch.isfinite(p.detach()).all() for _, p in named]) if named \
            else torch.ones(1, dtype=torch.bool)
        if not bool(finite.all()):  # one host sync per checkpoint
            bad = [n for (n, _), ok in zip(named, finite.tolist()) if not ok]
            raise NumericalFault(f"non-finite parameters after step {self.step} ({len(bad)} tensors, first {bad[0]}); "
                                 f"not saved: {self._last_checkpoint()}")
        if self.is_main:
            save_checkpoint(path, self.state())
        self.saved_step = self.step
        return path

    def _check_resume_config(self, stored, path: Path) -> None:
        was, now = to_dict(stored), to_dict(self.cfg)
        for sec in self.task.RESUME_SECTIONS:
            diff = first_difference(was.get(sec, {}), now[sec], ignore=self.task.RESUME_IGNORE, prefix=f"{sec}.")
            if diff:
                raise ConfigError(f"{path}: cannot resume: {diff[0]} differs from the stored run (the '{sec}' "
                                  f"config section may not change; {difference_text(diff)})")

    def _load_resume(self, path: Path) -> None:
        ckpt = load_checkpoint(path, kind=self.task.KIND)
        self._check_resume_config(checkpoint_config(ckpt, path), path)
        self.task.load_extra_state(ckpt, path)
        self.task.load_models(ckpt, path)
        self._load_optimizer(ckpt, path)
        if self.scheduler is not None and ckpt.get("scheduler"):
            self.scheduler.load_state_dict(ckpt["scheduler"])
        if self.scaler is not None and ckpt.get("scaler"):
            self.scaler.load_state_dict(ckpt["scaler"])
        set_rng_state(ckpt["rng"])
        self.step = int(ckpt["step"])
        self.samples = int(ckpt["sampler"]["samples"])
        self.bad_steps = int(ckpt.get("bad_steps", 0))
        self.metrics = dict(ckpt.get("metrics", {}))
        self.saved_step = self.step

    def _load_optimizer(self, ckpt: dict, path: Path) -> None:
        try:
            self.optimizer.load_state_dict(ckpt["optimizer"])
        except ValueError as exc:  # e.g. a checkpoint from before the per-layer multipliers
            raise CheckpointError(f"{path}: cannot resume: its optimiser state does not fit this run's parameter "
                                  f"groups ({exc}); start a new run with --set train.init_from={path}") from None
        for group in self.optimizer.param_groups:  # this run's Adam flavour, whatever the checkpoint's was
            group["fused"] = True if self.fused else None
            group["foreach"] = None
        if self.fused:  # fused Adam keeps its step counters on the parameters' device
            for p, st in self.optimizer.state.items():
                if torch.is_tensor(st.get("step")):
                    st["step"] = st["step"].to(p.device, torch.float32)

    # ------------------------------------------------------------------ loop
    def _loaders(self):
        train_ds, val_ds = self.task.datasets()
        if train_ds is None or len(train_ds) == 0:
            raise ConfigError(f"{self.task.KIND}: the training set has no samples")
        t = self.t
        sampler = ResumableBatchSampler(len(train_ds), t.batch_size, seed=t.seed, rank=self.rank,
                                        world_size=self.world, start_sample=self.samples,
                                        num_steps=max(t.steps - self.step, 0))
        workers = self.cfg.data.num_workers
        loader = SignalSafeDataLoader(train_ds, batch_sampler=sampler, num_workers=workers,
                                      pin_memory=self.device.type == "cuda", persistent_workers=False,
                                      prefetch_factor=4 if workers > 0 else None)
        self.val_ds = val_ds if (t.val_every and val_ds is not None and len(val_ds) > 0) else None
        return loader

    def _stop_requested(self) -> bool:
        """A signal reached this process, or (under DDP) any rank: all ranks stop after the same step."""
        if self.world > 1:
            flag = torch.tensor([float(self.stop.signum or 0)], device=self.device)
            torch.distributed.all_reduce(flag, op=torch.distributed.ReduceOp.MAX)
            # decide on the reduced flag alone: a signal that lands on one rank after its all-reduce
            # contribution is seen by every rank at the next check, not by that rank now
            if flag.item() > 0 and self.stop.signum is None:
                self.stop.signum = int(flag.item())
            return flag.item() > 0
        return self.stop.signum is not None

    def _start(self) -> None:
        """Record the (re)start in the run directory (config.yaml, run.json, logs cut at the resumed
        step): only once the data has given a first batch, so a run that fails on its input leaves an
        earlier run's files as they were."""
        if self.is_main and not self._started:
            start_run(self.out, self.cfg, self.task.COMMAND, self.step, self.t.steps,
                      {"world_size": self.world, **self.task.run_info()})
        self._started = True

    def run(self) -> dict:
        self._started = False
        loader = self._loaders()
        with self.stop:
            try:
                return self._loop(loader)
            finally:
                dist_utils.cleanup()

    def _loop(self, loader) -> dict:
        t = self.t
        batches = iter(loader)
        first = next(batches, None)  # the data's own errors surface here, before the run directory changes
        self._start()
        bar = progress_bar(t.steps, self.step, self.task.COMMAND, enabled=self.is_main and not self.quiet)
        log = JsonlLog(self.out / "metrics.jsonl", enabled=self.is_main, events=EventLog(self.out, self.is_main))
        self.events = log.events
        self.skipped.streak, self.skipped.last_good = 0, None
        self.nonfinite = NonFiniteCounters(self.device)
        self._bad_base = self.bad_steps  # bad steps before this run segment (resume)
        speed = Throughput(self.step, t.batch_size * self.world)
        self.system.train()
        buffers = BufferSnapshot(self.system)  # BatchNorm statistics: restored when a step is skipped
        if self.val_ds is not None and self.task.VALIDATE_AT_START and self.step == 0:
            self._validate()
        try:
            for batch in itertools.chain([first], batches) if first is not None else ():
                batch, total, terms, out = self._train_step(batch, buffers)
                if is_log_step(self.step, t.log_every, t.steps):
                    self._log(log, bar, batch, total, terms, out, speed.rate(self.step))
                if bar is not None:
                    bar.update(1)
                if self.is_main and every(self.step, t.panel_every):
                    self._write_panel(batch, out)
                if self.val_ds is not None and is_val_step(self.step, t):
                    self._validate(plateau=every(self.step, t.val_every))  # tail-only rounds: measurement only
                if is_ckpt_step(self.step, t.ckpt_every, t.steps):
                    self.save()
                # under DDP asking the other ranks costs a sync: sync-free runs ask at check steps only
                if (not self.sync_free or self.world == 1 or self._is_check_step()) and self._stop_requested():
                    break
        finally:
            if bar is not None:
                bar.close()
            log.close()
            self.events = None
        if self.sync_free:
            self._check_health(terms=None)
        if self.step > 0 and self.bad_steps >= self.step:  # not one step applied: the run trained nothing
            raise NumericalFault(f"all {self.step} steps had a non-finite {self.task.WHAT} or gradient, so nothing "
                                 f"was trained; {self._last_checkpoint()}")
        interrupted = self.stop.signum is not None and self.step < t.steps
        if self.val_ds is not None and not interrupted and not is_val_step(self.step, t):
            self._validate()
        return self._finish(self.save(), interrupted)

    def _log(self, log: JsonlLog, bar, batch, total, terms, out, rate: float) -> None:
        """Write this step's ``metrics.jsonl`` line (a skipped step logs its non-finite terms as null)."""
        record = {"step": self.step, "loss": float(total.detach()), **{k: _number(v) for k, v in terms.items()},
                  "lr": self.base_lr(), self.task.RATE_KEY: rate, "bad_steps": self.bad_steps,
                  **self.task.log_extra(batch, total, terms, out)}
        warning = self.task.on_log(self, record)
        if warning and self.is_main:
            (bar.write if bar is not None else print)(warning, file=sys.stderr)
        log.write(record)
        if bar is not None:
            bar.set_postfix(**self.task.progress(record))

    def _train_step(self, batch: dict, buffers: BufferSnapshot):
        """One optimisation step (applied or skipped) and the schedule's step: ``(batch on the device,
        total loss, terms, outputs)``."""
        buffers.save()
        batch = _to_device(batch, self.device, self.channels_last)
        with autocast_context(self.device, self.t.amp):
            total, terms, out = self.model(batch)
        if self.sync_free:
            ok = self._apply_step_sync_free(total)
            buffers.restore(keep=ok)  # a skipped step leaves the BatchNorm statistics as they were
            self._advance()
            self.nonfinite.update(ok, self.step)
            if self._is_check_step():
                self._check_health(terms)
        else:
            self._step_checked(total, terms, buffers)
        if isinstance(self.scheduler, (torch.optim.lr_scheduler.StepLR, torch.optim.lr_scheduler.LambdaLR)):
            self.scheduler.step()
        return batch, total, terms, out

    def _write_panel(self, batch, out) -> None:
        panel = self.task.panel(batch, out, self.step)
        if panel is None:
            return
        write_png(self.out / "panels" / f"step_{self.step:07d}.png", panel)
        if self.events is not None:
            self.events.image("panel", panel, self.step)

    def _finish(self, path: Path, interrupted: bool) -> dict:
        """The run's summary; ``summary.json`` (and the task's own files) too when it finished."""
        summary = {"step": self.step, "steps": self.t.steps, "finished": self.step >= self.t.steps and not interrupted,
                   "interrupted_by": self.stop.signum if interrupted else None, "bad_steps": self.bad_steps,
                   "checkpoint": str(path), "metrics": self.metrics, **self.task.summary_extra()}
        if self.is_main and summary["finished"]:
            atomic_write_text(self.out / "summary.json", json.dumps(json_safe(summary), indent=2, default=str) + "\n")
            self.task.on_finish(self, summary)
        return summary

    def _advance(self) -> None:
        """One step done (applied or skipped): the step count and the sampler position move on."""
        self.step += 1
        self.samples += self.t.batch_size * self.world

    def _validate(self, plateau: bool = True) -> None:
        """One validation round: ``val.jsonl``, TensorBoard, and (``plateau``) a step of the plateau
        schedule, which the extra rounds of ``train.val_tail_every`` do not take."""
        was = self.system.training
        res = self.task.validate(self, self.val_ds)
        self.system.train(was)
        if res is None:
            return
        res = {"step": self.step, **{k: v for k, v in res.items() if k != "step"}}
        if self.step == 0:
            self.metrics["val_initial"] = res
        self.metrics["val"] = res
        if (plateau and isinstance(self.scheduler, torch.optim.lr_scheduler.ReduceLROnPlateau)
                and res.get("loss") is not None):
            self.scheduler.step(res["loss"])
        if self.is_main:
            append_jsonl(self.out / "val.jsonl", res, default=float)
            if self.events is not None:
                self.events.scalars(self.step, res, prefix="val/")
            if not self.quiet:
                print(f"\n[val step {self.step}] {self.task.validation_line(res)}", file=sys.stderr)
