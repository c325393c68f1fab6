"""Running statistics of BatchNorm layers: PyTorch's exponential average or Caffe's.

A BatchNorm layer normalises with the batch's own mean and variance while training and with
running statistics at test time. How those running statistics average the batches differs:

* ``"torch"`` (``nn.BatchNorm2d``, momentum 0.1): ``r <- 0.9 r + 0.1 x`` from ``r = 0`` (mean) /
  ``1`` (variance), so test time sees about the last 10 batches.
* ``"caffe"`` (Caffe's ``BatchNorm`` layer, ``moving_average_fraction`` f = 0.999 by default; the
  released prototxts set only ``use_global_stats: false``): accumulators ``a <- f a + x`` and
  ``s <- f s + 1``, used as ``a / s``, i.e. an exponential average over about the last
  ``1 / (1 - f)`` = 1000 batches, corrected for its start (the first batch replaces the initial
  values). That is ``r <- r + w (x - r)`` with ``w = (1 - f) / (1 - f^n)`` at the n-th batch,
  n counted by the layer's own ``num_batches_tracked``; so a run resumed or fine-tuned from a
  checkpoint continues the average, as a caffemodel's scale-factor blob does (encoder weights
  loaded from a file bring their own count).

Both keep the unbiased batch variance (Caffe's ``m / (m - 1)``) and eps 1e-5, and both train the
same weights (a training step normalises with its own batch); only the averaging differs, and
the state dict is the same. :class:`CaffeBatchNorm2d` updates with tensor operations only: no
host synchronisation per layer, and nothing that changes between steps for ``torch.compile`` to
recompile on.
"""
from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["BN_STATS", "CAFFE_FRACTION", "CaffeBatchNorm2d", "caffe_weight", "use_running_stats"]

BN_STATS = ("caffe", "torch")
CAFFE_FRACTION = 0.999  # Caffe's BatchNormParameter.moving_average_fraction default


def caffe_weight(n: torch.Tensor, fraction: float = CAFFE_FRACTION) -> torch.Tensor:
    """Weight of the ``n``-th batch (n >= 1) in Caffe's average: (1 - f) / (1 - f^n), float32 on
    ``n``'s device; exactly 1 at n = 1 (f rounded to float32 once, so both differences are exact).
    f enters as a Python number: no host-to-device copy, which would wait for the device."""
    f = float(np.float32(fraction))
    return (1.0 - f) / (1.0 - f ** n.to(torch.float32))


class CaffeBatchNorm2d(nn.BatchNorm2d):
    """``nn.BatchNorm2d`` whose running statistics follow Caffe's average (module docstring);
    ``fraction`` is Caffe's ``moving_average_fraction``. Evaluation is ``nn.BatchNorm2d``'s."""

    fraction: float = CAFFE_FRACTION

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not (self.training and self.track_running_stats):
            return super().forward(x)
        self._check_input_dim(x)
        # momentum 1 into fresh buffers: F.batch_norm leaves this batch's mean and unbiased variance there
        mean, var = torch.zeros_like(self.running_mean), torch.ones_like(self.running_var)
        y = F.batch_norm(x, mean, var, self.weight, self.bias, True, 1.0, self.eps)
        with torch.no_grad():
            self.num_batches_tracked.add_(1)
            w = caffe_weight(self.num_batches_tracked, self.fraction).to(self.running_mean.dtype)
            self.running_mean.lerp_(mean, w)
            self.running_var.lerp_(var, w)
        return y


def use_running_stats(module: nn.Module, mode: str, fraction: float = CAFFE_FRACTION) -> int:
    """Make every BatchNorm layer under ``module`` average its statistics as ``mode`` (module
    docstring): ``"caffe"`` turns each ``nn.BatchNorm2d`` into a :class:`CaffeBatchNorm2d` in place
    (same parameters, buffers and state-dict keys), ``"torch"`` turns a :class:`CaffeBatchNorm2d`
    back. Other subclasses of ``nn.BatchNorm2d`` are left as they are. Returns the number of
    layers that now follow ``mode``."""
    if mode not in BN_STATS:
        raise ValueError(f"BatchNorm statistics: expected one of {', '.join(BN_STATS)}, got {mode!r}")
    if not 0.0 < fraction < 1.0:
        raise ValueError(f"moving-average fraction: expected a value in (0, 1), got {fraction}")
    layers = [m for m in module.modules() if type(m) in (nn.BatchNorm2d, CaffeBatchNorm2d)]
    for m in layers:
        if mode == "caffe":
            m.__class__ = CaffeBatchNorm2d
            m.fraction = float(fraction)
        else:
            m.__class__ = nn.BatchNorm2d
            m.__dict__.pop("fraction", None)
    return len(layers)
