"""Pieces every training loop shares (the depth-VO :class:`~featrecon.training.trainer.Trainer`
and plugin trainers alike).

* :func:`guard_run_dir` -- a run directory holding a checkpoint is continued only with
  ``resume`` (:func:`open_run`: that, the device and determinism, for a plugin trainer);
  :func:`start_run` -- creates it, cleans what a killed process left
  (:func:`~featrecon.training.run_dir.prepare_run_dir`) and records ``config.yaml`` and
  ``run.json`` (the invocation with ``resumed_at_step`` and ``total_steps``, which progress
  reporting such as ``featrecon ablate`` reads);
* :class:`StopSignals` -- SIGINT/SIGTERM set a flag that the loop checks between steps, so an
  interrupted run saves its checkpoint and exits cleanly;
* :func:`progress_bar` -- the tqdm bar on stderr (None when quiet);
* :class:`JsonlLog` / :func:`append_jsonl` -- one flushed strict-JSON line per record
  (non-finite floats as null);
* :class:`BadSteps` -- the policy for non-finite steps: a skipped step is counted, and
  ``limit`` consecutive ones stop the run;
* :class:`Throughput` and the cadence helpers :func:`every`, :func:`is_log_step`,
  :func:`is_ckpt_step`;
* :class:`BufferSnapshot`, :func:`optimizer_step` and :func:`run_step_loop` -- the whole step loop
  of a plugin trainer (progress bar, logs, non-finite steps with their BatchNorm statistics put
  back, checkpoints, signals).
"""
from __future__ import annotations

import json
import math
import os
import signal
import sys
import threading
import time
from pathlib import Path

import torch

from featrecon.checkpoint import (LATEST, checkpoint_config, load_checkpoint, load_state, rng_state, save_checkpoint,
                                  set_rng_state)
from featrecon.config import difference_text, first_difference, to_dict
from featrecon.errors import ConfigError, FeatreconError
from featrecon.training.run_dir import json_safe, prepare_run_dir
from featrecon.training.run_info import write_run_info
from featrecon.training.tensorboard import EventLog

__all__ = ["guard_run_dir", "open_run", "start_run", "StopSignals", "progress_bar", "JsonlLog", "append_jsonl",
           "SingleNetRun", "BadSteps", "Throughput", "every", "is_log_step", "is_ckpt_step", "BufferSnapshot", "optimizer_step",
           "run_step_loop"]


# ------------------------------------------------------------------ run directory

def guard_run_dir(out: str | os.PathLike, resume: bool) -> Path | None:
    """The checkpoint to continue (``out/latest.pt`` when ``resume`` and it exists), else None.

    A run directory that already holds a checkpoint is refused without ``resume``.
    """
    latest = Path(out) / LATEST
    if latest.exists() and not resume:
        raise FeatreconError(f"{out}: run directory already holds a checkpoint; "
                             "pass --resume to continue it or choose another --out")
    return latest if (resume and latest.exists()) else None


def open_run(cfg, out: str | os.PathLike, resume: bool) -> tuple[torch.device, Path | None]:
    """A single-process plugin trainer's first checks: ``(device, checkpoint to resume or None)``.

    ``train.device`` must exist (CUDA asked for but absent is a ConfigError), ``out`` may hold a
    checkpoint only with ``resume`` (:func:`guard_run_dir`), and ``train.deterministic`` switches
    torch to deterministic algorithms.
    """
    dev = cfg.train.device
    if dev.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"train.device={dev}: CUDA is not available (torch.cuda.is_available() is false)")
    resume_from = guard_run_dir(out, resume)
    if cfg.train.deterministic:
        torch.use_deterministic_algorithms(True)
    return torch.device(dev), resume_from


