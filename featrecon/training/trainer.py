"""The iteration-based trainer for depth + VO with any feature reconstruction loss.

Run directory layout (``out_dir``)::

    config.yaml      resolved config           run.json       version, git commit, command lines, threads
    metrics.jsonl    one object per logged step (step, loss, terms, lr, samples/s)
    val.jsonl        one object per validation round (losses, depth metrics, scale ratio)
    latest.pt        the latest checkpoint (atomic; always loadable)
    panels/          step_XXXXXXX.png panels     summary.json   written when the run finishes

Checkpoints hold models, optimiser, scheduler, RNG states, the sampler position and the
resolved config; ``resume=True`` continues exactly (same data order, same parameters).
Under ``torchrun`` the trainer uses DistributedDataParallel; rank 0 logs and saves.
"""
from __future__ import annotations

import json
import math
import os
import sys
from pathlib import Path

import torch

from featrecon.checkpoint import (LATEST, checkpoint_config, load_checkpoint, load_state, rng_state, seed_all,
                                           save_checkpoint, set_rng_state)
from featrecon.config import Config, difference_text, first_difference, to_dict
from featrecon.data.loader import SignalSafeDataLoader, build_dataset
from featrecon.errors import CheckpointError, ConfigError, FeatreconError
from featrecon.evaluation.vo_eval import dataset_vo_errors, has_sequences
from featrecon.features import FeatureContext, build_feature, resolve_feature_requirements
from featrecon.io import atomic_write_text
from featrecon.models.loading import build_networks
from featrecon.models.lr_mult import param_groups
from featrecon.plugins import plugin_context
from featrecon.runtime import flush_denormals
from featrecon.training import distributed as dist_utils
from featrecon.training.health import CollapseMonitor, training_health
from featrecon.training.loop import (BadSteps, BufferSnapshot, JsonlLog, StopSignals, Throughput, append_jsonl, every,
                                     guard_run_dir, is_ckpt_step, is_log_step, progress_bar, start_run)
from featrecon.training.panels import training_panel, write_png
from featrecon.training.tensorboard import EventLog
from featrecon.training.sampler import ResumableBatchSampler
from featrecon.training.schedule import lr_factor, lr_period
from featrecon.training.nonfinite_counters import NonFiniteCounters
from featrecon.training.system import DepthVOSystem, autocast_context
from featrecon.training.validation import validate

# config sections that must match when resuming a run
_RESUME_SECTIONS = ("model", "loss", "feature")


class NumericalFault(FeatreconError):
    """Too many consecutive steps with a non-finite loss or gradient."""


def _to_device(batch: dict, device: torch.device) -> dict:
    return {k: (v.to(device, non_blocking=True) if torch.is_tensor(v) else v) for k, v in batch.items()}


