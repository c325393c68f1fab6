"""The optimiser step of the run loop and its one non-finite policy (:class:`OptimizerSteps`).

A step whose loss or gradient is not finite is skipped: parameters, Adam's moments and step
count, and the BatchNorm statistics stay as they were. Two paths:

* sync-free (fused Adam, no fp16 GradScaler): the device skips the update through ``found_inf``;
  :class:`~featrecon.training.nonfinite_counters.NonFiniteCounters` count bad steps on the
  device and the host reads them at check steps (log, checkpoint, validation, the last);
* checked (fp16 GradScaler, or Adam without fused support): the host checks every step.

``train.max_bad_steps`` consecutive bad steps raise :class:`NumericalFault`, naming the first bad
term and the last good checkpoint. Under DDP every rank skips together.
"""
from __future__ import annotations

import math

import torch

from featrecon.checkpoint import LATEST
from featrecon.errors import FeatreconError
from featrecon.training.loop import BufferSnapshot, is_val_step

__all__ = ["NumericalFault", "OptimizerSteps"]


class NumericalFault(FeatreconError):
    """Too many consecutive steps with a non-finite loss or gradient."""


class OptimizerSteps:
    """The step methods of :class:`~featrecon.training.run.Run`, which sets what they read: ``t``
    (train settings), ``optimizer``, ``params``, ``scaler``, ``world``, ``device``, ``skipped``,
    ``nonfinite``, ``_bad_base``, ``step``, ``saved_step``, ``out`` and ``task.WHAT``."""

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
        t = self.t
        return (self.step % t.log_every == 0 or self.step % t.ckpt_every == 0 or self.step >= t.steps
                or is_val_step(self.step, t))

    def _apply_step_sync_free(self, total: torch.Tensor) -> torch.Tensor:
        """Backward + fused Adam step that the device skips when the loss or gradient is not finite.

        Returns ``ok``, a 0-d bool tensor on the device (all ranks agree under DDP); nothing
        here waits for the device.
        """
        self.optimizer.zero_grad(set_to_none=True)
        total.backward()
        clip = self.t.grad_clip if self.t.grad_clip > 0 else math.inf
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
        if rep.worst < self.t.max_bad_steps:
            return
        bad = f"{self.task.WHAT} or gradient"
        if terms is not None and rep.streak > 0:  # the current step is bad: name its first bad term
            bad = next((k for k, v in terms.items() if torch.is_tensor(v) and not torch.isfinite(v)), "gradient")
        last = rep.last_good if rep.last_good >= 0 else None
        raise NumericalFault(f"{rep.worst} consecutive steps with non-finite {bad} "
                             f"(step {self.step}, last finite step {last}); {self._last_checkpoint()}")

    def _apply_step(self, total: torch.Tensor, terms: dict) -> str | None:
        """Backward + optimiser step with host checks; returns the name of the bad term when skipped.

        The path for fp16 (GradScaler) and for optimisers without ``found_inf`` support.
        """
        bad = None if torch.isfinite(total) else next(
            (k for k, v in terms.items() if torch.is_tensor(v) and not torch.isfinite(v)), self.task.WHAT)
        if self.world > 1:  # every rank skips together, or DDP's gradient all-reduce would hang
            flag = torch.tensor([0.0 if bad is None else 1.0], device=self.device)
            torch.distributed.all_reduce(flag, op=torch.distributed.ReduceOp.MAX)
            if flag.item() > 0 and bad is None:
                bad = f"{self.task.WHAT} (on another rank)"
        if bad is not None:
            return bad
        self.optimizer.zero_grad(set_to_none=True)
        if self.scaler is not None:
            self.scaler.scale(total).backward()
            self.scaler.unscale_(self.optimizer)
        else:
            total.backward()
        clip = self.t.grad_clip if self.t.grad_clip > 0 else math.inf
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
