"""Learning-rate schedules that are a function of the step: the step decay and linear warm-up.

``lr(step) = train.lr * warm(step) * lr_gamma ** (step // period)`` (the ``step`` schedule; the
``none`` schedule has no decay), with ``warm(step) = min(1, (step + 1) / warmup_steps)``
(1 when ``warmup_steps`` is 0) and ``period = lr_period(train)``.
"""
from __future__ import annotations

__all__ = ["lr_period", "lr_factor"]


def lr_period(t) -> int:
    """Iterations between two decays of the step schedule: ``round(lr_step_fraction * steps)``
    when ``train.lr_step_fraction`` > 0 (a period that scales with the run), else ``train.lr_step``."""
    if t.lr_step_fraction > 0:
        return max(1, round(t.lr_step_fraction * t.steps))
    return t.lr_step


def lr_factor(t):
    """``step -> multiplier of train.lr`` for ``train`` config ``t`` (schedule ``step`` or ``none``)."""
    period, gamma, warm, decay = lr_period(t), t.lr_gamma, t.warmup_steps, t.schedule == "step"

    def factor(step: int) -> float:
        w = min(1.0, (step + 1) / warm) if warm > 0 else 1.0
        return w * (gamma ** (step // period) if decay else 1.0)

    return factor