class Trainer:
    """``Trainer(cfg, out_dir, resume=False).run() -> summary dict``."""

    def __init__(self, cfg: Config, out_dir: str | os.PathLike, resume: bool = False, plugins=None,
                 quiet: bool = False, datasets: tuple | None = None):
        self.cfg = cfg
        self.out = Path(out_dir)
        self.quiet = quiet
        self.plugins = plugins or plugin_context()
        resolve_feature_requirements(cfg, self.plugins)
        self.rank, self.world, self.device = dist_utils.setup(cfg.train.device)
        self.is_main = self.rank == 0
        if cfg.train.deterministic:
            torch.use_deterministic_algorithms(True)
            torch.backends.cudnn.benchmark = False
        flush_denormals(cfg.train.flush_denormal)
        seed_all(cfg.train.seed + self.rank)
        self.step = 0
        self.samples = 0  # global samples consumed (sampler position)
        self.skipped = BadSteps(cfg.train.max_bad_steps)  # the checked path's streak; total = bad_steps
        self.metrics: dict = {}
        self.saved_step: int | None = None  # step of the checkpoint in out_dir/latest.pt, when known
        self.stop = StopSignals()
        self._datasets = datasets
        self._resume_from = guard_run_dir(self.out, resume)
        self._build()

    @property
    def bad_steps(self) -> int:
        """Non-finite (skipped) steps of the whole run, resumed segments included."""
        return self.skipped.total

    @bad_steps.setter
    def bad_steps(self, n: int) -> None:
        self.skipped.total = int(n)

    @property
    def _stop_signal(self) -> int | None:
        return self.stop.signum

    @_stop_signal.setter
    def _stop_signal(self, signum: int | None) -> None:
        self.stop.signum = signum

    # ------------------------------------------------------------------ setup
    def _build(self) -> None:
        cfg = self.cfg
        depth_net, vo_net = build_networks(cfg)
        feature = None
        if cfg.feature.name:
            opts = {"weights": cfg.feature.weights, **cfg.feature.options}
            feature = build_feature(self.plugins.features, cfg.feature.name, opts,
                                    FeatureContext(depth_net=depth_net, device=self.device, config=cfg))
        self.system = DepthVOSystem(cfg, depth_net, vo_net, feature, self.plugins.loss_terms).to(self.device)
        if cfg.train.channels_last:
            self.system.to(memory_format=torch.channels_last)
        if cfg.train.init_from and self._resume_from is None:
            self._init_from(cfg.train.init_from)
        if cfg.train.compile:
            self._compile()
        self.model = dist_utils.wrap_ddp(self.system, self.device) if self.world > 1 else self.system
        t = cfg.train
        groups = param_groups(self.system, t.lr, t.weight_decay, t.bias_lr_mult, use_multipliers=t.lr_mult)
        self.params = [p for g in groups for p in g["params"]]
        self.optimizer = self._adam(groups)
        if t.warmup_steps > 0 and t.schedule in ("step", "none"):
            self.scheduler = torch.optim.lr_scheduler.LambdaLR(self.optimizer, lr_factor(t))
        elif cfg.train.schedule == "step":
            self.scheduler = torch.optim.lr_scheduler.StepLR(self.optimizer, lr_period(t), cfg.train.lr_gamma)
        elif cfg.train.schedule == "plateau":
            self.scheduler = torch.optim.lr_scheduler.ReduceLROnPlateau(
                self.optimizer, factor=cfg.train.lr_gamma, patience=cfg.train.plateau_patience,
                min_lr=[cfg.train.min_lr * g["lr_mult"] for g in groups])  # the multipliers' ratios hold
        else:
            self.scheduler = None
        self.scaler = torch.amp.GradScaler("cuda") if (cfg.train.amp == "fp16" and self.device.type == "cuda") \
            else None
        # sync-free steps need fused Adam's found_inf; fp16's GradScaler keeps the checked path
        self.sync_free = self.fused and self.scaler is None
        if self._resume_from is not None:
            self._load_resume(self._resume_from)

    def _adam(self, params) -> torch.optim.Adam:
        """Adam with the fused kernel when ``train.fused_adam`` and this torch/device support it.

        ``params``: parameter groups from :func:`~featrecon.models.lr_mult.param_groups` (each
        with its own ``lr`` and ``weight_decay``: the networks' declared multipliers).
        """
        t = self.cfg.train
        kw = dict(lr=t.lr, betas=tuple(t.betas), eps=t.eps, weight_decay=t.weight_decay)
        self.fused = False
        if t.fused_adam:
            try:
                opt = torch.optim.Adam(params, fused=True, **kw)
                self.fused = True
                return opt
            except (RuntimeError, TypeError, ValueError) as exc:  # e.g. an old torch without CPU fused Adam
                print(f"warning: fused Adam unavailable ({exc}); using the foreach implementation, which checks "
                      "every step for non-finite values with a host sync", file=sys.stderr)
        return torch.optim.Adam(params, **kw)

    def _base_lr(self) -> float:
        """train.lr as the scheduler has moved it: a group's rate over its multiplier."""
        g = next((g for g in self.optimizer.param_groups if g.get("lr_mult", 1.0) > 0), self.optimizer.param_groups[0])
        return g["lr"] / g.get("lr_mult", 1.0)

    def _compile(self) -> None:
        try:
            self.system.depth_net = torch.compile(self.system.depth_net)
            if self.system.vo_net is not None:
                self.system.vo_net = torch.compile(self.system.vo_net)
        except Exception as exc:  # unsupported platform: keep eager mode
            print(f"warning: torch.compile unavailable ({type(exc).__name__}: {exc}); running eagerly",
                  file=sys.stderr)

    def _init_from(self, path: str) -> None:
        ckpt = load_checkpoint(path, kind="depth_vo")
        net = unwrapped(self.system.depth_net)
        fresh = load_state(net, ckpt["models"]["depth_net"], "depth network", path, may_lack=net.new_on_fine_tune)
        if fresh and self.is_main:
            print(f"train.init_from={path}: {len(fresh)} depth-network tensors it lacks keep their initialisation "
                  f"({', '.join(sorted({k.rsplit('.', 2)[0] for k in fresh}))})", file=sys.stderr)
        if self.system.vo_net is not None and "vo_net" in ckpt["models"]:
            load_state(self.system.vo_net, ckpt["models"]["vo_net"], "VO network", path)

    def _load_resume(self, path: Path) -> None:
        ckpt = load_checkpoint(path, kind="depth_vo")
        stored = checkpoint_config(ckpt, path)
        was, now = to_dict(stored), to_dict(self.cfg)
        for sec in _RESUME_SECTIONS:
            diff = first_difference(was[sec], now[sec], prefix=f"{sec}.")
            if diff:
                raise ConfigError(f"{path}: cannot resume: the '{sec}' config section differs from the stored run "
                                  f"({difference_text(diff)})")
        load_state(self.system.depth_net, ckpt["models"]["depth_net"], "depth network", path)
        if self.system.vo_net is not None:
            load_state(self.system.vo_net, ckpt["models"]["vo_net"], "VO network", path)
        if "feature" in ckpt["models"] and self.system.feature is not None:
            load_state(self.system.feature, ckpt["models"]["feature"], "feature", path)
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

    def _data(self):
        if self._datasets is not None:
            train_ds, val_ds = self._datasets
        else:
            train_ds = build_dataset(self.cfg, "train", plugins=self.plugins)
            val_ds = build_dataset(self.cfg, "val", plugins=self.plugins) if self.cfg.train.val_every else None
        cfg = self.cfg.train
        steps_left = max(cfg.steps - self.step, 0)
        sampler = ResumableBatchSampler(len(train_ds), cfg.batch_size, seed=cfg.seed, rank=self.rank,
                                        world_size=self.world, start_sample=self.samples, num_steps=steps_left)
        workers = self.cfg.data.num_workers
        loader = SignalSafeDataLoader(train_ds, batch_sampler=sampler, num_workers=workers,
                            pin_memory=self.device.type == "cuda", persistent_workers=False,
                            prefetch_factor=4 if workers > 0 else None)
        val_loader = None
        if val_ds is not None and len(val_ds) > 0:
            val_loader = SignalSafeDataLoader(val_ds, batch_size=1, shuffle=False, num_workers=0)
        return loader, val_loader

    # ------------------------------------------------------------------ state
    def state(self) -> dict:
        models = {"depth_net": unwrapped(self.system.depth_net).state_dict()}
        if self.system.vo_net is not None:
            models["vo_net"] = unwrapped(self.system.vo_net).state_dict()
        fx = self.system.feature
        if fx is not None and fx.trainable and any(True for _ in fx.parameters()):
            models["feature"] = fx.state_dict()
        return {
            "kind": "depth_vo", "step": self.step, "config": to_dict(self.cfg), "models": models,
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict() if self.scheduler is not None else {},
            "scaler": self.scaler.state_dict() if self.scaler is not None else {},
            "rng": rng_state(), "sampler": {"samples": self.samples, "world_size": self.world},
            "bad_steps": self.bad_steps, "metrics": self.metrics,
        }

    def save(self) -> Path:
        path = self.out / LATEST
        if self.is_main:
            save_checkpoint(path, self.state())
        self.saved_step = self.step
        return path

    # ------------------------------------------------------------------ loop
    def _stop_requested(self) -> bool:
        """A signal reached this process, or (under DDP) any rank: all ranks stop after the same step."""
        if self.world > 1:
            flag = torch.tensor([float(self._stop_signal or 0)], device=self.device)
            torch.distributed.all_reduce(flag, op=torch.distributed.ReduceOp.MAX)
            # decide on the reduced flag alone: a signal that lands on one rank after its all-reduce
            # contribution is seen by every rank at the next check, not by that rank now
            if flag.item() > 0 and self._stop_signal is None:
                self._stop_signal = int(flag.item())
            return flag.item() > 0
        return self._stop_signal is not None

    def run(self) -> dict:
        cfg = self.cfg
        if self.is_main:
            start_run(self.out, cfg, "train", self.step, cfg.train.steps, {"world_size": self.world})
        loader, val_loader = self._data()
        with self.stop:
            try:
                return self._loop(loader, val_loader)
            finally:
                dist_utils.cleanup()

    def _loop(self, loader, val_loader) -> dict:
        cfg = self.cfg.train
        bar = progress_bar(cfg.steps, self.step, "train", enabled=self.is_main and not self.quiet)
        log = JsonlLog(self.out / "metrics.jsonl", enabled=self.is_main, events=EventLog(self.out, self.is_main))
        self._events = log.events
        self.skipped.streak, self.skipped.last_good = 0, None  # checked path: consecutive bad steps, last good step
        self.nonfinite = NonFiniteCounters(self.device)
        self.collapse_monitor = CollapseMonitor()
        self._bad_base = self.bad_steps  # bad steps before this run segment (resume)
        speed = Throughput(self.step, cfg.batch_size * self.world)
        self.system.train()
        buffers = BufferSnapshot(self.system)  # BatchNorm statistics: restored when a step is skipped
        try:
            for batch in loader:
                batch, total, terms, out = self._train_step(batch, buffers)
                if is_log_step(self.step, cfg.log_every, cfg.steps):
                    record = self._log_record(batch, total, terms, out, speed.rate(self.step))
                    warning = self.collapse_monitor.update(self.step, record)
                    if warning and self.is_main:
                        (bar.write if bar is not None else print)(warning, file=sys.stderr)
                    log.write(record)  # a skipped step logs its non-finite terms as null
                    if bar is not None:
                        bar.set_postfix(loss=f"{record['loss']:.4g}", img_s=f"{record['samples_per_s']:.1f}")
                if bar is not None:
                    bar.update(1)
                if self.is_main and every(self.step, cfg.panel_every):
                    self._write_panel(batch, out)
                if val_loader is not None and every(self.step, cfg.val_every):
                    self._validate(val_loader)
                if is_ckpt_step(self.step, cfg.ckpt_every, cfg.steps):
                    self.save()
                # under DDP asking the other ranks costs a sync: sync-free runs ask at check steps only
                if (not self.sync_free or self.world == 1 or self._is_check_step()) and self._stop_requested():
                    break
        finally:
            if bar is not None:
                bar.close()
            log.close()
        if self.sync_free:
            self._check_health(terms=None)
        interrupted = self._stop_signal is not None and self.step < cfg.steps
        if val_loader is not None and cfg.val_every and not interrupted and self.step % cfg.val_every != 0:
            self._validate(val_loader)
        return self._finish(self.save(), interrupted)

    def _train_step(self, batch: dict, buffers: BufferSnapshot):
        """One optimisation step (applied or skipped) and the schedule's step: ``(batch on the device,
        total loss, terms, network outputs)``."""
        cfg = self.cfg.train
        buffers.save()
        batch = _to_device(batch, self.device)
        if cfg.channels_last:
            batch = {k: (v.contiguous(memory_format=torch.channels_last) if torch.is_tensor(v) and v.dim() == 4
                         else v) for k, v in batch.items()}
        with autocast_context(self.device, cfg.amp):
            total, terms, out = self.model(batch)
        if self.sync_free:
            self._step_sync_free(total, terms, buffers)
        else:
            self._step_checked(total, terms, buffers)
        if isinstance(self.scheduler, (torch.optim.lr_scheduler.StepLR, torch.optim.lr_scheduler.LambdaLR)):
            self.scheduler.step()
        return batch, total, terms, out

    def _log_record(self, batch, total, terms, out, rate: float) -> dict:
        """The ``metrics.jsonl`` line of this step: losses, learning rate, throughput, bad steps, health."""
        record = {"step": self.step, "loss": float(total.detach()), **{k: float(v.detach()) for k, v in terms.items()},
                  "lr": self._base_lr(), "samples_per_s": rate, "bad_steps": self.bad_steps}
        record.update(training_health(batch, out, unwrapped(self.system.depth_net)))
        return record

    def _write_panel(self, batch, out) -> None:
        panel = training_panel(batch, out, self.step)
        write_png(self.out / "panels" / f"step_{self.step:07d}.png", panel)
        if self._events is not None:
            self._events.image("panel", panel, self.step)

    def _finish(self, path: Path, interrupted: bool) -> dict:
        """The run's summary; ``summary.json`` too when it finished."""
        cfg = self.cfg.train
        summary = {"step": self.step, "steps": cfg.steps, "finished": self.step >= cfg.steps and not interrupted,
                   "interrupted_by": self._stop_signal if interrupted else None, "bad_steps": self.bad_steps,
                   "checkpoint": str(path), "metrics": self.metrics, "collapsed": self.collapse_monitor.verdict,
                   "collapse_episodes": self.collapse_monitor.episodes}
        if self.is_main and summary["finished"]:
            atomic_write_text(self.out / "summary.json", json.dumps(summary, indent=2, default=str) + "\n")
        return summary

    def _advance(self) -> None:
        """One step done (applied or skipped): the step count and the sampler position move on."""
        self.step += 1
        self.samples += self.cfg.train.batch_size * self.world

    def _step_sync_free(self, total, terms, buffers: BufferSnapshot) -> None:
        ok = self._apply_step_sync_free(total)
        buffers.restore(keep=ok)  # a skipped step leaves the BatchNorm statistics as they were
        self._advance()
        self.nonfinite.update(ok, self.step)
        if self._is_check_step():
            self._check_health(terms)

    def _step_checked(self, total, terms, buffers: BufferSnapshot) -> None:
        bad_term = self._apply_step(total, terms)
        self._advance()
        too_many = self.skipped.record(bad_term is None, self.step)  # counts the bad step into bad_steps
        if bad_term is None:
            return
        buffers.restore()  # a NaN batch must not poison the running statistics
        if too_many:
            raise NumericalFault(f"{self.skipped.streak} consecutive steps with non-finite {bad_term} "
                                 f"(step {self.step}, last finite step {self.skipped.last_good}); "
                                 f"{self._last_checkpoint()}")

    def _last_checkpoint(self) -> str:
        ck = self.out / LATEST
        at = f" (step {self.saved_step})" if self.saved_step is not None else ""
        return f"last good checkpoint: {ck}{at}" if ck.exists() else "no checkpoint was written"

    def _is_check_step(self) -> bool:
        """Steps at which the host reads the device: logging, checkpoint, validation, the last."""
        t = self.cfg.train
        return (self.step % t.log_every == 0 or self.step % t.ckpt_every == 0 or self.step >= t.steps
                or every(self.step, t.val_every))

    def _apply_step_sync_free(self, total: torch.Tensor) -> torch.Tensor:
        """Backward + fused Adam step that the device skips when the loss or gradient is not finite.

        Returns ``ok``, a 0-d bool tensor on the device (all ranks agree under DDP); nothing
        here waits for the device.
        """
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        clip = self.cfg.train.grad_clip if self.cfg.train.grad_clip > 0 else math.inf
        norm = torch.nn.utils.clip_grad_norm_(self.params, clip, foreach=True)
        ok = torch.isfinite(total.detach()) & torch.isfinite(norm)
        if self.world > 1:  # a NaN on one rank: every rank skips (the all-reduce is queued, not awaited)
            flag = ok.float()
            torch.distributed.all_reduce(flag, op=torch.distributed.ReduceOp.MIN)
            ok = flag > 0
        self.optimizer.found_inf = (~ok).float()  # fused Adam: no update, no step count when 1
        self.optimizer.step()
        self.optimizer.found_inf = None
        return ok

    def _check_health(self, terms: dict | None) -> None:
        """Read the bad-step counters (one sync); NumericalFault after max_bad_steps in a row."""
        rep = self.nonfinite.read()
        self.bad_steps = self._bad_base + rep.total
        if rep.worst < self.cfg.train.max_bad_steps:
            return
        bad = "loss or gradient"
        if terms is not None and rep.streak > 0:  # the current step is bad: name its first bad term
            bad = next((k for k, v in terms.items() if not torch.isfinite(v)), "gradient")
        last = rep.last_good if rep.last_good >= 0 else None
        raise NumericalFault(f"{rep.worst} consecutive steps with non-finite {bad} "
                             f"(step {self.step}, last finite step {last}); {self._last_checkpoint()}")

    def _apply_step(self, total: torch.Tensor, terms: dict) -> str | None:
        """Backward + optimiser step with host checks; returns the name of the bad term when skipped.

        The path for fp16 (GradScaler) and for optimisers without ``found_inf`` support.
        """
        bad = None if torch.isfinite(total) else next((k for k, v in terms.items() if not torch.isfinite(v)), "loss")
        if self.world > 1:  # every rank skips together, or DDP's gradient all-reduce would hang
            flag = torch.tensor([0.0 if bad is None else 1.0], device=self.device)
            torch.distributed.all_reduce(flag, op=torch.distributed.ReduceOp.MAX)
            if flag.item() > 0 and bad is None:
                bad = "loss (on another rank)"
        if bad is not None:
            return bad
        self.optimizer.zero_grad(set_to_none=True)
        if self.scaler is not None:
            self.scaler.scale(total).backward()
            self.scaler.unscale_(self.optimizer)
        else:
            total.backward()
        clip = self.cfg.train.grad_clip if self.cfg.train.grad_clip > 0 else math.inf
        norm = torch.nn.utils.clip_grad_norm_(self.params, clip)
        if not torch.isfinite(norm):
            self.optimizer.zero_grad(set_to_none=True)
            if self.scaler is not None:
                self.scaler.update()
                return None  # fp16 overflow: the scaler lowers the scale, not a fault
            return "gradient"
        if self.scaler is not None:
            self.scaler.step(self.optimizer)
            self.scaler.update()
        else:
            self.optimizer.step()
        return None

    def _validate(self, val_loader) -> None:
        res = validate(self.system, val_loader, self.device, self.cfg.train.val_batches * self.cfg.train.batch_size,
                       caps=self.cfg.eval.caps, crop=None if self.cfg.eval.crop == "none" else self.cfg.eval.crop)
        vo_net = unwrapped(self.system.vo_net) if self.system.vo_net is not None else None
        if vo_net is not None and has_sequences(val_loader.dataset):  # the VO net on whole held-out sequences
            vo = dataset_vo_errors(vo_net, val_loader.dataset, self.device, self.cfg.eval.vo_lengths or None,
                                   self.cfg.eval.vo_step, self.cfg.train.batch_size)
            if vo is not None:
                res["vo"] = vo
        res["step"] = self.step
        self.metrics = {"val": res}
        if isinstance(self.scheduler, torch.optim.lr_scheduler.ReduceLROnPlateau):
            self.scheduler.step(res["loss"])
        if self.is_main:
            append_jsonl(self.out / "val.jsonl", res, default=float)
            if getattr(self, "_events", None) is not None:
                self._events.scalars(self.step, res, prefix="val/")
            if not self.quiet:
                d = res.get("depth", {})
                first = next(iter(d.values()), None) if d else None
                extra = f" abs_rel {first['abs_rel']:.3f} scale {res.get('scale_ratio', float('nan')):.3f}" \
                    if first and first.get("abs_rel") is not None else ""
                if "vo" in res:
                    extra += f" t_err {res['vo']['t_err']:.1f}%"
                print(f"\n[val step {self.step}] loss {res['loss']:.4g}{extra}", file=sys.stderr)


def unwrapped(module):
    """The original module behind torch.compile / DDP wrappers."""
    return getattr(module, "_orig_mod", module)

