"""The pieces of the run loop (:class:`~featrecon.training.run.Run`), usable on their own.

* :func:`guard_run_dir` -- a run directory holding a checkpoint is continued only with
  ``resume``; :func:`start_run` -- creates it, cleans what a killed process left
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
* :class:`BufferSnapshot` -- BatchNorm statistics saved before a step and put back when it is
  skipped.
"""
from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
from pathlib import Path

import torch

from featrecon.checkpoint import LATEST
from featrecon.errors import FeatreconError
from featrecon.training.run_dir import json_safe, prepare_run_dir
from featrecon.training.run_info import write_run_info

__all__ = ["guard_run_dir", "start_run", "StopSignals", "progress_bar", "JsonlLog", "append_jsonl", "BadSteps",
           "Throughput", "every", "is_log_step", "is_ckpt_step", "is_val_step", "BufferSnapshot"]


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


def start_run(out: str | os.PathLike, cfg, command: str, step: int, total_steps: int,
              extra: dict | None = None) -> None:
    """Before the first step: create ``out``, clean it for a (re)start at ``step``, write config.yaml and run.json."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    prepare_run_dir(out, step)
    write_run_info(out, cfg, command, {"resumed_at_step": step, "total_steps": total_steps, **(extra or {})})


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


def is_val_step(step: int, t) -> bool:
    """Validate at step ``step`` of train config ``t``: every ``t.val_every`` steps and, when
    ``t.val_tail_every`` > 0, also every ``t.val_tail_every`` steps from ``t.val_tail * t.steps`` on
    (the points the ablation's convergence rule fits over a run's last quarter)."""
    if not t.val_every:
        return False
    tail = bool(t.val_tail_every) and step >= t.val_tail * t.steps and step % t.val_tail_every == 0
    return tail or step % t.val_every == 0


def is_ckpt_step(step: int, ckpt_every: int, total: int) -> bool:
    """An intermediate checkpoint every ``ckpt_every`` steps (the final one is written after the loop)."""
    return step % ckpt_every == 0 and step < total


# ------------------------------------------------------------------ BatchNorm statistics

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
