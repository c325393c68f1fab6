"""Running statistics of BatchNorm layers: PyTorch's exponential average or Caffe's.

A BatchNorm layer normalises with the batch's own mean and variance while training and with
running statistics at test time. How those running statistics average the batches differs:

* ``"torch"`` (``nn.BatchNorm2d``, momentum 0.1): ``r <- 0.9 r + 0.1 x`` from ``r = 0`` (mean) /
  ``1`` (variance), so test time sees about the last 10 batches.
* ``"caffe"`` (Caffe's ``BatchNorm`` layer, ``moving_average_fraction`` f = 0.999 by default; the
  released prototxts set only ``use_global_stats: false``): accumulators ``a <- f a + x`` and
  ``s <- f s + 1``, used as ``a / s``, i.e. an exponential average over about the last
  ``1 / (1 - f)`` = 1000 batches, corrected for its start (the first batch replaces the initial
  values). That is PyTorch's update with momentum ``(1 - f) / (1 - f^n)`` at the n-th batch, which
  :func:`use_running_stats` sets before every training forward pass from the layer's own
  ``num_batches_tracked``; so a run resumed or fine-tuned from a checkpoint continues the average,
  as a caffemodel's scale-factor blob does (encoder weights loaded from a file bring their own count).

Both keep the unbiased batch variance (Caffe's ``m / (m - 1)``) and eps 1e-5; only the averaging
differs. The state dict is the same either way.
"""
from __future__ import annotations

from torch import nn

__all__ = ["BN_STATS", "CAFFE_FRACTION", "caffe_momentum", "use_running_stats"]

BN_STATS = ("caffe", "torch")
CAFFE_FRACTION = 0.999  # Caffe's BatchNormParameter.moving_average_fraction default


def caffe_momentum(n: int, fraction: float = CAFFE_FRACTION) -> float:
    """PyTorch momentum that makes the ``n``-th update (n >= 1) equal Caffe's: (1 - f) / (1 - f^n)."""
    if n < 1:
        raise ValueError(f"n: expected a batch count >= 1, got {n}")
    return (1.0 - fraction) / (1.0 - fraction ** n)


def _caffe_pre_hook(module: nn.modules.batchnorm._BatchNorm, args) -> None:  # noqa: ARG001
    if module.training and module.track_running_stats and module.num_batches_tracked is not None:
        module.momentum = caffe_momentum(int(module.num_batches_tracked) + 1, module.caffe_fraction)


def use_running_stats(module: nn.Module, mode: str, fraction: float = CAFFE_FRACTION) -> int:
    """Make every BatchNorm layer under ``module`` average its statistics as ``mode`` (see the module
    docstring). Returns the number of layers changed; ``"torch"`` leaves them as built."""
    if mode not in BN_STATS:
        raise ValueError(f"BatchNorm statistics: expected one of {', '.join(BN_STATS)}, got {mode!r}")
    if not 0.0 < fraction < 1.0:
        raise ValueError(f"moving-average fraction: expected a value in (0, 1), got {fraction}")
    layers = [m for m in module.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    if mode == "torch":
        return 0
    for m in layers:
        if getattr(m, "caffe_fraction", None) is None:
            m.register_forward_pre_hook(_caffe_pre_hook)
        m.caffe_fraction = float(fraction)
    return len(layers)
