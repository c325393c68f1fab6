"""Counting non-finite training steps on the device, read by the host only at check points.

A step is *bad* when its loss or its gradient norm is not finite; the optimiser then
skips it (fused Adam's ``found_inf``: parameters, moments and step count untouched). The
trainer learns about bad steps only when it calls :meth:`NonFiniteCounters.read` -- at logging,
checkpoint and validation steps -- so the training step itself has no host-device sync.

All counters are 0-d tensors on the training device:

* ``total``: bad steps since the counters were created;
* ``streak``: the current run of consecutive bad steps (0 after a good step);
* ``worst``: the longest streak since the last :meth:`read` (a streak that ended between
  two reads still counts against ``train.max_bad_steps``);
* ``last_good``: the trainer step number of the last good step (-1: none yet).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass
class HealthReport:
    """What :meth:`NonFiniteCounters.read` returns (host integers)."""

    total: int
    streak: int
    worst: int
    last_good: int


class NonFiniteCounters:
    """``update(ok, step)`` after every step (no sync), ``read()`` at check points (one sync)."""

    def __init__(self, device: torch.device, last_good: int = -1) -> None:
        z = lambda v=0: torch.tensor(v, dtype=torch.int64, device=device)  # noqa: E731
        self.total, self.streak, self.worst, self.last_good = z(), z(), z(), z(last_good)

    def update(self, ok: torch.Tensor, step: int) -> None:
        """ok: 0-d bool tensor (this step was applied); step: the step's number (1-based)."""
        bad = (~ok).to(torch.int64)
        self.total.add_(bad)
        self.streak.add_(bad).mul_(bad)  # +1 on a bad step, reset to 0 on a good one
        torch.maximum(self.worst, self.streak, out=self.worst)
        torch.where(ok, torch.full_like(self.last_good, step), self.last_good, out=self.last_good)

    def read(self) -> HealthReport:
        """The counters on the host (one device sync); resets ``worst`` to the current streak."""
        total, streak, worst, last_good = torch.stack([self.total, self.streak, self.worst, self.last_good]).tolist()
        self.worst.copy_(self.streak)
        return HealthReport(int(total), int(streak), int(worst), int(last_good))