def start_run(out: str | os.PathLike, cfg, command: str, step: int, total_steps: int,
              extra: dict | None = None) -> None:
    """Before the first step: create ``out``, clean it for a (re)start at ``step``, write config.yaml and run.json."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    prepare_run_dir(out, step)
    write_run_info(out, cfg, command, {"resumed_at_step": step, "total_steps": total_steps, **(extra or {})})


class SingleNetRun:
    """The run state a plugin trainer shares with the others: one network ``self.net`` trained by
    ``self.optimizer``; ``step``, ``samples`` (the sampler's position), ``skipped`` (:class:`BadSteps`),
    ``metrics``, ``stop`` and ``events``; saved to and resumed from ``out/latest.pt`` of kind
    :attr:`KIND`, whose config section :attr:`SECTION` a resume may not change but for its
    ``steps``. A subclass sets ``cfg``, ``out``, ``net`` and ``optimizer``, calls :meth:`_init_run`
    and may add to the checkpoint with :meth:`_extra_state` / :meth:`_resume_extra`."""

    KIND = ""
    SECTION = ""

    def _init_run(self, resume_from: Path | None) -> None:
        self.step, self.samples, self.metrics = 0, 0, {}
        self.skipped = BadSteps(self.cfg.train.max_bad_steps)
        self.stop = StopSignals()
        self.events = None  # the run's EventLog while the step loop runs
        if resume_from is not None:
            self._load_resume(resume_from)

    def _load_resume(self, path: Path) -> None:
        ckpt = load_checkpoint(path, kind=self.KIND)
        diff = first_difference(to_dict(checkpoint_config(ckpt, path))[self.SECTION], to_dict(self.cfg)[self.SECTION],
                                ignore=("steps",), prefix=f"{self.SECTION}.")  # a resume may only raise the steps
        if diff:
            raise ConfigError(f"{path}: cannot resume: {diff[0]} differs from the stored run ({difference_text(diff)})")
        self._resume_extra(ckpt, path)
        load_state(self.net, ckpt["models"][self.KIND], self.KIND, path)
        self.optimizer.load_state_dict(ckpt["optimizer"])
        set_rng_state(ckpt["rng"])
        self.step, self.samples = int(ckpt["step"]), int(ckpt["sampler"]["samples"])
        self.skipped.total, self.metrics = int(ckpt.get("bad_steps", 0)), dict(ckpt.get("metrics", {}))

    def _resume_extra(self, ckpt: dict, path: Path) -> None:
        """A subclass's own checks and state on resume (before the shared state is loaded)."""

    def _extra_state(self) -> dict:
        """A subclass's own checkpoint entries (merged into :meth:`state`)."""
        return {}

    def state(self) -> dict:
        extra = self._extra_state()
        return {"kind": self.KIND, "step": self.step, "config": to_dict(self.cfg),
                "models": {self.KIND: self.net.state_dict()}, "optimizer": self.optimizer.state_dict(),
                "sampler": {"samples": self.samples, "world_size": 1}, "bad_steps": self.skipped.total,
                "metrics": self.metrics, **extra, "rng": {**rng_state(), **extra.get("rng", {})}}

    def save(self) -> Path:
        save_checkpoint(Path(self.out) / LATEST, self.state())
        return Path(self.out) / LATEST


# ------------------------------------------------------------------ signals, progress, logs

class StopSignals:
    """``with StopSignals() as stop: ... if stop.requested: break``.

    Inside the block SIGINT and SIGTERM only record their number (:attr:`signum`); the
    previous handlers come back on exit. Outside the main thread (where Python cannot
    install handlers) it installs nothing.
    """

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.signum: int | None = None
        self._old: dict = {}

    def _handle(self, signum, frame) -> None:  # noqa: ARG002
        self.signum = signum

    @property
    def requested(self) -> bool:
        return self.signum is not None

    def __enter__(self) -> "StopSignals":
        if threading.current_thread() is threading.main_thread():
            self._old = {s: signal.signal(s, self._handle) for s in self.SIGNALS}
        return self

    def __exit__(self, *exc) -> None:
        for s, h in self._old.items():
            signal.signal(s, h)
        self._old = {}


def progress_bar(total: int, initial: int, desc: str, enabled: bool = True):
    """A tqdm progress bar in steps on stderr, or None when not ``enabled``."""
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc=desc, unit="step", dynamic_ncols=True, file=sys.stderr)


def append_jsonl(path: str | os.PathLike, record: dict, default=None) -> None:
    """Append one strict-JSON line (non-finite floats as null) to ``path``."""
    with open(path, "a") as f:
        f.write(json.dumps(json_safe(record), default=default) + "\n")


class JsonlLog:
    """An open JSONL file, one flushed line per :meth:`write`; every call is a no-op when not ``enabled``.

    ``events``: an :class:`~featrecon.training.tensorboard.EventLog` that also receives every
    record with a ``step`` as TensorBoard scalars (closed with the log).
    """

    def __init__(self, path: str | os.PathLike, enabled: bool = True, events=None) -> None:
        self._f = open(path, "a") if enabled else None
        self.events = events if enabled else None

    def write(self, record: dict) -> None:
        if self._f is not None:
            self._f.write(json.dumps(json_safe(record)) + "\n")
            self._f.flush()
            if self.events is not None and "step" in record:
                self.events.scalars(record["step"], record)

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None
        if self.events is not None:
            self.events.close()
            self.events = None

    def __enter__(self) -> "JsonlLog":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# ------------------------------------------------------------------ bad steps, cadence

class BadSteps:
    """Non-finite steps: ``record(ok, step)`` after each; True when ``limit`` consecutive bad ones were reached.

    ``total`` counts every bad step (resumed runs start from the checkpoint's count),
    ``streak`` the current run of consecutive ones, ``last_good`` the last good step (None: none yet).
    """

    def __init__(self, limit: int, total: int = 0) -> None:
        self.limit, self.total, self.streak, self.last_good = int(limit), int(total), 0, None

    def record(self, ok: bool, step: int) -> bool:
        if ok:
            self.streak, self.last_good = 0, step
            return False
        self.total += 1
        self.streak += 1
        return self.streak >= self.limit


class Throughput:
    """Samples per second between two logging steps: ``rate(step)`` since the previous call."""

    def __init__(self, step: int, samples_per_step: int) -> None:
        self.per_step = samples_per_step
        self._t, self._step = time.perf_counter(), step

    def rate(self, step: int) -> float:
        now = time.perf_counter()
        r = (step - self._step) * self.per_step / max(now - self._t, 1e-9)
        self._t, self._step = now, step
        return r


def every(step: int, n: int) -> bool:
    """Step ``step`` is a multiple of ``n`` (``n`` = 0: never)."""
    return bool(n) and step % n == 0


def is_log_step(step: int, log_every: int, total: int) -> bool:
    """Log every ``log_every`` steps and at the last step."""
    return step % log_every == 0 or step == total


def is_ckpt_step(step: int, ckpt_every: int, total: int) -> bool:
    """An intermediate checkpoint every ``ckpt_every`` steps (the final one is written after the loop)."""
    return step % ckpt_every == 0 and step < total


# ------------------------------------------------------------------ a plugin trainer's loop

class BufferSnapshot:
    """The buffers of ``modules`` (BatchNorm statistics) saved before a forward pass with :meth:`save`
    and put back with :meth:`restore` when its step is skipped: a non-finite batch must not poison
    the running statistics."""

    def __init__(self, *modules) -> None:
        self.buffers = [b for m in modules for b in m.buffers()]
        self._saved: list = []

    def save(self) -> None:
        self._saved = [b.detach().clone() for b in self.buffers]

    def restore(self, keep=None) -> None:
        """Put the saved values back (``keep``: a 0-d bool tensor; where true the new values stay,
        without a host sync)."""
        with torch.no_grad():
            for b, old in zip(self.buffers, self._saved):
                b.copy_(old if keep is None else torch.where(keep, b, old))


def optimizer_step(loss, optimizer, params) -> bool:
    """``backward`` and ``optimizer.step()`` when the loss and the gradient are finite; False (no step)
    otherwise. One host sync: the loss and the total gradient norm are checked together."""
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    params = [p for p in params if p.grad is not None]
    ok = torch.isfinite(loss.detach())
    if params:
        ok = ok & torch.isfinite(torch.nn.utils.clip_grad_norm_(params, math.inf, foreach=True))
    ok = bool(ok)
    if ok:
        optimizer.step()
    return ok


def run_step_loop(trainer, loader, *, total: int, command: str, samples_per_step: int, log_every: int,
                  ckpt_every: int, step_fn, record_fn, postfix_fn=None, after_step=None,
                  what: str = "loss", buffers: BufferSnapshot | None = None) -> bool:
    """Run ``step_fn`` on every batch of ``loader``; True when a signal stopped it before ``total``.

    ``trainer`` has ``step`` and ``samples`` (advanced here), ``skipped`` (:class:`BadSteps`),
    ``stop`` (:class:`StopSignals`), ``out``, ``quiet`` and ``save()``; ``trainer.events`` is the
    run's :class:`~featrecon.training.tensorboard.EventLog` while the loop runs (None after).
    ``step_fn(batch) -> (ok, stats)``: one optimisation step, ``ok`` False when it was skipped
    for a non-finite loss or gradient (:func:`optimizer_step`); ``trainer.skipped.limit`` consecutive
    ones stop the run with an error naming ``what``. At log steps ``record_fn(stats, rate)`` gives the
    ``metrics.jsonl`` record (``step`` and ``bad_steps`` are added; ``rate``: samples/s) and
    ``postfix_fn(record)`` the progress bar's postfix. ``after_step()`` runs after every step
    (e.g. validation), then the checkpoint cadence ``ckpt_every``. ``buffers``: saved before every
    step and restored when it was skipped (the depth-VO trainer's policy).
    """
    out = Path(trainer.out)
    speed = Throughput(trainer.step, samples_per_step)
    bar = log = None
    with trainer.stop:
        try:
            bar = progress_bar(total, trainer.step, command, enabled=not trainer.quiet)
            log = JsonlLog(out / "metrics.jsonl", events=EventLog(out))
            trainer.events = log.events
            for batch in loader:
                if buffers is not None:
                    buffers.save()
                ok, stats = step_fn(batch)
                if not ok and buffers is not None:
                    buffers.restore()
                if trainer.skipped.record(ok, trainer.step + 1):
                    raise FeatreconError(f"{trainer.skipped.streak} consecutive steps with a non-finite {what} or "
                                         f"gradient "
                                         f"(step {trainer.step + 1}); last checkpoint: {out / LATEST}")
                trainer.step += 1
                trainer.samples += samples_per_step
                if is_log_step(trainer.step, log_every, total):
                    rate = speed.rate(trainer.step)
                    record = {"step": trainer.step, **record_fn(stats, rate), "bad_steps": trainer.skipped.total}
                    log.write(record)
                    if bar is not None and postfix_fn is not None:
                        bar.set_postfix(**postfix_fn(record))
                if bar is not None:
                    bar.update(1)
                if after_step is not None:
                    after_step()
                if is_ckpt_step(trainer.step, ckpt_every, total):
                    trainer.save()
                if trainer.stop.requested:
                    break
        finally:
            if bar is not None:
                bar.close()
            if log is not None:
                log.close()
            trainer.events = None
    return trainer.stop.requested and trainer.step < total
